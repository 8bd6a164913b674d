"""Stage 1 and clustering: ``probe`` and ``cluster`` (docs/concepts.md sections 4-6)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BeforeValidator,
    Field,
    Strict,
    field_validator,
    model_validator,
)

from posetsearch.spec.base import Float, Int, PosInt, Section, int_from_text

# a whole episode count, never a float: cluster.episodes tells fractions ([0.17, 0.83],
# [0.0, 1.0]) from episode numbers ([0, 3500]) by this
StrictCount = Annotated[int, BeforeValidator(int_from_text), Strict()]


def needs_noisy(estimator: str) -> bool:
    """Whether stage 1 must run noisy-ddqn for ``estimator``: the sigmas u_sigma reads exist
    only in noisy layers. The one place this rule is written."""
    return estimator == "sigma"


class ProbeSpec(Section):
    """Stage 1: uncertainty probes on the parallel structure (docs/concepts.md sections 4-5)."""

    estimator: Literal["q", "sigma"] = Field(
        default="q",
        description="q: minus the episode mean of the spread of the module's Q-vector (plain "
        "DDQN; q_statistic says which spread). sigma: the spread of the module's noisy sigmas "
        "(implies agent.algorithm noisy-ddqn; sigma_statistic says which).",
    )
    q_statistic: Literal["std", "variance"] = Field(
        default="std",
        description="u_q's spread of a Q-vector at each step: std (population; the authors' "
        "code) or variance (the paper's Eq. 6). Same order of the module means, different "
        "shapes for DTW k-means and the elbow.",
    )
    sigma_statistic: Literal["layers", "union"] = Field(
        default="layers",
        description="u_sigma: layers = the std of each of the module's noisy layers' weight "
        "sigmas, averaged weighted by each layer's weight count (the authors' code); union = "
        "the std over the union of all its sigmas, weights and noisy biases, which the gap "
        "between the layers' sigma0/sqrt(fan_in) dominates.",
    )
    sigma_orientation: Literal["highest-on-top", "lowest-on-top"] = Field(
        default="highest-on-top",
        description="u_sigma only: which end of the sigma spread goes on top. highest-on-top: "
        "the authors' clustering code, which produced the paper's Table 5; lowest-on-top: the "
        "paper's prose (Section 3.2: low sigma spread = low uncertainty). u_q has no such "
        "conflict: the largest Q spread is on top in both.",
    )
    runs: PosInt = Field(
        default=3,
        description="n: independent stage-1 runs, averaged (stop joint with max_runs: the "
        "runs it starts with).",
    )
    max_runs: PosInt | None = Field(
        default=None,
        description="stop joint only: add a run (up to this many) while the elbow keeps "
        "proposing levels that the runs cannot confirm at cluster.separation_level; null: "
        "always probe.runs runs.",
    )
    warmup_episodes: PosInt = Field(
        default=350, description="W: episodes before the initial score IS is measured."
    )
    k: Float = Field(
        default=1.5,
        ge=1,
        description="Stop when the score reaches S = IS + (k - 1) * |IS| (= k * IS for IS > 0).",
    )
    score_window: PosInt = Field(
        default=20, description="Episodes in the moving mean return that is the score."
    )
    max_steps: PosInt = Field(
        default=1_000_000,
        description="Step budget per run; hitting it ends the run with a warning.",
    )
    stop: Literal["score", "settled", "episodes", "joint"] = Field(
        default="score",
        description="score: stop at S (Algorithm 1). settled: stop once the structure inferred "
        "from the run's series so far has not changed for settle_episodes (after warm-up). "
        "episodes: a fixed length of probe.episodes episodes (the authors' protocol). joint: "
        "the runs advance together, checked every check_every episodes from check_from on; "
        "stop once stable_checks checks in a row gave the same levels (at least two), every "
        "boundary passing the replicates test at cluster.separation_level.",
    )
    check_every: PosInt = Field(
        default=10, description="joint: episodes each run trains between two checks."
    )
    stable_checks: PosInt = Field(
        default=3,
        description="joint: checks in a row that must give the same decided levels to stop.",
    )
    check_from: PosInt | None = Field(
        default=None,
        description="joint: the episode (per run) of the first check; null: warmup_episodes.",
    )
    episodes: PosInt | None = Field(
        default=None,
        description="stop: episodes only: episodes per run (the authors ran Hopper 4000, "
        "Walker2d and HalfCheetah 6000, Humanoid 15000).",
    )
    settle_episodes: PosInt = Field(
        default=100, description="settled: episodes the structure must stay unchanged."
    )
    settle_every: PosInt = Field(
        default=10, description="settled: re-infer the run's structure every this many episodes."
    )
    checkpoint_every: PosInt = Field(
        default=50,
        description="Save a resumable checkpoint (weights, optimiser, replay, RNG states, "
        "series) every this many episodes of a run...",
    )
    checkpoint_minutes: Float = Field(
        default=5.0, gt=0, description="...and at least every this many minutes."
    )

    @model_validator(mode="after")
    def _check(self) -> ProbeSpec:
        if self.stop == "episodes" and self.episodes is None:
            raise ValueError("stop 'episodes' needs probe.episodes (episodes per run)")
        if self.max_runs is not None:
            if self.stop != "joint":
                raise ValueError(
                    f"max_runs adds runs under stop 'joint' only (stop is {self.stop!r})"
                )
            if self.max_runs < self.runs:
                raise ValueError(
                    f"max_runs ({self.max_runs}) is below runs ({self.runs}), the runs stage 1 "
                    "starts with"
                )
        if self.max_steps < self.warmup_episodes:
            raise ValueError(
                f"max_steps ({self.max_steps:,}) is below warmup_episodes "
                f"({self.warmup_episodes:,}): every run would end at the step guard before its "
                "warm-up did"
            )
        if self.stop == "joint" and self.check_from is not None and self.check_from < 2:
            raise ValueError("check_from must be at least 2 (a series of 2 episodes)")
        return self

    @property
    def first_check(self) -> int:
        """joint: the episode of the first check."""
        return self.warmup_episodes if self.check_from is None else self.check_from


class ClusterSpec(Section):
    """Structure inference from the series (docs/concepts.md section 6)."""

    max_clusters: PosInt = Field(
        default=6, description="Largest cluster count tried (capped at the number of modules)."
    )
    length: Int = Field(
        default=200, ge=2, description="Points of the common training-progress grid (0..1)."
    )
    smooth: PosInt = Field(
        default=100,
        description="Moving mean over this many episodes before averaging, full windows only "
        "(E episodes give E - smooth + 1 points; the authors': 100). A series shorter than the "
        "window is smoothed over its whole length.",
    )
    align: Literal["progress", "truncate"] = Field(
        default="progress",
        description="How runs of different lengths are lined up before averaging. progress: "
        "resample every smoothed series onto a grid of training progress 0..1 (docs/concepts.md "
        "section 5). "
        "truncate: cut every run to the shortest run's episode count, on the episode axis (the "
        "authors' fixed episode range).",
    )
    episodes: tuple[StrictCount, StrictCount] | tuple[Float, Float] | None = Field(
        default=None,
        union_mode="left_to_right",
        description="[start, end]: cluster only the smoothed points of episodes start..end-1 "
        "of every run (the authors clustered Hopper's episodes 0-3500); written as fractions "
        "(numbers with a decimal point, 0 <= start < end <= 1) it is that part of each run, "
        "whatever its length ([0.17, 0.83]: the authors' Walker2d window, episodes 1000-5000 "
        "of 6000); null: all.",
    )
    elbow: Literal["knee", "explained"] = Field(
        default="knee",
        description="How c is chosen. knee: among c = 2..m-1, the knee of the inertia curve "
        "(Kneedle: the point furthest below the chord from c = 1 to the last fitted c, both "
        "axes scaled to 0..1); c = 1 when the series are alike or no c lies below the chord "
        "(no clear knee); then further splits by split_ratio. explained: the smallest c "
        "explaining `explained` of the dispersion, then further splits by split_ratio.",
    )
    knee_min: Float = Field(
        default=0.1,
        ge=0,
        description="knee: a knee scoring below this (distance below the chord, 0..1) is "
        "kept but reported as no clear knee.",
    )
    one_per_level: bool = Field(
        default=False,
        description="Allow c = m (every module its own level), the trivial split that DTW "
        "k-means always fits exactly; false: c <= m - 1 for m >= 3.",
    )
    explained: Float = Field(
        default=0.8,
        gt=0,
        le=1,
        description="elbow explained: the smallest c whose inertia is at most (1 - explained) "
        "x the inertia of c = 1.",
    )
    split_ratio: Float = Field(
        default=0.2,
        gt=0,
        lt=1,
        description="Both elbow rules: after the first choice, take c + 1 (up to m - 1) while "
        "its inertia is at most this fraction of inertia(c) (a split that removes most of the "
        "rest).",
    )
    normalise: Literal["none", "relative"] = Field(
        default="none",
        description="none: cluster the series as recorded (the paper's). relative: divide each "
        "episode's values by their mean over modules, removing the trend all modules share.",
    )
    bootstrap: Int = Field(
        default=30,
        ge=0,
        description="Bootstrap resamples of the runs for the confidence report (0: none).",
    )
    settling: Int = Field(
        default=10,
        ge=0,
        description="Points of the settling curve (re-inference from the first t episodes); "
        "0: none.",
    )
    min_spread: Float = Field(
        default=0.01,
        ge=0,
        description="If the RMS DTW distance of the series to their common centroid is below "
        "this fraction of their mean |u|, the modules are alike: one level (parallel). The "
        "rule of separation spread, and of replicates when the runs are too few to decide.",
    )
    separation: Literal["spread", "replicates"] = Field(
        default="replicates",
        description="What decides that modules (and two adjacent levels) differ. spread: the "
        "min_spread gate on the averaged series. replicates: the runs themselves: per run, "
        "each module's mean offset from the modules' mean on the lined-up (not DTW-warped) "
        "series; a permutation test of module labels within runs keeps a boundary only where "
        "the runs agree on the gap at separation_level (a small gap every run shows is an "
        "order, a large one that flips is not). With too few runs for any test to reach the "
        "level (one run; 2 runs of 3 modules) the spread gate decides, said in the rule.",
    )
    separation_level: Float = Field(
        default=0.05,
        gt=0,
        lt=1,
        description="separation replicates: the permutation p-value a boundary must reach.",
    )

    @field_validator("episodes")
    @classmethod
    def _check_episodes(cls, value: tuple[Any, Any] | None) -> tuple[Any, Any] | None:
        if value is None:
            return value
        if isinstance(value[0], float):  # fractions of each run
            if not 0.0 <= value[0] < value[1] <= 1.0:
                raise ValueError(
                    f"{list(value)}: fractions of a run must be [start, end] with "
                    "0 <= start < end <= 1"
                )
        elif not 0 <= value[0] < value[1]:
            raise ValueError(f"{list(value)} must be [start, end] with 0 <= start < end")
        return value
