"""Off-policy actor-critic training of the diffusion (or categorical) packing agent.

``python -m binpack.train env=rs agent=diffusion collector.total_frames=20000
hydra.run.dir=outputs/rs-short`` trains in the run folder, logging to CSV (and offline
wandb), validating periodically on held-out generated sequences through the evaluation
harness' code, and writing ``checkpoint.pt`` (resume), ``best.pt`` (best validation) and
``final.pt``. Run the same command again to resume from ``checkpoint.pt``. Sweeps:
``python -m binpack.train -m agent.diffusion.steps=5,10,100`` (one folder per run under
``multirun/``, one wandb group).

The loop, top to bottom: collect a batch with the current policy (mask-aware random during
the warm-up), store it, run ``optim.updates_per_batch`` SAC updates on uniform replay
samples, soft-update the target critics, push the new weights to the collector, log.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch
from torchrl.objectives import SoftUpdate

from binpack.checkpoint import load_checkpoint, save_checkpoint
from binpack.evaluate import env_kwargs, exit_on_bad_input, run_episodes
from binpack.factory import (
    make_agent,
    make_collector,
    make_env,
    make_logger,
    make_loss,
    make_optimizers,
    make_replay_buffer,
    stored_transitions,
)
from binpack.modules import RandomWarmup


def validate(actor, cfg) -> float:
    """Mean utilisation of the deterministic policy on the held-out validation sequences."""
    env = make_env(cfg, batch_size=cfg.validation.num_sequences, seed=cfg.validation.seed)
    was_training = actor.training
    actor.eval()
    records, _ = run_episodes(actor, env, cfg.validation.num_sequences, progress=False)
    actor.train(was_training)
    return sum(r.utilization for r in records) / len(records)


def update(loss, optimizers, batch, grad_clip: float) -> dict[str, float]:
    """One SAC step on a replay batch: every loss term, one backward, every optimiser."""
    losses = loss(batch)
    total = sum(value for key, value in losses.items() if key.startswith("loss_"))
    for optimizer in optimizers.values():
        optimizer.zero_grad(set_to_none=True)
    total.backward()
    torch.nn.utils.clip_grad_norm_(loss.actor.parameters(), grad_clip)
    torch.nn.utils.clip_grad_norm_(list(loss.qvalue_network_params.values(True, True)), grad_clip)
    for optimizer in optimizers.values():
        optimizer.step()
    return {key: float(value.detach()) for key, value in losses.items()}


def train(cfg, run_dir: Path) -> dict:
    """Train per ``cfg`` in ``run_dir``; returns the final progress record."""
    from omegaconf import OmegaConf

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    run_dir.mkdir(parents=True, exist_ok=True)
    probe = make_env(cfg, batch_size=1)
    actor, critic = make_agent(cfg, probe)
    loss = make_loss(cfg, actor, critic)
    target_updater = SoftUpdate(loss, tau=cfg.loss.tau)
    optimizers = make_optimizers(cfg, loss)
    progress = {"frames": 0, "updates": 0, "best_validation": -1.0, "episodes": 0}
    checkpoint_path = run_dir / "checkpoint.pt"
    env_config = {**env_kwargs(cfg.env), "container": list(probe.container), "items": cfg.env["items"]}
    agent_config = OmegaConf.to_container(cfg.agent, resolve=True)
    full_config = OmegaConf.to_container(cfg, resolve=True)
    if cfg.resume and checkpoint_path.exists():
        payload = load_checkpoint(checkpoint_path)
        actor.load_state_dict(payload["actor"])
        critic.load_state_dict(payload["critic"])
        loss.load_state_dict(payload["loss"])
        for name, optimizer in optimizers.items():
            optimizer.load_state_dict(payload["optimizers"][name])
        progress.update(payload["progress"])
        print(f"resuming from {checkpoint_path} at {progress['frames']} frames")

    def save(path: Path) -> None:
        progress["wall_s"] = time.perf_counter() - started
        save_checkpoint(path, env_config=env_config, agent=agent_config, config=full_config, actor=actor,
                        critic=critic, loss=loss, optimizers=optimizers, progress=progress)

    started = time.perf_counter() - progress.get("wall_s", 0.0)  # wall time accumulates over resumes
    remaining = cfg.collector.total_frames - progress["frames"]
    if remaining <= 0:
        return progress
    # after a resume the buffer is empty: refill it with the trained policy, not at random
    warmup = progress["frames"] < cfg.collector.init_random_frames
    teacher = None
    if cfg.collector.warmup_policy != "random":
        from binpack.heuristics import make_heuristic

        teacher = make_heuristic(cfg.collector.warmup_policy, probe)
    policy = RandomWarmup(actor, warmup=warmup, teacher=teacher)
    collector_cfg = OmegaConf.merge(cfg, {"collector": {"total_frames": remaining}})
    collector = make_collector(collector_cfg, policy, env_seed=cfg.seed + progress["frames"])
    buffer = make_replay_buffer(cfg)
    loggers = make_logger(cfg, run_dir)
    start_updates = max(cfg.collector.init_random_frames, cfg.optim.batch_size) if warmup else 0
    next_validation = (progress["frames"] // cfg.validation.every_frames + 1) * cfg.validation.every_frames
    last_checkpoint = progress["updates"]
    recent: list[float] = []
    metrics: dict[str, float] = {}
    from tqdm.auto import tqdm

    bar = tqdm(total=cfg.collector.total_frames, initial=progress["frames"], desc="frames", dynamic_ncols=True)
    try:
        for step, batch in enumerate(collector):
            buffer.extend(stored_transitions(batch))
            frames = batch.numel()
            progress["frames"] += frames
            bar.update(frames)
            ended = batch["next", "done"].reshape(-1)
            if ended.any():
                finished = batch["next", "utilization"].reshape(-1)[ended]
                recent = (recent + finished.tolist())[-200:]
                progress["episodes"] += int(ended.sum())
            if policy.warmup and progress["frames"] >= cfg.collector.init_random_frames:
                policy.warmup.fill_(False)
            if len(buffer) >= max(start_updates, cfg.optim.batch_size):
                for _ in range(cfg.optim.updates_per_batch):
                    metrics = update(loss, optimizers, buffer.sample(), cfg.optim.grad_clip)
                    target_updater.step()
                    progress["updates"] += 1
            collector.update_policy_weights_()
            if recent:
                bar.set_postfix(utilization=f"{sum(recent) / len(recent):.3f}", updates=progress["updates"])
            if step % cfg.logger.log_every == 0:
                scalars = {**metrics, "train_utilization": sum(recent) / len(recent) if recent else 0.0,
                           "episodes": progress["episodes"], "updates": progress["updates"],
                           "frames_per_s": (progress["frames"]) / (time.perf_counter() - started + 1e-9)}
                for logger in loggers:
                    for key, value in scalars.items():
                        logger.log_scalar(key, value, step=progress["frames"])
            if progress["frames"] >= next_validation:
                score = validate(actor, cfg)
                next_validation += cfg.validation.every_frames
                for logger in loggers:
                    logger.log_scalar("validation_utilization", score, step=progress["frames"])
                if score > progress["best_validation"]:
                    progress["best_validation"] = score
                    save(run_dir / "best.pt")
                tqdm.write(f"frames {progress['frames']}: validation utilisation {score:.4f}")
            if progress["updates"] - last_checkpoint >= cfg.checkpoint.every_updates:
                save(checkpoint_path)
                last_checkpoint = progress["updates"]
    finally:
        bar.close()
        collector.shutdown()
        save(checkpoint_path)
    score = validate(actor, cfg)
    progress["final_validation"] = score
    if score > progress["best_validation"]:
        progress["best_validation"] = score
        save(run_dir / "best.pt")
    save(run_dir / "final.pt")
    save(checkpoint_path)
    (run_dir / "progress.json").write_text(json.dumps(progress, indent=2) + "\n")
    return progress


def main() -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import DictConfig

    from binpack.evaluate import REPO_ROOT

    @hydra.main(config_path=str(REPO_ROOT / "conf"), config_name="train", version_base="1.3")
    def app(cfg: DictConfig) -> None:
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        with exit_on_bad_input("binpack.train"):
            progress = train(cfg, run_dir)
        print(json.dumps(progress, indent=2))
        if cfg.final_evaluation.num_sequences > 0:
            from binpack.evaluate import evaluate, markdown_table, write_evaluation

            with exit_on_bad_input("binpack.train"):
                summary, records = evaluate(
                    str(run_dir / "best.pt"), env_kwargs(cfg.env), cfg.env.test_file,
                    num_sequences=cfg.final_evaluation.num_sequences,
                    latency_decisions=cfg.final_evaluation.latency_decisions, progress=False,
                )
            write_evaluation(run_dir / "evaluation", summary, records)
            print(markdown_table(summary))

    app()


if __name__ == "__main__":
    main()
