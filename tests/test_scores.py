"""The comparison's figures (Table 2) under their stated definitions, on seeds that end after
different numbers of episodes: the case the first build scored wrongly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from posetsearch.running.summaries import TrainSummary
from posetsearch.training.comparison import aggregate
from posetsearch.training.scores import episodes_grid, score, steps_grid


def summary(evaluations: list[tuple[int, int, float]], seed: int, mark: bool = True) -> dict:
    """A training run's ``summary.json`` whose last evaluation is its final one (marked, or
    unmarked as the first builds wrote it)."""
    last = len(evaluations) - 1
    evals = [
        {"episode": e, "step": s, "return": r, **({"final": i == last} if mark else {})}
        for i, (e, s, r) in enumerate(evaluations)
    ]
    return {
        "steps": evaluations[-1][1],
        "episodes": evaluations[-1][0],
        "wall_seconds": 1.0,
        "steps_per_second": 100.0,
        "final_eval_return": evaluations[-1][2],
        "best_eval_return": max(r for _, _, r in evaluations),
        "evaluations": evals,
        "structure": {"description": "parallel", "label": "parallel"},
        "seed": seed,
    }


# seed 1 ends after 120 episodes, seed 2 after 170; both end at the 1000-step budget
SHORT = [(50, 400, 10.0), (100, 700, 20.0), (120, 1000, 1000.0)]
LONG = [(50, 300, 10.0), (100, 500, 30.0), (150, 800, 40.0), (170, 1000, 50.0)]


@pytest.fixture(params=[True, False], ids=["marked", "unmarked"])
def runs(request) -> list[TrainSummary]:
    return [
        TrainSummary.model_validate(summary(SHORT, 1, request.param)),
        TrainSummary.model_validate(summary(LONG, 2, request.param)),
    ]


def test_a_summary_knows_its_final_evaluation_with_or_without_the_mark(runs):
    assert [e.episode for e in runs[0].periodic_evaluations] == [50, 100]
    assert runs[0].final_evaluation.ret == 1000.0 and runs[1].final_evaluation.episode == 170


def test_the_episodes_grid_leaves_final_evaluations_out(runs):
    episodes_E, returns_SE = episodes_grid(runs)
    assert episodes_E.tolist() == [50, 100]
    assert returns_SE.tolist() == [[10.0, 20.0], [10.0, 30.0]]


def test_table_2s_maximum_is_on_the_episode_counts_every_seed_reached(runs):
    row = score("parallel", runs)
    # lining seeds up by evaluation number would average seed 1's final 1000 (at the budget)
    # with seed 2's episode-150 evaluation: (1000 + 40) / 2 = 520
    assert row.max_mean_eval_return == pytest.approx(25.0)
    assert row.max_at_episode == 100 and row.grid_episodes == 2
    assert row.std_at_max == pytest.approx(5.0)
    assert row.final_mean_eval_return == pytest.approx(525.0)
    assert row.max_mean_low <= 25.0 <= row.max_mean_high


def test_the_steps_grid_joins_each_seeds_evaluations_by_straight_lines(runs):
    steps_G, returns_SG = steps_grid(runs)
    assert steps_G.tolist() == [400, 500, 700, 800, 1000]  # from the later first evaluation
    short = np.interp(steps_G, [400, 700, 1000], [10, 20, 1000])
    long = np.interp(steps_G, [300, 500, 800, 1000], [10, 30, 40, 50])
    np.testing.assert_allclose(returns_SG, [short, long])
    row = score("parallel", runs)
    assert row.max_mean_steps_return == pytest.approx(525.0) and row.max_at_step == 1000


def test_runs_sharing_no_periodic_evaluation_have_no_episode_figure(runs):
    lone = TrainSummary.model_validate(summary([(3, 100, 5.0)], 3))
    row = score("parallel", [lone])
    assert np.isnan(row.max_mean_eval_return) and row.max_at_episode is None
    assert row.final_mean_eval_return == 5.0
    assert "n/a" in row.cells()[0]


def test_the_comparison_table_scores_each_structure_over_its_own_seeds(runs):
    other = [TrainSummary.model_validate(summary(LONG, s, True)) for s in (1, 2)]
    table = aggregate(
        ["parallel", "sequential"],
        {
            ("parallel", 1): runs[0],
            ("parallel", 2): runs[1],
            ("sequential", 1): other[0],
            ("sequential", 2): other[1],
        },
    )
    assert [r.structure for r in table] == ["parallel", "sequential"]
    assert table[1].max_mean_eval_return == pytest.approx(40.0)
    assert json.loads(json.dumps(table[0].row()))["max_at_episode"] == 100
