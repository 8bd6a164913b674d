"""The spec language: defaults for every section, numeric strings, overrides, schema."""

from __future__ import annotations

import json

import pytest
from conftest import SPECS, run_cli, write_spec
from hypothesis import given, settings
from hypothesis import strategies as st

from posetsearch.errors import SpecError
from posetsearch.spec import Spec, load_spec


def test_minimal_spec_fills_every_section_with_paper_defaults(tmp_path):
    spec = load_spec(write_spec(tmp_path, "env: {id: Hopper-v5}\n", "mini.yaml"))
    assert spec.name == "mini"  # from the file stem
    assert spec.seed == 0 and spec.device == "auto"
    assert spec.env.kwargs == {} and spec.env.max_episode_steps is None
    assert spec.actions.bins == 17 and spec.actions.names == "auto"
    assert spec.network.trunk == [512, 256] and spec.network.module_hidden == [128]
    a = spec.agent
    assert (a.algorithm, a.lr, a.gamma, a.batch_size) == ("ddqn", 1e-4, 0.99, 64)
    assert (a.buffer_size, a.target_update, a.learning_starts, a.train_every) == (
        1_000_000,
        1000,
        1000,
        1,
    )
    assert (a.epsilon.start, a.epsilon.end, a.epsilon.decay_steps) == (1.0, 0.05, 50_000)
    assert a.target_reduction == "module" and a.exploration == "epsilon"
    p = spec.probe
    assert (p.estimator, p.runs, p.warmup_episodes, p.k, p.score_window, p.max_steps) == (
        "q",
        3,
        350,
        1.5,
        20,
        1_000_000,
    )
    assert (spec.cluster.max_clusters, spec.cluster.length) == (6, 200)
    assert spec.train.eval_every == 50 and spec.train.eval_games == 30
    assert spec.search is None and spec.reference_structures == {}


def test_every_section_is_read_from_the_file(tmp_path):
    text = """
    name: full
    seed: 7
    device: cpu
    env: {id: Hopper-v5, kwargs: {terminate_when_unhealthy: false}, max_episode_steps: 300}
    actions: {bins: {foot_joint: 5}, names: auto}
    network: {trunk: [64, 32], module_hidden: [16, 16], noisy_sigma0: 0.4}
    agent:
      algorithm: noisy-ddqn
      lr: 3e-4
      gamma: 0.95
      batch_size: 32
      buffer_size: 1e5
      target_update: 500
      learning_starts: 2e3
      train_every: 2
      epsilon: {start: 0.9, end: 0.1, decay_steps: 1_000}
      target_reduction: mean
      loss: huber
      grad_clip: null
    train: {steps: 5e4, eval_every: 10, eval_games: 3, threads: 1}
    probe: {estimator: sigma, runs: 5, warmup_episodes: 50, k: 2, score_window: 10, max_steps: 1e6}
    cluster: {max_clusters: 4, length: 64, smooth: 30, explained: 0.7, min_spread: 0.02}
    search: {trials: 10, space: {bins: [11, 17], k: {low: 1.0, high: 2.0}}}
    reference_structures: {skeleton: [[thigh_joint], [leg_joint, foot_joint]]}
    """
    spec = load_spec(write_spec(tmp_path, text))
    assert spec.seed == 7 and spec.device == "cpu"
    assert spec.env.kwargs == {"terminate_when_unhealthy": False}
    assert spec.actions.bins == {"foot_joint": 5}
    assert spec.network.module_hidden == [16, 16]
    assert spec.agent.lr == pytest.approx(3e-4)  # PyYAML reads 3e-4 as a string
    assert spec.agent.buffer_size == 100_000 and spec.agent.learning_starts == 2000
    assert spec.agent.grad_clip is None and spec.agent.loss == "huber"
    assert spec.train.steps == 50_000 and spec.probe.max_steps == 1_000_000
    assert spec.cluster.explained == 0.7
    assert spec.search is not None and spec.search.space["k"].high == 2.0
    assert spec.reference_structures["skeleton"][1] == ["leg_joint", "foot_joint"]


def test_sigma_estimator_implies_noisy_ddqn(tmp_path):
    spec = load_spec(write_spec(tmp_path, "env: {id: Hopper-v5}\nprobe: {estimator: sigma}\n"))
    assert spec.agent.algorithm == "noisy-ddqn"


def test_set_overrides_parse_yaml_values_and_create_sections(tmp_path):
    path = write_spec(tmp_path, "env: {id: Hopper-v5}\n")
    spec = load_spec(
        path,
        overrides=[
            "network.trunk=[64, 64]",
            "actions.bins={thigh_joint: 9}",
            "agent.epsilon.decay_steps=1e4",
            "env.kwargs.reset_noise_scale=0.01",
            "probe.k=2",
        ],
    )
    assert spec.network.trunk == [64, 64]
    assert spec.actions.bins == {"thigh_joint": 9}
    assert spec.agent.epsilon.decay_steps == 10_000
    assert spec.env.kwargs == {"reset_noise_scale": 0.01}
    assert spec.probe.k == 2.0


def test_a_mapping_set_on_a_section_merges_into_it(tmp_path):
    path = write_spec(tmp_path, "env: {id: Hopper-v5}\nprobe: {runs: 5, k: 1.2}\n")
    spec = load_spec(path, overrides=["probe={k: 2}"])
    assert spec.probe.k == 2.0 and spec.probe.runs == 5  # runs kept, not reset to 3
    # a free-form mapping is replaced whole
    path = write_spec(tmp_path, "env: {id: Hopper-v5, kwargs: {a: 1}}\n", "b.yaml")
    assert load_spec(path, overrides=["env.kwargs={b: 2}"]).env.kwargs == {"b": 2}


def test_set_value_is_validated_like_the_file(tmp_path):
    path = write_spec(tmp_path, "env: {id: Hopper-v5}\n")
    with pytest.raises(SpecError, match="probe.runs"):
        load_spec(path, overrides=["probe.runs=0"])


def test_error_names_file_line_and_field(tmp_path):
    path = write_spec(tmp_path, "env:\n  id: Hopper-v5\nagent:\n  gamma: 1.5\n")
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert f"{path}:4: agent.gamma" in str(info.value)


def test_schema_spec_prints_a_json_schema(capsys):
    code, out, _ = run_cli(["schema", "spec"], capsys)
    assert code == 0
    schema = json.loads(out)
    assert set(schema["properties"]) >= {"env", "actions", "network", "agent", "probe", "cluster"}
    assert schema["$defs"]["AgentSpec"]["properties"]["lr"]["description"]


def test_every_field_has_a_description():
    def walk(model):
        for name, field in model.model_fields.items():
            assert field.description, f"{model.__name__}.{name} has no description"
            from posetsearch.spec import unwrap_model

            inner = unwrap_model(field.annotation)
            if inner is not None and inner.__module__ == "posetsearch.spec":
                walk(inner)

    walk(Spec)


@pytest.mark.parametrize("name", ["hopper", "walker", "halfcheetah", "humanoid", "quickstart"])
def test_shipped_specs_load(name):
    spec = load_spec(SPECS / f"{name}.yaml")
    assert spec.name == name


yaml_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 10**7),
    # no subnormals: importing posetsearch's trainer flushes them to zero in this process
    st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=False),
    st.text(max_size=8),
)


@settings(max_examples=60, deadline=None)
@given(
    section=st.sampled_from(["agent", "probe", "cluster", "network", "actions", "train", "zzz"]),
    key=st.sampled_from(["lr", "k", "runs", "bins", "trunk", "length", "steps", "gamma", "x"]),
    value=yaml_scalars | st.lists(yaml_scalars, max_size=3),
)
def test_any_override_is_a_valid_spec_or_a_clean_error(tmp_path_factory, section, key, value):
    path = tmp_path_factory.mktemp("h") / "s.yaml"
    path.write_text("env: {id: Hopper-v5}\n")
    try:
        spec = load_spec(path, overrides=[f"{section}.{key}={json.dumps(value)}"])
    except SpecError as exc:
        assert str(exc)
    else:
        assert isinstance(spec, Spec)


def test_the_spec_reference_page_is_generated_from_the_models():
    from conftest import ROOT

    from posetsearch.docs import PAGE, spec_reference_markdown

    assert spec_reference_markdown() in (ROOT / PAGE).read_text(encoding="utf-8")


@pytest.mark.parametrize("name", ["hopper", "walker", "halfcheetah", "humanoid", "quickstart"])
def test_paper_specs_take_either_estimator(name):
    spec = load_spec(SPECS / f"{name}.yaml", overrides=["probe.estimator=sigma"])
    assert spec.probe_agent().algorithm == "noisy-ddqn"
    assert load_spec(SPECS / f"{name}.yaml").probe_agent().algorithm == "ddqn"
