"""precision=bfloat16: the learner's losses under torch.autocast, the output layers in float32."""

from __future__ import annotations

import json

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from binpack.factory import learner_autocast
from binpack.modules import CategoricalLogits, DiffusionLogits, TwinQCritic, ValueNetwork, make_actor
from binpack.modules.precision import OutputConv2d, OutputLinear, output_addmm
from binpack.objectives import PackingSACLoss

BF16 = OmegaConf.create({"precision": "bfloat16", "device": "cpu"})
SHAPE = dict(container=(10, 10, 10), orientations=2, action_mode="candidates", num_candidates=16,
             channels=(8, 16), embedding=32, side_range=(2, 5))


def states(n: int = 32, seed: int = 0):
    from binpack.envs import PackingEnv

    env = PackingEnv(batch_size=n, items="rs", orientations=2, action_mode="candidates", num_candidates=16, seed=seed)
    td = env.reset()
    for _ in range(3):  # states with boxes in them
        td["action"] = td["action_mask"].float().argmax(-1)
        td = env.step(td)["next"]
    return td


def test_output_layers_compute_in_float32_under_autocast_and_match_float32_arithmetic():
    torch.manual_seed(0)
    x = torch.randn(5, 8).bfloat16()
    linear, conv = OutputLinear(8, 3), OutputConv2d(8, 2, 1)
    image = torch.randn(2, 8, 4, 4).bfloat16()
    with learner_autocast(BF16):
        outputs = linear(x), conv(image), output_addmm(linear.bias, x, linear.weight)
    assert all(out.dtype == torch.float32 for out in outputs)
    expected = torch.nn.functional.linear(x.float(), linear.weight, linear.bias)
    assert torch.equal(outputs[0], expected) and torch.allclose(outputs[2], expected, atol=1e-6)
    assert torch.allclose(outputs[1], torch.nn.functional.conv2d(image.float(), conv.weight, conv.bias), atol=1e-6)
    # same parameters as the plain layers: checkpoints load either way
    assert list(linear.state_dict()) == list(torch.nn.Linear(8, 3).state_dict())


@pytest.mark.parametrize("network", ["twin_q", "value", "diffusion", "categorical_grid"])
def test_every_network_scores_in_float32_under_bfloat16_autocast_close_to_float32(network):
    torch.manual_seed(0)
    td = states()
    if network == "twin_q":
        module, key = TwinQCritic(**SHAPE, shared_encoder=True), "action_value"
    elif network == "value":
        module, key = ValueNetwork(**SHAPE), "state_value"
    elif network == "diffusion":
        module, key = DiffusionLogits(**SHAPE, steps=10, sampler="ddim", sample_steps=5), "logits"
    else:
        from binpack.envs import PackingEnv

        td = PackingEnv(batch_size=8, items="rs", orientations=2).reset()
        module = CategoricalLogits(container=(10, 10, 10), orientations=2, channels=(8,), embedding=16)
        key = "logits"
    module.eval()
    with torch.no_grad():
        reference = module(td.clone())[key]
        with learner_autocast(BF16):
            low = module(td.clone())[key]
    assert low.dtype == torch.float32
    finite = reference > -1e8  # masked logits sit at a finite -1e9 either way
    assert torch.equal(finite, low > -1e8)
    spread = reference[finite].std().clamp(min=1e-3)
    assert (low - reference)[finite].abs().max() < 0.1 * spread + 1e-2


def test_the_sac_loss_under_bfloat16_autocast_is_finite_close_to_float32_and_trains():
    torch.manual_seed(0)
    from binpack.envs import PackingEnv

    env = PackingEnv(batch_size=64, items="rs", orientations=2, action_mode="candidates", num_candidates=16)
    td = env.reset()
    td["action"] = td["action_mask"].float().argmax(-1)
    batch = env.step(td)
    actor = make_actor(DiffusionLogits(**SHAPE, steps=10, sampler="ddim", sample_steps=5, train_steps=2))
    loss = PackingSACLoss(actor, TwinQCritic(**SHAPE, shared_encoder=True))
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
    assert grads and all(torch.isfinite(g).all() and g.dtype == torch.float32 for g in grads)


def test_an_unknown_precision_is_refused_with_the_key_named():
    with pytest.raises(ValueError, match="precision='float16'"):
        learner_autocast(OmegaConf.create({"precision": "float16", "device": "cpu"}))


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
