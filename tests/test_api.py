"""The Python API: one call per command, on specs given as objects, files or shipped names."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import TOY_SPEC, run_cli, write_spec

import posetsearch

pytestmark = pytest.mark.slow  # the calls run real commands (infer, train) or start Python


def test_the_package_exports_one_call_per_command():
    # the modules behind the commands, imported first: none may shadow a call
    import posetsearch.inference.pipeline
    import posetsearch.planning.planner
    import posetsearch.training.comparison
    import posetsearch.training.stage2
    import posetsearch.tuning  # noqa: F401

    calls = ("validate", "plan", "infer", "train", "compare", "tune", "evaluate", "export")
    for name in (*calls, "load_spec", "load_structure"):
        assert callable(getattr(posetsearch, name)), name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        posetsearch.nope  # noqa: B018


# what names each call's work, given by position; every other argument by keyword
NAMED_BY_POSITION = {
    "validate": ["spec"],
    "plan": ["spec"],
    "infer": ["spec"],
    "train": ["spec", "structure"],
    "compare": ["spec", "structures"],
    "tune": ["spec"],
    "evaluate": ["run_dir"],
    "export": ["run_dir", "out"],
    "load_structure": ["path"],
    "load_spec": ["path"],
    "make_plan": ["spec"],
}


def test_every_call_takes_by_position_only_what_names_its_work():
    import inspect

    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    found = {
        name: [
            p.name
            for p in inspect.signature(getattr(posetsearch, name)).parameters.values()
            if p.kind in positional
        ]
        for name in NAMED_BY_POSITION
    }
    assert found == NAMED_BY_POSITION
    with pytest.raises(TypeError, match="positional"):
        posetsearch.evaluate("runs/x", 5)


def test_import_stays_light():
    code = "import sys, posetsearch; print('torch' in sys.modules, 'tslearn' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout
    assert out.split() == ["False", "False"]


def test_validate_takes_a_shipped_name_a_file_or_a_spec_with_overrides(tmp_path):
    plan = posetsearch.validate("hopper", overrides=["probe.runs=5"])
    assert plan.names == ["thigh_joint", "leg_joint", "foot_joint"]
    assert len(plan.probe_jobs) == 5
    spec = posetsearch.load_spec(write_spec(tmp_path, TOY_SPEC))
    assert posetsearch.validate(spec, overrides=["probe.runs=3"]).spec.probe.runs == 3
    assert spec.probe.runs == 2  # the given spec is not changed


def test_infer_then_train_from_python_on_a_tiny_spec(tmp_path):
    path = write_spec(tmp_path, TOY_SPEC)
    result = posetsearch.infer(path, out=str(tmp_path / "i"), workers=1, quiet=True)
    assert result.structure.levels[0] == ("lead",)
    assert result.file.confidence.checks
    trained = posetsearch.train(
        path,
        structure=str(result.out_dir / "structure.json"),
        out=str(tmp_path / "t"),
        steps=300,
        quiet=True,
    )
    assert trained.summary.steps == 300 and trained.structure.levels[0] == ("lead",)
    score = posetsearch.evaluate(tmp_path / "t", episodes=2, checkpoint="last")
    assert len(score.returns) == 2 and score.mean == sum(score.returns) / 2
    exported = posetsearch.export(tmp_path / "t", tmp_path / "policy.pt")
    assert exported.stat().st_size > 0


def test_init_copies_a_shipped_spec_and_never_overwrites(tmp_path, capsys):
    target = tmp_path / "mine.yaml"
    code, out, _ = run_cli(["init", "walker", "--out", target], capsys)
    assert code == 0 and "wrote" in out
    assert target.read_text() == (posetsearch.spec.SHIPPED_SPECS / "walker.yaml").read_text()
    code, _, err = run_cli(["init", "walker", "--out", target], capsys)
    assert code == 2 and "exists already" in err
    code, _, err = run_cli(["init", "nope", "--out", tmp_path / "x.yaml"], capsys)
    assert code == 2 and "hopper" in err and "Traceback" not in err


def test_a_bare_shipped_name_works_where_a_spec_file_does(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(["validate", "hopper"], capsys)
    assert code == 0 and "Hopper-v5" in out, err
