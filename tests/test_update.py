"""The update interface: the manual (hand-written) path trains as the autograd reference
does, on every network kind; options only autograd covers pick it under ``engine: auto``."""

from __future__ import annotations

import copy

import pytest
import torch
from test_manual_passes import NETWORKS, network

from posetsearch.agent.learner import DoubleDQNLearner
from posetsearch.agent.replay import ReplaySamples
from posetsearch.agent.update import autograd_only_options, choose_engine
from posetsearch.spec import AgentSpec
from posetsearch.spec.learning import AUTOGRAD_ONLY


def auto_engine(net) -> str:
    """What ``engine: auto`` picks for ``net``: the one rule, ``choose_engine``."""
    return choose_engine("auto", "none", autograd_only_options(net))


def _batches(bins: list[int], n: int, b: int = 16) -> list[ReplaySamples]:
    g = torch.Generator().manual_seed(1)
    out = []
    for _ in range(n):
        actions = torch.stack([torch.randint(0, k, (b,), generator=g) for k in bins], dim=1)
        out.append(
            ReplaySamples(
                obs_BI=torch.randn(b, 7, generator=g),
                actions_BM=actions,
                rewards_B=torch.randn(b, generator=g),
                next_obs_BI=torch.randn(b, 7, generator=g),
                terminated_B=(torch.rand(b, generator=g) < 0.2).float(),
                act_obs_1I=torch.randn(1, 7, generator=g),
            )
        )
    return out


def _agent(engine: str, noisy: bool, loss: str = "mse") -> AgentSpec:
    algorithm = "noisy-ddqn" if noisy else "ddqn"
    return AgentSpec(engine=engine, algorithm=algorithm, lr=1e-3, grad_clip=1.0, loss=loss)


def train_side_by_side(a, b, batches, rtol: float, atol: float) -> None:
    """Two learners take the same updates in lockstep: after each, the acting Q-values, the
    greedy bins and the loss agree; at the end every weight agrees to ``rtol``/``atol``."""
    for batch in batches:
        (q_a, greedy_a), (q_b, greedy_b) = a.begin_update(batch), b.begin_update(batch)
        torch.testing.assert_close(q_a, q_b, rtol=1e-4, atol=1e-5)
        assert greedy_a == greedy_b
        torch.testing.assert_close(a.finish_update(), b.finish_update(), rtol=1e-4, atol=1e-6)
    for p_a, p_b in zip(a.online.parameters(), b.online.parameters(), strict=True):
        torch.testing.assert_close(p_a, p_b, rtol=rtol, atol=atol)


@pytest.mark.parametrize("loss", ["mse", "huber"])
@pytest.mark.parametrize("name", list(NETWORKS))
def test_manual_trains_as_autograd_does(name, loss):
    """Same start, same batches, same noise: after every update the acting Q-values, the
    greedy bins, the loss and (at the end) every weight agree with the autograd reference."""
    net = network(name)
    noisy = bool(NETWORKS[name][3])
    manual = DoubleDQNLearner(copy.deepcopy(net), _agent("manual", noisy, loss), seed=3)
    reference = DoubleDQNLearner(copy.deepcopy(net), _agent("autograd", noisy, loss), seed=3)
    assert (manual.engine, reference.engine) == ("manual", "autograd")
    train_side_by_side(manual, reference, _batches(NETWORKS[name][1], 6), rtol=1e-3, atol=1e-5)


def test_auto_takes_manual_where_it_covers_the_network_else_autograd():
    assert auto_engine(network("parallel")) == "manual"
    assert auto_engine(network("parallel", layer_norm=True)) == "autograd"
    with pytest.raises(ValueError, match="layer_norm"):
        DoubleDQNLearner(network("parallel", layer_norm=True), _agent("manual", False), seed=0)


@pytest.mark.parametrize("option", [None, *AUTOGRAD_ONLY])
def test_the_trainer_plan_resolves_the_engine_the_network_would(option):
    """The plan picks the engine before any network exists (from the spec); the rule must
    be the one the update applies to the built network, and the Trainer must run it."""
    from posetsearch.agent.trainer import Trainer
    from posetsearch.envs import make_env, resolve_modules
    from posetsearch.planning.trainer_plan import plan_trainer
    from posetsearch.spec import Spec
    from posetsearch.structure import parallel

    network_spec = {"trunk": [16], "module_hidden": [8], **({option: True} if option else {})}
    spec = Spec.model_validate(
        {"name": "t", "env": {"id": "Hopper-v5"}, "network": network_spec, "device": "auto"}
    )
    modules = resolve_modules(make_env(spec.env), spec.actions)
    plan = plan_trainer(spec, modules, parallel([m.name for m in modules]), seed=0)
    expected = "manual" if option is None else "autograd"
    assert plan.engine == expected and plan.device == (
        "cuda" if torch.cuda.is_available() else "cpu"
    )
    trainer = Trainer(plan)
    assert trainer.learner.engine == auto_engine(trainer.net) == expected


@pytest.mark.parametrize("name", ["parallel", "independent", "three-levels-two-hidden"])
def test_layer_norm_trains_under_autograd(name):
    """An option only the autograd path has: it fits a fixed batch (the loss falls)."""
    learner = DoubleDQNLearner(network(name, layer_norm=True), _agent("auto", False), seed=0)
    assert learner.engine == "autograd"
    assert any("trunk_norms" in k for k in learner.online.state_dict())
    batch = _batches(NETWORKS[name][1], 1)[0]
    learner.target.load_state_dict(learner.online.state_dict())
    learner.target.requires_grad_(False)
    losses = [float(learner.update(batch)) for _ in range(60)]
    assert losses[-1] < 0.5 * losses[0]


def test_auto_trains_a_dueling_network_with_autograd_and_manual_refuses_it():
    assert auto_engine(network("parallel", dueling=True)) == "autograd"
    with pytest.raises(ValueError, match="dueling"):
        DoubleDQNLearner(network("parallel", dueling=True), _agent("manual", False), seed=0)


DUELING_KINDS = [
    "parallel",
    "two-levels-unequal-bins",
    "independent",
    "three-levels-two-hidden",
]


@pytest.mark.parametrize("name", DUELING_KINDS)
def test_a_dueling_value_moves_every_bin_of_its_module_alike(name):
    """Q = V + A - mean(A): raising one module's value bias raises each of its real bins' Q
    by as much, leaves the other modules' Q and its padding bins (-inf) as they were."""
    net = network(name, dueling=True).eval()
    obs = torch.randn(5, 7)
    with torch.no_grad():
        before = net(obs)
        p = 1  # the module in level-order position 1
        net.value.bias[p] += 0.75
        after = net(obs)
    module = net.order[p]
    bins = NETWORKS[name][1][module]
    torch.testing.assert_close(after[:, module, :bins], before[:, module, :bins] + 0.75)
    assert torch.isneginf(after[:, module, bins:]).all()
    others = [i for i in range(net.m) if i != module]
    torch.testing.assert_close(after[:, others], before[:, others])


@pytest.mark.parametrize("name", DUELING_KINDS)
def test_a_dueling_network_trains_under_autograd(name):
    """It fits a fixed batch (the loss falls), value stream included."""
    learner = DoubleDQNLearner(network(name, dueling=True), _agent("auto", False), seed=0)
    assert learner.engine == "autograd"
    start = learner.online.value.weight.detach().clone()
    batch = _batches(NETWORKS[name][1], 1)[0]
    learner.target.load_state_dict(learner.online.state_dict())
    learner.target.requires_grad_(False)
    losses = [float(learner.update(batch)) for _ in range(120)]
    assert losses[-1] < 0.5 * losses[0]
    assert not torch.equal(learner.online.value.weight, start)


def test_dueling_without_a_module_hidden_layer_is_a_clear_error(tmp_path, capsys, tiny_hopper):
    from conftest import run_cli

    args = ["validate", tiny_hopper, "--set", "network.dueling=true"]
    code, _, err = run_cli([*args, "--set", "network.module_hidden=[]"], capsys)
    assert code == 2 and "network.dueling" in err and "Traceback" not in err


@pytest.mark.slow
def test_the_run_summary_says_which_engine_ran(tmp_path, capsys, tiny_hopper):
    import json

    from conftest import run_cli

    for engine, layer_norm, expected in [
        ("auto", "false", "manual"),
        ("auto", "true", "autograd"),
        ("autograd", "false", "autograd"),
    ]:
        out = tmp_path / f"{engine}-{layer_norm}"
        args = ["train", tiny_hopper, "--out", out, "--steps", "150", "-q"]
        args += ["--set", f"agent.engine={engine}", "--set", f"network.layer_norm={layer_norm}"]
        code, _, err = run_cli(args, capsys)
        assert code == 0, err
        assert json.loads((out / "summary.json").read_text())["engine"] == expected


@pytest.mark.slow
def test_a_dueling_run_trains_evaluates_and_exports(tmp_path, capsys, tiny_hopper):
    import json

    from conftest import run_cli

    out = tmp_path / "duel"
    args = ["train", tiny_hopper, "--out", out, "--steps", "300", "-q"]
    code, _, err = run_cli([*args, "--set", "network.dueling=true"], capsys)
    assert code == 0, err
    assert json.loads((out / "summary.json").read_text())["engine"] == "autograd"
    code, text, err = run_cli(["evaluate", out, "-n", "1", "--checkpoint", "last"], capsys)
    assert code == 0 and "mean return" in text, err
    code, _, err = run_cli(
        ["export", out, "--out", tmp_path / "p.pt", "--checkpoint", "last"], capsys
    )
    assert code == 0 and (tmp_path / "p.pt").exists(), err


def test_manual_on_a_network_it_does_not_cover_is_a_clear_error(tmp_path, capsys, tiny_hopper):
    from conftest import run_cli

    args = ["train", tiny_hopper, "--out", tmp_path / "o", "--steps", "50", "-q"]
    args += ["--set", "agent.engine=manual", "--set", "network.layer_norm=true"]
    code, _, err = run_cli(args, capsys)
    assert code == 2 and "layer_norm" in err and "Traceback" not in err


@pytest.mark.slow  # torch.compile takes tens of seconds
def test_the_compiled_update_trains_as_the_uncompiled_one():
    net = network("two-levels-unequal-bins")
    eager = DoubleDQNLearner(copy.deepcopy(net), _agent("autograd", False), seed=3)
    agent = _agent("autograd", False).model_copy(update={"compile": "inductor"})
    compiled = DoubleDQNLearner(copy.deepcopy(net), agent, seed=3)
    assert compiled.engine == "autograd+inductor"
    batches = _batches(NETWORKS["two-levels-unequal-bins"][1], 3)
    train_side_by_side(compiled, eager, batches, rtol=1e-4, atol=1e-6)


def test_compile_options_that_cannot_run_are_refused_by_the_spec(tmp_path, capsys, tiny_hopper):
    from conftest import run_cli

    for sets, words in [
        (["agent.compile=inductor", "agent.engine=manual"], "engine 'manual'"),
        (["agent.compile=cudagraph", "device=cpu"], "needs CUDA"),
    ]:
        args = ["validate", tiny_hopper]
        for s in sets:
            args += ["--set", s]
        code, _, err = run_cli(args, capsys)
        assert code == 2 and words in err, err


def test_after_100_updates_both_engines_give_the_same_q_values():
    net = network("three-levels-two-hidden")
    manual = DoubleDQNLearner(copy.deepcopy(net), _agent("manual", False), seed=3)
    reference = DoubleDQNLearner(copy.deepcopy(net), _agent("autograd", False), seed=3)
    batches = _batches(NETWORKS["three-levels-two-hidden"][1], 100)
    for i, batch in enumerate(batches):
        for learner in (manual, reference):
            learner.update(batch)
            if i % 25 == 24:
                learner.sync_target()
    obs = torch.randn(64, 7, generator=torch.Generator().manual_seed(9))
    with torch.no_grad():
        torch.testing.assert_close(manual.online(obs), reference.online(obs), rtol=0, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="runs only where CUDA exists")
@pytest.mark.parametrize("compile", ["none", "cudagraph"])
def test_the_autograd_update_on_cuda(compile):
    net = network("parallel").cuda()
    agent = _agent("autograd", False).model_copy(update={"compile": compile})
    learner = DoubleDQNLearner(net, agent, seed=0)
    batch = ReplaySamples(*[t.cuda() if t is not None else None for t in _batches([17] * 3, 1)[0]])
    losses = [float(learner.update(batch)) for _ in range(30)]
    assert losses[-1] < losses[0]


BIAS_FREE = [
    "parallel",
    "two-levels-unequal-bins",
    "independent",
    "three-levels-two-hidden",
    "three-levels-noisy-modules-only",
    "independent-noisy-modules-only",
]


@pytest.mark.parametrize("name", BIAS_FREE)
def test_bias_free_modules_stay_bias_free_and_both_engines_agree(name):
    """network.module_bias false (the authors' module layers, x W only): after updates the
    modules' biases are still exactly zero on both engines, the trunk's have moved, and the
    manual path trains as the autograd reference does."""
    net = network(name, module_bias=False)
    noisy = bool(NETWORKS[name][3])
    manual = DoubleDQNLearner(copy.deepcopy(net), _agent("manual", noisy), seed=3)
    reference = DoubleDQNLearner(copy.deepcopy(net), _agent("autograd", noisy), seed=3)
    trunk_before = [layer.bias.detach().clone() for layer in net.trunk]
    train_side_by_side(manual, reference, _batches(NETWORKS[name][1], 6), rtol=1e-3, atol=1e-5)
    for learner in (manual, reference):
        for bias in learner.online.module_biases():
            assert torch.count_nonzero(bias) == 0
        for before, layer in zip(trunk_before, learner.online.trunk, strict=True):
            assert not torch.equal(before, layer.bias)
    with_bias = network(name)
    assert any(torch.count_nonzero(b) > 0 for b in with_bias.module_biases())


def test_module_bias_false_with_noisy_biases_is_refused_by_the_spec():
    from pydantic import ValidationError

    from posetsearch.spec import NetworkSpec

    with pytest.raises(ValidationError, match="noisy_bias false"):
        NetworkSpec(module_bias=False, noisy_bias=True)
    assert NetworkSpec(module_bias=False).module_bias is False
