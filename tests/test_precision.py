"""precision=bfloat16: the learner's losses under torch.autocast, the output layers in float32."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from binpack.envs import PackingEnv
from binpack.factory import learner_autocast, native_bfloat16
from binpack.modules import CategoricalLogits, DiffusionLogits, TwinQCritic, ValueNetwork, make_actor
from binpack.modules.precision import OutputConv2d, OutputLinear, output_addmm
from binpack.objectives import PackingSACLoss

ROOT = Path(__file__).resolve().parents[1]
BF16 = OmegaConf.create({"precision": "bfloat16", "device": "cpu"})
CANDIDATES = dict(container=(10, 10, 10), orientations=2, action_mode="candidates", num_candidates=16,
                  channels=(8, 16), embedding=32, side_range=(2, 5))
GRID = dict(container=(10, 10, 10), orientations=2, channels=(8,), embedding=16)
CHAIN = dict(steps=10, sampler="ddim", sample_steps=5, train_steps=2)


def candidate_states(n: int = 32):
    env = PackingEnv(batch_size=n, items="rs", orientations=2, action_mode="candidates", num_candidates=16)
    td = env.reset()
    for _ in range(3):  # states with boxes in them
        td["action"] = td["action_mask"].float().argmax(-1)
        td = env.step(td)["next"]
    return td


def test_output_layers_compute_in_float32_under_autocast_and_are_the_plain_layers_without():
    torch.manual_seed(0)
    x, image = torch.randn(5, 8).bfloat16(), torch.randn(2, 8, 4, 4).bfloat16()
    linear, conv = OutputLinear(8, 3), OutputConv2d(8, 2, 1)
    with learner_autocast(BF16):
        outputs = linear(x), conv(image), output_addmm(linear.bias, x, linear.weight)
        plain = torch.nn.functional.linear(x, linear.weight.bfloat16(), linear.bias.bfloat16())
    assert all(out.dtype == torch.float32 for out in outputs) and plain.dtype == torch.bfloat16
    expected = torch.nn.functional.linear(x.float(), linear.weight, linear.bias)
    assert torch.equal(outputs[0], expected) and torch.allclose(outputs[2], expected, atol=1e-6)
    assert torch.allclose(outputs[1], torch.nn.functional.conv2d(image.float(), conv.weight, conv.bias), atol=1e-6)
    y = torch.randn(5, 8)
    assert torch.equal(linear(y), torch.nn.functional.linear(y, linear.weight, linear.bias))
    assert torch.equal(output_addmm(linear.bias, y, linear.weight), torch.addmm(linear.bias, y, linear.weight.t()))


def networks():
    """(name, module, states, output key, the paths of its output layers)."""
    from binpack.modules import MaskPredictor

    candidates, grid = candidate_states(), PackingEnv(batch_size=8, items="rs", orientations=2).reset()
    return [
        ("twin Q, candidates", TwinQCritic(**CANDIDATES, shared_encoder=True), candidates, "action_value",
         ["heads.0.score.body.3", "heads.1.score.body.3"]),
        ("twin Q, grid", TwinQCritic(**GRID), grid, "action_value",
         ["q1.head.local.2", "q1.head.global_", "q2.head.local.2", "q2.head.global_"]),
        ("V, candidates", ValueNetwork(**CANDIDATES), candidates, "state_value", ["value.2"]),
        ("diffusion, candidates", DiffusionLogits(**CANDIDATES, **CHAIN), candidates, "logits", ["denoiser.body.3"]),
        ("categorical, grid, mask predictor", CategoricalLogits(**GRID, mask_predictor=MaskPredictor(16, 200)), grid,
         "logits", ["local.2", "global_", "mask_predictor.net.2"]),
    ]


@pytest.mark.parametrize("case", range(5))
def test_every_networks_output_layers_are_float32_under_bfloat16_autocast_and_close_to_float32(case):
    torch.manual_seed(0)
    name, module, td, key, layers = networks()[case]
    module.eval()
    seen = {}
    for path in layers:
        module.get_submodule(path).register_forward_hook(
            lambda layer, inputs, output, path=path: seen.update({path: output.dtype}) and None)
    with torch.no_grad():
        reference = module(td.clone())[key]
        seen.clear()
        with learner_autocast(BF16):
            low = module(td.clone())[key]
    assert seen == {path: torch.float32 for path in layers}, name
    assert low.dtype == torch.float32
    finite = reference > -1e8  # masked logits sit at a finite -1e9 either way
    assert torch.equal(finite, low > -1e8)
    error = (low - reference)[finite].abs().max()
    assert error < 0.05 * reference[finite].abs().max() + 1e-3, (name, float(error))


def test_candidate_features_are_exact_under_bfloat16_autocast():
    """The features' one linear map runs in float64, which autocast leaves alone: the same
    values, bit for bit, inside the learner's autocast as outside it."""
    from binpack.modules.features import candidate_placement_features

    td = candidate_states()
    plain = candidate_placement_features(td["height_map"], td["candidates"], (10, 10, 10), 5)
    with learner_autocast(BF16):
        under = candidate_placement_features(td["height_map"], td["candidates"], (10, 10, 10), 5)
    assert under.dtype == torch.float32 and torch.equal(under, plain)


def test_the_grid_denoisers_functional_output_layer_is_float32_under_autocast():
    torch.manual_seed(0)
    module = DiffusionLogits(**GRID, **CHAIN)
    flat = torch.randn(4, 16)
    prepared = module.denoiser.prepare(flat, torch.tensor([9, 0]))
    with learner_autocast(BF16):
        assert module.denoiser(torch.randn(4, 200), prepared, 0).dtype == torch.float32


def test_the_sac_loss_under_bfloat16_autocast_is_finite_close_to_float32_and_trains():
    torch.manual_seed(0)
    env = PackingEnv(batch_size=64, items="rs", orientations=2, action_mode="candidates", num_candidates=16)
    td = env.reset()
    td["action"] = td["action_mask"].float().argmax(-1)
    batch = env.step(td)
    loss = PackingSACLoss(make_actor(DiffusionLogits(**CANDIDATES, **CHAIN)),
                          TwinQCritic(**CANDIDATES, shared_encoder=True))
    torch.manual_seed(1)
    reference = loss(batch.clone())
    torch.manual_seed(1)
    with learner_autocast(BF16):
        low = loss(batch.clone())
    for key in ("loss_qvalue", "loss_actor", "q_taken", "target_value"):
        assert low[key].dtype == torch.float32 and torch.isfinite(low[key])
        assert low[key].item() == pytest.approx(reference[key].item(), rel=0.05, abs=0.02)
    (low["loss_qvalue"] + low["loss_actor"]).backward()
    grads = [p.grad for p in loss.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_a_stored_actions_log_probability_recomputed_in_bfloat16_stays_inside_ppos_clip():
    """Acting is float32, PPO's loss recomputes the log-probability under autocast: the first
    ratio of a batch is off 1 by the hidden layers' rounding only (the shipped agent's width)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    torch.manual_seed(0)
    actor = make_actor(DiffusionLogits(**{**CANDIDATES, "channels": (16, 32), "embedding": 128}, hidden=32,
                                       record_noise=True, prior_scale=20.0, **CHAIN))
    td = candidate_states(128)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        acted = actor(td.clone())
        stored = acted["action_log_prob"]
        with learner_autocast(BF16):
            again = actor.log_prob(acted.clone())
    assert (again - stored).abs().max() < 0.1


@pytest.mark.parametrize("loss", ["sac", "ppo"])
def test_only_the_learners_losses_run_under_autocast(tmp_path, monkeypatch, loss):
    """A tiny bfloat16 run in this process, each actor and value-network call recording whether
    autocast was on: every call with gradients (the losses) ran under bfloat16; acting
    (collection), validation and PPO's GAE ran without it."""
    from hydra import compose, initialize_config_dir

    from binpack import train as train_module
    from binpack.modules import critic, diffusion
    from tests.test_train import TINY

    calls = []  # (what, gradients on, autocast on)

    def spy(name, function):
        def wrapped(*args, **kwargs):
            calls.append((name, torch.is_grad_enabled(), torch.is_autocast_enabled("cpu")))
            return function(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(diffusion.DiffusionLogits, "compute", spy("actor", diffusion.DiffusionLogits.compute))
    monkeypatch.setattr(critic.ValueNetwork, "compute", spy("value", critic.ValueNetwork.compute))
    monkeypatch.setattr(train_module, "validate", spy("validate", train_module.validate))
    learner = train_module.SACLearner if loss == "sac" else train_module.PPOLearner
    monkeypatch.setattr(learner, "learn", spy("learn", learner.learn))
    chain = ["agent.diffusion.steps=10", "agent.diffusion.train_steps=2", "agent.diffusion.sampler=ddim",
             "agent.diffusion.sample_steps=2"]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose("train", overrides=[*TINY, f"loss={loss}", "env.action_mode=candidates", "env.num_candidates=16",
                                          "agent.planes=[]", *chain, "precision=bfloat16",
                                          "collector.total_frames=192"])
    train_module.train(cfg, tmp_path / "run")
    with_gradients = [autocast for name, grad, autocast in calls if grad and name in ("actor", "value")]
    assert with_gradients and all(with_gradients)  # the losses' forward passes
    assert {"validate", "learn"} <= {name for name, _, _ in calls}
    assert not any(autocast for name, _, autocast in calls if name in ("validate", "learn"))
    # outside learn (acting, validation) no call runs under autocast; inside it only the loss's
    # (PPO's GAE comes first, without autocast)
    inside = False
    for name, grad, autocast in calls:
        if name == "learn":
            inside = True
        elif name == "validate" or (name == "actor" and not grad and not autocast and not inside):
            inside = False
        if not inside:
            assert not autocast, calls
    if loss == "ppo":
        assert any(name == "value" and not grad and not autocast for name, grad, autocast in calls)


def test_an_unknown_precision_is_refused_with_the_key_named():
    with pytest.raises(ValueError, match="precision='float16'"):
        learner_autocast(OmegaConf.create({"precision": "float16", "device": "cpu"}))


@pytest.mark.parametrize("avx512_bf16, amx, native", [(False, False, False), (True, False, True),
                                                      (False, True, True), (None, True, None)])
def test_native_bfloat16_reads_the_cpus_units(monkeypatch, avx512_bf16, amx, native):
    """A CPU computes bfloat16 natively with AVX512-BF16 or AMX; where torch lacks a probe
    (None here: the private function missing), it cannot tell."""
    for name, supported in (("_is_avx512_bf16_supported", avx512_bf16), ("_is_amx_tile_supported", amx)):
        if supported is None:
            monkeypatch.delattr(torch.cpu, name)
        else:
            monkeypatch.setattr(torch.cpu, name, lambda supported=supported: supported)
    assert native_bfloat16("cpu") is native
    assert native_bfloat16(None) is native  # cfg.device unset: the CPU


@pytest.mark.parametrize("native, warned", [(False, True), (True, False), (None, False)])
def test_a_bfloat16_run_warns_where_the_device_has_no_native_bfloat16(tmp_path, monkeypatch, caplog, native, warned):
    from hydra import compose, initialize_config_dir

    from binpack import train as train_module
    from tests.test_train import TINY

    monkeypatch.setattr(train_module, "native_bfloat16", lambda device: native)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose("train", overrides=[*TINY, "precision=bfloat16", "collector.total_frames=0"])
    with caplog.at_level("WARNING", logger="binpack.train"):
        train_module.train(cfg, tmp_path / "run")
    assert any("no native bfloat16" in record.getMessage() for record in caplog.records) is warned


@pytest.mark.slow
@pytest.mark.parametrize("loss", ["sac", "ppo"])
def test_a_tiny_bfloat16_run_trains_and_a_bad_precision_exits_2(tmp_path, loss):
    from tests.test_train import train

    run = train(tmp_path / "run", f"loss={loss}", "env.action_mode=candidates", "env.num_candidates=16",
                "agent.planes=[]", "precision=bfloat16", "collector.total_frames=256")
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads((tmp_path / "run" / "progress.json").read_text())["updates"] > 0
    refused = train(tmp_path / "bad", f"loss={loss}", "precision=half", "collector.total_frames=256")
    assert refused.returncode == 2 and "precision='half'" in refused.stderr
