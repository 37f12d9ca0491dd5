"""The agent's modules, loss and training app."""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from binpack.checkpoint import CheckpointError, policy_from_checkpoint, save_checkpoint
from binpack.envs import PackingEnv
from binpack.factory import agent_dims, build_agent
from binpack.modules import CategoricalActor, DiffusionActor, MaskPredictor, NoiseSchedule, TwinQCritic
from binpack.objectives import PackingSACLoss

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"channels": (8, 8), "embedding": 32, "hidden": 32}


def observation(n, actions, feasible=None, candidates=False, seed=0):
    generator = torch.Generator().manual_seed(seed)
    if feasible is None:
        mask = torch.rand(n, actions, generator=generator) < 0.2
        mask[torch.arange(n), torch.randint(actions, (n,), generator=generator)] = True
    else:
        mask = torch.zeros(n, actions, dtype=torch.bool)
        mask[:, feasible] = True
    td = {"state": torch.rand(n, 4, 10, 10, generator=generator), "action_mask": mask}
    if candidates:
        td["candidates"] = torch.randint(0, 6, (n, actions, 6), generator=generator)
    return TensorDict(td, batch_size=[n])


def actors(action_mode="grid"):
    kwargs = dict(in_channels=4, container=(10, 10, 10), orientations=6, action_mode=action_mode,
                  num_candidates=24, **SMALL)
    return [
        DiffusionActor(**kwargs, steps=20, sampler="ddim", sample_steps=4, train_steps=3),
        DiffusionActor(**kwargs, steps=10, sampler="ddpm"),
        CategoricalActor(**kwargs),
    ]


@pytest.mark.parametrize("action_mode", ["grid", "candidates"])
def test_shapes_in_both_action_modes(action_mode):
    actions = 600 if action_mode == "grid" else 24
    td = observation(5, actions, candidates=action_mode == "candidates")
    for actor in actors(action_mode):
        out = actor(td.clone())
        assert out["action"].shape == (5,) and out["logits"].shape == (5, actions)
        assert out["action_log_prob"].shape == (5,) and (out["action_log_prob"] <= 0).all()
    critic = TwinQCritic(4, (10, 10, 10), 6, action_mode, **SMALL)
    assert critic(td.clone())["action_value"].shape == (5, 2, actions)


@pytest.mark.parametrize("action_mode", ["grid", "candidates"])
def test_actor_never_picks_a_masked_action(action_mode):
    actions = 600 if action_mode == "grid" else 24
    td = observation(1000, actions, candidates=action_mode == "candidates", seed=1)
    for actor in actors(action_mode):
        for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
            with torch.no_grad(), set_exploration_type(mode):
                chosen = actor(td.clone())["action"]
            assert td["action_mask"].gather(1, chosen.view(-1, 1)).all(), f"{type(actor).__name__} {mode}"


def test_deterministic_chain_is_reproducible_and_random_chain_varies():
    actor = DiffusionActor(4, (10, 10, 10), 6, steps=10, sampler="ddpm", **SMALL)
    td = observation(64, 600, feasible=list(range(600)))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(actor(td.clone())["logits"], actor(td.clone())["logits"])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        assert not torch.equal(actor(td.clone())["logits"], actor(td.clone())["logits"])


def test_guidance_and_best_of_favour_high_value_actions():
    torch.manual_seed(0)
    actor = DiffusionActor(4, (10, 10, 10), 1, steps=20, sampler="ddpm", **SMALL)
    critic = TwinQCritic(4, (10, 10, 10), 1, **SMALL)
    td = observation(256, 100, feasible=list(range(100)))
    with torch.no_grad():
        q = critic.q_values(td).min(1).values
        actor.attach_critic(critic)

        def mean_q(**settings):
            for key, value in settings.items():
                setattr(actor, key, value)
            with set_exploration_type(ExplorationType.RANDOM):
                chosen = actor(td.clone())["action"]
            return q.gather(1, chosen.view(-1, 1)).mean()

        plain = mean_q(guidance_scale=0.0, best_of=1)
        guided = mean_q(guidance_scale=20.0, best_of=1)
        best = mean_q(guidance_scale=0.0, best_of=8)
    assert guided > plain and best > plain


@pytest.mark.parametrize("kind", ["linear", "cosine"])
def test_noise_schedules_decay_and_ddim_subsequences(kind):
    schedule = NoiseSchedule(100, kind)
    cumulative = schedule.alphas_cumprod
    assert (cumulative[1:] < cumulative[:-1]).all() and cumulative[0] > 0.9 and cumulative[-1] < 0.05
    assert schedule.ddim_timesteps(5) == [99, 74, 50, 25, 0]
    assert schedule.ddim_timesteps(1) == [0] or schedule.ddim_timesteps(1) == [99]
    with pytest.raises(ValueError, match="noise schedule"):
        NoiseSchedule(10, "quadratic")


def transitions(n, actions, feasible=None, candidates=False):
    now = observation(n, actions, feasible, candidates, seed=2)
    later = observation(n, actions, feasible, candidates, seed=3)
    action = torch.multinomial(now["action_mask"].float(), 1).squeeze(1)
    return TensorDict(
        {**now, "action": action,
         "next": {**later, "reward": torch.rand(n, 1), "terminated": torch.rand(n, 1) < 0.3}},
        batch_size=[n],
    )


@pytest.mark.parametrize("feasible", [None, [7], [0, 599]])
@pytest.mark.parametrize("agent", ["diffusion", "categorical"])
def test_losses_are_finite_with_any_mask(agent, feasible):
    dims = {"in_channels": 4, "container": (10, 10, 10), "orientations": 6, "action_mode": "grid",
            "num_candidates": 24}
    actor, critic = build_agent({"name": agent, **SMALL, "critic_hidden": 16,
                                 "diffusion": {"steps": 10, "train_steps": 2}}, dims)
    loss = PackingSACLoss(actor, critic, denoise_weight=1.0)
    losses = loss(transitions(16, 600, feasible))
    for key, value in losses.items():
        assert torch.isfinite(value).all(), key
    total = sum(v for k, v in losses.items() if k.startswith("loss_"))
    total.backward()
    for name, parameter in loss.named_parameters():
        if parameter.grad is not None:
            assert torch.isfinite(parameter.grad).all(), name


def test_actor_gradients_reach_the_denoiser_through_the_chain():
    actor = DiffusionActor(4, (10, 10, 10), 6, steps=20, train_steps=4, **SMALL)
    loss = PackingSACLoss(actor, TwinQCritic(4, (10, 10, 10), 6, **SMALL))
    loss(transitions(8, 600))["loss_actor"].backward()
    for module in (actor.denoiser.x_in, actor.denoiser.body[-1], actor.encoder.conv[0]):
        assert module.weight.grad is not None and module.weight.grad.abs().sum() > 0


def test_mask_predictor_learns_the_mask():
    torch.manual_seed(0)
    predictor = MaskPredictor(embedding=8, actions=20)
    features = torch.randn(256, 8)
    truth = features[:, :1].repeat(1, 20) > 0
    optimizer = torch.optim.Adam(predictor.parameters(), lr=1e-2)
    for _ in range(200):
        optimizer.zero_grad()
        torch.nn.functional.binary_cross_entropy_with_logits(predictor(features), truth.float()).backward()
        optimizer.step()
    assert ((predictor(features) > 0) == truth).float().mean() > 0.95


def test_predicted_mask_mode_never_empties_the_distribution():
    predictor = MaskPredictor(embedding=32, actions=600)
    actor = CategoricalActor(4, (10, 10, 10), 6, **SMALL, mask_mode="predicted", mask_predictor=predictor)
    with torch.no_grad():
        torch.nn.init.constant_(predictor.net[-1].bias, -50.0)  # predicts "nothing fits"
        out = actor(observation(4, 600))
    assert torch.isfinite(torch.log_softmax(out["logits"], -1).exp().sum(-1)).all()


def test_checkpoint_round_trip_and_container_mismatch(tmp_path):
    env = PackingEnv(batch_size=3, items="cut1", orientations=2, support="zhao")
    agent = {"name": "diffusion", **SMALL, "critic_hidden": 16, "diffusion": {"steps": 10, "sampler": "ddpm"}}
    actor, critic = build_agent(agent, agent_dims(env))
    env_config = {"container": [10, 10, 10], "orientations": 2, "action_mode": "grid", "num_candidates": 64,
                  "lookahead": 1}
    path = tmp_path / "agent.pt"
    save_checkpoint(path, env_config=env_config, agent=agent, config={}, actor=actor, critic=critic)
    loaded = policy_from_checkpoint(path, env)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        actor.eval()
        assert torch.equal(actor(td.clone())["action"], loaded(td.clone())["action"])
    with pytest.raises(CheckpointError, match="container"):
        policy_from_checkpoint(path, PackingEnv(container=(8, 8, 8), orientations=2, item_options={"sides": (2, 3)}))
    with pytest.raises(CheckpointError, match="orientations"):
        policy_from_checkpoint(path, PackingEnv(orientations=6))
    (tmp_path / "bad.pt").write_bytes(b"junk")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        policy_from_checkpoint(tmp_path / "bad.pt", env)


TINY = [
    "agent.channels=[8]", "agent.embedding=32", "agent.hidden=32", "agent.critic_hidden=32",
    "agent.diffusion.steps=10", "agent.diffusion.train_steps=2", "collector.envs_per_worker=4",
    "collector.frames_per_batch=64", "collector.init_random_frames=64", "optim.updates_per_batch=2",
    "validation.every_frames=128", "validation.num_sequences=4", "logger.wandb=false", "checkpoint.every_updates=4",
]


def train(run_dir, *overrides):
    return subprocess.run(
        [sys.executable, "-m", "binpack.train", f"hydra.run.dir={run_dir}", *TINY, *overrides],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )


@pytest.mark.slow
def test_tiny_training_run_writes_a_checkpoint_that_round_trips_and_resumes(tmp_path):
    run = tmp_path / "run"
    result = train(run, "env=cut1", "env.orientations=2", "env.support=zhao", "collector.total_frames=256")
    assert result.returncode == 0, result.stderr[-3000:]
    for name in ("checkpoint.pt", "best.pt", "final.pt", "progress.json"):
        assert (run / name).exists(), name
    assert list((run / "logs").rglob("*.csv")), "CSV logs"
    first = json.loads((run / "progress.json").read_text())
    assert first["frames"] >= 256
    evaluation = subprocess.run(
        [sys.executable, "-m", "binpack.evaluate", f"policy={run / 'final.pt'}", "env=cut1", "eval.num_sequences=5",
         "eval.latency_decisions=5", "eval.progress=false", f"eval.out={tmp_path / 'eval'}"],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )
    assert evaluation.returncode == 0, evaluation.stderr[-3000:]
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["num_sequences"] == 5
    # the preset says 6 orientations and `com`: the checkpoint's own settings win unless set explicitly
    assert (summary["env"]["orientations"], summary["env"]["support"]) == (2, "zhao")
    mismatch = subprocess.run(
        [sys.executable, "-m", "binpack.evaluate", f"policy={run / 'final.pt'}", "env=cut1", "env.container=[8,8,8]",
         "eval.num_sequences=2", "eval.progress=false", f"eval.out={tmp_path / 'eval2'}"],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )
    assert mismatch.returncode != 0 and "container" in mismatch.stderr
    resumed = train(run, "env=cut1", "env.orientations=2", "env.support=zhao", "collector.total_frames=512")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resuming from" in resumed.stdout
    second = json.loads((run / "progress.json").read_text())
    assert second["frames"] >= 512
    assert second["wall_s"] > first["wall_s"]  # wall time accumulates over the resume


def test_unknown_config_key_fails_clearly(tmp_path):
    result = train(tmp_path / "run", "optim.lr=1")
    assert result.returncode != 0 and "Key 'lr' is not in struct" in result.stderr


@pytest.mark.slow
@pytest.mark.parametrize("agent", ["diffusion", "categorical"])
def test_training_beats_random_on_a_small_fixed_problem(agent):
    """Eight 2x2x2 cubes in a 4x4x4 box fill it exactly; random play leaves gaps."""
    from hydra import compose, initialize_config_dir

    from binpack.train import train as run_training

    cubes = [[[2, 2, 2]] * 8]
    overrides = [
        f"agent={agent}", "env.container=[4,4,4]", "env.orientations=1", "env.support=full", "env.dataset=cubes",
        "optim.actor_lr=1e-3", "optim.critic_lr=1e-3", "optim.updates_per_batch=8",
        "collector.workers=1", "collector.envs_per_worker=8", "collector.frames_per_batch=64",
        "collector.total_frames=2500", "collector.init_random_frames=256", "replay.size=5000",
        "logger.wandb=false", "logger.log_every=10",
        "validation.every_frames=1000000000", "validation.num_sequences=1", "validation.seed=0",
        "agent.channels=[16,16]", "agent.embedding=64", "agent.hidden=64", "agent.critic_hidden=64",
    ]
    if agent == "diffusion":
        overrides += ["agent.diffusion.steps=10", "agent.diffusion.train_steps=3", "agent.diffusion.sampler=ddim",
                      "agent.diffusion.sample_steps=3"]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name="train", overrides=overrides)
    cfg.env.items = cubes

    with tempfile.TemporaryDirectory() as folder:
        progress = run_training(cfg, Path(folder))
    random_env = PackingEnv(batch_size=256, items=cubes, container=(4, 4, 4), orientations=1, support="full", seed=0)
    td = random_env.reset()
    while not td["done"].all():
        td = random_env.step(random_env.rand_action(td))["next"]
    random_utilization = td["utilization"].mean().item()
    assert progress["final_validation"] > random_utilization + 0.2, (progress, random_utilization)


def test_terminal_states_with_no_item_keep_everything_finite():
    """An episode whose sequence ran out shows item (0, 0, 0); planes and losses stay finite."""
    env = PackingEnv(batch_size=2, items=[[[5, 5, 5]] * 8], container=(10, 10, 10), orientations=1,
                     support="full", action_mode="candidates", num_candidates=8)
    td = env.reset()
    while not td["done"].all():
        td["action"] = torch.zeros(2, dtype=torch.long)
        step = env.step(td)
        td = step["next"]
    assert (td["item"] == 0).all()
    agent = {"name": "diffusion", **SMALL, "critic_hidden": 16, "planes": ["height", "contact", "waste"],
             "diffusion": {"steps": 10, "train_steps": 2}}
    actor, critic = build_agent(agent, agent_dims(env))
    assert torch.isfinite(actor.planes(td.clone())).all()
    batch = step.select("state", "action_mask", "candidates", "height_map", "item", "action", ("next", "state"),
                        ("next", "action_mask"), ("next", "candidates"), ("next", "height_map"), ("next", "item"),
                        ("next", "reward"), ("next", "terminated"))
    losses = PackingSACLoss(actor, critic)(batch)
    assert all(torch.isfinite(v).all() for v in losses.values())


def test_random_warmup_is_feasible_then_hands_over_to_teacher_or_policy():
    from tensordict.nn import TensorDictModule

    from binpack.heuristics import make_heuristic
    from binpack.modules import RandomWarmup

    env = PackingEnv(batch_size=64, items="rs", orientations=6, support="com", seed=3)
    td = env.reset()
    last = TensorDictModule(lambda m: m.shape[-1] - 1 - m.flip(-1).int().argmax(-1), ["action_mask"], ["action"])
    warmup = RandomWarmup(last)
    chosen = torch.stack([warmup(td.clone())["action"] for _ in range(20)])
    assert td["action_mask"].gather(1, chosen.T).all()
    assert chosen.unique().numel() > 64  # random, not one fixed action per env
    teacher = make_heuristic("best_fit", env)
    assert torch.equal(RandomWarmup(last, teacher=teacher)(td.clone())["action"], teacher(td.clone())["action"])
    warmup.warmup.fill_(False)
    assert torch.equal(warmup(td.clone())["action"], last(td.clone())["action"])
    assert "warmup" in warmup.state_dict()  # a buffer: the switch reaches collector workers with the weights
