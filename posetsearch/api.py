"""The library behind every command: each function takes a validated spec, returns a result.

The CLI only parses arguments and prints ``result.render()``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from posetsearch.argument_checks import check_count, check_overrides
from posetsearch.errors import PosetsearchError
from posetsearch.planning.planner import Plan, make_plan
from posetsearch.spec import Spec
from posetsearch.structure import Structure, read_structure_file
from posetsearch.structure import load_structure as load_structure_file

if TYPE_CHECKING:
    from posetsearch.inference.pipeline import InferResult
    from posetsearch.training.comparison import CompareResult
    from posetsearch.training.evaluation import EvaluateResult
    from posetsearch.training.train_command import TrainResult
    from posetsearch.tuning import TuneResult


SpecLike = Spec | str | Path


def _preflight(spec: Spec) -> None:
    from posetsearch.running.executors import preflight

    preflight(spec.executor, spec.ray_address)


def as_spec(spec: SpecLike, overrides: Sequence[str] = ()) -> Spec:
    """A validated spec from a :class:`Spec`, a spec file or a shipped spec's bare name
    (``"hopper"``), with ``--set``-style overrides (``"probe.runs=5"``) applied."""
    check_overrides(overrides)
    if not isinstance(spec, (Spec, str, Path)):
        raise PosetsearchError(
            f"a spec is a Spec, a spec file's path or a shipped spec's name, not "
            f"{type(spec).__name__}",
            where="spec",
        )
    if isinstance(spec, Spec):
        if not overrides:
            return spec
        from posetsearch.spec import apply_override, validate_spec_data

        raw = spec.model_dump(mode="json")
        for text in overrides:
            apply_override(raw, text)
        return validate_spec_data(raw, source=spec._source)
    from posetsearch.spec import load_spec

    return load_spec(spec, overrides=list(overrides))


def load_structure(path: str | Path, *, env: Any = None) -> Structure:
    """Load a structure file and check it (partition, edges downward, acyclic, complete);
    given ``env``, check that it fits. ``env`` is a gymnasium ``Env`` (names, count and bounds
    are checked; bins are the spec's choice, not the env's) or a sequence of modules with
    ``name``, ``bins``, ``low`` and ``high`` such as a plan's (bins checked too)."""
    if env is not None:
        env = _modules_to_check(path, env)
    return load_structure_file(path, env)


def _modules_to_check(path: str | Path, env: Any) -> list[Any]:
    """``load_structure``'s ``env``: a gymnasium Env's modules (bins from the file), or a
    sequence of module-like objects; anything else is refused by name."""
    import gymnasium as gym

    if isinstance(env, gym.Env):
        from posetsearch.envs.make import check_spaces, resolve_modules
        from posetsearch.spec import ActionsSpec

        check_spaces(env, type(env.unwrapped).__name__, where="env")
        by_name = {m.name: m.bins for m in read_structure_file(path).modules}
        return [
            type(m)(m.name, m.index, by_name.get(m.name, m.bins), m.low, m.high)
            for m in resolve_modules(env, ActionsSpec())
        ]
    fields = ("name", "bins", "low", "high")
    if (
        isinstance(env, (str, bytes))
        or not isinstance(env, Sequence)
        or not all(all(hasattr(m, f) for f in fields) for m in env)
    ):
        raise PosetsearchError(
            f"must be a gymnasium Env or a sequence of modules with {', '.join(fields)} "
            f"(such as a plan's modules), not {type(env).__name__}",
            where="load_structure(env=...)",
        )
    return list(env)


def validate(spec: SpecLike, *, overrides: Sequence[str] = ()) -> Plan:
    """Every check ``posetsearch validate`` runs; returns the resolved :class:`Plan`."""
    return make_plan(as_spec(spec, overrides))


def plan(spec: SpecLike, *, overrides: Sequence[str] = (), out: Path | None = None) -> Plan:
    """The explicit plan ``posetsearch plan`` prints: modules, bins, probe jobs, stop rule."""
    return make_plan(as_spec(spec, overrides), out_dir=out)


def init(name: str, *, out: str | Path | None = None) -> Path:
    """Copy the shipped spec ``name`` into ``out`` (default ``NAME.yaml`` here), never over an
    existing file (``posetsearch init``); returns the file written."""
    from posetsearch.running.runs import atomic_write_text
    from posetsearch.spec import SHIPPED_SPECS, shipped_specs

    if name not in shipped_specs():
        raise PosetsearchError(
            f"no shipped spec {name!r}; choose one of {', '.join(shipped_specs())}", where="NAME"
        )
    target = Path(out) if out is not None else Path(f"{name}.yaml")
    if target.exists():
        raise PosetsearchError("exists already; choose another --out", where=str(target))
    if not target.parent.is_dir():
        raise PosetsearchError("its folder does not exist", where=str(target))
    atomic_write_text(target, (SHIPPED_SPECS / f"{name}.yaml").read_text(encoding="utf-8"))
    return target


def schema(which: str) -> dict[str, Any]:
    """The JSON Schema of the spec (``"spec"``) or of the structure file (``"structure"``)."""
    if which == "spec":
        from posetsearch.spec import spec_json_schema

        return spec_json_schema()
    if which == "structure":
        from posetsearch.structure import structure_json_schema

        return structure_json_schema()
    raise PosetsearchError(f"unknown schema {which!r}; choose 'spec' or 'structure'", "schema")


def show(path: str | Path, *, fmt: str = "text") -> str:
    """A structure file as ``posetsearch show`` prints it: text, or converted (``dot``,
    ``graphml``, ``node-link``; the registry is ``posetsearch.structure.render.FORMATTERS``)."""
    from posetsearch.structure.render import render_structure

    return render_structure(Path(path), fmt)


def train(
    spec: SpecLike,
    structure: str = "parallel",
    *,
    out: str | Path | None = None,
    steps: int | None = None,
    quiet: bool = False,
    argv: Sequence[str] | None = None,
    resume: bool = False,
    overrides: Sequence[str] = (),
    from_stage1: str | Path | None = None,
) -> TrainResult:
    """Stage 2: train ``spec``'s agent with a structure; write curve, summary, checkpoint.

    ``resume`` continues the run in ``out`` from its last resumable state (or returns it when
    it is finished); without it an earlier run in ``out`` is never overwritten.
    ``from_stage1``: a kept stage-1 run folder (``<infer --out>/traces/run_<i>`` of an
    inference made with ``keep_checkpoints``) to start from: its network, replay and
    exploration schedule (:mod:`posetsearch.training.warm_start`).
    """
    check_count(steps, "--steps")
    from posetsearch.training.train_command import run_training

    return run_training(
        as_spec(spec, overrides),
        structure,
        out=Path(out) if out is not None else None,
        steps=steps,
        quiet=quiet,
        argv=argv,
        resume=resume,
        from_stage1=Path(from_stage1) if from_stage1 is not None else None,
    )


def infer(
    spec: SpecLike,
    *,
    out: str | Path | None = None,
    workers: int | None = None,
    quiet: bool = False,
    argv: Sequence[str] | None = None,
    resume: bool = False,
    overrides: Sequence[str] = (),
    keep_checkpoints: bool = False,
) -> InferResult:
    """Stage 1 and structure inference (see :mod:`posetsearch.inference.pipeline`): returns the
    inferred :class:`~posetsearch.structure.Structure`, the structure file and the runs.
    ``keep_checkpoints`` keeps every stage-1 run's weights and replay
    (``traces/run_<i>/final.pt``), which ``train(from_stage1=...)`` starts from.

    >>> result = posetsearch.infer("quickstart", overrides=["probe.runs=2"])  # doctest: +SKIP
    >>> result.structure.levels, result.file.confidence.verdict
    """
    from posetsearch.inference.pipeline import run_inference

    check_count(workers, "--workers")
    spec = as_spec(spec, overrides)
    _preflight(spec)
    return run_inference(
        spec,
        out=Path(out) if out is not None else None,
        workers=workers,
        quiet=quiet,
        argv=argv,
        resume=resume,
        keep_checkpoints=keep_checkpoints,
    )


def compare(
    spec: SpecLike,
    structures: Sequence[str] | None = None,
    *,
    seeds: int = 2,
    steps: int | None = None,
    workers: int | None = None,
    out: str | Path | None = None,
    structure_file: str | Path | None = None,
    overrides: Sequence[str] = (),
    quiet: bool = False,
    argv: Sequence[str] | None = None,
    from_stage1: str | Path | None = None,
) -> CompareResult:
    """Train structures side by side over seeds (``posetsearch compare``): ``structures``
    as ``--structures`` names them (default: all), each for ``steps`` with ``seeds`` seeds."""
    from posetsearch.training.comparison import run_compare

    check_count(seeds, "--seeds", optional=False)
    check_count(steps, "--steps")
    check_count(workers, "--workers")
    spec = as_spec(spec, overrides)
    _preflight(spec)
    return run_compare(
        spec,
        structures=structures,
        seeds=seeds,
        steps=steps,
        workers=workers,
        out=Path(out) if out is not None else None,
        structure_file=Path(structure_file) if structure_file is not None else None,
        quiet=quiet,
        argv=argv,
        from_stage1=Path(from_stage1) if from_stage1 is not None else None,
    )


def tune(
    spec: SpecLike,
    *,
    trials: int | None = None,
    workers: int = 1,
    storage: str | None = None,
    study: str | None = None,
    out: str | Path | None = None,
    overrides: Sequence[str] = (),
    quiet: bool = False,
    argv: Sequence[str] | None = None,
) -> TuneResult:
    """An Optuna study around the inference (``posetsearch tune``); re-running resumes it."""
    from posetsearch.tuning import run_tune

    check_count(trials, "--trials")
    check_count(workers, "--workers", optional=False)
    spec = as_spec(spec, overrides)
    _preflight(spec)
    return run_tune(
        spec,
        trials=trials,
        workers=workers,
        storage=storage,
        study=study,
        out=Path(out) if out is not None else None,
        quiet=quiet,
        argv=argv,
    )


def evaluate(
    run_dir: str | Path,
    *,
    episodes: int = 10,
    checkpoint: str = "best",
    video: str | Path | None = None,
    seed: int | None = None,
    device: str = "cpu",
    quiet: bool = True,
) -> EvaluateResult:
    """Play a training run's greedy policy (``posetsearch evaluate``): mean and std return;
    ``checkpoint`` is ``best`` (best.pt) or ``last`` (checkpoint.pt)."""
    from posetsearch.training.evaluation import evaluate_run

    check_count(episodes, "--episodes", optional=False)
    check_count(seed, "--seed", minimum=0)
    if checkpoint not in ("best", "last"):
        raise PosetsearchError(f"{checkpoint!r}: choose best or last", where="--checkpoint")
    return evaluate_run(
        Path(run_dir),
        episodes,
        checkpoint,
        Path(video) if video else None,
        seed,  # type: ignore[arg-type]
        device,
        quiet,
    )


def export(
    run_dir: str | Path,
    out: str | Path,
    *,
    checkpoint: str = "best",
    fmt: str = "torchscript",
    device: str = "cpu",
    quiet: bool = True,
    batch: bool = False,
) -> Path:
    """Write a training run's greedy policy (``posetsearch export``): observation in,
    continuous action out (with ``batch``: ``(B, I)`` in, ``(B, M)`` out, any B), as
    TorchScript (``torch.jit.load``) or ``pt2`` (``torch.export.load(path).module()``),
    loadable with torch alone."""
    from posetsearch.training.policy_file import export_run

    if checkpoint not in ("best", "last"):
        raise PosetsearchError(f"{checkpoint!r}: choose best or last", where="--checkpoint")
    if fmt not in ("torchscript", "pt2"):
        raise PosetsearchError(f"{fmt!r}: choose torchscript or pt2", where="--format")
    if not isinstance(batch, bool):
        raise PosetsearchError(f"{batch!r}: give True or False", where="batch")
    return export_run(Path(run_dir), Path(out), checkpoint, fmt, device, quiet, batch)  # type: ignore[arg-type]
