"""Adam's step without the optimiser's per-call Python work.

``torch.optim.Adam(fused=True).step()`` spends more time in Python (profiling hooks,
regrouping tensors by device, building state lists) than in its kernel at the paper's sizes:
about 160 us of which the kernel is 80-100 us on this project's 2-core CPU. This class keeps a
real ``torch.optim.Adam`` for its state and ``state_dict`` (so checkpoints stay standard) and
calls the same fused kernel with lists built once. A test checks it matches ``Adam.step``
bit for bit; where the kernel is missing it falls back to ``Adam.step``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch


class FastAdam:
    """``step(grads)`` applies Adam to ``params`` with gradients given as a list."""

    def __init__(self, params: Sequence[torch.nn.Parameter], lr: float) -> None:
        self.params = list(params)
        try:
            self.optimizer = torch.optim.Adam(self.params, lr=lr, fused=True)
            self._fused = hasattr(torch, "_fused_adam_")
        except (RuntimeError, ValueError):  # a device without the fused kernel
            self.optimizer = torch.optim.Adam(self.params, lr=lr)
            self._fused = False
        self._lists: tuple[list[torch.Tensor], ...] | None = None

    def step(self, grads: Sequence[torch.Tensor]) -> None:
        if self._lists is None:
            self._step_through_optimizer(grads)
            if self._fused:
                state = [self.optimizer.state[p] for p in self.params]
                # every parameter's step count as a view of one tensor: one add per step
                self._steps = torch.stack([s["step"] for s in state])
                for i, s in enumerate(state):
                    s["step"] = self._steps[i]
                self._lists = tuple(
                    [s[key] for s in state] for key in ("exp_avg", "exp_avg_sq", "step")
                )
            return
        exp_avgs, exp_avg_sqs, steps = self._lists
        group = self.optimizer.param_groups[0]
        beta1, beta2 = group["betas"]
        self._steps.add_(1)
        torch._fused_adam_(
            self.params,
            list(grads),
            exp_avgs,
            exp_avg_sqs,
            [],
            steps,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            amsgrad=False,
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )

    def _step_through_optimizer(self, grads: Sequence[torch.Tensor]) -> None:
        for p, g in zip(self.params, grads, strict=True):
            p.grad = g
        self.optimizer.step()
        for p in self.params:
            p.grad = None

    def state_dict(self) -> dict:
        return self.optimizer.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state)
        self._lists = None  # the optimiser replaced its state tensors: rebuild on next step
