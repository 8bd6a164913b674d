"""Every bad input answers with exit code 2, a message naming the problem, and no traceback."""

from __future__ import annotations

import pytest
from conftest import SPECS, run_cli, write_spec

HOPPER = "env: {id: Hopper-v5}\n"

# (id, spec text, extra CLI args, words the message must contain)
SPEC_CASES = [
    ("malformed-yaml", "env: {id: Hopper-v5}\nagent: lr: 3\n", [], ["malformed YAML", ":2"]),
    ("unknown-key", HOPPER + "agent:\n  lrr: 0.1\n", [], ["agent.lrr", "did you mean 'lr'", ":3"]),
    ("unknown-section", HOPPER + "agnet: {}\n", [], ["agnet", "did you mean 'agent'"]),
    ("wrong-type", HOPPER + "network: {trunk: big}\n", [], ["network.trunk", "list"]),
    ("bins-below-2", HOPPER + "actions: {bins: 1}\n", [], ["actions.bins", "between 2 and 255"]),
    ("bins-not-int", HOPPER + "actions: {bins: 2.5}\n", [], ["actions.bins"]),
    ("k-below-1", HOPPER + "probe: {k: 0.5}\n", [], ["probe.k", "greater than or equal to 1"]),
    ("runs-below-1", HOPPER + "probe: {runs: 0}\n", [], ["probe.runs"]),
    ("gamma-1", HOPPER + "agent: {gamma: 1.0}\n", [], ["agent.gamma"]),
    ("negative-lr", HOPPER + "agent: {lr: -1e-3}\n", [], ["agent.lr"]),
    ("bad-algorithm", HOPPER + "agent: {algorithm: ppo}\n", [], ["agent.algorithm", "ddqn"]),
    (
        "eps-end-above-start",
        HOPPER + "agent: {epsilon: {start: 0.1, end: 0.5}}\n",
        [],
        ["epsilon.end"],
    ),
    (
        "sigma-needs-noisy",
        HOPPER + "agent: {algorithm: ddqn}\nprobe: {estimator: sigma}\n",
        [],
        ["noisy-ddqn"],
    ),
    ("missing-env", "seed: 1\n", [], ["env", "required"]),
    ("empty-file", "", [], ["empty"]),
    ("top-level-list", "- a\n- b\n", [], ["mapping"]),
    ("unknown-env-id", "env: {id: Nope-v9}\n", [], ["env.id", "Nope-v9", ":1"]),
    ("discrete-actions", "env: {id: CartPole-v1}\n", [], ["env.id", "Discrete"]),
    (
        "entry-point-import-fails",
        "env: {id: 'no_such_pkg.envs:Env'}\n",
        [],
        ["env.id", "cannot import", "no_such_pkg"],
    ),
    (
        "entry-point-no-attribute",
        "env: {id: 'envs_for_tests:Missing'}\n",
        [],
        ["env.id", "no attribute"],
    ),
    (
        "entry-point-not-an-env",
        "env: {id: 'collections:OrderedDict'}\n",
        [],
        ["env.id", "not a gymnasium.Env"],
    ),
    ("entry-point-raises", "env: {id: 'envs_for_tests:Broken'}\n", [], ["env.id", "always fails"]),
    (
        "unbounded-actions",
        "env: {id: 'envs_for_tests:UnboundedEnv'}\n",
        [],
        ["env.id", "unbounded"],
    ),
    ("matrix-actions", "env: {id: 'envs_for_tests:ImageActionEnv'}\n", [], ["env.id", "shape"]),
    ("bad-env-kwargs", "env: {id: Hopper-v5, kwargs: {no_such_kwarg: 1}}\n", [], ["env.kwargs"]),
    (
        "wrong-name-count",
        HOPPER + "actions: {names: [a, b]}\n",
        [],
        ["actions.names", "2 names", "3 dimensions"],
    ),
    ("duplicate-names", HOPPER + "actions: {names: [a, a, b]}\n", [], ["actions.names", "unique"]),
    ("bins-unknown-module", HOPPER + "actions: {bins: {knee: 5}}\n", [], ["actions.bins", "knee"]),
    (
        "reference-not-partition",
        HOPPER + "reference_structures: {s: [[thigh_joint]]}\n",
        [],
        ["reference_structures.s", "missing"],
    ),
    ("set-unknown-path", HOPPER, ["--set", "agent.foo=1"], ["--set", "agent.foo", "not a field"]),
    ("set-misspelt-path", HOPPER, ["--set", "probe.kk=2"], ["--set", "did you mean 'k'"]),
    ("set-no-equals", HOPPER, ["--set", "agent.lr"], ["--set", "path=value"]),
    ("set-into-a-value", HOPPER, ["--set", "seed.x=1"], ["--set", "seed", "is a value"]),
    ("set-bad-value", HOPPER, ["--set", "probe.k=0"], ["probe.k"]),
]


@pytest.mark.parametrize("case", SPEC_CASES, ids=[c[0] for c in SPEC_CASES])
def test_bad_spec_is_refused_cleanly(case, tmp_path, capsys):
    _, text, extra, words = case
    path = write_spec(tmp_path, text)
    code, out, err = run_cli(["validate", path, *extra], capsys)
    assert code == 2, (out, err)
    assert "Traceback" not in err + out
    assert err.startswith("error: ")
    for word in words:
        assert word in err, f"{word!r} not in {err!r}"


def test_missing_spec_file(tmp_path, capsys):
    code, _, err = run_cli(["plan", tmp_path / "nope.yaml"], capsys)
    assert code == 2 and "spec file not found" in err and "nope.yaml" in err


def test_unknown_schema(capsys):
    code, _, err = run_cli(["schema", "widgets"], capsys)
    assert code == 2 and "widgets" in err


def test_unknown_structure_argument(tmp_path, capsys, tiny_hopper):
    code, _, err = run_cli(["train", tiny_hopper, "--structure", "zigzag", "-q"], capsys)
    assert code == 2 and "--structure" in err and "zigzag" in err


def test_out_folder_that_is_a_file(tmp_path, capsys, tiny_hopper):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run_cli(["train", tiny_hopper, "--out", blocker, "-q"], capsys)
    assert code == 2 and "--out" in err and "not a folder" in err


def test_zero_steps(tmp_path, capsys, tiny_hopper):
    code, _, err = run_cli(
        ["train", tiny_hopper, "--steps", "0", "--out", tmp_path / "o", "-q"], capsys
    )
    assert code == 2 and "--steps" in err


def test_tune_without_a_search_section(capsys, tmp_path):
    code, _, err = run_cli(["tune", SPECS / "hopper.yaml", "--out", tmp_path / "t"], capsys)
    assert code == 2 and "search" in err and "hopper.yaml" in err
