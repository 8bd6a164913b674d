"""Networks, replay, learner and the training loop."""
