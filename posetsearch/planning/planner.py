"""Spec -> Plan: everything a run will do, resolved and checked before any training.

The environment is created once here, so a wrong id or an unusable action space fails at
``validate``/``plan`` time with the spec field named.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from posetsearch.agent.replay_memory import replay_bytes
from posetsearch.envs.discretise import ModuleInfo
from posetsearch.envs.make import episodes_run_to_limit, make_env, resolve_modules
from posetsearch.errors import PosetsearchError
from posetsearch.running.executors import check_installed
from posetsearch.running.runs import standard_json
from posetsearch.spec import ProbeSpec, Spec, needs_noisy
from posetsearch.structure import from_levels


def episodes_for_series(smooth: int) -> int:
    """The episodes a run needs for the series check: twice the smoothing window, so the
    first and last smoothed points are means over disjoint episodes."""
    return 2 * max(1, smooth)


@dataclass(frozen=True)
class ProbeJob:
    """One stage-1 run: its index and seed (derived from the spec's seed)."""

    run: int
    seed: int


@dataclass(frozen=True)
class StopRule:
    """What ends a stage-1 run (docs/concepts.md section 5): ``kind`` is ``probe.stop``; the step
    guard ``max_steps`` ends it in every case."""

    kind: str  # score | settled | episodes | joint
    warmup_episodes: int
    k: float
    score_window: int
    max_steps: int
    settle_episodes: int | None = None
    settle_every: int | None = None
    episodes: int | None = None
    # joint: checks every check_every episodes from first_check on, stable_checks to stop;
    # runs from min_runs up to max_runs
    check_every: int | None = None
    stable_checks: int | None = None
    first_check: int | None = None
    min_runs: int | None = None
    max_runs: int | None = None

    def describe(self) -> str:
        measure = (
            f"after {self.warmup_episodes} warm-up episodes, IS = mean return of the last "
            f"{self.score_window}"
        )
        target = f"S = IS + {self.k - 1:g} x |IS| (k = {self.k:g})"
        guard = f"or at the step guard of {self.max_steps:,} steps"
        if self.kind == "settled":
            return (
                f"stop once the run's own structure has not changed for {self.settle_episodes} "
                f"episodes (checked every {self.settle_every}, after {self.warmup_episodes} "
                f"warm-up episodes), {guard}; IS and {target} are reported"
            )
        if self.kind == "episodes":
            return (
                f"stop after {self.episodes} episodes, {guard}; {measure} and {target} are reported"
            )
        if self.kind == "joint":
            runs = (
                f"{self.min_runs} runs"
                if self.max_runs == self.min_runs
                else f"{self.min_runs} runs, up to {self.max_runs} while the runs cannot "
                "confirm the levels the elbow proposes"
            )
            return (
                f"the runs advance together ({runs}); from episode {self.first_check} on, "
                f"every {self.check_every} episodes, the levels are inferred from all runs' "
                f"series; stop once {self.stable_checks} checks in a row gave the same levels "
                f"(at least two), every boundary passing the replicates test, {guard}; "
                f"IS and {target} are reported"
            )
        return f"{measure}; stop when that mean reaches {target}, {guard}"


def stop_rule(probe: ProbeSpec) -> StopRule:
    """The stop rule the spec's ``probe`` section names; stage 1's runs are built from it."""
    return StopRule(
        kind=probe.stop,
        warmup_episodes=probe.warmup_episodes,
        k=probe.k,
        score_window=probe.score_window,
        max_steps=probe.max_steps,
        settle_episodes=probe.settle_episodes if probe.stop == "settled" else None,
        settle_every=probe.settle_every if probe.stop == "settled" else None,
        episodes=probe.episodes if probe.stop == "episodes" else None,
        **(
            {
                "check_every": probe.check_every,
                "stable_checks": probe.stable_checks,
                "first_check": probe.first_check,
                "min_runs": probe.runs,
                "max_runs": probe.max_runs or probe.runs,
            }
            if probe.stop == "joint"
            else {}
        ),
    )


@dataclass(frozen=True)
class Plan:
    """The resolved, explicit form of a spec."""

    spec: Spec
    env_id: str
    obs_dim: int
    episode_limit: int | None
    modules: tuple[ModuleInfo, ...]
    probe_algorithm: str
    probe_jobs: tuple[ProbeJob, ...]
    stop: StopRule
    out_dir: Path
    step_estimate: int
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.modules]

    @property
    def max_clusters(self) -> int:
        return min(self.spec.cluster.max_clusters, len(self.modules))

    @property
    def joint_actions(self) -> int:
        return math.prod(m.bins for m in self.modules)

    def to_json(self) -> str:
        """The plan as ``plan --json`` prints it (standard JSON: no NaN or Infinity)."""

        return standard_json(self.to_dict())

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.spec.name,
            "env": {
                "id": self.env_id,
                "observation_dim": self.obs_dim,
                "episode_limit": self.episode_limit,
            },
            "modules": [asdict(m) for m in self.modules],
            "joint_actions": self.joint_actions,
            "joint_actions_text": f"{float(self.joint_actions):.3g}",
            "outputs": sum(m.bins for m in self.modules),
            "probe": {
                "estimator": self.spec.probe.estimator,
                "algorithm": self.probe_algorithm,
                "jobs": [asdict(j) for j in self.probe_jobs],
                "stop_rule": self.stop.describe(),
                "stop": asdict(self.stop),
                "max_steps_per_run": self.spec.probe.max_steps,
            },
            "cluster": self.spec.cluster.model_dump(),
            "out_dir": str(self.out_dir),
            "step_estimate": self.step_estimate,
            "notes": list(self.notes),
        }

    def render(self) -> str:
        d = self.to_dict()
        lines = [
            f"plan for '{self.spec.name}' (seed {self.spec.seed}, device {self.spec.device})",
            f"  env            {self.env_id}  obs {self.obs_dim}  episode limit "
            f"{self.episode_limit or 'none'}",
            f"  modules        {len(self.modules)}   joint actions {d['joint_actions_text']}   "
            f"Q outputs {d['outputs']}",
        ]
        for m in self.modules:
            lines.append(
                f"    [{m.index:2d}] {m.name:<20} bins {m.bins:3d}  [{m.low:+.3g}, {m.high:+.3g}]"
            )
        lines += [
            f"  stage 1        {len(self.probe_jobs)} run(s) of parallel {self.probe_algorithm}, "
            f"estimator u_{self.spec.probe.estimator}",
            "    seeds        " + ", ".join(str(j.seed) for j in self.probe_jobs),
            f"    stop         {self.stop.describe()}",
            f"  clustering     DTW k-means, c = 1..{self.max_clusters}, "
            f"smooth {self.spec.cluster.smooth} episodes, grid {self.spec.cluster.length} "
            f"(a firm verdict needs {episodes_for_series(self.spec.cluster.smooth)}+ episodes "
            "per run)",
            f"  out            {self.out_dir}",
            f"  step estimate  at most {self.step_estimate:,} environment steps in stage 1",
        ]
        lines += [f"  note           {n}" for n in self.notes]
        return "\n".join(lines)


def derive_seeds(seed: int, count: int) -> list[int]:
    """``count`` independent 31-bit seeds from one root seed (stable across versions)."""
    state = np.random.SeedSequence(seed).generate_state(count, dtype=np.uint32)
    return [int(s) & 0x7FFFFFFF for s in state]


def default_out_dir(spec: Spec, command: str) -> Path:
    """The documented default run folder: ``runs/<spec name>/<command>``."""
    return Path("runs") / str(spec.name) / command


def make_plan(spec: Spec, *, out_dir: Path | None = None, command: str = "infer") -> Plan:
    """Resolve ``spec`` against its environment; raise a :class:`PosetsearchError` if unusable.

    Errors found here name a spec field; they are re-raised with the file and line of it.
    """
    try:
        return _make_plan(spec, out_dir, command)
    except PosetsearchError as exc:
        if exc.where and not exc.where.startswith(spec._source):
            raise type(exc)(exc.message, where=spec.where(exc.where)) from None
        raise


def memory_needed(spec: Spec, obs_dim: int, modules: Sequence[ModuleInfo]) -> tuple[int, int]:
    """Bytes one run allocates: (replay buffer, network). The network's parameters are held
    about six times (online, target, gradients, Adam's two moments, one flat copy)."""

    replay = replay_bytes(spec.agent.buffer_size, obs_dim, len(modules))
    sizes = [obs_dim, *spec.network.trunk]
    trunk = sum((a + 1) * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    head = [*spec.network.module_hidden, max(m.bins for m in modules)]
    m, k = len(modules), head[-1]
    first = (sizes[-1] + 1 + k * m) * head[0] * m  # trunk output and softmax inputs
    further = sum((a + 1) * b * m for a, b in zip(head[:-1], head[1:], strict=True))
    params = (trunk + first + further) * 4
    noisy = 2 if spec.agent.algorithm == "noisy-ddqn" or needs_noisy(spec.probe.estimator) else 1
    return replay, params * 6 * noisy


def _physical_memory() -> int | None:
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _check_resources(spec: Spec, obs_dim: int, modules: Sequence[ModuleInfo]) -> None:
    """Refuse, before anything is allocated, a run that cannot fit this machine's memory, and
    more torch threads than it has cores (torch can crash on absurd thread counts)."""
    cores = os.cpu_count() or 1
    if spec.train.threads is not None and spec.train.threads > cores:
        raise PosetsearchError(
            f"{spec.train.threads} threads asked for, but this machine has {cores} cores",
            where="train.threads",
        )
    replay, network = memory_needed(spec, obs_dim, modules)
    total = _physical_memory()
    if total is not None and replay + network > total:
        field_name = "agent.buffer_size" if replay >= network else "network"
        raise PosetsearchError(
            f"one run needs about {(replay + network) / 1e9:,.1f} GB (replay buffer "
            f"{replay / 1e9:,.1f} GB, network {network / 1e9:,.1f} GB), more than this "
            f"machine's {total / 1e9:,.1f} GB",
            where=field_name,
        )


def _check_guard(spec: Spec, limit: int | None, to_limit: bool | None) -> list[str]:
    """Refuse a stage 1 whose warm-up (or fixed episode count) cannot fit the step guard:
    ``episodes x the episode limit > probe.max_steps`` when every episode runs to the limit
    (IS would never be measured); a note when only some episodes may end earlier."""
    probe = spec.probe
    counts = [("probe.warmup_episodes", probe.warmup_episodes, "warm-up")]
    if probe.stop == "episodes":
        counts.append(("probe.episodes", probe.episodes, "fixed episode count"))
    notes = []
    for field_name, episodes, what in counts:
        if limit is None or episodes * limit <= probe.max_steps:
            continue
        need = episodes * limit
        if to_limit:
            raise PosetsearchError(
                f"the {what} of {episodes} episodes needs {need:,} steps ({episodes} x the "
                f"episode limit {limit}, which every episode of {spec.env.id} runs to), more "
                f"than probe.max_steps ({probe.max_steps:,}): every run would end at the step "
                f"guard first. Lower {field_name} to at most {probe.max_steps // limit} or "
                f"raise probe.max_steps to at least {need:,}",
                where=field_name,
            )
        notes.append(
            f"{field_name} ({episodes}) fits probe.max_steps ({probe.max_steps:,}) only if "
            f"episodes average at most {probe.max_steps // episodes} steps (limit {limit}); "
            "runs whose episodes last longer end at the step guard"
        )
    return notes


EVIDENCE = Path(__file__).parent.parent / "specs" / "stage1_evidence.json"


def guard_below_evidence(spec: Spec) -> list[str]:
    """A note when the shipped studies saw stage-1 runs of this environment and estimator
    end at a step guard at least as high as this spec's (``specs/stage1_evidence.json``):
    the stop rule will likely not end its runs either."""
    records = json.loads(EVIDENCE.read_text(encoding="utf-8"))["records"]
    notes = []
    for r in records:
        at_guard = r["runs"] - r["reached"]
        ran = (r["env"], r["estimator"], r["stop"])
        if ran != (spec.env.id, spec.probe.estimator, spec.probe.stop) or not at_guard:
            continue
        if spec.probe.max_steps <= r["max_steps"]:
            notes.append(
                f"probe.max_steps ({spec.probe.max_steps:,}) is no higher than the guard under "
                f"which {at_guard} of {r['runs']} stage-1 runs of {r['env']} (u_{r['estimator']}) "
                f"ended before the stop rule ({r['source']}): expect runs that end at the "
                "guard, and a verdict of 'not firm (stop)'; raise probe.max_steps"
            )
    return notes


def _make_plan(spec: Spec, out_dir: Path | None, command: str) -> Plan:
    env = make_env(spec.env)
    try:
        modules = resolve_modules(env, spec.actions)
        obs_shape = env.observation_space.shape
        limit = getattr(env.spec, "max_episode_steps", None) if env.spec is not None else None
        limit = spec.env.max_episode_steps or limit
        to_limit = episodes_run_to_limit(env)
    finally:
        env.close()
    names = [m.name for m in modules]
    for ref_name, levels in spec.reference_structures.items():
        from_levels(levels).check_partition(names, where=f"reference_structures.{ref_name}")
    if len(obs_shape) != 1:
        raise PosetsearchError(
            f"observations of shape {obs_shape}; posetsearch's MLP trunk needs flat vectors",
            where="env.id",
        )
    _check_resources(spec, int(obs_shape[0]), modules)

    check_installed(spec.executor, where=spec.where("executor"))  # before any folder is made
    probe = spec.probe
    # joint with max_runs: every run it may add is planned (the first probe.runs start)
    planned = max(probe.runs, probe.max_runs or 0)
    jobs = tuple(ProbeJob(i, s) for i, s in enumerate(derive_seeds(spec.seed, planned)))
    stop = stop_rule(probe)
    notes = [*_check_guard(spec, limit, to_limit), *guard_below_evidence(spec)]
    if needs_noisy(spec.probe.estimator):
        notes.append("u_sigma needs noisy layers: stage 1 runs noisy-ddqn")
    return Plan(
        spec=spec,
        env_id=spec.env.id,
        obs_dim=int(obs_shape[0]),
        episode_limit=limit,
        modules=tuple(modules),
        probe_algorithm=spec.probe_agent().algorithm,
        probe_jobs=jobs,
        stop=stop,
        out_dir=Path(out_dir) if out_dir is not None else default_out_dir(spec, command),
        step_estimate=planned * probe.max_steps,
        notes=tuple(notes),
    )
