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
    ...               "critic_hidden": 32, "planes": ["mask"], "mask_predictor": False, "mask_mode": "true"},
    ...     "loss": {"name": "sac"}})
    >>> env = make_env(cfg, batch_size=2)
    >>> actor, critic = make_agent(cfg, env)
    >>> actor(env.reset())["action"].shape
    torch.Size([2])
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType

from binpack.checks import class_from_path, is_import_path
from binpack.config import env_kwargs
from binpack.config import plain as _plain
from binpack.envs import PackingEnv
from binpack.envs.packing import num_actions
from binpack.modules import (
    CandidateFeatures,
    CategoricalLogits,
    DiffusionLogits,
    LogitsModule,
    MaskPredictor,
    TwinQCritic,
    ValueNetwork,
    logits_module_of,
    make_actor,
)
from binpack.modules.encoder import observation_in_keys
from binpack.objectives import PackingPPOLoss, PackingSACLoss

AGENTS = ("diffusion", "categorical")
CRITICS = ("twin_q", "value")
LOSSES = ("sac", "ppo")
STORED_KEYS = tuple(observation_in_keys("candidates"))  # what the networks read, in either action mode


def make_env(cfg, batch_size: int, seed: int | None = None, items=None) -> PackingEnv:
    """The packing env of ``cfg.env`` (training items unless ``items`` is given) on ``cfg.device``.
    Settings the config leaves out (the seed unless ``seed`` is given, the device) take
    PackingEnv's defaults."""
    env_cfg = _plain(cfg.env)
    options = {"items": env_cfg.get("items") if items is None else items, "seed": seed, "device": cfg.get("device")}
    return PackingEnv(
        batch_size=batch_size,
        **{key: value for key, value in options.items() if value is not None},
        **env_kwargs(env_cfg),
    )


def make_collection_env(cfg, batch_size: int, seed: int):
    """The env a collector steps: :func:`make_env`, in ``candidates`` mode with
    ``collector.candidate_features`` the :class:`~binpack.modules.CandidateFeatures` transform, so
    the features of each collected state are computed once (the policy reads them, the replay
    stores them for the loss)."""
    from torchrl.envs import TransformedEnv

    env = make_env(cfg, batch_size, seed=seed)
    if env.action_mode != "candidates" or not cfg.get("collector", {}).get("candidate_features", True):
        return env
    return TransformedEnv(env, CandidateFeatures(env.container, max_side=int(env.source.side_range[1])))


def agent_dims(env: PackingEnv) -> dict:
    """What the networks need to know of an env."""
    return {
        "container": env.container,
        "orientations": env.num_orientations,
        "action_mode": env.action_mode,
        "num_candidates": env.num_candidates,
        "lookahead": env.lookahead,
        "side_range": tuple(env.source.side_range),
    }


def build_agent(agent_cfg: dict, dims: dict):
    """The actor (a ``ProbabilisticActor`` over a logits module) and its critic (the
    twin Q critic of SAC, or with ``critic: value`` the state-value network of PPO) from an
    ``agent`` config and :func:`agent_dims`. Keys absent from the config take the
    constructors' defaults (``mask_predictor``: none). ``name``: ``diffusion``, ``categorical``,
    or a :class:`~binpack.modules.LogitsModule` subclass of one's own by import path
    (``"package.module:Class"``), called with the env's shape (``container``, ``orientations``,
    ``action_mode``, ``num_candidates``, ``lookahead``), ``planes``, ``side_range``,
    ``mask_mode``, ``prior_scale``, ``mask_predictor`` (of width ``embedding``) when set, and
    the mapping ``options`` (its own keyword arguments; refused for the two built-in agents,
    which ignore ``options`` and take their widths from ``hidden``, unused by one's own): its
    ``__init__`` passes what it does not use on to ``LogitsModule.__init__``. The critic is
    built from ``channels``, ``embedding`` and ``critic_hidden`` for all three."""
    agent_cfg = dict(_plain(agent_cfg))
    name = agent_cfg.get("name")
    if name not in AGENTS and not is_import_path(name):
        raise ValueError(f"unknown agent {name!r}; expected one of {AGENTS} or 'module:Class' (a LogitsModule)")
    own_options = agent_cfg.get("options") or {}
    if not isinstance(own_options, Mapping):
        raise ValueError(f"agent.options must be a mapping of keyword arguments, got {own_options!r}")
    if own_options and name in AGENTS:
        raise ValueError(f"agent.options {dict(own_options)} are for an agent of one's own (agent.name=module:Class); "
                         f"the {name} agent takes its settings as agent.* keys")
    network = {key: agent_cfg[key] for key in ("channels", "embedding") if key in agent_cfg}
    shape = {key: dims[key] for key in ("container", "orientations", "action_mode", "num_candidates", "lookahead")}
    planes = {"planes": tuple(agent_cfg["planes"]) if "planes" in agent_cfg else (), "side_range": dims.get("side_range")}
    actor_options = {key: agent_cfg[key] for key in ("hidden", "mask_mode", "prior_scale") if key in agent_cfg}
    if agent_cfg.get("mask_predictor", False):
        actions = num_actions(dims["container"], dims["orientations"], dims["action_mode"], dims["num_candidates"])
        actor_options["mask_predictor"] = MaskPredictor(network.get("embedding", 256), actions)
    if name == "diffusion":
        logits = DiffusionLogits(**shape, **planes, **network, **actor_options, **dict(agent_cfg.get("diffusion", {})))
    elif name == "categorical":
        logits = CategoricalLogits(**shape, **planes, **network, **actor_options)
    else:  # one's own: LogitsModule's options and its own (agent.options)
        cls = class_from_path(name, LogitsModule, "agent")
        actor_options.pop("hidden", None)
        try:
            logits = cls(**shape, **planes, **actor_options, **own_options)
        except TypeError as error:
            raise ValueError(f"agent {name!r} (agent.options {dict(own_options)}): {error}") from None
        if not any(parameter.requires_grad for parameter in logits.parameters()):
            raise ValueError(f"agent {name!r} has no trainable parameters: there is nothing for a loss to train")
    critic_network = dict(network, **({"hidden": agent_cfg["critic_hidden"]} if "critic_hidden" in agent_cfg else {}))
    twin_options = {"shared_encoder": agent_cfg["shared_critic_encoder"]} if "shared_critic_encoder" in agent_cfg else {}
    kind = agent_cfg.get("critic", "twin_q")
    if kind not in CRITICS:
        raise ValueError(f"unknown critic {kind!r}; expected one of {CRITICS}")
    if kind == "twin_q":
        critic = TwinQCritic(**shape, **planes, **critic_network, **twin_options)
        if name == "diffusion":
            logits.attach_critic(critic)
    else:
        critic = ValueNetwork(**shape, **planes, **critic_network)
    return make_actor(logits), critic


def agent_config(cfg) -> dict:
    """The ``agent`` config with the critic the loss needs (what a checkpoint records)."""
    agent = dict(_plain(cfg.agent))
    agent["critic"] = "value" if cfg.loss.name == "ppo" else "twin_q"
    if cfg.loss.name == "ppo" and agent["name"] == "diffusion":
        # PPO needs the exact log-probability of each stored action: keep the chain's noise
        agent["diffusion"] = {**agent.get("diffusion", {}), "record_noise": True}
    return agent


def make_agent(cfg, env: PackingEnv):
    return build_agent(agent_config(cfg), agent_dims(env))


def check_agent_acts(actor, env: PackingEnv) -> None:
    """Act once on ``env``'s first observation, so that a network of one's own that does not fit
    the env (wrong logits, a candidates network in grid mode) fails with a ``ValueError`` naming
    it before a run starts, not inside a collector."""
    name = type(logits_module_of(actor)).__name__
    try:
        with torch.no_grad():
            out = actor(env.reset())
    except Exception as error:
        problem = " ".join(str(error).split())[:400]
        raise ValueError(f"agent {name} fails on the env's first observation ({type(error).__name__}: {problem})"
                         ) from None
    if not torch.isfinite(out["logits"][out["action_mask"]]).all():  # sampling them would fail in the collector
        raise ValueError(f"agent {name} returns logits that are NaN or infinite at feasible actions of the env's "
                         f"first observation")


def make_loss(cfg, actor, critic):
    """The loss of ``cfg.loss.name`` and its target updater (None without targets):
    ``sac`` -> :class:`~binpack.objectives.PackingSACLoss` with TorchRL's ``SoftUpdate``;
    ``ppo`` -> :class:`~binpack.objectives.PackingPPOLoss` (TorchRL's ``ClipPPOLoss`` with the
    search teacher's term; its ``GAE`` advantage is made by :func:`make_advantage`)."""
    from torchrl.objectives import SoftUpdate

    loss_cfg = dict(_plain(cfg.loss))
    name = loss_cfg.pop("name")
    loss_cfg.pop("teacher")  # the training loop's (binpack.train.SearchTeacher)
    if name == "sac":
        tau = loss_cfg.pop("tau")
        loss_cfg.pop("n_steps")  # the training loop's (the targets' horizon)
        loss = PackingSACLoss(actor, critic, **loss_cfg)
        return loss, SoftUpdate(loss, tau=tau)
    if name == "ppo":
        loss = PackingPPOLoss(
            actor, critic, clip_epsilon=loss_cfg["clip_epsilon"], entropy_coeff=loss_cfg["entropy_coeff"],
            critic_coeff=loss_cfg["critic_coeff"], loss_critic_type=loss_cfg["loss_critic_type"],
            normalize_advantage=loss_cfg["normalize_advantage"], teacher_weight=loss_cfg["teacher_weight"],
            teacher_confidence=loss_cfg["teacher_confidence"],
        )
        return loss, None
    raise ValueError(f"unknown loss {name!r}; expected one of {LOSSES}")


def make_advantage(cfg, critic):
    """TorchRL's ``GAE`` over the value network (``loss=ppo``)."""
    from torchrl.objectives.value import GAE

    return GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.lmbda, value_network=critic, average_gae=False)


PRECISIONS = {"float32": None, "bfloat16": torch.bfloat16}  # precision -> the learner's autocast dtype


def learner_autocast(cfg):
    """The context the learner's losses run in: nothing for ``precision=float32``; for
    ``bfloat16`` ``torch.autocast`` on ``cfg.device`` (hidden layers in bfloat16, the output
    layers in float32: :mod:`binpack.modules.precision`). Acting, validation and evaluation
    always run in float32.

    >>> from omegaconf import OmegaConf
    >>> with learner_autocast(OmegaConf.create({"precision": "bfloat16", "device": "cpu"})):
    ...     torch.ones(2, 2).mm(torch.ones(2, 2)).dtype
    torch.bfloat16
    """
    precision = cfg.get("precision", "float32")
    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r}: expected one of {sorted(PRECISIONS)}")
    if PRECISIONS[precision] is None:
        return contextlib.nullcontext()
    return torch.autocast(torch.device(cfg.get("device") or "cpu").type, dtype=PRECISIONS[precision])


def native_bfloat16(device) -> bool | None:
    """Whether ``device`` computes bfloat16 natively (a CUDA GPU that supports it; a CPU with
    AVX512-BF16 or AMX), None where torch cannot tell. Without it autocast's bfloat16 is
    emulated: the tuned loop ran 7.4 times slower than in float32 on an AVX2-only AMD EPYC
    (``benchmarks/results/agent-bfloat16-emulated.json``).

    >>> native_bfloat16("meta") is None
    True
    """
    device = torch.device(device or "cpu")
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return None
    probes = [getattr(torch.cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    if any(probe is None for probe in probes):
        return None
    return any(probe() for probe in probes)


def make_optimizers(cfg, loss) -> dict[str, torch.optim.Optimizer]:
    """Adam for the actor (mask predictor included), the critic(s) and (SAC) the temperature."""
    optim = cfg.optim
    if isinstance(loss, PackingSACLoss):
        return {
            "actor": torch.optim.Adam(loss.actor.parameters(), lr=optim.actor_lr),
            "critic": torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=optim.critic_lr),
            "alpha": torch.optim.Adam([loss.log_alpha], lr=optim.alpha_lr),
        }
    return {
        "actor": torch.optim.Adam(loss.actor_network_params.values(True, True), lr=optim.actor_lr),
        "critic": torch.optim.Adam(loss.critic_network_params.values(True, True), lr=optim.critic_lr),
    }


def anneal_learning_rates(cfg, optimizers: dict[str, torch.optim.Optimizer], frames: int) -> float:
    """Set every learning rate for the batch that follows ``frames`` collected frames: its
    configured value, until ``optim.anneal_from_frames`` (when set), then decaying linearly to 0
    at ``collector.total_frames``; returns the factor applied.

    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.create({"optim": {"anneal_from_frames": 100, "actor_lr": 1e-3},
    ...                         "collector": {"total_frames": 300}})
    >>> actor = torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=1e-3)
    >>> anneal_learning_rates(cfg, {"actor": actor}, frames=200), actor.param_groups[0]["lr"]
    (0.5, 0.0005)
    """
    start, end = cfg.optim.anneal_from_frames, cfg.collector.total_frames
    if start is not None and not 0 <= start < end:
        raise ValueError(f"optim.anneal_from_frames={start} must lie in [0, collector.total_frames={end})")
    factor = 1.0 if start is None else min(1.0, max(0.0, (end - frames) / (end - start)))
    for name, optimizer in optimizers.items():
        if f"{name}_lr" not in cfg.optim:
            raise ValueError(f"optimizer {name!r} has no learning rate optim.{name}_lr")
        for group in optimizer.param_groups:  # also after a resume: the configured rate, not the checkpoint's
            group["lr"] = cfg.optim[f"{name}_lr"] * factor
    return factor


EXPLORATION = {"random": ExplorationType.RANDOM, "deterministic": ExplorationType.DETERMINISTIC}  # collector.exploration


def make_collector(cfg, policy, env_seed: int, total_frames: int):
    """TorchRL collection of ``frames_per_batch = workers * envs * steps`` frames per batch:
    a ``Collector`` over one batched env (``collector.workers`` = 1), a ``MultiSyncCollector``
    of worker processes, or (``collector.backend=ray``) TorchRL's ``RayCollector``; with
    ``collector.sync=false`` a ``MultiAsyncCollector`` of worker processes that collect while
    the learner trains, each batch one worker's ``envs * steps`` frames. The policy acts as
    ``collector.exploration`` says (:data:`EXPLORATION`): sampled, or its likeliest action."""
    from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
    from torchrl.envs import EnvCreator

    collector_cfg = cfg.collector
    envs, workers = collector_cfg.envs, collector_cfg.workers
    learner_process = (socket.gethostname(), os.getpid())

    def env_factory(offset: int):
        def create():
            if (socket.gethostname(), os.getpid()) != learner_process:  # in a worker (EnvCreator also builds one here)
                torch.manual_seed(env_seed + offset)  # the policy's sampling: a seeded stream per worker
                if collector_cfg.backend == "local" and threading.current_thread() is threading.main_thread():
                    # a SIGTERM to the process group is the learner's to act on (binpack.train stops
                    # after its batch, then shuts the workers down)
                    signal.signal(signal.SIGTERM, signal.SIG_IGN)
            return make_collection_env(cfg, envs, seed=env_seed + offset)

        return EnvCreator(create)

    if collector_cfg.exploration not in EXPLORATION:
        raise ValueError(f"collector.exploration={collector_cfg.exploration!r}: expected one of {sorted(EXPLORATION)}")
    common = dict(
        frames_per_batch=frames_per_batch(cfg),
        total_frames=total_frames,
        max_frames_per_traj=-1,
        auto_register_policy_transforms=False,
        exploration_type=EXPLORATION[collector_cfg.exploration],
    )
    if collector_cfg.backend == "ray" and not collector_cfg.sync:
        raise ValueError("collector.sync=false is for the local backend; the ray backend collects synchronously")
    if collector_cfg.backend == "ray":
        from binpack.distributed import make_ray_collector

        return make_ray_collector(cfg, policy, [env_factory(1000 * i) for i in range(workers)], **common)
    if collector_cfg.backend != "local":
        raise ValueError(f"unknown collector.backend {collector_cfg.backend!r}; expected 'local' or 'ray'")
    # num_threads: the learner keeps threads=N (TorchRL would lower it by one per worker)
    if not collector_cfg.sync:
        return MultiAsyncCollector([env_factory(1000 * i) for i in range(workers)], policy, **common,
                                   num_threads=cfg.threads)
    if workers == 1:
        return Collector(make_collection_env(cfg, envs, seed=env_seed), policy, **common)
    return MultiSyncCollector(
        # cat_results=0: [workers * envs, T], worker-major rows (the layout of the Ray backend)
        [env_factory(1000 * i) for i in range(workers)], policy, **common, cat_results=0, num_threads=cfg.threads
    )


def frames_per_batch(cfg) -> int:
    workers = cfg.collector.workers if cfg.collector.sync else 1
    return workers * cfg.collector.envs * cfg.collector.steps


def make_replay_buffer(cfg, size: int | None = None):
    """Uniform replay over a ``LazyTensorStorage`` of compact transitions
    (:func:`stored_transitions`), sampling ``optim.batch_size``. (Prioritized replay needs
    torchrl's C++ extension, which does not load with torch 2.13.)"""
    from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(size or cfg.replay.size, device=cfg.device),
        sampler=RandomSampler(),
        batch_size=cfg.optim.batch_size,
    )


def stored_transitions(batch: TensorDictBase, container) -> TensorDictBase:
    """The keys a transition needs, flat, in compact dtypes: the networks read ``height_map``,
    ``items`` and ``candidates`` (small ints, stored as uint8 when the container allows),
    ``action_mask`` and, when the collection env wrote them, ``candidate_features`` (fractions,
    stored as float16), never the float ``state`` planes they rebuild from them."""
    batch = batch.reshape(-1)
    dtype = torch.uint8 if max(container) <= 255 else torch.int16
    observation = [k for k in STORED_KEYS if k in batch.keys()]
    keys = observation + ["action"] + [k for k in ("steps_to_next_obs", "chain_noise", "teacher_action")
                                       if k in batch.keys()]
    keys += [("next", k) for k in observation] + [("next", k) for k in ("reward", "terminated", "done")]
    out = batch.select(*keys)
    compact = {"action_mask": torch.bool, "candidate_features": torch.float16}
    for key in observation:
        out.set(key, out[key].to(compact.get(key, dtype)))
        out.set(("next", key), out["next", key].to(compact.get(key, dtype)))
    return out


def make_logger(cfg, run_dir: Path):
    """TorchRL loggers: CSV always (``run_dir/logs``), wandb (offline by default, ``run_dir/wandb``)
    when ``logger.wandb``: a new wandb run in :func:`wandb_group`, with the resolved config as its
    hyper-parameters. Close it with :func:`finish_loggers` when the run ends (``binpack.train`` does)."""
    from torchrl.record.loggers import CSVLogger

    loggers = [CSVLogger(exp_name="csv", log_dir=str(run_dir / "logs"))]
    if cfg.logger.wandb:
        try:
            from torchrl.record.loggers import WandbLogger

            logger = WandbLogger(
                exp_name=cfg.logger.exp_name or run_dir.name,
                offline=cfg.logger.mode == "offline",
                save_dir=str(run_dir),
                project=cfg.logger.project,
                group=wandb_group(cfg),
                # a run this process left open (a multirun job that died before finish_loggers)
                # is finished, never returned for this run to log into
                reinit="finish_previous",
                # TorchRL's package list would sit under config["env"], the env settings' key;
                # wandb's own files/requirements.txt records the packages
                log_env_packages=False,
            )
            logger.log_hparams(cfg)
            loggers.append(logger)
        except Exception as error:  # wandb is optional at run time; CSV carries on
            import logging

            logging.getLogger(__name__).warning(
                "wandb logger unavailable (%s: %s); logging to CSV only", type(error).__name__, error)
    return loggers


def wandb_group(cfg) -> str:
    """The wandb group of a run: ``logger.group`` (``<dataset>-<agent>``) for a single run; in a
    Hydra multirun (any launcher: basic, submitit local or SLURM) one group for all its jobs, named
    after the sweep folder (``multirun/20250101-120000`` -> ``20250101-120000``; every job resolves
    the same ``hydra.sweep.dir``), unless ``logger.group`` is set on the command line."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        hydra_cfg = HydraConfig.get()
    except (ImportError, ValueError):  # not inside a Hydra app
        return cfg.logger.group
    explicit = any(o.lstrip("+~").startswith("logger.group=") for o in hydra_cfg.overrides.task)
    if hydra_cfg.mode != RunMode.MULTIRUN or explicit:
        return cfg.logger.group
    return Path(hydra_cfg.sweep.dir).name


def finish_loggers(loggers=(), exit_code: int = 0) -> None:
    """Finish the wandb run of ``loggers``, and any wandb run still open in this process (so the next
    job of a multirun, which Hydra's basic launcher runs in the same process, starts its own run).
    ``exit_code`` != 0 marks the run failed. Nothing to do (and wandb not imported) without one."""
    import sys

    for logger in loggers:
        if type(logger).__name__ == "WandbLogger":
            logger.experiment.finish(exit_code=exit_code)
    wandb = sys.modules.get("wandb")
    if wandb is not None and getattr(wandb, "run", None) is not None:  # None once finished
        wandb.run.finish(exit_code=exit_code)
