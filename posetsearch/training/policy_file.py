"""``posetsearch export``: a trained run as one file that needs torch alone.

The file maps one observation (a float tensor of the env's observation shape) to the
continuous action the greedy policy plays: per module the bin of highest Q, then that bin's
value (``low + i (high - low) / (bins - 1)``). With ``batch`` it maps a batch ``(B, I)`` of
any size B to ``(B, M)`` instead (a vectorised env, an offline evaluation): an exported
program has one input rank, so the two are separate files. Two formats: TorchScript
(``torch.jit.load``; deprecated from torch 2.10 on but still the most widely loadable, C++
included) and ``torch.export``'s ExportedProgram (``torch.export.load(path).module()``), its
successor. No posetsearch, gymnasium or MuJoCo is needed to run either.
"""

from __future__ import annotations

import io
import sys
import warnings
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from posetsearch.errors import RunFolderError
from posetsearch.running.runs import atomic_write_bytes
from posetsearch.training.evaluation import Which, load_policy


class GreedyContinuousPolicy(nn.Module):
    """Observation ``(I,)`` -> continuous action ``(M,)``: argmax bin per module, then its
    value from the bin table."""

    def __init__(self, net: nn.Module, table_MK: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("table_MK", table_MK)

    def forward(self, obs_I: torch.Tensor) -> torch.Tensor:
        q_MK = self.net(obs_I.to(torch.float32).unsqueeze(0))[0]
        bins_M = q_MK.argmax(dim=-1)
        return self.table_MK.gather(1, bins_M.unsqueeze(1)).squeeze(1)


class BatchedGreedyContinuousPolicy(GreedyContinuousPolicy):
    """Observations ``(B, I)`` -> continuous actions ``(B, M)``, row by row the action of
    :class:`GreedyContinuousPolicy`."""

    def forward(self, obs_BI: torch.Tensor) -> torch.Tensor:
        bins_BM = self.net(obs_BI.to(torch.float32)).argmax(dim=-1)
        return self.table_MK.gather(1, bins_BM.transpose(0, 1)).transpose(0, 1)


Format = Literal["torchscript", "pt2"]


def export_run(
    run_dir: Path,
    out: Path,
    which: Which = "best",
    fmt: Format = "torchscript",
    device: str = "cpu",
    quiet: bool = True,
    batch: bool = False,
) -> Path:
    """Write ``out``: the run's greedy policy traced (TorchScript) or exported
    (``torch.export``), checked against the network it came from on random observations
    (with ``batch``, on batches of several sizes) before it is kept."""

    out = Path(out)
    if out.exists():
        raise RunFolderError("exists already; choose another --out", where=str(out))
    if not out.parent.is_dir():
        raise RunFolderError("its folder does not exist", where=str(out))
    policy = load_policy(Path(run_dir), which, device)
    for note in policy.notes:  # e.g. best.pt torn: its previous copy is exported
        sys.stderr.write(f"posetsearch export: note: {note}\n")
    if not quiet:
        sys.stderr.write(
            f"posetsearch export: {policy.checkpoint.name} (step {policy.step:,}) as {fmt} on "
            f"{policy.device}, checked against the network on 8 random observations\n"
        )
    # a batch example of 2 rows: a size of 1 would be taken for a constant by torch.export
    example = torch.zeros((2, policy.obs_dim) if batch else policy.obs_dim, device=policy.device)
    table = torch.as_tensor(policy.table_MK).float().to(policy.device)
    kind = BatchedGreedyContinuousPolicy if batch else GreedyContinuousPolicy
    module = kind(policy.net, table).eval()
    module.requires_grad_(False)
    # traced with grad mode on: the network's in-place fast path (taken under no_grad) writes
    # into its outputs with ``out=``, which a caller with grad mode on could not run
    with torch.inference_mode(False), torch.enable_grad():
        if fmt == "torchscript":
            with warnings.catch_warnings():  # deprecated: said in --help and docs/commands.md
                warnings.simplefilter("ignore", DeprecationWarning)
                program = torch.jit.trace(module, example, check_trace=False)
            run = program
        else:
            dynamic = ({0: torch.export.Dim("batch", min=1, max=1 << 20)},) if batch else None
            program = torch.export.export(module, (example,), dynamic_shapes=dynamic)
            run = program.module()
        generator = torch.Generator().manual_seed(0)
        rows = (1, 3, 2, 17, 64, 5, 2, 1) if batch else (None,) * 8
        for n in rows:  # the file must act as the module does (no baked-in branch or size)
            shape = (n, policy.obs_dim) if batch else example.shape
            obs = torch.randn(shape, generator=generator).to(policy.device)
            if not torch.equal(run(obs), module(obs)):
                raise RuntimeError("the exported policy differs from the network it came from")
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        (torch.jit.save if fmt == "torchscript" else torch.export.save)(program, buf)
    atomic_write_bytes(out, buf.getvalue())
    return out
