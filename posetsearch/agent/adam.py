"""Adam's step without the optimiser's per-call Python work.

``torch.optim.Adam(fused=True).step()`` spends more time in Python (profiling hooks, regrouping
tensors by device, building state lists) than in its kernel at the paper's sizes
(docs/development-record.md has the measured split). This class keeps a real ``torch.optim.Adam``
for its state and ``state_dict`` (so checkpoints stay standard) and calls the same fused kernel with
lists built once. Given the gradients as one flat tensor too, it runs the kernel once over every
parameter (each is made a view of one flat tensor, and so are Adam's moments), so the kernel's
per-tensor work is paid once. A test checks both match ``Adam.step`` bit for bit; where the kernel
is missing it falls back to ``Adam.step``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch


class FastAdam:
    """``step(grads)`` applies Adam to ``params`` with gradients given as a list."""

    def __init__(self, params: Sequence[torch.nn.Parameter], lr: float) -> None:
        self.params = list(params)
        try:  # a torch without the fused kernel's op: the public optimiser, unfused
            self._fused = hasattr(torch, "_fused_adam_")
            self.optimizer = torch.optim.Adam(self.params, lr=lr, fused=self._fused or None)
        except (RuntimeError, ValueError):  # a device without the fused kernel
            self.optimizer = torch.optim.Adam(self.params, lr=lr)
            self._fused = False
        self._lists: tuple[list[torch.Tensor], ...] | None = None
        self._flat: list[torch.Tensor] | None = None  # the parameters as one tensor
        if self._fused and len({(p.device, p.dtype) for p in self.params}) == 1:
            # done here, before anyone takes views of the parameters (the update caches some)
            self._flat = [as_views_of_one_tensor(self.params)]

    def step(self, grads: Sequence[torch.Tensor], flat_grad: torch.Tensor | None = None) -> None:
        """One Adam step; ``flat_grad``, when given, holds ``grads`` end to end in order."""
        if self._lists is None:
            self._step_through_optimizer(grads)
            if self._fused:
                state = [self.optimizer.state[p] for p in self.params]
                # every parameter's step count as a view of one tensor: one add per step
                self._steps = torch.stack([s["step"] for s in state])
                self._one = torch.ones((), dtype=self._steps.dtype, device=self._steps.device)
                for i, s in enumerate(state):
                    s["step"] = self._steps[i]
                if self._flat is not None:  # the moments as views of one tensor each
                    self._flat_lists = tuple(
                        [as_views_of_one_tensor([s[key] for s in state])]
                        for key in ("exp_avg", "exp_avg_sq")
                    ) + ([self._steps[0]],)  # every parameter's count is the same
                self._lists = tuple(
                    [s[key] for s in state] for key in ("exp_avg", "exp_avg_sq", "step")
                )
            return
        per_param = grads
        if flat_grad is not None and self._flat is not None:
            params, grads = self._flat, [flat_grad]
            exp_avgs, exp_avg_sqs, steps = self._flat_lists
        else:
            params, grads = self.params, list(grads)
            exp_avgs, exp_avg_sqs, steps = self._lists
        group = self.optimizer.param_groups[0]
        beta1, beta2 = group["betas"]
        self._steps.add_(self._one)  # a tensor: a Python 1 is wrapped and converted each call
        try:
            torch._fused_adam_(
                params,
                grads,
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
        except (TypeError, RuntimeError, AttributeError):
            # a torch whose private op is gone or takes other arguments: the public optimiser
            # from here on (the same state tensors, so nothing is lost)
            self._steps.sub_(self._one)
            self._unfuse()
            self._step_through_optimizer(per_param)

    def _step_through_optimizer(self, grads: Sequence[torch.Tensor]) -> None:
        for p, g in zip(self.params, grads, strict=True):
            p.grad = g
        try:
            self.optimizer.step()
        except (TypeError, AttributeError):  # the fused op is not what this torch's Adam calls
            for state in self.optimizer.state.values():  # it counted the step before failing
                if "step" in state:
                    state["step"] -= 1
            self._unfuse()
            self.optimizer.step()
        for p in self.params:
            p.grad = None

    def _unfuse(self) -> None:
        """From here on the public optimiser's own loop (same state tensors, nothing lost)."""
        self._fused, self._lists = False, None
        for group in self.optimizer.param_groups:
            group["fused"] = False

    def state_dict(self) -> dict:
        return self.optimizer.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state)
        self._lists = None  # the optimiser replaced its state tensors: rebuild on next step


def as_views_of_one_tensor(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """Move ``tensors`` (same device and dtype) into one flat tensor, each becoming a view of
    it in order (``.data`` is replaced, so parameters keep their identity); returns it."""
    with torch.no_grad():
        flat = torch.cat([t.detach().reshape(-1) for t in tensors])
        offset = 0
        for t in tensors:
            t.data = flat[offset : offset + t.numel()].view_as(t)
            offset += t.numel()
    return flat
