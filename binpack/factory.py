"""Factories of the training app, TorchRL sota-implementations style.

``make_env``, ``make_agent``, ``make_loss``, ``make_optimizers``, ``make_collector``,
``make_replay_buffer`` and ``make_logger`` each read one config group (``conf/``), so a
reader can see where every piece of a run comes from, and other projects can build the same
pieces without Hydra from plain dicts.

Example:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.create({"env": {"items": "rs", "container": [10, 10, 10], "orientations": 2,
    ...     "support": "zhao", "action_mode": "grid"},
    ...     "agent": {"name": "categorical", "channels": [16], "embedding": 32, "hidden": 32,
    ...               "critic_hidden": 32, "planes": ["mask"], "mask_predictor": False, "mask_mode": "true"}})
    >>> env = make_env(cfg, batch_size=2)
    >>> actor, critic = make_agent(cfg, env)
    >>> actor(env.reset())["action"].shape
    torch.Size([2])
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from binpack.envs import PackingEnv
from binpack.evaluate import env_kwargs
from binpack.modules import CategoricalActor, DiffusionActor, MaskPredictor, TwinQCritic
from binpack.objectives import PackingSACLoss

AGENTS = ("diffusion", "categorical")
STORED_KEYS = ("state", "action_mask", "candidates", "height_map", "item")


def _plain(cfg: Any) -> Any:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else cfg


def make_env(cfg, batch_size: int, seed: int | None = None, items=None) -> PackingEnv:
    """The packing env of ``cfg.env`` (training items unless ``items`` is given)."""
    env_cfg = _plain(cfg.env)
    return PackingEnv(
        batch_size=batch_size,
        items=items if items is not None else env_cfg["items"],
        seed=env_cfg.get("seed", 0) if seed is None else seed,
        **env_kwargs(env_cfg),
    )


def agent_dims(env: PackingEnv) -> dict:
    """What the networks need to know of an env."""
    return {
        "in_channels": 1 + 3 * env.lookahead,
        "container": env.container,
        "orientations": env.num_orientations,
        "action_mode": env.action_mode,
        "num_candidates": env.num_candidates,
        "side_range": tuple(env.source.side_range),
    }


def build_agent(agent_cfg: dict, dims: dict) -> tuple[torch.nn.Module, torch.nn.Module]:
    """Actor and twin critic from an ``agent`` config and :func:`agent_dims`."""
    agent_cfg = dict(_plain(agent_cfg))
    name = agent_cfg.get("name")
    if name not in AGENTS:
        raise ValueError(f"unknown agent {name!r}; expected one of {AGENTS}")
    channels = tuple(agent_cfg.get("channels", (32, 64, 64)))
    embedding = agent_cfg.get("embedding", 256)
    num_actions = (
        dims["orientations"] * dims["container"][0] * dims["container"][1]
        if dims["action_mode"] == "grid"
        else dims["num_candidates"]
    )
    predictor = MaskPredictor(embedding, num_actions) if agent_cfg.get("mask_predictor", True) else None
    common = dict(
        in_channels=dims["in_channels"],
        container=dims["container"],
        orientations=dims["orientations"],
        action_mode=dims["action_mode"],
        num_candidates=dims["num_candidates"],
        channels=channels,
        embedding=embedding,
        hidden=agent_cfg.get("hidden", 128),
        planes=tuple(agent_cfg.get("planes", ("mask",))),
        side_range=dims.get("side_range"),
        mask_mode=str(agent_cfg.get("mask_mode", "true")),
        mask_predictor=predictor,
    )
    if name == "diffusion":
        actor = DiffusionActor(**common, **dict(agent_cfg.get("diffusion", {})))
    else:
        actor = CategoricalActor(**common)
    critic = TwinQCritic(
        dims["in_channels"],
        dims["container"],
        dims["orientations"],
        dims["action_mode"],
        planes=tuple(agent_cfg.get("planes", ("mask",))),
        side_range=dims.get("side_range"),
        channels=channels,
        embedding=embedding,
        hidden=agent_cfg.get("critic_hidden", 128),
    )
    if name == "diffusion":
        actor.attach_critic(critic)
    return actor, critic


def make_agent(cfg, env: PackingEnv):
    return build_agent(cfg.agent, agent_dims(env))


def make_loss(cfg, actor, critic) -> PackingSACLoss:
    loss_cfg = dict(_plain(cfg.loss))
    loss_cfg.pop("tau", None)
    return PackingSACLoss(actor, critic, **loss_cfg)


def make_optimizers(cfg, loss: PackingSACLoss) -> dict[str, torch.optim.Optimizer]:
    """Adam for the actor (mask predictor included), the critics and the temperature."""
    optim = cfg.optim
    return {
        "actor": torch.optim.Adam(loss.actor.parameters(), lr=optim.actor_lr),
        "critic": torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=optim.critic_lr),
        "alpha": torch.optim.Adam([loss.log_alpha], lr=optim.alpha_lr),
    }


def make_collector(cfg, policy, env_seed: int):
    """A TorchRL ``Collector`` (``collector.workers`` = 1) or ``MultiSyncCollector``."""
    from torchrl.collectors import Collector, MultiSyncCollector
    from torchrl.envs import EnvCreator

    collector_cfg = cfg.collector
    envs = collector_cfg.envs_per_worker

    def env_factory(offset: int):
        return EnvCreator(lambda: make_env(cfg, envs, seed=env_seed + offset))

    common = dict(
        frames_per_batch=collector_cfg.frames_per_batch,
        total_frames=collector_cfg.total_frames,
        max_frames_per_traj=-1,
        auto_register_policy_transforms=False,
    )
    if collector_cfg.workers == 1:
        return Collector(make_env(cfg, envs, seed=env_seed), policy, **common)
    return MultiSyncCollector(
        [env_factory(1000 * i) for i in range(collector_cfg.workers)], policy, **common, cat_results="stack"
    )


def make_replay_buffer(cfg):
    """Uniform replay over a ``LazyTensorStorage`` (prioritized replay needs torchrl's C++
    extension, which does not load with torch 2.13)."""
    from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.replay.size),
        sampler=RandomSampler(),
        batch_size=cfg.optim.batch_size,
    )


def stored_transitions(batch):
    """The keys a transition needs in the buffer (observations, action, reward, flags)."""
    batch = batch.reshape(-1)
    keep = [k for k in STORED_KEYS if k in batch.keys()] + ["action"]
    following = [("next", k) for k in STORED_KEYS if k in batch["next"].keys()]
    return batch.select(*keep, *following, ("next", "reward"), ("next", "terminated"), ("next", "done"))


def make_logger(cfg, run_dir: Path):
    """TorchRL loggers: CSV always, wandb (offline by default) when ``logger.wandb``."""
    from torchrl.record.loggers import CSVLogger

    loggers = [CSVLogger(exp_name="csv", log_dir=str(run_dir / "logs"))]
    if cfg.logger.wandb:
        try:
            from torchrl.record.loggers import WandbLogger

            loggers.append(
                WandbLogger(
                    exp_name=cfg.logger.exp_name or run_dir.name,
                    offline=cfg.logger.mode == "offline",
                    save_dir=str(run_dir),
                    project=cfg.logger.project,
                    group=cfg.logger.group,
                )
            )
        except Exception as error:  # wandb is optional at run time; CSV carries on
            print(f"wandb logger unavailable ({type(error).__name__}: {error}); logging to CSV only")
    return loggers
