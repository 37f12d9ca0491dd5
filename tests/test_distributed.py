"""Collection on Ray (``collector.backend=ray``, binpack.distributed) on a local Ray instance
with two collector actors: batch layout, seeds, feasible actions, weight sync, a training run.

Needs the ``distributed`` extra (CI installs it): without Ray this module fails, it does not skip.
"""

import copy
import json
from datetime import timedelta
from pathlib import Path

import pytest
import ray  # noqa: F401  (the distributed extra; an ImportError here fails the module)
import torch
import torchrl.weight_update._ray
from hydra import compose, initialize_config_dir

from helpers import logits_made_by

from binpack.distributed import PackingRayCollector, ray_init_config, remote_config
from binpack.factory import make_agent, make_collector, make_env
from binpack.modules import logits_module_of

# one xdist worker runs the module: one Ray instance, started once
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ray")]

CONFIG_DIR = Path(__file__).resolve().parents[1] / "conf"
WORKERS, ENVS, STEPS = 2, 4, 8
RAY = ["collector.backend=ray", f"collector.workers={WORKERS}", f"collector.envs={ENVS}", f"collector.steps={STEPS}"]
TINY = ["agent.channels=[8]", "agent.embedding=32", "agent.hidden=32", "agent.critic_hidden=32",
        "logger.wandb=false", "progress_bar=false"]
DIFFUSION = ["agent.diffusion.steps=10", "agent.diffusion.train_steps=2"]


def config(*overrides):
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose("train", overrides=[*RAY, *TINY, *overrides])


@pytest.fixture(scope="module")
def local_ray():
    """The local instance make_ray_collector would start (its own ray.init settings), kept up
    for the whole module: collectors find Ray initialised, use it and leave it running."""
    settings = ray_init_config(config())
    assert settings["address"] == "local" and settings["num_cpus"] == WORKERS and not settings["include_dashboard"]
    with pytest.MonkeyPatch.context() as patch:
        # TorchRL's Ray weight sync waits 60 s for the workers to join its process group; on a
        # machine as loaded as CI's (two test processes beside Ray's) a worker's start took longer
        patch.setattr(torchrl.weight_update._ray, "_DIST_TIMEOUT", timedelta(minutes=10))
        ray.init(**settings)
        yield
        ray.shutdown()


def collector_of(cfg, total_frames=-1, seed=0):
    actor, _ = make_agent(cfg, make_env(cfg, batch_size=1))
    return actor, make_collector(cfg, actor, env_seed=seed, total_frames=total_frames)


def test_ray_settings_follow_the_collector_config():
    cluster = ray_init_config(config("collector.ray_address=auto"))
    assert cluster["address"] == "auto" and "num_cpus" not in cluster and "object_store_memory" not in cluster
    local = ray_init_config(config("collector.ray_num_cpus=6", "collector.ray_object_store_mb=300"))
    assert (local["address"], local["num_cpus"], local["object_store_memory"]) == ("local", 6, 300 * 1024**2)
    assert ray_init_config(config("collector.ray_cpus_per_worker=1.5"))["num_cpus"] == 3
    assert remote_config(config("collector.ray_cpus_per_worker=2")) == {"num_cpus": 2.0}
    assert remote_config(config("device=cuda"))["num_gpus"] == 1 / WORKERS


def test_ray_collector_yields_local_shaped_batches_of_feasible_actions_from_both_workers(local_ray):
    cfg = config(*DIFFUSION)  # the paper's diffusion actor (pickled with its attached critic)
    _, collector = collector_of(cfg, total_frames=3 * WORKERS * ENVS * STEPS, seed=5)
    assert isinstance(collector, PackingRayCollector)
    batches = list(collector)  # ends (and releases its actors) after total_frames
    collector.shutdown()
    assert len(batches) == 3
    for batch in batches:
        assert batch.batch_size == (WORKERS * ENVS, STEPS) and batch.names[-1] == "time"
        assert batch.numel() == WORKERS * ENVS * STEPS
        # masked sampling: every action of a live env is feasible (an infeasible one rewards 0)
        assert (batch["next", "reward"] > 0).all()
        assert batch["action_mask"].gather(-1, batch["action"].unsqueeze(-1)).all()
        worker = batch["collector", "worker"]
        assert (worker[:ENVS] == 0).all() and (worker[ENVS:] == 1).all()
        # trajectory ids unique over workers
        ids = batch["collector", "traj_ids"]
        assert not set(ids[:ENVS].unique().tolist()) & set(ids[ENVS:].unique().tolist())
    # worker w steps the env of seed env_seed + 1000 w (as make_collector's local workers):
    # rows w * ENVS ... of the first batch start exactly as that env does
    first = batches[0][:, 0]
    for w in range(WORKERS):
        start = make_env(cfg, ENVS, seed=5 + 1000 * w).reset()
        rows = slice(w * ENVS, (w + 1) * ENVS)
        assert torch.equal(first["items"][rows], start["items"]), f"worker {w}"
        assert torch.equal(first["sequence_index"][rows], start["sequence_index"])
    assert not torch.equal(first["items"][:ENVS], first["items"][ENVS:])  # two seeds, two sequences
    ended = torch.cat([b["next", "done"].reshape(-1) for b in batches])
    assert ended.any()  # episodes of 10x10x10 bins end within 24 steps, and reset automatically


def test_weight_updates_reach_the_remote_workers(local_ray):
    cfg = config("agent=categorical")  # deterministic logits: the remote ones can be recomputed
    actor, collector = collector_of(cfg)
    logits = logits_module_of(actor)
    try:
        batches = iter(collector)
        assert logits_made_by(logits, next(batches))  # start: the learner's weights
        before = copy.deepcopy(logits)
        with torch.no_grad():
            for parameter in logits.parameters():
                parameter.add_(0.1 * torch.randn_like(parameter))
        stale = next(batches)  # not sent yet: the workers still act with the old weights
        assert logits_made_by(before, stale) and not logits_made_by(logits, stale)
        collector.update_policy_weights_()
        fresh = next(batches)
        assert logits_made_by(logits, fresh) and not logits_made_by(before, fresh)
    finally:
        collector.shutdown()


def test_a_tiny_training_run_collects_on_ray_and_writes_its_checkpoint(local_ray, tmp_path):
    from binpack.checkpoint import load_checkpoint
    from binpack.train import train

    frames = WORKERS * ENVS * STEPS
    cfg = config("agent=categorical", f"collector.total_frames={2 * frames}", f"collector.init_frames={frames}",
                 "optim.batch_size=32", "optim.replay_ratio=1", f"validation.every_frames={2 * frames}",
                 "validation.num_sequences=4", "checkpoint.every_updates=1", "threads=1")
    threads = torch.get_num_threads()
    try:
        progress = train(cfg, tmp_path)
    finally:
        torch.set_num_threads(threads)
    assert progress["frames"] == 2 * frames and progress["updates"] > 0
    for name in ("checkpoint.pt", "best.pt", "final.pt", "progress.json"):
        assert (tmp_path / name).exists(), name
    assert json.loads((tmp_path / "progress.json").read_text())["frames"] == 2 * frames
    assert load_checkpoint(tmp_path / "checkpoint.pt")["progress"]["frames"] == 2 * frames
