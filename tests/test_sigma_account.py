"""benchmarks/sigma_account.py: the account of a u_sigma inference read from its files, and
the diffusion it sets the levels beside."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from conftest import load_benchmark, run_cli


@pytest.fixture(scope="module")
def sigma_account():
    return load_benchmark("sigma_account")


def test_adam_on_pure_noise_spreads_equal_parameters_by_lr_sqrt_updates(sigma_account):
    for lr, updates in ((1e-3, 400), (1e-3, 1600)):
        spread = sigma_account.adam_on_noise(lr, updates, size=2048)
        assert spread == pytest.approx(lr * np.sqrt(updates), rel=0.1)


def _episodes(folder):
    for run in sorted((folder / "traces").glob("run_*")):
        with (run / "series.csv").open() as fh:
            yield list(csv.DictReader(fh))


@pytest.mark.slow  # re-clusters or replays real runs
def test_the_account_reads_each_modules_end_level_from_the_runs(
    sigma_account, tmp_path, capsys, tiny_hopper
):
    out = tmp_path / "s"
    args = ["infer", tiny_hopper, "--out", out, "--workers", "1", "-q"]
    # Runs of one length (stop: episodes), so that the first L = all episodes of every run
    # is the whole of what infer clustered.
    fixed = ["--set", "probe.stop=episodes", "--set", "probe.episodes=8"]
    code, _, err = run_cli([*args, "--set", "probe.estimator=sigma", *fixed], capsys)
    assert code == 0, err
    text = sigma_account.account(out, (0.17, 0.83))
    ends = []
    for run in sorted((out / "traces").glob("run_*")):
        with (run / "series.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        tail = rows[-max(1, round(len(rows) * 0.1)) :]
        ends.append(np.mean([float(r["foot_joint"]) for r in tail]))
    row = next(line for line in text.splitlines() if line.startswith("| foot_joint |"))
    assert float(row.split("|")[2]) == pytest.approx(np.mean(ends), abs=1e-5)
    assert all(f"| {name} |" in text for name in ("thigh_joint", "leg_joint", "foot_joint"))

    # Re-inferred from every episode, the structure is the one infer wrote; past the shortest
    # run there is nothing to infer from, and the row says so.
    shortest = min(len(ends) for ends in _episodes(out))
    assert shortest == 8
    lengths = sigma_account.by_length(out, [shortest, shortest + 1])
    levels = json.loads((out / "structure.json").read_text())["levels"]
    written = " > ".join("{" + ", ".join(level) + "}" for level in levels)
    assert f"| {shortest:,} |" in lengths and f"| {written} |" in lengths
    assert f"a run has only {shortest:,} episodes" in lengths
    assert "cluster.separation replicates" in lengths  # the shipped default

    # Clustered again under another rule, the lengths use that rule, not stage 1's spec.
    again = ["--set", "probe.estimator=sigma", *fixed, "--set", "cluster.separation=spread"]
    code, _, err = run_cli([*args, "--resume", *again], capsys)
    assert code == 0, err
    assert "separation: replicates" in (out / "spec.resolved.yaml").read_text()
    assert "cluster.separation spread" in sigma_account.by_length(out, [shortest])
    with pytest.raises(SystemExit, match="not a u_sigma inference"):
        q = tmp_path / "q"
        assert run_cli(["infer", tiny_hopper, "--out", q, "--workers", "1", "-q"], capsys)[0] == 0
        sigma_account.account(q, (0.17, 0.83))
