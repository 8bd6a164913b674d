"""The bad-input catalogue: every bad input the tool can meet, one case per line.

Each case answers with exit code 2, a message that names the problem and where it is, and
no traceback. Case ids are ``kind/name``; ``python -m pytest tests/test_bad_inputs.py
--collect-only -q`` lists them, and ``test_catalogue_covers_every_kind`` keeps every kind
present. Kinds: spec (YAML, keys, types, ranges), env (ids, entry points, action spaces),
set (``--set`` paths and values), structure (files: every malformation, and files that do
not fit the env), storage (Optuna URLs), out (out folders and resuming), flag (other
command-line arguments), checkpoint (nothing intact to resume from).
"""

from __future__ import annotations

import collections
import copy
import os
import sys

import pytest
from conftest import good_file, run_cli, write, write_spec

from posetsearch.running.checkpoints import save_checkpoint
from posetsearch.running.runs import FolderLock

HOPPER = "env: {id: Hopper-v5}\n"


def _alias_bomb(levels: int = 8) -> str:
    """A few hundred bytes of chained anchors under env.kwargs: 10^9 nodes once expanded."""
    lines = ["env:", "  id: Hopper-v5", "  kwargs:", "    a: &a [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(levels):
        prev, name = chr(97 + i), chr(98 + i)
        lines.append(f"    {name}: &{name} [" + ", ".join([f"*{prev}"] * 10) + "]")
    return "\n".join(lines) + "\n"


SEARCH = HOPPER + "search:\n  space:\n"

# (kind/id, spec text, extra CLI args for `validate`, words the message must contain)
SPEC_CASES = [
    ("spec/malformed-yaml", "env: {id: Hopper-v5}\nagent: lr: 3\n", [], ["malformed YAML", ":2"]),
    (
        "spec/unknown-key",
        HOPPER + "agent:\n  lrr: 0.1\n",
        [],
        ["agent.lrr", "did you mean 'lr'", ":3"],
    ),
    ("spec/unknown-section", HOPPER + "agnet: {}\n", [], ["agnet", "did you mean 'agent'"]),
    ("spec/wrong-type", HOPPER + "network: {trunk: big}\n", [], ["network.trunk", "list"]),
    (
        "spec/bins-below-2",
        HOPPER + "actions: {bins: 1}\n",
        [],
        ["actions.bins", "between 2 and 255"],
    ),
    ("spec/bins-not-int", HOPPER + "actions: {bins: 2.5}\n", [], ["actions.bins"]),
    ("spec/k-below-1", HOPPER + "probe: {k: 0.5}\n", [], ["probe.k", "greater than or equal to 1"]),
    ("spec/runs-below-1", HOPPER + "probe: {runs: 0}\n", [], ["probe.runs"]),
    (
        "spec/joint-check-every-0",
        HOPPER + "probe: {stop: joint, check_every: 0}\n",
        [],
        ["probe.check_every", ":2"],
    ),
    (
        "spec/joint-stable-checks-0",
        HOPPER + "probe: {stop: joint, stable_checks: 0}\n",
        [],
        ["probe.stable_checks", ":2"],
    ),
    (
        "spec/joint-max-runs-below-runs",
        HOPPER + "probe: {stop: joint, runs: 4, max_runs: 3}\n",
        [],
        ["probe", "max_runs (3) is below runs (4)", ":2"],
    ),
    (
        "spec/max-runs-without-joint",
        HOPPER + "probe: {max_runs: 6}\n",
        [],
        ["probe", "max_runs", "stop 'joint' only"],
    ),
    (
        "spec/joint-with-spread",
        HOPPER + "probe: {stop: joint, max_runs: 6}\ncluster: {separation: spread}\n",
        [],
        ["probe.stop 'joint'", "cluster.separation 'replicates'"],
    ),
    (
        "spec/guard-below-warm-up",
        HOPPER + "probe: {warmup_episodes: 350, max_steps: 300}\n",
        [],
        ["probe", "max_steps (300) is below warmup_episodes (350)", ":2"],
    ),
    (
        "spec/joint-check-from-1",
        HOPPER + "probe: {stop: joint, check_from: 1}\n",
        [],
        ["probe", "check_from must be at least 2"],
    ),
    (
        "spec/threads-true",
        HOPPER + "train: {threads: true}\n",
        [],
        ["train.threads", "got true", ":2"],
    ),
    ("spec/bins-false", HOPPER + "actions: {bins: false}\n", [], ["actions.bins", "got false"]),
    ("spec/gamma-1", HOPPER + "agent: {gamma: 1.0}\n", [], ["agent.gamma"]),
    ("spec/negative-lr", HOPPER + "agent: {lr: -1e-3}\n", [], ["agent.lr"]),
    ("spec/bad-algorithm", HOPPER + "agent: {algorithm: ppo}\n", [], ["agent.algorithm", "ddqn"]),
    (
        "spec/eps-end-above-start",
        HOPPER + "agent: {epsilon: {start: 0.1, end: 0.5}}\n",
        [],
        ["epsilon.end"],
    ),
    (
        "spec/sigma-needs-noisy",
        HOPPER + "agent: {algorithm: ddqn}\nprobe: {estimator: sigma}\n",
        [],
        ["noisy-ddqn"],
    ),
    ("spec/missing-env", "seed: 1\n", [], ["env", "required"]),
    ("spec/name-leaves-runs", "name: ../../escape\n" + HOPPER, [], ["name", "plain name"]),
    ("spec/name-absolute", "name: /tmp/x\n" + HOPPER, [], ["name", "'/'"]),
    ("spec/name-control-char", 'name: "a\\x00b"\n' + HOPPER, [], ["name", "control"]),
    (
        "spec/reference-name-leaves-out",
        HOPPER + "reference_structures:\n  ../x: [[thigh_joint, leg_joint, foot_joint]]\n",
        [],
        ["reference_structures", "plain name"],
    ),
    (
        "spec/replay-beyond-memory",
        HOPPER + "agent: {buffer_size: 1e12}\n",
        [],
        ["agent.buffer_size", ":2", "GB", "more than this machine's"],
    ),
    (
        "spec/network-beyond-memory",
        HOPPER + "network: {trunk: [100000000]}\n",
        [],
        ["network", "network", "GB"],
    ),
    (
        "spec/threads-beyond-the-machine",
        HOPPER + "train: {threads: 100000}\n",
        [],
        ["train.threads", "cores"],
    ),
    ("spec/seed-beyond-32-bits", HOPPER + "seed: 4294967296\n", [], ["seed", "less than"]),
    ("spec/seed-beyond-64-bits", HOPPER + "seed: 18446744073709551616\n", [], ["seed"]),
    (
        "spec/module-name-with-comma",
        HOPPER + "actions: {names: ['thigh,hip', leg, foot]}\n",
        [],
        ["actions.names", "','"],
    ),
    (
        "spec/module-name-with-newline",
        HOPPER + 'actions: {names: ["thigh\\nhip", leg, foot]}\n',
        [],
        ["actions.names", "newlines"],
    ),
    (
        "spec/duplicate-section",
        HOPPER + "agent: {lr: 0.1}\nprobe: {k: 2}\nagent: {gamma: 0.9}\n",
        [],
        ["duplicate key 'agent'", "line 2", "line 4"],
    ),
    ("spec/alias-bomb", _alias_bomb(), [], ["aliases", "100,000 nodes"]),
    (
        "spec/nested-too-deep",
        HOPPER.replace("}", ", kwargs: {x: " + "[" * 300 + "]" * 300 + "}}"),
        [],
        ["nesting deeper than 64"],
    ),
    (
        "spec/set-nested-too-deep",
        HOPPER,
        ["--set", "env.kwargs={x: " + "[" * 300 + "]" * 300 + "}"],
        ["--set", "nesting deeper than 64"],
    ),
    (
        "spec/warmup-cannot-fit-the-step-guard",
        "env: {id: HalfCheetah-v5}\nprobe: {warmup_episodes: 350, max_steps: 200_000}\n",
        [],
        ["probe.warmup_episodes", ":2", "350,000 steps", "at most 200"],
    ),
    (
        "spec/fixed-episodes-cannot-fit-the-step-guard",
        "env: {id: HalfCheetah-v5}\n"
        "probe: {warmup_episodes: 5, stop: episodes, episodes: 300, max_steps: 200_000}\n",
        [],
        ["probe.episodes", "300,000 steps"],
    ),
    (
        "spec/stop-episodes-without-a-count",
        HOPPER + "probe: {stop: episodes}\n",
        [],
        ["probe", "probe.episodes"],
    ),
    (
        "spec/cluster-episodes-backwards",
        HOPPER + "cluster: {episodes: [300, 100]}\n",
        [],
        ["cluster.episodes", "start < end"],
    ),
    ("spec/empty-file", "", [], ["empty"]),
    ("spec/top-level-list", "- a\n- b\n", [], ["mapping"]),
    ("env/unknown-env-id", "env: {id: Nope-v9}\n", [], ["env.id", "Nope-v9", ":1"]),
    ("env/discrete-actions", "env: {id: CartPole-v1}\n", [], ["env.id", "Discrete"]),
    (
        "env/entry-point-import-fails",
        "env: {id: 'no_such_pkg.envs:Env'}\n",
        [],
        ["env.id", "cannot import", "no_such_pkg"],
    ),
    (
        "env/entry-point-no-attribute",
        "env: {id: 'envs_for_tests:Missing'}\n",
        [],
        ["env.id", "no attribute"],
    ),
    (
        "env/entry-point-not-an-env",
        "env: {id: 'collections:OrderedDict'}\n",
        [],
        ["env.id", "not a gymnasium.Env"],
    ),
    (
        "env/entry-point-runs-a-command",
        "env: {id: 'subprocess:run', kwargs: {args: [touch, CALLED]}}\n",
        [],
        ["env.id", "not a gymnasium.Env subclass", "calls only those"],
    ),
    (
        "env/entry-point-deletes-a-folder",
        "env: {id: 'shutil:rmtree', kwargs: {path: KEEP}}\n",
        [],
        ["env.id", "not a gymnasium.Env subclass"],
    ),
    (
        "env/entry-point-raises",
        "env: {id: 'envs_for_tests:Broken'}\n",
        [],
        ["env.id", "always fails"],
    ),
    (
        "env/unbounded-actions",
        "env: {id: 'envs_for_tests:UnboundedEnv'}\n",
        [],
        ["env.id", "unbounded"],
    ),
    (
        "env/equal-bounds",
        "env: {id: 'envs_for_tests:FixedDimensionEnv'}\n",
        [],
        ["env.id", "action dimension 1", "bounds are equal"],
    ),
    (
        "spec/separation-level-outside-0-1",
        HOPPER + "cluster: {separation: replicates, separation_level: 1.5}\n",
        [],
        ["cluster.separation_level", ":2"],
    ),
    (
        "spec/fraction-window-backwards",
        HOPPER + "cluster: {episodes: [0.83, 0.17]}\n",
        [],
        ["cluster.episodes", "0 <= start < end <= 1"],
    ),
    (
        "spec/fraction-window-past-the-run",
        HOPPER + "cluster: {episodes: [0.2, 1.5]}\n",
        [],
        ["cluster.episodes", "0 <= start < end <= 1"],
    ),
    (
        "spec/bias-free-modules-with-noisy-biases",
        HOPPER + "network: {module_bias: false, noisy_bias: true}\n",
        [],
        ["network", "noisy_bias false", ":2"],
    ),
    (
        "spec/nesting-bomb",
        HOPPER + "agent: {lr: " + "[" * 1000 + "]" * 1000 + "}\n",
        [],
        ["nesting deeper than 64", ":2"],
    ),
    (
        "env/no-action-space",
        "env: {id: 'envs_for_tests:NoActionSpaceEnv'}\n",
        [],
        ["env.id", "no action_space"],
    ),
    ("env/matrix-actions", "env: {id: 'envs_for_tests:ImageActionEnv'}\n", [], ["env.id", "shape"]),
    (
        "env/bad-env-kwargs",
        "env: {id: Hopper-v5, kwargs: {no_such_kwarg: 1}}\n",
        [],
        ["env.kwargs"],
    ),
    (
        "spec/wrong-name-count",
        HOPPER + "actions: {names: [a, b]}\n",
        [],
        ["actions.names", "2 names", "3 dimensions"],
    ),
    (
        "spec/duplicate-names",
        HOPPER + "actions: {names: [a, a, b]}\n",
        [],
        ["actions.names", "unique"],
    ),
    (
        "spec/bins-unknown-module",
        HOPPER + "actions: {bins: {knee: 5}}\n",
        [],
        ["actions.bins", "knee"],
    ),
    (
        "spec/reference-not-partition",
        HOPPER + "reference_structures: {s: [[thigh_joint]]}\n",
        [],
        ["reference_structures.s", "missing"],
    ),
    (
        "spec/search-misspelt-field",
        SEARCH + "    agent.lrr: {low: 1.0e-4, high: 1.0e-2}\n",
        [],
        ["search.space.agent.lrr", "did you mean 'lr'"],
    ),
    (
        "spec/search-low-above-high",
        SEARCH + "    agent.lr: {low: 1.0, high: 0.5}\n",
        [],
        ["search.space", "below high"],
    ),
    (
        "set/set-unknown-path",
        HOPPER,
        ["--set", "agent.foo=1"],
        ["--set", "agent.foo", "not a field"],
    ),
    ("set/set-misspelt-path", HOPPER, ["--set", "probe.kk=2"], ["--set", "did you mean 'k'"]),
    ("set/set-no-equals", HOPPER, ["--set", "agent.lr"], ["--set", "path=value"]),
    ("set/set-into-a-value", HOPPER, ["--set", "seed.x=1"], ["--set", "seed", "is a value"]),
    ("set/set-bad-value", HOPPER, ["--set", "probe.k=0"], ["probe.k"]),
]


def _assert_clean(code: int, out: str, err: str, words: list[str]) -> None:
    assert code == 2, (out, err)
    assert "Traceback" not in err + out
    assert err.startswith("error: "), err
    for word in words:
        assert word in err, f"{word!r} not in {err!r}"


@pytest.mark.parametrize("case", SPEC_CASES, ids=[c[0] for c in SPEC_CASES])
def test_bad_spec(case, tmp_path, capsys, monkeypatch):
    _, text, extra, words = case
    path = write_spec(tmp_path, text)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "KEEP").mkdir()
    _assert_clean(*run_cli(["validate", path, *extra], capsys), words)
    # nothing the spec named was run: no file created, no folder deleted
    assert not (tmp_path / "CALLED").exists() and (tmp_path / "KEEP").is_dir()


# environments that fail only when stepped: through `train`
RUN_CASES = [
    ("env/step-raises", "raise", ["StepRaisesEnv", "raised ValueError at step 3", "exploded"]),
    ("env/step-wrong-shape", "shape", ["observation of shape (3,) at step 3", "(2,)"]),
    ("env/step-reward-not-a-number", "reward", ["reward that is not a number at step 3"]),
]


# (id, env kwargs, words): values an env's step returns that are not what gymnasium promises
ODD_VALUE_CASES = [
    ("env/reward-nan", "{value: .nan}", ["non-finite reward (nan) at step 3"]),
    ("env/reward-inf", "{value: .inf}", ["non-finite reward (inf) at step 3"]),
    ("env/reward-none", "{value: null}", ["reward that is not a number at step 3: 'None'"]),
    ("env/reward-a-string", "{value: '1.0'}", ["reward that is not a number at step 3: '1.0'"]),
    (
        "env/terminated-none",
        "{field: terminated, value: null}",
        ["terminated='None' at step 3, not a bool"],
    ),
]


def _train_env(env: str, tmp_path, capsys) -> tuple[int, str, str]:
    """``train`` 20 steps of the env the YAML mapping ``env`` names, with a tiny network."""
    spec = write_spec(
        tmp_path,
        f"env: {env}\nnetwork: {{trunk: [8], module_hidden: [4]}}\nagent: {{buffer_size: 100}}\n",
    )
    result = run_cli(["train", spec, "--out", tmp_path / "t", "--steps", "20", "-q"], capsys)
    assert not (tmp_path / "t" / "summary.json").exists()  # never a finished run
    return result


@pytest.mark.parametrize("case", ODD_VALUE_CASES, ids=[c[0] for c in ODD_VALUE_CASES])
def test_env_that_returns_odd_values(case, tmp_path, capsys):
    _, kwargs, words = case
    env = "{id: 'envs_for_tests:OddValuesEnv', kwargs: " + kwargs + "}"
    _assert_clean(*_train_env(env, tmp_path, capsys), ["OddValuesEnv", *words])


def test_env_that_exits_the_interpreter_is_an_error_not_a_success(tmp_path, capsys):
    result = _train_env("{id: 'envs_for_tests:ExitingEnv'}", tmp_path, capsys)
    _assert_clean(*result, ["ExitingEnv", "called sys.exit(0) in step 5"])


@pytest.mark.parametrize("case", RUN_CASES, ids=[c[0] for c in RUN_CASES])
def test_env_that_fails_when_stepped(case, tmp_path, capsys):
    _, fault, words = case
    env = "{id: 'envs_for_tests:StepRaisesEnv', kwargs: {fault: " + fault + "}}"
    _assert_clean(*_train_env(env, tmp_path, capsys), words)


# --- structure files: through `show` (the file alone) and `train` (against the env) --------
def _mutated(fn) -> dict:
    d = good_file()
    fn(d)
    return d


def _rename_thigh(d: dict) -> None:
    d["modules"][0].update(name="hip")
    d["levels"][1][0] = "hip"
    for e in d["edges"]:
        if e["target"] == "thigh_joint":
            e["target"] = "hip"


STRUCTURE_CASES = [
    ("structure/bad-format", lambda d: d.update(format="other"), ["format"]),
    ("structure/bad-version", lambda d: d.update(version=2), ["version 2"]),
    ("structure/unknown-module-in-levels", lambda d: d["levels"][1].append("knee"), ["unknown"]),
    (
        "structure/duplicate-module",
        lambda d: d["modules"].append(copy.deepcopy(d["modules"][0])),
        ["duplicate"],
    ),
    (
        "structure/duplicate-module-name",
        lambda d: d["modules"].append({**d["modules"][0], "index": 3}),
        ["duplicate"],
    ),
    ("structure/edge-twice", lambda d: d["edges"].append(dict(d["edges"][0])), ["listed twice"]),
    (
        "structure/module-twice-in-levels",
        lambda d: d["levels"][0].append("leg_joint"),
        ["more than one"],
    ),
    ("structure/not-a-partition", lambda d: d["levels"][1].remove("leg_joint"), ["partition"]),
    ("structure/empty-level", lambda d: d["levels"].append([]), ["empty"]),
    (
        "structure/edge-goes-up",
        lambda d: d["edges"].append({"source": "thigh_joint", "target": "foot_joint"}),
        ["cycle"],
    ),
    (
        "structure/edge-within-a-level",
        lambda d: d["edges"].append({"source": "thigh_joint", "target": "leg_joint"}),
        ["must go down"],
    ),
    (
        "structure/edge-to-unknown",
        lambda d: d["edges"].append({"source": "foot_joint", "target": "nose"}),
        ["unknown module 'nose'"],
    ),
    ("structure/missing-edge", lambda d: d["edges"].pop(), ["every (higher level"]),
    ("structure/missing-key", lambda d: d.pop("levels"), ["levels"]),
    ("structure/bins-wrong-type", lambda d: d["modules"][0].update(bins="many"), ["bins"]),
    ("structure/bad-indices", lambda d: d["modules"][0].update(index=7), ["indices"]),
    ("structure/low-above-high", lambda d: d["modules"][0].update(low=2.0), ["low"]),
    ("structure/top-level-list", lambda d: None, ["top level"]),
    ("structure/version-true", lambda d: d.update(version=True), ["version", "got true"]),
    (
        "structure/version-as-text",
        lambda d: d.update(version="1"),
        ["version must be a whole number", 'got "1"'],
    ),
    ("structure/index-false", lambda d: d["modules"][0].update(index=False), ["index"]),
    ("structure/low-a-string", lambda d: d["modules"][0].update(low="-1"), ["low"]),
    (
        "structure/module-name-with-control-char",
        lambda d: d["modules"][0].update(name="thigh\u0007"),
        ["control characters"],
    ),
]


@pytest.mark.parametrize("case", STRUCTURE_CASES, ids=[c[0] for c in STRUCTURE_CASES])
def test_bad_structure_file(case, tmp_path, capsys):
    cid, mutate, words = case
    data = [1, 2] if cid.endswith("top-level-list") else _mutated(mutate)
    path = write(tmp_path, data)
    _assert_clean(*run_cli(["show", path], capsys), words)


# the refusals JSON Schema cannot express (docs/structure-file.md: rules for readers)
NOT_IN_THE_SCHEMA = {
    "structure/unknown-module-in-levels",
    "structure/duplicate-module-name",
    "structure/module-twice-in-levels",
    "structure/not-a-partition",
    "structure/edge-goes-up",
    "structure/edge-within-a-level",
    "structure/edge-to-unknown",
    "structure/missing-edge",
    "structure/bad-indices",
    "structure/low-above-high",
}


@pytest.mark.parametrize("case", STRUCTURE_CASES, ids=[c[0] for c in STRUCTURE_CASES])
def test_the_schema_refuses_what_it_can_express(case):
    """Every refusal of load_structure that JSON Schema can say, the shipped schema says too;
    the others are accepted by it (so this list stays true)."""
    import jsonschema

    from posetsearch.structure import structure_json_schema

    cid, mutate, _ = case
    data = [1, 2] if cid.endswith("top-level-list") else _mutated(mutate)
    validator = jsonschema.Draft202012Validator(structure_json_schema())
    refused = not validator.is_valid(data)
    assert refused == (cid not in NOT_IN_THE_SCHEMA), cid


FIT_CASES = [
    ("structure/other-bins-than-the-env", lambda d: d["modules"][2].update(bins=5), ["bins"]),
    ("structure/other-bounds", lambda d: d["modules"][0].update(low=-0.5), ["bounds"]),
    ("structure/other-names", _rename_thigh, ["names"]),
]


@pytest.mark.parametrize("case", FIT_CASES, ids=[c[0] for c in FIT_CASES])
def test_structure_file_that_does_not_fit_the_env(case, tmp_path, capsys, tiny_hopper):
    _, mutate, words = case
    path = write(tmp_path, _mutated(mutate))
    run_cli(["show", path], capsys)  # valid on its own ...
    args = ["train", tiny_hopper, "--structure", path, "--out", tmp_path / "o", "-q"]
    _assert_clean(*run_cli(args, capsys), [str(path), *words])  # ... but not for Hopper
    assert not (tmp_path / "o" / "summary.json").exists()


# (id, change to the good file's JSON text, words): what strict JSON reading refuses
RAW_STRUCTURE_CASES = [
    ("structure/infinite-bound", ('"high": 1.0', '"high": Infinity'), ["Infinity"]),
    ("structure/overflowing-bound", ('"high": 1.0', '"high": 1e999'), ["overflows"]),
    ("structure/nan-bound", ('"low": -1.0', '"low": NaN'), ["NaN"]),
    ("structure/duplicate-key", ('"version": 1,', '"version": 1, "version": 99,'), ["twice"]),
    ("structure/huge-integer", ('"bins": 17', '"bins": ' + "9" * 5000), ["5,000 digits"]),
]


@pytest.mark.parametrize("case", RAW_STRUCTURE_CASES, ids=[c[0] for c in RAW_STRUCTURE_CASES])
def test_structure_file_that_strict_json_refuses(case, tmp_path, capsys):
    import json

    from posetsearch import load_structure
    from posetsearch.errors import StructureError

    _, (old, new), words = case
    text = json.dumps(good_file())
    assert old in text
    path = write(tmp_path, text.replace(old, new, 1))
    _assert_clean(*run_cli(["show", path], capsys), words)
    with pytest.raises(StructureError):  # the Python API refuses it too
        load_structure(path)


def test_structure_file_nested_too_deep(tmp_path, capsys):
    path = write(tmp_path, '{"format": ' + "[" * 100_000 + "]" * 100_000 + "}")
    _assert_clean(*run_cli(["show", path], capsys), ["nested too deeply"])


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_spec_or_structure_that_is_not_a_regular_file(kind, tmp_path, capsys):
    """A FIFO would hang a reader, /dev/zero fill its memory: both are refused at once."""
    if kind == "fifo":
        path = tmp_path / "pipe"
        os.mkfifo(path)
    else:
        path = "/dev/zero"
    _assert_clean(*run_cli(["validate", path], capsys), ["not a regular file"])
    _assert_clean(*run_cli(["show", path], capsys), ["not a regular file"])


def test_a_folder_named_like_a_shipped_spec_does_not_hide_it(tmp_path, capsys, monkeypatch):
    """``posetsearch infer tiny --out tiny`` leaves a folder ``tiny``; the next command that
    names ``tiny`` means the shipped spec, not the folder."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny").mkdir()
    code, out, err = run_cli(["validate", "tiny"], capsys)
    assert code == 0, err
    assert "tiny" in out + err and "not a regular file" not in err
    (tmp_path / "other").mkdir()  # a folder that names no shipped spec is still refused
    _assert_clean(*run_cli(["validate", "other"], capsys), ["not a regular file"])


def test_structure_file_not_json_or_missing(tmp_path, capsys):
    _assert_clean(
        *run_cli(["show", write(tmp_path, "{nope")], capsys), ["not valid JSON", "line 1"]
    )
    _assert_clean(*run_cli(["show", tmp_path / "absent.json"], capsys), ["not found"])


# --- Optuna storage URLs ------------------------------------------------------------------
TUNE = (
    "name: tunetoy\nenv: {id: 'posetsearch.envs.toy:ToyOrderEnv'}\n"
    "search: {trials: 1, space: {k: [1.2, 1.5]}}\n"
)
STORAGE_CASES = [
    ("storage/unsupported-scheme", "redis://x", ["--storage", "unsupported storage URL"]),
    ("storage/not-a-url", "not a url", ["--storage", "unsupported"]),
    ("storage/sqlite-folder-missing", "sqlite:////nonexistent/dir/x.db", ["--storage", "open"]),
    ("storage/server-unreachable", "postgresql://u:p@127.0.0.1:1/db", ["--storage", "refused"]),
    ("storage/driver-missing", "mysql://u@127.0.0.1:1/db", ["--storage", "driver for mysql"]),
    ("storage/sqlite-in-memory", "sqlite://", ["--storage", "in-memory", "sqlite:///PATH"]),
    ("storage/sqlite-memory-file", "sqlite:///:memory:", ["--storage", "in-memory"]),
    (
        "storage/sqlite-read-only",
        "sqlite:///file:{tmp}/empty.db?mode=ro&uri=true",
        ["--storage", "cannot write", "readonly"],
    ),
]


@pytest.mark.parametrize("case", STORAGE_CASES, ids=[c[0] for c in STORAGE_CASES])
def test_bad_storage_url(case, tmp_path, capsys):
    _, url, words = case
    (tmp_path / "empty.db").write_bytes(b"")
    url = url.replace("{tmp}", str(tmp_path))
    spec = write_spec(tmp_path, TUNE)
    args = ["tune", spec, "--storage", url, "--out", tmp_path / "t"]
    _assert_clean(*run_cli(args, capsys), words)


# --- out folders and resuming -------------------------------------------------------------
def _out_is_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    return ["train", "{spec}", "--out", tmp_path / "file"], ["--out", "not a folder"]


def _out_below_a_file(tmp_path):
    (tmp_path / "file").write_text("x")
    return ["train", "{spec}", "--out", tmp_path / "file" / "sub"], ["--out", "Not a directory"]


def _out_unwritable(tmp_path):
    # /proc refuses new folders even to root (chmod does not stop root)
    return ["infer", "{spec}", "--out", "/proc/1/posetsearch"], ["--out", "cannot write there"]


def _out_locked(tmp_path):
    (tmp_path / "busy").mkdir()
    lock = FolderLock(tmp_path / "busy").__enter__()  # released by the test's cleanup
    args = ["train", "{spec}", "--out", tmp_path / "busy"]
    return args, ["another posetsearch process"], lock.__exit__


def _earlier_training(tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "summary.json").write_text("{}")
    return ["train", "{spec}", "--out", tmp_path / "o"], ["earlier training run", "--resume"]


def _earlier_inference(tmp_path):
    (tmp_path / "o" / "traces").mkdir(parents=True)
    return ["infer", "{spec}", "--out", tmp_path / "o"], ["earlier inference", "--resume"]


def _train_into_an_inference(tmp_path):
    (tmp_path / "o" / "traces").mkdir(parents=True)
    (tmp_path / "o" / "provenance.json").write_text('{"kind": "inference"}')
    (tmp_path / "o" / "spec.resolved.yaml").write_text(HOPPER)
    args = ["train", "{spec}", "--out", tmp_path / "o", "--resume"]
    return args, ["holds an inference, not a training run", "another --out"]


def _out_holds_other_files(tmp_path):
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "thesis.tex").write_text("years of work")
    args = ["infer", "{spec}", "--out", tmp_path / "home"]
    return args, ["not empty and holds no posetsearch run", "thesis.tex"]


def _out_lock_is_a_planted_link(tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "precious").write_text("keep me")
    (tmp_path / "o" / ".lock").symlink_to(tmp_path / "precious")
    (tmp_path / "o" / ".write-test").symlink_to(tmp_path / "precious")
    return ["train", "{spec}", "--out", tmp_path / "o"], [".lock is a symbolic link"]


def _resume_without_out(tmp_path):
    return ["train", "{spec}", "--resume"], ["--resume", "--out"]


def _resume_nothing_there(tmp_path):
    return ["infer", "{spec}", "--out", tmp_path / "new", "--resume"], ["nothing to resume"]


def _resume_other_spec(tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "spec.resolved.yaml").write_text(HOPPER + "seed: 3\n")
    (tmp_path / "o" / "resume.pt").write_bytes(b"")
    return ["train", "{spec}", "--out", tmp_path / "o", "--resume"], ["spec differs", "seed"]


OUT_CASES = [
    ("out/is-a-file", _out_is_a_file),
    ("out/below-a-file", _out_below_a_file),
    ("out/unwritable", _out_unwritable),
    ("out/locked-by-another-process", _out_locked),
    ("out/holds-an-earlier-training", _earlier_training),
    ("out/holds-an-earlier-inference", _earlier_inference),
    ("out/train-into-an-inference", _train_into_an_inference),
    ("out/holds-files-that-are-no-run", _out_holds_other_files),
    ("out/lock-is-a-planted-link", _out_lock_is_a_planted_link),
    ("out/resume-without-out", _resume_without_out),
    ("out/resume-with-nothing-there", _resume_nothing_there),
    ("out/resume-with-another-spec", _resume_other_spec),
]


@pytest.mark.parametrize("case", OUT_CASES, ids=[c[0] for c in OUT_CASES])
def test_bad_out_folder(case, tmp_path, capsys, tiny_hopper):
    args, words, *cleanup = case[1](tmp_path)
    args = [str(tiny_hopper) if a == "{spec}" else a for a in args]
    try:
        _assert_clean(*run_cli([*args, "-q"], capsys), words)
    finally:
        for release in cleanup:
            release()
    # nothing that was there is lost or changed
    if (tmp_path / "precious").exists():
        assert (tmp_path / "precious").read_text() == "keep me"
    if (tmp_path / "home").exists():
        assert [p.name for p in (tmp_path / "home").iterdir()] == ["thesis.tex"]
    if (tmp_path / "o" / "provenance.json").exists():
        assert (tmp_path / "o" / "provenance.json").read_text() == '{"kind": "inference"}'


# --- other command-line arguments ---------------------------------------------------------
FLAG_CASES = [
    ("flag/missing-spec-file", ["plan", "{tmp}/nope.yaml"], ["spec file not found", "nope.yaml"]),
    ("flag/unknown-schema", ["schema", "widgets"], ["widgets"]),
    ("flag/unknown-structure", ["train", "{spec}", "--structure", "zigzag"], ["zigzag"]),
    ("flag/zero-steps", ["train", "{spec}", "--steps", "0", "--out", "{tmp}/o"], ["--steps"]),
    ("flag/zero-seeds", ["compare", "{spec}", "--seeds", "0", "--out", "{tmp}/o"], ["--seeds"]),
    ("flag/zero-workers", ["infer", "{spec}", "--workers", "0", "--out", "{tmp}/o"], ["--workers"]),
    (
        "flag/unknown-compare-structure",
        ["compare", "{spec}", "--structures", "parallel,zigzag", "--out", "{tmp}/o"],
        ["--structures", "zigzag"],
    ),
    (
        "flag/structure-named-twice",
        ["compare", "{spec}", "--structures", "parallel,parallel", "--out", "{tmp}/o"],
        ["--structures", "twice"],
    ),
    (
        "flag/compare-budget-below-warmup",
        ["compare", "{spec}", "--steps", "50", "--out", "{tmp}/o"],
        ["--steps", "warm-up", "learning_starts"],
    ),
    ("flag/evaluate-negative-seed", ["evaluate", "{tmp}/none", "--seed", "-1"], ["--seed"]),
    ("flag/tune-without-search", ["tune", "{spec}", "--out", "{tmp}/t"], ["search"]),
    ("flag/unknown-show-format", ["show", "{structure}", "--format", "svg"], ["--format"]),
]


@pytest.mark.parametrize("case", FLAG_CASES, ids=[c[0] for c in FLAG_CASES])
def test_bad_flag(case, tmp_path, capsys, tiny_hopper):
    _, args, words = case
    structure = write(tmp_path, good_file())
    fill = {"{spec}": str(tiny_hopper), "{structure}": str(structure)}
    args = [fill.get(a, a).replace("{tmp}", str(tmp_path)) for a in args]
    quiet = ["-q"] if args[0] in ("train", "infer", "compare", "tune") else []
    _assert_clean(*run_cli([*args, *quiet], capsys), words)


# --- checkpoints --------------------------------------------------------------------------
def test_no_intact_checkpoint_to_resume_from(tmp_path, capsys, tiny_hopper):
    out = tmp_path / "o"
    out.mkdir()
    (out / "spec.resolved.yaml").write_text(tiny_hopper.read_text())
    save_checkpoint({"step": 1}, out / "resume.pt")
    (out / "resume.pt").write_bytes(b"corrupted")  # the checksum no longer matches
    args = ["train", tiny_hopper, "--out", out, "--resume", "-q"]
    _assert_clean(*run_cli(args, capsys), ["no intact checkpoint", "corrupt"])


def test_a_checkpoint_of_an_older_format_is_refused(tmp_path, capsys, tiny_hopper):
    out = tmp_path / "o"
    out.mkdir()
    (out / "spec.resolved.yaml").write_text(tiny_hopper.read_text())
    save_checkpoint({"format": "posetsearch.checkpoint", "version": 1}, out / "resume.pt")
    args = ["train", tiny_hopper, "--out", out, "--resume", "-q"]
    _assert_clean(*run_cli(args, capsys), ["format version 1", "without --resume", "resume.pt"])


class _RunsACommand:
    def __reduce__(self):
        return (os.system, ("touch HACKED",))


def test_a_checkpoint_that_carries_code_is_refused_and_not_run(
    tmp_path, capsys, tiny_hopper, monkeypatch
):
    import hashlib
    import pickle

    monkeypatch.chdir(tmp_path)
    out = tmp_path / "o"
    out.mkdir()
    (out / "spec.resolved.yaml").write_text(tiny_hopper.read_text())
    data = pickle.dumps({"x": _RunsACommand()})
    (out / "resume.pt").write_bytes(data)
    (out / "resume.pt.sha256").write_text(hashlib.sha256(data).hexdigest() + "\n")
    args = ["train", tiny_hopper, "--out", out, "--resume", "-q"]
    code, out_text, err = run_cli(args, capsys)
    _assert_clean(
        code, out_text, err, ["not a posetsearch checkpoint", "weights only", "never run"]
    )
    assert "weights_only=False" not in err  # torch's advice to load it anyway is not passed on
    assert not (tmp_path / "HACKED").exists()


@pytest.mark.parametrize(
    "state, words",
    [
        ({"format": "posetsearch.checkpoint", "version": 2}, ["not a complete", "learner"]),
        (
            {
                "format": "posetsearch.checkpoint",
                "version": 2,
                "structure": [["thigh_joint", "leg_joint", "foot_joint"]],
            },
            ["trained with the structure {thigh_joint, leg_joint, foot_joint}", "--structure"],
        ),
    ],
    ids=["lacks-keys", "another-structure"],
)
def test_a_checkpoint_that_does_not_fit_is_refused(state, words, tmp_path, capsys, tiny_hopper):
    out = tmp_path / "o"
    out.mkdir()
    (out / "spec.resolved.yaml").write_text(tiny_hopper.read_text())
    save_checkpoint(state, out / "resume.pt")
    structure = "parallel" if "structure" not in state else "sequential"
    args = ["train", tiny_hopper, "--structure", structure, "--out", out, "--resume", "-q"]
    _assert_clean(*run_cli(args, capsys), words)


CHECKPOINT_CASES = [
    "checkpoint/corrupt-with-no-previous-copy",
    "checkpoint/older-format",
    "checkpoint/carries-code",
    "checkpoint/lacks-keys",
    "checkpoint/another-structure",
]


def test_catalogue_covers_every_kind():
    ids = [c[0] for c in SPEC_CASES + STRUCTURE_CASES + FIT_CASES + STORAGE_CASES + OUT_CASES]
    ids += [c[0] for c in FLAG_CASES] + CHECKPOINT_CASES
    ids += ["structure/not-json", "structure/missing-file", "structure/nested-too-deep"]
    ids += [c[0] for c in RUN_CASES] + ["spec/not-a-regular-file", "structure/not-a-regular-file"]
    ids += [c[0] for c in ODD_VALUE_CASES + RAW_STRUCTURE_CASES] + ["env/exits-the-interpreter"]
    counts = collections.Counter(i.split("/")[0] for i in ids)
    assert len(ids) == len(set(ids))
    kinds = {"spec", "env", "set", "structure", "storage", "out", "flag", "checkpoint"}
    assert set(counts) == kinds, counts
    if os.environ.get("POSETSEARCH_CATALOGUE_COUNTS"):
        sys.stderr.write(f"catalogue: {sum(counts.values())} cases {dict(counts)}\n")


def test_device_and_seed_flags_on_every_training_command(tmp_path, capsys, tiny_hopper):
    for command in ("train", "infer", "compare", "tune"):
        code, _, err = run_cli([command, tiny_hopper, "--device", "gpu", "-q"], capsys)
        assert code == 2 and "device" in err and "Traceback" not in err, (command, err)
        code, _, err = run_cli([command, tiny_hopper, "--seed", str(2**40), "-q"], capsys)
        assert code == 2 and "seed" in err and "Traceback" not in err, (command, err)
