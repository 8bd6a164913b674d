"""The package a user installs: the built wheel, in a fresh virtual environment and away from
the checkout, validates every shipped spec, copies one with ``init`` and infers a structure."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import ROOT

pytestmark = pytest.mark.slow  # builds a wheel and trains a tiny inference


def test_the_wheel_runs_every_shipped_spec_away_from_the_checkout(tmp_path):
    from posetsearch.spec import shipped_specs

    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + [str(ROOT), "-w", str(wheels)],
        check=True,
        capture_output=True,
    )
    (wheel,) = wheels.glob("posetsearch-*.whl")
    venv = tmp_path / "venv"
    # the dependencies come from this interpreter's site-packages; the package from the wheel
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    python, cli = venv / "bin" / "python", venv / "bin" / "posetsearch"
    subprocess.run(
        [python, "-m", "pip", "install", "-q", "--no-deps", str(wheel)],
        check=True,
        capture_output=True,
    )
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    home = tmp_path / "user"
    home.mkdir()

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(a) for a in args], cwd=home, env=env, capture_output=True, text=True
        )

    where = run(python, "-c", "import posetsearch; print(posetsearch.__file__)")
    assert where.stdout.strip().startswith(str(venv)), where
    # every shipped spec through the installed package, in one interpreter (one import)
    names = shipped_specs()
    code = f"import posetsearch\nfor n in {names!r}:\n    print(n, posetsearch.validate(n).env_id)"
    proc = run(python, "-c", code)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert [line.split()[0] for line in proc.stdout.splitlines()] == names
    assert run(cli, "validate", "sailing").stdout.startswith("ok: sailing")  # the CLI too
    assert run(cli, "init", "tiny", "--out", "tiny.yaml").returncode == 0
    proc = run(cli, "infer", "tiny.yaml", "--out", "out", "-q", "--set", "probe.runs=2")
    assert proc.returncode == 0, proc.stderr[-2000:]
    levels = json.loads((home / "out" / "structure.json").read_text())["levels"]
    assert sorted(n for level in levels for n in level) == ["follow", "lead", "minor"]
