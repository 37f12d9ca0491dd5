"""Training of the packing agents: off-policy discrete SAC (the paper's actor-critic) or PPO.

``python -m binpack.train env=rs agent=diffusion collector.total_frames=20000
hydra.run.dir=outputs/rs-short`` trains in the run folder, logging to CSV (and offline
wandb) and through ``logging`` (Hydra's ``train.log``), validating periodically on held-out
generated sequences through the evaluation harness' code, and writing ``checkpoint.pt``
(every ``checkpoint.every_updates`` updates and ``checkpoint.every_minutes``), ``best.pt``
(best validation), ``final.pt`` and ``progress.json``. Run the same command again to resume
from ``checkpoint.pt`` (a run killed after its last frame resumes into its final validation).
SIGTERM (``kill``, a scheduler's pre-emption) stops a run after its current batch, with a
checkpoint of that batch, and exits 143; a further SIGTERM goes to the handler in place before.
``init_from=<checkpoint.pt>`` starts a new run from another's actor and critic (fine-tuning;
fresh optimisers), validated at frame 0 so the starting point competes for ``best.pt``.
``loss=ppo`` trains on-policy with TorchRL's ``ClipPPOLoss`` and ``GAE`` instead. Sweeps:
``python -m binpack.train -m agent.diffusion.steps=5,10,100``.

One iteration, top to bottom: collect ``collector.workers * envs * steps`` frames (one
worker's ``envs * steps`` with ``collector.sync=false``) with the current policy from batched
envs; set the learning rates (constant, or decaying linearly from ``optim.anneal_from_frames``);
then

* ``loss=sac``: turn them into ``loss.n_steps``-step transitions, store them compactly in the
  replay buffer, and once ``collector.init_frames`` are stored run as many SAC updates of
  ``optim.batch_size`` as ``optim.replay_ratio`` (sampled transitions per collected frame)
  asks for, soft-updating the target critics after each (the critic alone before
  ``optim.actor_start_frames``);
* ``loss=ppo``: compute GAE advantages on the batch and run ``loss.epochs`` passes of
  ``ClipPPOLoss`` over it in minibatches of ``optim.batch_size``;

push the new weights to the collector, log, validate, checkpoint.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import logging
import math
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from binpack.checkpoint import ACTING_OPTIONS, CheckpointError, load_checkpoint, policy_from_checkpoint, save_checkpoint
from binpack.config import RESUME_KEYS, env_kwargs
from binpack.envs import PackingEnv
from binpack.checks import is_import_path, require_device, require_in_range, require_int
from binpack.evaluate import exit_on_bad_input, played_env_config, resolve_path, test_file
from binpack.io import write_atomic
from binpack.rollout import run_episodes
from binpack.factory import (
    agent_config,
    anneal_learning_rates,
    check_agent_acts,
    learner_autocast,
    make_advantage,
    make_agent,
    make_collector,
    make_env,
    make_logger,
    make_loss,
    make_optimizers,
    make_replay_buffer,
    native_bfloat16,
    stored_transitions,
)
from binpack.modules import logits_module_of
from binpack.modules.search import CriticLookahead
from binpack.objectives import PackingSACLoss, n_step_transitions

log = logging.getLogger(__name__)


def validation_env(cfg):
    """The env of the validation sequences: ``validation.items`` (a sequence file) when set,
    else the training items at ``validation.seed`` (a generator's held-out draw; a training
    file's first sequences). Refuses a file with fewer than ``validation.num_sequences``."""
    count = cfg.validation.num_sequences
    env = make_env(cfg, batch_size=count, seed=cfg.validation.seed, items=cfg.validation.get("items"))
    available = env.source.num_sequences
    if available is not None and available < count:
        raise ValueError(f"validation.num_sequences={count}, but {getattr(env.source, 'name', 'the sequence file')} "
                         f"holds {available} sequences")
    return env


def check_final_evaluation(cfg) -> None:
    """With ``final_evaluation.num_sequences > 0``, read the test file the run ends by playing
    now, before training: a missing file, one of another container or one with too few sequences
    fails here (``ValueError``), not after the run."""
    count = cfg.final_evaluation.num_sequences
    if count <= 0:
        return
    path = resolve_path(test_file(cfg.env))
    available = PackingEnv(batch_size=1, items=str(path), **played_env_config(env_kwargs(cfg.env))).source.num_sequences
    if available is not None and available < count:
        raise ValueError(f"final_evaluation.num_sequences={count}, but the test file {path} holds {available} sequences")


def validate(actor, cfg) -> float:
    """Mean utilisation of the deterministic policy on the held-out validation sequences."""
    env = validation_env(cfg)
    was_training = actor.training
    actor.eval()
    records, _ = run_episodes(actor, env, cfg.validation.num_sequences, progress=False)
    actor.train(was_training)
    return sum(r.utilization for r in records) / len(records)


def optimize(loss_terms: dict, optimizers: dict, parameters: list, grad_clip: float) -> None:
    """One backward through every ``loss_*`` term, gradient clipping, every optimiser."""
    total = sum(value for key, value in loss_terms.items() if key.startswith("loss_"))
    for optimizer in optimizers.values():
        optimizer.zero_grad(set_to_none=True)
    total.backward()
    for group in parameters:
        torch.nn.utils.clip_grad_norm_(group, grad_clip)
    for optimizer in optimizers.values():
        optimizer.step()


def scalars(loss_terms: dict) -> dict[str, float]:
    return {key: float(value.detach().mean()) for key, value in loss_terms.items()}


class SearchTeacher:
    """Expert iteration (``loss.teacher_weight`` > 0): from ``loss.teacher.start_frames`` on, a
    random ``loss.teacher.fraction`` of each collected batch's states is labelled with the action
    decision-time critic search (:class:`~binpack.modules.search.CriticLookahead`, options
    ``loss.teacher.*``) chooses there (``teacher_action``, -1 elsewhere), and the loss pulls the
    policy towards the labels (:mod:`binpack.objectives.teacher`). The search runs on the run's
    own actor and critic, or with ``loss.teacher.policy`` on a fixed trained agent's (a checkpoint
    of this env: distillation of that agent's search)."""

    def __init__(self, cfg, actor, critic, shape_env) -> None:
        self.cfg = cfg
        options = {k: v for k, v in cfg.loss.teacher.items() if k not in ("fraction", "start_frames", "policy")}
        if cfg.loss.teacher.policy:
            search = policy_from_checkpoint(cfg.loss.teacher.policy, shape_env, search=options)
        else:
            search = CriticLookahead.from_env(shape_env, actor, critic, gamma=cfg.loss.gamma, **options)
        self.search = search.to(cfg.device)  # its probe items are buffers made on the CPU

    def label(self, batch, frames: int):
        """``batch`` with ``teacher_action`` set (unchanged before ``start_frames``)."""
        if frames < self.cfg.loss.teacher.start_frames:
            return batch
        flat = batch.reshape(-1)
        rows = torch.randperm(flat.numel(), device=flat.device)[: int(flat.numel() * self.cfg.loss.teacher.fraction)]
        teacher = torch.full((flat.numel(),), -1, dtype=torch.int64, device=flat.device)
        teacher[rows] = self.search(flat[rows].select(*self.search.in_keys))["action"]
        batch.set("teacher_action", teacher.view(batch.shape))
        return batch


def search_teacher(cfg, actor, critic, shape_env) -> SearchTeacher | None:
    return SearchTeacher(cfg, actor, critic, shape_env) if cfg.loss.teacher_weight else None


class SACLearner:
    """Replay and SAC updates at ``optim.replay_ratio`` sampled transitions per frame, with the
    search teacher's labels when ``loss.teacher_weight`` is set."""

    def __init__(self, cfg, loss: PackingSACLoss, target_updater, optimizers, shape_env) -> None:
        self.cfg, self.loss, self.target_updater, self.optimizers = cfg, loss, target_updater, optimizers
        self.container = shape_env.container
        self.buffer = make_replay_buffer(cfg)
        self.credit = 0.0
        self.parameters = [list(loss.actor.parameters()), list(loss.qvalue_network_params.values(True, True))]
        self.teacher = search_teacher(cfg, loss.actor, loss.qvalue_network, shape_env)

    def learn(self, batch, progress: dict) -> dict[str, float]:
        cfg = self.cfg
        if self.teacher is not None:
            batch = self.teacher.label(batch, progress["frames"])
        transitions = n_step_transitions(batch, cfg.loss.n_steps, cfg.loss.gamma)
        self.buffer.extend(stored_transitions(transitions, self.container))
        if len(self.buffer) < max(cfg.collector.init_frames, cfg.optim.batch_size):
            return {}
        self.credit += batch.numel() * cfg.optim.replay_ratio / cfg.optim.batch_size
        metrics: dict[str, float] = {}
        critic_only = progress["frames"] < cfg.optim.actor_start_frames
        while self.credit >= 1:
            self.credit -= 1
            with learner_autocast(cfg):
                terms = self.loss(self.buffer.sample().to(cfg.device))
            if critic_only:
                terms = {key: value for key, value in terms.items() if not key.startswith("loss_") or key == "loss_qvalue"}
            optimize(terms, self.optimizers, self.parameters, cfg.optim.grad_clip)
            self.target_updater.step()
            progress["updates"] += 1
            progress["sampled"] += cfg.optim.batch_size
            metrics = scalars(terms)
        return metrics


class PPOLearner:
    """GAE on the collected batch, then ``loss.epochs`` passes of minibatch PPO updates, with
    the search teacher's labels when ``loss.teacher_weight`` is set."""

    def __init__(self, cfg, loss, optimizers, shape_env) -> None:
        self.cfg, self.loss, self.optimizers = cfg, loss, optimizers
        self.advantage = make_advantage(cfg, loss.critic_network)
        self.parameters = [list(loss.actor_network_params.values(True, True)),
                           list(loss.critic_network_params.values(True, True))]
        self.teacher = search_teacher(cfg, loss.actor_network, loss.critic_network, shape_env)

    def learn(self, batch, progress: dict) -> dict[str, float]:
        cfg = self.cfg
        batch = batch.to(cfg.device)
        if self.teacher is not None:
            batch = self.teacher.label(batch, progress["frames"])
        with torch.no_grad():
            batch = self.advantage(batch)
        flat = batch.reshape(-1)
        metrics: dict[str, float] = {}
        for _ in range(cfg.loss.epochs):
            order = torch.randperm(flat.numel(), device=flat.device)
            for start in range(0, flat.numel(), cfg.optim.batch_size):
                with learner_autocast(cfg):
                    terms = self.loss(flat[order[start:start + cfg.optim.batch_size]])
                optimize(terms, self.optimizers, self.parameters, cfg.optim.grad_clip)
                progress["updates"] += 1
                progress["sampled"] += min(cfg.optim.batch_size, flat.numel() - start)
                metrics = scalars(terms)
        return metrics


@contextlib.contextmanager
def stop_on_sigterm():
    """Yields an event that SIGTERM sets (the training loop checks it after each batch); once
    it is set, a further SIGTERM goes to the handler that was there before (by default: exit
    now). Signal handlers belong to the main thread: elsewhere the event is never set."""
    requested = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield requested
        return
    previous = signal.getsignal(signal.SIGTERM)
    previous = signal.SIG_DFL if previous is None else previous  # None: a handler not set from Python

    def request_stop(signum, frame) -> None:  # no logging here: the main thread may be mid-write
        requested.set()
        signal.signal(signal.SIGTERM, previous)

    signal.signal(signal.SIGTERM, request_stop)
    try:
        yield requested
    finally:
        signal.signal(signal.SIGTERM, previous)


def rng_state() -> dict:
    """torch's RNG states: the CPU generator's (``cpu``) and, once CUDA is in use, each GPU's (``cuda``)."""
    state = {"cpu": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state) -> None:
    """Set the states :func:`rng_state` recorded (or a CPU state alone, as checkpoints recorded it before)."""
    if isinstance(state, torch.Tensor):
        state = {"cpu": state}
    torch.set_rng_state(state["cpu"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def run_config(cfg, shape_env) -> dict:
    """The env settings a checkpoint records (and a resume must match)."""
    return {**env_kwargs(cfg.env), "container": list(shape_env.container), "items": cfg.env["items"]}


def check_resume(payload: dict, env_config: dict, agent: dict, path: Path) -> None:
    """A ``CheckpointError`` unless the checkpoint at ``path`` (its ``payload``) was trained with
    the networks of ``agent`` and in the env settings ``env_config`` (``RESUME_KEYS``)."""
    changed = differences(trained_networks(payload["agent"]), trained_networks(agent), "agent")
    if changed:
        raise CheckpointError(f"{path}: the run was trained with another agent (checkpoint vs now): "
                              f"{', '.join(changed)}; resume with the same agent or train in a new folder")
    for key in RESUME_KEYS:
        want, have = payload["env"].get(key), env_config.get(key)
        if key == "container":
            want, have = list(want or []), list(have)
        if want != have:
            raise CheckpointError(
                f"{path}: the run was trained with env.{key}={want!r}, not {have!r}; "
                f"resume with the same setting or train in a new folder"
            )


RUN_FILES = ("checkpoint.pt", "best.pt", "final.pt")


def start_fresh(run_dir: Path) -> None:
    """Before a run starts from frame 0 in ``run_dir``: refuse a folder that holds another run's
    checkpoints (a fresh start would overwrite them), and drop the CSV rows of an earlier start
    that was stopped before its first checkpoint (they would be logged again)."""
    kept = [name for name in RUN_FILES if (run_dir / name).exists()]
    if kept:
        resume = "resume it (resume=true) or " if "checkpoint.pt" in kept else ""
        raise ValueError(f"{run_dir} holds a run ({', '.join(kept)}) that a fresh start would overwrite: "
                         f"{resume}train in another folder (hydra.run.dir=...)")
    clean_run_dir(run_dir, frames=-1)


def remove_unstarted_run(run_dir: Path) -> None:
    """Remove the folder of a run that failed before it logged anything (refused settings): it
    holds Hydra's own record and log alone, so a refused command leaves nothing behind."""
    if run_dir.is_dir() and {path.name for path in run_dir.iterdir()} <= {".hydra", "train.log"}:
        shutil.rmtree(run_dir)


def clean_run_dir(run_dir: Path, frames: int) -> None:
    """Before resuming: remove temporary files of interrupted checkpoint writes, and CSV log
    rows written after the checkpoint (they are logged again; ``frames=-1``: every row)."""
    for leftover in run_dir.glob(".*.pt.*"):
        leftover.unlink()
    for csv in (run_dir / "logs").rglob("*.csv"):
        rows = csv.read_text().splitlines(keepends=True)
        kept = [row for row in rows if row.split(",", 1)[0].isdigit() and int(row.split(",", 1)[0]) <= frames]
        if len(kept) != len(rows):
            csv.write_text("".join(kept))


# the run's counts (key: smallest allowed) and rates (key: (lowest, highest, whether the lowest is
# allowed)), checked by name before anything is built; keys a config lacks (PPO has no n_steps) are skipped
COUNTS = {"seed": 0, "threads": 1, "collector.envs": 1, "collector.steps": 1, "collector.workers": 1,
          "collector.total_frames": 0, "collector.init_frames": 0, "optim.batch_size": 1,
          "optim.actor_start_frames": 0, "replay.size": 1, "loss.n_steps": 1, "loss.epochs": 1,
          "validation.every_frames": 1, "validation.num_sequences": 1, "checkpoint.every_updates": 1,
          "final_evaluation.num_sequences": 0, "final_evaluation.latency_decisions": 0}
RATES = {"optim.replay_ratio": (0.0, math.inf, False), "optim.grad_clip": (0.0, math.inf, False),
         "optim.actor_lr": (0.0, math.inf, True), "optim.critic_lr": (0.0, math.inf, True),
         "optim.alpha_lr": (0.0, math.inf, True), "loss.gamma": (0.0, 1.0, True),
         "checkpoint.every_minutes": (0.0, math.inf, False)}


def check_run_options(cfg) -> None:
    """A ``ValueError`` naming the first count or rate of ``cfg`` out of its range, or a device
    torch cannot use. Without this, ``optim.replay_ratio=-1`` trains nothing and exits 0, and
    ``optim.batch_size=0`` or ``device=cuda`` on a machine without one end in tracebacks.

    >>> cfg = OmegaConf.create({"optim": {"batch_size": 0}})
    >>> check_run_options(cfg)
    Traceback (most recent call last):
    ...
    ValueError: optim.batch_size must be an int >= 1, got 0
    """
    for key, minimum in COUNTS.items():
        value = OmegaConf.select(cfg, key)
        if value is not None:
            require_int(key, value, minimum)
    for key, (low, high, low_allowed) in RATES.items():
        value = OmegaConf.select(cfg, key)
        if value is not None:
            require_in_range(key, value, low, high, low_allowed)
    replay, batch, init = (OmegaConf.select(cfg, key) for key in ("replay.size", "optim.batch_size",
                                                                  "collector.init_frames"))
    if OmegaConf.select(cfg, "loss.name") == "sac" and None not in (replay, batch, init) and replay < max(batch, init):
        raise ValueError(f"replay.size={replay} is smaller than what updates wait for, max(optim.batch_size, "
                         f"collector.init_frames) = {max(batch, init)}: the run would never update")
    device = OmegaConf.select(cfg, "device")
    if device is not None:
        require_device("device", device)
    if OmegaConf.select(cfg, "collector.backend") == "ray" and importlib.util.find_spec("ray") is None:
        from binpack.distributed import RAY_MISSING

        raise ValueError(RAY_MISSING)
    agent = OmegaConf.select(cfg, "agent")
    if agent is not None and is_import_path(agent.get("name")) and agent.get("diffusion"):
        raise ValueError(f"agent.diffusion holds the diffusion agent's settings, which an agent of one's own "
                         f"({agent.get('name')}) does not read: start from agent=categorical, and give its own "
                         f"settings as agent.options")


def train(cfg, run_dir: Path) -> dict:
    """Train per ``cfg`` in ``run_dir``; returns the final progress record."""
    check_run_options(cfg)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    run_dir.mkdir(parents=True, exist_ok=True)
    shape_env = make_env(cfg, batch_size=1)  # the run's env at batch 1: what networks and checkpoints are built for
    checkpoint_path = run_dir / "checkpoint.pt"
    resuming = cfg.resume and checkpoint_path.exists()
    if not resuming:
        start_fresh(run_dir)
    if shape_env.source.num_sequences is not None and cfg.validation.get("items") is None:
        log.warning("env.items is a sequence file and validation.items is not set: validation plays the file's "
                    "first %d sequences, which training plays too, so best.pt is chosen on training sequences",
                    cfg.validation.num_sequences)
    validation = validation_env(cfg)  # a short validation file fails here, not at the first validation
    longest, trained_longest = validation.source.side_range[1], shape_env.source.side_range[1]
    if longest > trained_longest:
        raise ValueError(f"validation.items holds items with sides up to {longest}, longer than the training items' "
                         f"{trained_longest}: the networks are built for the training items' sides and would "
                         f"describe longer ones wrongly")
    check_final_evaluation(cfg)
    actor, critic, loss, target_updater, source = make_networks(cfg, shape_env,
                                                                initialise=bool(cfg.init_from) and not resuming)
    optimizers = make_optimizers(cfg, loss)
    agent = agent_config(cfg)
    if is_import_path(agent["name"]):
        check_agent_acts(actor, make_env(cfg, batch_size=2))
    progress = {"frames": 0, "updates": 0, "sampled": 0, "episodes": 0, "best_validation": -1.0, "wall_s": 0.0}
    if source is not None:
        progress["init_from"] = source
    env_config = run_config(cfg, shape_env)
    full_config = OmegaConf.to_container(cfg, resolve=True)
    if resuming:
        payload = load_checkpoint(checkpoint_path)
        check_resume(payload, env_config, agent, checkpoint_path)
        payload_weights(payload, actor, critic, loss, optimizers)
        progress.update(payload["progress"])
        if "rng" in payload:
            restore_rng(payload["rng"])
        clean_run_dir(run_dir, progress["frames"])
        log.info("resuming from %s at %d frames", checkpoint_path, progress["frames"])
    started = time.perf_counter() - progress["wall_s"]  # wall time accumulates over resumes

    def save(path: Path) -> None:
        progress["wall_s"] = time.perf_counter() - started
        save_checkpoint(path, env_config=env_config, agent=agent, config=full_config, actor=actor, critic=critic,
                        loss=loss, optimizers=optimizers, progress=progress, rng=rng_state())

    # a bad anneal_from_frames or precision fails here, not later
    anneal_learning_rates(cfg, optimizers, progress["frames"])
    learner_autocast(cfg)  # builds the context without entering it: the check alone
    if cfg.get("precision") == "bfloat16" and native_bfloat16(cfg.get("device")) is False:
        log.warning("precision=bfloat16 on %s, which has no native bfloat16 (AVX512-BF16, AMX or a bfloat16 "
                    "GPU): autocast emulates it, several times slower than precision=float32", cfg.get("device") or "cpu")
    remaining = cfg.collector.total_frames - progress["frames"]
    if remaining > 0:
        progress.pop("final_validation", None)  # a finished run resumed with a larger budget: no longer final
        if collect_and_learn(cfg, run_dir, actor, loss, target_updater, optimizers, progress, shape_env, save, started,
                             remaining) == "stopped":
            log.warning("stopped by SIGTERM at %d frames, checkpoint.pt saved: resume with the same overrides "
                        "and hydra.run.dir=%s", progress["frames"], run_dir)
            raise SystemExit(128 + signal.SIGTERM)
    return finish(cfg, run_dir, actor, progress, save)


def make_networks(cfg, shape_env, initialise: bool):
    """Actor, critic, loss, target updater of ``cfg`` on the device, and where the networks
    started: with ``initialise`` from ``cfg.init_from`` (``{"checkpoint", "frames"}``), loaded
    before the loss is built (SAC's target critics are copies of the critic made then), else None."""
    actor, critic = make_agent(cfg, shape_env)
    source = None
    if initialise:
        source = init_weights(cfg.init_from, actor, critic, agent_config(cfg), run_config(cfg, shape_env))
        log.info("actor and critic initialised from %s (%s frames)", cfg.init_from, source["frames"])
    actor.to(cfg.device)
    critic.to(cfg.device)
    loss, target_updater = make_loss(cfg, actor, critic)
    return actor, critic, loss, target_updater, source


def trained_networks(agent: dict) -> dict:
    """What of an agent config its weights depend on: all of it but the chain's acting options
    (and an empty ``options``, which checkpoints from before that key lack)."""
    config = {key: value for key, value in agent.items() if key != "options" or value}
    if "diffusion" in config:
        config["diffusion"] = {k: v for k, v in config["diffusion"].items() if k not in ACTING_OPTIONS}
    return config


def differences(want: dict, have: dict, prefix: str) -> list[str]:
    """``prefix.key (want vs have)`` for every nested key where two config dicts differ."""
    found = []
    for key in sorted(set(want) | set(have), key=str):
        a, b = want.get(key), have.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            found += differences(a, b, f"{prefix}.{key}")
        elif a != b:
            found.append(f"{prefix}.{key} ({a!r} vs {b!r})")
    return found


def init_weights(path, actor, critic, agent: dict, env_config: dict) -> dict:
    """Load the actor's and critic's weights of checkpoint ``path`` (``init_from``) into a new
    run's networks (its optimisers, frames and RNG start fresh); returns ``{"checkpoint",
    "frames"}`` of the source. The agent config must be the checkpoint's (but for the chain's
    acting options); the env may differ, with a warning naming the differences: with
    ``action_mode=candidates`` a 1-orientation agent fine-tunes with 2 orientations (its networks
    see placements, not orientations; grid actions are one per orientation and cell, so there
    the weights do not fit)."""
    try:
        payload = load_checkpoint(path)
    except CheckpointError as error:
        raise CheckpointError(f"init_from={error}") from None

    mismatched = differences(trained_networks(payload["agent"]), trained_networks(agent), "agent")
    if mismatched:
        raise CheckpointError(f"init_from={path}: the checkpoint's agent differs from this run's (checkpoint vs run): "
                              + ", ".join(mismatched))
    changed = differences(payload["env"], env_config, "env")
    for name, module in (("actor", logits_module_of(actor)), ("critic", critic)):
        try:
            module.load_state_dict(payload[name])
        except (RuntimeError, KeyError) as error:
            problem = " ".join(str(error).split())[:300]
            cause = f" it was trained in another env (checkpoint vs run): {', '.join(changed)};" if changed else ""
            raise CheckpointError(
                f"init_from={path}:{cause} its {name} weights do not fit this run's agent ({problem})") from None
    if changed:
        log.warning("init_from=%s was trained in another env (checkpoint vs run): %s", path, ", ".join(changed))
    return {"checkpoint": str(path), "frames": payload.get("progress", {}).get("frames")}


def payload_weights(payload: dict, actor, critic, loss, optimizers) -> None:
    logits_module_of(actor).load_state_dict(payload["actor"])
    critic.load_state_dict(payload["critic"])
    loss.load_state_dict(payload["loss"])
    for name, optimizer in optimizers.items():
        optimizer.load_state_dict(payload["optimizers"][name])


def collect_and_learn(cfg, run_dir, actor, loss, target_updater, optimizers, progress, shape_env, save, started,
                      remaining) -> str:
    """Collect and learn until ``remaining`` frames are collected ("done") or a SIGTERM asks
    the loop to stop after its batch ("stopped"); checkpoints either way. A run that fails
    (an exception, Ctrl-C) keeps its last periodic checkpoint.pt: weights that may have just
    diverged never replace it, and its progress counts only batches that were learned. The
    failure keeps its traceback: it is raised as a RuntimeError naming the frames, not as
    bad input."""
    from tqdm.auto import tqdm

    learner = (SACLearner(cfg, loss, target_updater, optimizers, shape_env) if cfg.loss.name == "sac"
               else PPOLearner(cfg, loss, optimizers, shape_env))
    collector = make_collector(cfg, actor, env_seed=cfg.seed + progress["frames"], total_frames=remaining)
    loggers = make_logger(cfg, run_dir)
    every = cfg.validation.every_frames
    next_validation = (progress["frames"] // every + 1) * every
    last_checkpoint = (progress["updates"], time.perf_counter())
    recent: list[float] = []
    metrics: dict[str, float] = {}
    bar = tqdm(total=cfg.collector.total_frames, initial=progress["frames"], desc="frames", dynamic_ncols=True,
               disable=not cfg.progress_bar)
    kept = {"frames": progress["frames"] if (run_dir / "checkpoint.pt").exists() else None}  # checkpoint.pt's

    def checkpoint() -> None:
        save(run_dir / "checkpoint.pt")
        kept["frames"] = progress["frames"]

    def validation_point() -> None:
        nonlocal last_checkpoint
        score = validate(actor, cfg)
        for logger in loggers:
            logger.log_scalar("validation_utilization", score, step=progress["frames"])
        if score > progress["best_validation"]:
            progress["best_validation"] = score
            save(run_dir / "best.pt")
            # the checkpoint records the new best too: a resume must not let a worse validation
            # overwrite best.pt
            checkpoint()
            last_checkpoint = (progress["updates"], time.perf_counter())
        log.info("frames %d: validation utilisation %.4f (best %.4f)", progress["frames"], score,
                 progress["best_validation"])

    # installed after the collector is built: ray.init (collector.backend=ray) sets its own handler
    with stop_on_sigterm() as stop:
        try:
            if progress.get("init_from") and progress["best_validation"] < 0:  # the start competes for best.pt
                validation_point()
            for step, batch in enumerate(collector):
                lr_factor = anneal_learning_rates(cfg, optimizers, progress["frames"])  # frames before this batch
                frames = batch.numel()
                progress["frames"] += frames
                bar.update(frames)
                ended = batch["next", "done"].reshape(-1)
                if ended.any():
                    recent = (recent + batch["next", "utilization"].reshape(-1)[ended].tolist())[-500:]
                    progress["episodes"] += int(ended.sum())
                metrics = learner.learn(batch, progress) or metrics
                collector.update_policy_weights_()
                elapsed = time.perf_counter() - started
                if step % cfg.logger.log_every == 0:
                    values = {**metrics, "train_utilization": sum(recent) / len(recent) if recent else 0.0,
                              "episodes": progress["episodes"], "updates": progress["updates"], "lr_factor": lr_factor,
                              "frames_per_s": progress["frames"] / elapsed,
                              "sampled_per_s": progress["sampled"] / elapsed}
                    for logger in loggers:
                        for key, value in values.items():
                            logger.log_scalar(key, value, step=progress["frames"])
                    log.info("frames %d  updates %d  train utilisation %.3f  %.0f frames/s", progress["frames"],
                             progress["updates"], values["train_utilization"], values["frames_per_s"])
                if progress["frames"] >= next_validation:
                    validation_point()
                    next_validation += every
                updates_since = progress["updates"] - last_checkpoint[0]
                minutes_since = (time.perf_counter() - last_checkpoint[1]) / 60
                if updates_since >= cfg.checkpoint.every_updates or minutes_since >= cfg.checkpoint.every_minutes:
                    checkpoint()
                    last_checkpoint = (progress["updates"], time.perf_counter())
                if stop.is_set():
                    break
        except (ValueError, FileNotFoundError, KeyError) as error:  # not bad input: the config was checked
            where = (f"checkpoint.pt keeps the run at {kept['frames']} frames" if kept["frames"] is not None
                     else "no checkpoint.pt was written before it")
            raise RuntimeError(f"training failed after {progress['frames']} frames ({type(error).__name__}: "
                               f"{error}); {where}") from error
        finally:
            bar.close()
            collector.shutdown()
        checkpoint()
    return "stopped" if stop.is_set() else "done"


def finish(cfg, run_dir: Path, actor, progress: dict, save) -> dict:
    """Final validation, ``best.pt``, ``final.pt`` and ``progress.json`` (also when a resumed
    run had collected every frame before it was interrupted)."""
    score = validate(actor, cfg)
    progress["final_validation"] = score
    if score > progress["best_validation"] or not (run_dir / "best.pt").exists():
        progress["best_validation"] = score
        save(run_dir / "best.pt")
    save(run_dir / "final.pt")
    save(run_dir / "checkpoint.pt")
    write_atomic(run_dir / "progress.json", json.dumps(progress, indent=2) + "\n")  # last: the mark of a finished run
    log.info("done: %d frames, %d updates, best validation %.4f", progress["frames"], progress["updates"],
             progress["best_validation"])
    return progress


def main() -> None:
    import hydra
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import DictConfig

    from binpack.evaluate import CONFIG_DIR, _check_overrides, check_job_overrides, work_in_launch_dir
    from binpack.factory import finish_loggers

    with exit_on_bad_input("binpack.train"):
        submitit = importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher")
        if "hydra/launcher=slurm" in sys.argv[1:] and submitit is None:
            raise ValueError("hydra/launcher=slurm needs Hydra's submitit launcher: install the 'cluster' extra "
                             "(pip install 'binpack[cluster]'; from a checkout: pip install -e '.[cluster]')")
        composed = _check_overrides(sys.argv[1:], "train")
        if composed is not None:
            check_run_options(composed)  # before Hydra makes the run folder

    @hydra.main(config_path=str(CONFIG_DIR), config_name="train", version_base="1.3")
    def app(cfg: DictConfig) -> None:
        work_in_launch_dir()
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        # the run's wandb run ends with the run, failed or not: Hydra's basic launcher runs the jobs
        # of a multirun one after another in this process, each must log into its own
        try:
            with exit_on_bad_input("binpack.train"):
                check_job_overrides(cfg, "train")  # a multirun's jobs too
                progress = train(cfg, run_dir)
        except BaseException:
            finish_loggers(exit_code=1)
            remove_unstarted_run(run_dir)
            raise
        finish_loggers()
        print(json.dumps(progress, indent=2))
        if cfg.final_evaluation.num_sequences > 0:
            from binpack.evaluate import evaluate, markdown_table, write_evaluation

            with exit_on_bad_input("binpack.train"):
                summary, records = evaluate(
                    str(run_dir / "best.pt"), env_kwargs(cfg.env), test_file(cfg.env),
                    num_sequences=cfg.final_evaluation.num_sequences,
                    latency_decisions=cfg.final_evaluation.latency_decisions, progress=False,
                )
            write_evaluation(run_dir / "evaluation", summary, records)
            print(markdown_table(summary))

    app()


if __name__ == "__main__":
    main()
