"""MuJoCo's warnings go through Python's warnings: no MUJOCO_LOG.TXT where the user stands,
each message once, workers quiet about the model file but not about an unstable run, and a
warnings filter of "error" never aborts the process from inside MuJoCo's callback.

HalfCheetah-v5's model file uses a compiler attribute MuJoCo warns is deprecated, so making
it is a real MuJoCo warning; NaN velocities are a real unstable simulation."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np

from posetsearch.envs import make_env
from posetsearch.envs.mujoco_messages import (
    MujocoModelWarning,
    MujocoSimulationWarning,
    quiet_worker_warnings,
)
from posetsearch.spec import EnvSpec

CHEETAH = EnvSpec(id="HalfCheetah-v5")


def test_a_model_warning_is_a_python_warning_and_no_log_file_is_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("default")
        make_env(CHEETAH).close()
        make_env(CHEETAH).close()
    model = [w for w in seen if issubclass(w.category, MujocoModelWarning)]
    assert len(model) == 1  # the same message, shown once for two environments
    assert "settotalmass" in str(model[0].message)
    assert str(model[0].message).startswith("MuJoCo: ")
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_a_worker_hides_the_model_warning_but_shows_an_unstable_simulation(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings(record=True) as seen:
        quiet_worker_warnings()
        env = make_env(CHEETAH)
        env.reset(seed=0)
        env.unwrapped.data.qvel[:] = np.nan
        env.step(env.action_space.sample())
        env.close()
    assert [w.category for w in seen] == [MujocoSimulationWarning]
    assert "unstable" in str(seen[0].message).lower()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_a_filter_of_error_does_not_abort_inside_mujoco(tmp_path):
    code = (
        "from posetsearch.envs import make_env\n"
        "from posetsearch.spec import EnvSpec\n"
        "make_env(EnvSpec(id='HalfCheetah-v5')).close()\n"
        "print('made')\n"
    )
    done = subprocess.run(
        [sys.executable, "-W", "error", "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "made" in done.stdout
    assert "MujocoModelWarning: MuJoCo:" in done.stderr and "settotalmass" in done.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
