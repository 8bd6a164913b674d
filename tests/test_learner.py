"""Double DQN targets by hand, the replay ring, epsilon schedule, discretiser."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import branching_net

from posetsearch.agent.replay import ReplayBuffer, ReplaySamples
from posetsearch.agent.targets import double_dqn_targets
from posetsearch.agent.trainer import epsilon_at
from posetsearch.envs import DiscretiseActions, make_env, resolve_modules
from posetsearch.planning.trainer_plan import plan_trainer
from posetsearch.spec import ActionsSpec, AgentSpec, EnvSpec


def test_double_dqn_target_by_hand_terminal_and_truncated():
    # two transitions, two modules, three bins
    q_online = torch.tensor(
        [[[1.0, 5.0, 2.0], [0.0, -1.0, 3.0]], [[9.0, 0.0, 0.0], [0.0, 8.0, 0.0]]]
    )
    q_target = torch.tensor(
        [[[10.0, 20.0, 30.0], [4.0, 5.0, 6.0]], [[7.0, 1.0, 1.0], [2.0, 3.0, 4.0]]]
    )
    rewards = torch.tensor([1.0, 2.0])
    terminated = torch.tensor([0.0, 1.0])  # transition 0 was truncated (not terminal): bootstrap
    y = double_dqn_targets(q_online, q_target, rewards, terminated, gamma=0.5)
    # online argmax: (1, 2) for transition 0 -> target values 20 and 6
    assert y.tolist() == [[1.0 + 0.5 * 20.0, 1.0 + 0.5 * 6.0], [2.0, 2.0]]
    y_mean = double_dqn_targets(q_online, q_target, rewards, terminated, 0.5, reduction="mean")
    assert y_mean.tolist() == [[1.0 + 0.5 * 13.0, 1.0 + 0.5 * 13.0], [2.0, 2.0]]
    # the update's own module-major layout (M, B, K) gives the same targets, transposed
    for reduction in ("module", "mean"):
        y_mb = double_dqn_targets(
            q_online.transpose(0, 1),
            q_target.transpose(0, 1),
            rewards,
            terminated,
            0.5,
            reduction=reduction,
            module_dim=0,
        )
        expected = double_dqn_targets(q_online, q_target, rewards, terminated, 0.5, reduction)
        assert y_mb.t().tolist() == expected.tolist()


def test_replay_finds_next_observation_by_index_and_respects_episode_ends():
    buf = ReplayBuffer(capacity=8, obs_dim=1, modules=2, seed=0)
    # episode A: 0 -> 1 -> 2 (terminated); episode B: 10 -> 11 -> 12 -> 13 (truncated)
    for o, o2, term, over in [(0, 1, False, False), (1, 2, True, True)]:
        buf.add(np.array([o]), np.array([o, o]), float(o), np.array([o2]), term, over)
    for o in (10, 11, 12):
        buf.add(np.array([o]), np.array([1, 1]), float(o), np.array([o + 1]), False, o == 12)
    assert len(buf) == 5
    seen = set()
    for _ in range(30):
        b = buf.sample(4)
        for o, o2, r, t in zip(
            b.obs_BI[:, 0], b.next_obs_BI[:, 0], b.rewards_B, b.terminated_B, strict=True
        ):
            assert o2 == o + 1 and r == o  # next observation is the stored successor
            assert bool(t) == (o.item() == 1)
            seen.add(int(o))
    assert seen == {0, 1, 10, 11, 12}  # never a transition from a final observation


def test_replay_overwrites_the_oldest_and_stays_consistent():
    buf = ReplayBuffer(capacity=5, obs_dim=1, modules=1, seed=1)
    for o in range(20):
        buf.add(np.array([o]), np.array([0]), float(o), np.array([o + 1]), False, False)
    b = buf.sample(64)
    assert torch.all(b.next_obs_BI == b.obs_BI + 1) and b.obs_BI.min() >= 16


def test_replay_gathers_both_observations_and_the_acting_one_as_one_block_across_the_wrap():
    """A batch's s, s' and the observation to act on are views of one block of rows (the
    update's online pass reads it as it is); the successor of the ring's last slot is slot 0,
    also after a reload."""
    buf = ReplayBuffer(capacity=5, obs_dim=2, modules=1, seed=3)
    for o in range(22):  # the ring wraps four times; slot 4's successor is slot 0
        buf.add(
            np.array([o, -o]),
            np.array([o % 3]),
            float(o),
            np.array([o + 1, -o - 1]),
            o == 20,
            o == 20,
        )
    other = ReplayBuffer(capacity=5, obs_dim=2, modules=1, seed=3)
    other.load_state_dict(buf.state_dict())
    for ring in (buf, other):
        b = ring.sample(64, act_obs=np.array([0.25, 7.0]))
        assert b.rows.shape == (129, 2) and b.rows.is_contiguous()
        base = b.rows.untyped_storage().data_ptr()
        for view in (b.obs_BI, b.next_obs_BI, b.act_obs_1I):
            assert view.untyped_storage().data_ptr() == base
        assert b.act_obs_1I.tolist() == [[0.25, 7.0]]
        assert torch.equal(b.next_obs_BI, b.obs_BI + torch.tensor([1.0, -1.0]))
        assert torch.equal(b.rewards_B, b.obs_BI[:, 0])
        assert torch.equal(b.terminated_B, (b.obs_BI[:, 0] == 20).float())
        assert b.actions_BM.dtype == torch.int64
        assert torch.equal(b.actions_BM[:, 0], b.obs_BI[:, 0].long() % 3)
        # the ring holds 19 (slot 4), 20 (slot 0), 21 (the episode's last), 21 (the next
        # episode's first), 22: three transitions, one of them across the wrap
        assert set(b.obs_BI[:, 0].tolist()) == {19.0, 20.0, 21.0}
        assert ring.sample(8).rows.shape == (16, 2)  # no acting row unless asked for


def test_acting_rides_along_the_update_with_the_weights_it_starts_from():
    """The Q-values (and their argmax) the fused update returns for the acting row are what
    a separate acting pass gives, in module order, before the update changes the weights."""
    from posetsearch.agent.trainer import Trainer
    from posetsearch.spec import Spec
    from posetsearch.structure import from_levels

    spec = Spec.model_validate(
        {
            "name": "t",
            "env": {"id": "Hopper-v5"},
            "network": {"trunk": [16], "module_hidden": [8]},
            "agent": {"learning_starts": 0},
        }
    )
    env = make_env(spec.env)
    modules = resolve_modules(env, spec.actions)
    names = [m.name for m in modules]
    levels = [[names[2]], [names[0], names[1]]]  # not the index order
    trainer = Trainer(plan_trainer(spec, modules, from_levels(levels), seed=0))
    trainer.run(40)
    obs = trainer._obs
    for _ in range(3):
        expected = trainer.q_values(obs)
        q_MK, greedy = trainer.learner.begin_update(trainer.buffer.sample(32, act_obs=obs))
        torch.testing.assert_close(q_MK, expected, rtol=1e-5, atol=1e-6)
        assert greedy == expected.argmax(dim=-1).tolist()
        trainer.learner.finish_update()
    assert not torch.allclose(trainer.q_values(obs), expected)  # the updates changed them
    # the step interface the trainer drives: no update due, acting alone, nothing changes
    before = trainer.learner.updates
    q_MK, greedy = trainer.learner.begin_step(obs, trainer.buffer, updating=False)
    assert greedy is None and trainer.learner.end_step(trainer.buffer) is None
    torch.testing.assert_close(q_MK, trainer.q_values(obs))
    # an update due: acting rides in it, with the weights before the update
    expected = trainer.q_values(obs)
    q_MK, greedy = trainer.learner.begin_step(obs, trainer.buffer, updating=True)
    torch.testing.assert_close(q_MK, expected, rtol=1e-5, atol=1e-6)
    assert greedy == expected.argmax(dim=-1).tolist()
    assert trainer.learner.end_step(trainer.buffer) is not None
    assert trainer.learner.updates == before + 1


def test_the_first_update_on_an_empty_buffer_acts_first_and_updates_after_the_step():
    """The one update that cannot carry acting: the buffer is empty when the step begins, so
    acting is its own pass and the update samples once the step's transition is stored."""
    from posetsearch.agent.learner import DoubleDQNLearner

    net = branching_net(3, [2, 2], [[0, 1]], trunk=[8], module_hidden=[4])
    learner = DoubleDQNLearner(net, AgentSpec(batch_size=4, learning_starts=0), seed=0)
    ring = ReplayBuffer(capacity=8, obs_dim=3, modules=2, seed=0)
    obs = np.zeros(3, dtype=np.float32)
    q_MK, greedy = learner.begin_step(obs, ring, updating=True)
    assert greedy is None and q_MK.shape == (2, 2)
    with pytest.raises(ValueError):  # nothing to sample yet
        ring.sample(4)
    ring.add(obs, np.array([0, 1]), 1.0, obs + 1, False, False)
    assert learner.end_step(ring) is not None and learner.updates == 1


def test_replay_memory_for_humanoid_at_one_million_fits_the_goal():
    buf = ReplayBuffer(capacity=1_000_000, obs_dim=348, modules=17, seed=0)
    assert buf.nbytes() <= 1.6e9


def test_epsilon_schedules():
    agent = AgentSpec(epsilon={"start": 1.0, "end": 0.1, "decay_steps": 100})
    assert epsilon_at(agent, 0) == 1.0 and epsilon_at(agent, 50) == pytest.approx(0.55)
    assert epsilon_at(agent, 10**6) == pytest.approx(0.1)
    paper = AgentSpec(epsilon={"points": [[0, 1.0], [10000, 0.1], [100000, 0.01]]})
    assert epsilon_at(paper, 5000) == pytest.approx(0.55)
    assert epsilon_at(paper, 55000) == pytest.approx(0.055)
    assert epsilon_at(paper, 200000) == pytest.approx(0.01)


def test_noisy_agents_explore_with_their_own_epsilon_schedule():
    noisy = AgentSpec(algorithm="noisy-ddqn")  # the authors': 0.1 -> 0.01 over 10k steps
    assert epsilon_at(noisy, 0) == pytest.approx(0.1)
    assert epsilon_at(noisy, 5000) == pytest.approx(0.055)
    assert epsilon_at(noisy, 20000) == pytest.approx(0.01)
    assert epsilon_at(AgentSpec(algorithm="noisy-ddqn", noisy_epsilon=None), 0) == 0.0


@pytest.mark.parametrize("bootstrap", [True, False])
def test_a_time_limit_is_terminal_only_when_truncation_does_not_bootstrap(bootstrap):
    from posetsearch.agent.trainer import Trainer
    from posetsearch.spec import Spec
    from posetsearch.structure import parallel

    # Hopper held still lives past 5 steps: every episode ends at the time limit
    spec = Spec.model_validate(
        {
            "name": "t",
            "env": {"id": "Hopper-v5", "max_episode_steps": 5},
            "network": {"trunk": [8], "module_hidden": [8]},
            "agent": {"learning_starts": 10_000, "bootstrap_truncation": bootstrap},
        }
    )
    modules = resolve_modules(make_env(spec.env), spec.actions)
    trainer = Trainer(plan_trainer(spec, modules, parallel([m.name for m in modules]), seed=0))
    trainer.run(20)
    assert trainer.episode == 4
    stored = trainer.buffer.state_dict()
    terminal = stored["terminated"].numpy()
    assert terminal.sum() == (0 if bootstrap else 4)


@pytest.mark.parametrize("eps", [0.0, 0.3, 1.0])
def test_epsilon_greedy_explores_each_module_uniformly_with_probability_eps(eps):
    from posetsearch.agent.trainer import Trainer
    from posetsearch.spec import Spec
    from posetsearch.structure import parallel

    spec = Spec.model_validate(
        {
            "name": "t",
            "env": {"id": "Hopper-v5"},
            "network": {"trunk": [8], "module_hidden": [8]},
            "actions": {"bins": {"foot_joint": 5}},
            "agent": {"learning_starts": 0, "epsilon": {"start": eps, "end": eps}},
        }
    )
    env = make_env(spec.env)
    modules = resolve_modules(env, spec.actions)
    trainer = Trainer(plan_trainer(spec, modules, parallel([m.name for m in modules]), seed=0))
    q = torch.full((3, 17), -1.0)
    q[:, 2] = 1.0  # greedy bin 2 for every module
    picks = np.stack([trainer.choose(q) for _ in range(4000)])
    assert picks.shape == (4000, 3) and picks.dtype == np.int64
    assert picks.min() >= 0 and (picks.max(axis=0) < [17, 17, 5]).all()
    # a module explores with probability eps and then draws any of its bins uniformly
    # (the greedy bin among them), so it leaves the greedy bin with eps * (bins - 1) / bins
    left = (picks != 2).mean(axis=0)
    np.testing.assert_allclose(left, eps * np.array([16 / 17, 16 / 17, 4 / 5]), atol=0.03)
    if eps == 1.0:
        counts = np.bincount(picks[:, 2], minlength=5)
        assert counts.min() > 0.8 * 4000 / 5  # foot_joint's 5 bins about equally often


def test_discretiser_maps_bins_to_the_box_and_back():
    env = make_env(EnvSpec(id="Hopper-v5"))
    modules = resolve_modules(env, ActionsSpec(bins={"foot_joint": 5}))
    wrapped = DiscretiseActions(env, modules)
    assert isinstance(wrapped.action_space, gym.spaces.MultiDiscrete)
    assert wrapped.action_space.nvec.tolist() == [17, 17, 5]
    np.testing.assert_allclose(wrapped.action(np.array([0, 8, 4])), [-1.0, 0.0, 1.0])
    assert wrapped.to_bins(np.array([-1.0, 0.01, 0.55])).tolist() == [0, 8, 3]
    assert wrapped.to_bins(np.array([5.0, -5.0, 0.0])).tolist() == [16, 0, 2]


@pytest.mark.parametrize("flat", [False, True])
def test_fast_adam_matches_torch_adam_bit_for_bit_and_after_a_reload(flat):
    from posetsearch.agent.adam import FastAdam

    torch.manual_seed(0)
    shapes = [(5, 7), (7,), (3, 7, 4), (300,)]
    ours = [torch.nn.Parameter(torch.randn(s)) for s in shapes]
    ref = [torch.nn.Parameter(p.detach().clone()) for p in ours]
    fast = FastAdam(ours, lr=1e-2)
    adam = torch.optim.Adam(ref, lr=1e-2, fused=True)
    sizes = [torch.Size(s).numel() for s in shapes]
    assert len({p.untyped_storage().data_ptr() for p in ours}) == 1  # one tensor underneath
    for i in range(6):
        flat_grad = torch.randn(sum(sizes))  # the gradients end to end, as the update has them
        grads = [g.view(s) for g, s in zip(flat_grad.split(sizes), shapes, strict=True)]
        if i == 3:  # a checkpoint round trip in the middle rebuilds the cached state lists
            fast.load_state_dict(fast.state_dict())
        fast.step(grads, flat_grad if flat else None)
        for p, g in zip(ref, grads, strict=True):
            p.grad = g.clone()
        adam.step()
        for a, b in zip(ours, ref, strict=True):
            assert torch.equal(a, b), f"step {i}"
    assert all(p.grad is None for p in ours)  # gradients stay outside .grad
    assert float(fast.state_dict()["state"][0]["step"]) == 6


def test_every_update_sees_the_weights_adam_wrote():
    """The update caches views of the parameters and FastAdam moves the parameters into one
    flat tensor: done in the wrong order, later updates would read the initial weights."""
    from conftest import autograd_loss_and_grads

    from posetsearch.agent.learner import DoubleDQNLearner

    torch.manual_seed(0)
    net = branching_net(4, [3, 3, 3], [[0], [1, 2]], trunk=[8], module_hidden=[5])
    agent = AgentSpec(lr=1e-2)
    learner = DoubleDQNLearner(net, agent, seed=0)
    obs, next_obs = torch.randn(16, 4), torch.randn(16, 4)
    actions, rewards, terminated = torch.randint(0, 3, (16, 3)), torch.randn(16), torch.zeros(16)
    batch = ReplaySamples(obs, actions, rewards, next_obs, terminated)
    losses = []
    for _ in range(3):
        expected, _ = autograd_loss_and_grads(  # with the weights as they are now
            net,
            learner.target,
            (obs, actions, rewards, next_obs, terminated),
            agent.gamma,
            agent.loss,
            agent.target_reduction,
        )
        losses.append(float(learner.update(batch)))
        torch.testing.assert_close(losses[-1], expected.item(), rtol=1e-5, atol=1e-6)
    assert losses[0] != losses[-1]  # the weights did change


@pytest.mark.parametrize("torch_lacks", ["the-op", "its-signature"])
def test_fast_adam_falls_back_to_torch_adam_where_the_private_op_is_not_as_expected(
    torch_lacks, monkeypatch
):
    """A torch without ``torch._fused_adam_`` (or with another signature) must still train,
    through the public optimiser, with the same steps as ``torch.optim.Adam``."""
    from posetsearch.agent.adam import FastAdam

    def other_signature(*args, **kwargs):
        raise TypeError("_fused_adam_() got an unexpected keyword argument 'beta1'")

    torch.manual_seed(0)
    ours = [torch.nn.Parameter(torch.randn(5, 7)), torch.nn.Parameter(torch.randn(7))]
    ref = [torch.nn.Parameter(p.detach().clone()) for p in ours]
    if torch_lacks == "the-op":
        monkeypatch.delattr(torch, "_fused_adam_")
    else:
        monkeypatch.setattr(torch, "_fused_adam_", other_signature)
    fast = FastAdam(ours, lr=1e-2)
    adam = torch.optim.Adam(ref, lr=1e-2)
    for i in range(4):
        grads = [torch.randn(5, 7), torch.randn(7)]
        fast.step(grads, torch.cat([g.reshape(-1) for g in grads]))
        for p, g in zip(ref, grads, strict=True):
            p.grad = g.clone()
        adam.step()
        for a, b in zip(ours, ref, strict=True):
            torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7, msg=f"step {i}")
    assert float(fast.state_dict()["state"][0]["step"]) == 4
