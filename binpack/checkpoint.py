"""Checkpoints: weights + config + optimiser state, written atomically, loadable as a policy.

A checkpoint is a ``torch.save`` dict of plain data (loaded with ``weights_only=True``) with
``format`` (``"binpack-checkpoint/2"``), ``env`` (the env keywords it was trained for),
``agent`` (the agent config, its critic kind included), ``config`` (the whole resolved training
config), ``actor`` (the logits module's) and ``critic`` state dicts, and for resuming ``loss``
(target critics, temperature), ``optimizers``, ``progress`` (frames, updates, best
validation, wall time) and ``rng`` (torch's RNG states: ``cpu``, and ``cuda`` once a GPU is in
use), and optionally ``afterstate`` (a fitted
:class:`~binpack.modules.afterstate.AfterstateValue` for the search: ``config``, ``weights``,
``fit``; or an ensemble's ``members``, each ``config`` and ``weights``, and ``fit``;
:func:`with_afterstate`). :func:`export` drops the resume-only parts for shipping.

Example:
    >>> import tempfile, pathlib
    >>> from binpack.envs import PackingEnv
    >>> from binpack.factory import agent_dims, build_agent
    >>> env = PackingEnv(batch_size=1, container=(4, 4, 4), items=[[[2, 2, 2]]], orientations=1)
    >>> agent = {"name": "categorical", "channels": [8], "embedding": 16, "hidden": 16, "mask_predictor": False}
    >>> actor, critic = build_agent(agent, agent_dims(env))
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "tiny.pt"
    >>> save_checkpoint(path, env_config={"container": [4, 4, 4], "orientations": 1, "action_mode": "grid",
    ...     "num_candidates": 64, "lookahead": 1}, agent=agent, config={}, actor=actor, critic=critic)
    >>> policy_from_checkpoint(path, env)(env.reset())["action"].shape
    torch.Size([1])
    >>> type(agent_from_checkpoint(path, env)[1]).__name__  # the actor and its critic
    'TwinQCritic'
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import torch

from binpack.config import SHAPE_KEYS  # env keywords a policy's networks depend on: a mismatch cannot be evaluated
from binpack.io import check_output_file, save_torch
from binpack.modules.policy import logits_module_of
from binpack.modules.search import CriticLookahead

FORMAT = "binpack-checkpoint/2"  # 2: actor weights are the logits module's; plain data only
# what every checkpoint holds (each a mapping)
REQUIRED_ENTRIES = ("env", "agent", "actor", "critic")


class CheckpointError(ValueError):
    """A checkpoint file is missing, malformed, or built for another env."""


def save_checkpoint(path, *, env_config, agent, config, actor, critic, loss=None, optimizers=None, progress=None,
                    rng=None, afterstate: dict | None = None) -> None:
    """Write a checkpoint through a temporary file (never a half-written one)."""
    payload = {
        "format": FORMAT,
        "env": dict(env_config),
        "agent": dict(agent),
        "config": config,
        "actor": _weights(actor).state_dict(),
        "critic": critic.state_dict(),
    }
    if loss is not None:
        payload["loss"] = loss.state_dict()
    if optimizers is not None:
        payload["optimizers"] = {name: opt.state_dict() for name, opt in optimizers.items()}
    if progress is not None:
        payload["progress"] = dict(progress)
    if rng is not None:
        payload["rng"] = rng
    if afterstate is not None:
        payload["afterstate"] = afterstate
    save_torch(path, payload)


def load_checkpoint(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    _check_archive(path)
    try:
        # weights_only: a checkpoint is plain data (tensors, dicts, lists, numbers, strings);
        # unpickling arbitrary objects would run whatever code a crafted file carries
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(error).__name__}: {error})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} checkpoint")
    for key in REQUIRED_ENTRIES:
        if key not in payload:
            raise CheckpointError(f"{path}: the checkpoint has no {key!r} entry")
        if not isinstance(payload[key], dict):
            kind = type(payload[key]).__name__
            raise CheckpointError(f"{path}: the checkpoint's {key!r} entry is a {kind}, not a mapping")
    for key in ("actor", "critic"):
        if not payload[key]:
            raise CheckpointError(f"{path}: the checkpoint's {key!r} state dict is empty (no weights)")
        _check_finite(payload[key], f"the checkpoint's {key}", path)
    return payload


def _check_finite(weights: dict, owner: str, path) -> None:
    for name, value in weights.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not torch.isfinite(value).all():
            raise CheckpointError(f"{path}: {owner} weight {name!r} is not finite (NaN or inf)")


def _check_archive(path: Path) -> None:
    """torch.load does not check the zip archive's CRC-32s, so bytes changed inside the weights
    would load as other weights: check them first (torch's legacy non-zip files have none)."""
    if not zipfile.is_zipfile(path):
        return
    try:
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as error:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(error).__name__}: {error})") from None
    if damaged is not None:
        raise CheckpointError(f"{path}: the file is damaged (its record {damaged!r} fails its CRC-32 check)")


def check_env_compatible(payload: dict, env, path="checkpoint") -> None:
    """Raise :class:`CheckpointError` when ``env`` differs in a way the networks depend on."""
    trained = payload.get("env")
    if not isinstance(trained, dict):
        raise CheckpointError(f"{path}: the checkpoint has no 'env' settings")
    current = {
        "container": list(env.container),
        "orientations": env.num_orientations,
        "action_mode": env.action_mode,
        "num_candidates": env.num_candidates,
        "lookahead": env.lookahead,
    }
    for key in SHAPE_KEYS:
        if key == "num_candidates" and current["action_mode"] != "candidates":
            continue
        if key not in trained:
            raise CheckpointError(f"{path}: the checkpoint's env settings lack {key!r}")
        want = trained[key]
        if key == "container":
            try:
                want = list(want)
            except TypeError:
                raise CheckpointError(f"{path}: the checkpoint's env container {want!r} is not a list") from None
        if want != current[key]:
            raise CheckpointError(f"{path}: built for {key}={want}, but the env has {key}={current[key]}")


# the diffusion block's options that change how a trained chain acts, not its networks
ACTING_OPTIONS = ("sampler", "sample_steps", "eta", "acting_noise", "guidance_scale", "best_of")
# next_candidates: Q critics only; afterstate (true): the checkpoint's fitted AfterstateValue in place of the probes
SEARCH_OPTIONS = ("top_k", "samples", "next_candidates", "seed", "actor_weight", "afterstate")


def policy_from_checkpoint(path, env, search: dict | None = None, **overrides):
    """The trained actor of a checkpoint, ready for ``env``. ``overrides`` replace fields of
    the agent's ``diffusion`` block (e.g. ``sampler="ddim", sample_steps=5, guidance_scale=1``).
    ``search`` (``{"top_k": 2, "samples": 4}``) wraps actor and critic in decision-time search
    (:class:`~binpack.modules.search.CriticLookahead`, with the reward scale and discount the
    critic was trained with)."""
    if search is not None:
        if not isinstance(search, dict):
            raise CheckpointError(f"search options must be a mapping of {list(SEARCH_OPTIONS)}, got {search!r}")
        unknown = sorted(set(search) - set(SEARCH_OPTIONS))
        if unknown:
            raise CheckpointError(f"unknown search options {unknown}; expected some of {list(SEARCH_OPTIONS)}")
    payload, actor, critic = _trained_agent(path, env, overrides)
    if search is not None:
        trained = payload.get("config", {})
        gamma = trained.get("loss", {}).get("gamma", 0.99)
        search = dict(search)
        if search.pop("afterstate", False):
            search["afterstate"] = afterstate_from_payload(payload, path)
        try:
            return CriticLookahead.from_env(env, actor, critic, reward_scale=payload["env"].get("reward_scale", 1.0),
                                            gamma=gamma, **search).eval()
        except ValueError as error:
            raise CheckpointError(f"{path}: {error}") from None
    return actor


def agent_from_checkpoint(path, env, **overrides):
    """The trained actor and its critic of a checkpoint, both in eval mode, for ``env``
    (``overrides`` as for :func:`policy_from_checkpoint`; example in the module docstring)."""
    _, actor, critic = _trained_agent(path, env, overrides)
    return actor, critic


def _trained_agent(path, env, overrides: dict):
    """(payload, actor, critic) of a checkpoint, checked against ``env``, weights loaded, eval mode."""
    from binpack.factory import agent_dims, build_agent

    payload = load_checkpoint(path)
    check_env_compatible(payload, env, path)
    agent = dict(payload["agent"])
    if overrides:
        if agent.get("name") != "diffusion":
            raise CheckpointError(f"{path}: options {sorted(overrides)} apply to diffusion agents only")
        # the chain used to act; the schedule's T (``steps``) is the trained networks' own
        unknown = set(overrides) - set(ACTING_OPTIONS)
        if unknown:
            raise CheckpointError(f"unknown policy options {sorted(unknown)}")
        agent["diffusion"] = {**agent.get("diffusion", {}), **overrides}
    try:
        actor, critic = build_agent(agent, agent_dims(env))
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"{path}: cannot build its agent {agent.get('name')!r} ({_one_line(error)})") from None
    for name, module in (("actor", _weights(actor)), ("critic", critic)):
        try:
            module.load_state_dict(payload[name])
        except (RuntimeError, KeyError, TypeError, ValueError) as error:
            problem = _one_line(error)
            raise CheckpointError(f"{path}: its {name} weights do not fit its agent config ({problem})") from None
    return payload, actor.eval(), critic.eval()


def afterstate_from_payload(payload: dict, path="checkpoint"):
    """The afterstate value a checkpoint carries, in eval mode: its ``afterstate`` entry's
    :class:`~binpack.modules.afterstate.AfterstateValue` (``config``, ``weights``, ``fit``), or the
    :class:`~binpack.modules.afterstate.AfterstateEnsemble` of its ``members`` (each ``config``
    and ``weights``; one ``fit``)."""
    from binpack.modules.afterstate import AfterstateEnsemble, AfterstateValue

    entry = payload.get("afterstate")
    members = entry.get("members", [entry]) if isinstance(entry, dict) else None
    if not members or not all(isinstance(m, dict) and isinstance(m.get("weights"), dict) for m in members):
        raise CheckpointError(f"{path}: the checkpoint has no afterstate value network (search option afterstate); "
                              "fit one with experiments/afterstate_fit.py (in the binpack repository)")
    modules = []
    for member in members:
        _check_finite(member["weights"], "its afterstate value network's", path)
        try:
            module = AfterstateValue(**member["config"])
            module.load_state_dict(member["weights"])
        except (RuntimeError, KeyError, TypeError, ValueError) as error:
            raise CheckpointError(f"{path}: its afterstate value network does not load ({_one_line(error)})") from None
        if list(module.container) != list(payload["env"].get("container", [])):
            raise CheckpointError(f"{path}: its afterstate value network was built for container "
                                  f"{module.container}, the agent for {payload['env'].get('container')}")
        modules.append(module)
    return (modules[0] if "members" not in entry else AfterstateEnsemble(modules)).eval()


def with_afterstate(source, target, afterstate, fit: dict) -> None:
    """Write ``target``: checkpoint ``source`` plus the ``afterstate`` entry for ``afterstate``
    (an :class:`~binpack.modules.afterstate.AfterstateValue` or
    :class:`~binpack.modules.afterstate.AfterstateEnsemble`) and ``fit``, what it was fitted on."""
    from binpack.modules.afterstate import AfterstateEnsemble

    def network(value):
        return {"config": value.config(), "weights": value.state_dict()}

    payload = load_checkpoint(source)
    if isinstance(afterstate, AfterstateEnsemble):
        payload["afterstate"] = {"members": [network(m) for m in afterstate.members], "fit": dict(fit)}
    else:
        payload["afterstate"] = {**network(afterstate), "fit": dict(fit)}
    save_torch(target, payload)


def _weights(actor):
    """The module whose state dict a checkpoint stores as ``actor``: the logits module of a
    binpack actor (so the file does not depend on the ``ProbabilisticActor`` wrapping)."""
    return actor if isinstance(actor, _StateDict) else logits_module_of(actor)


def _one_line(error: BaseException, limit: int = 300) -> str:
    """An exception's message on one line, shortened to ``limit`` characters."""
    text = " ".join(str(error).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def export(source, target, half: bool = True) -> None:
    """Copy a checkpoint without its resume-only parts (optimisers, target critics), with
    the weights stored in float16 when ``half`` (loading casts them back to float32)."""
    try:
        check_output_file(target, "export target")
    except ValueError as error:
        raise CheckpointError(str(error)) from None
    payload = load_checkpoint(source)

    def shrink(state: dict) -> dict:
        return {k: v.half() if half and v.is_floating_point() else v for k, v in state.items()}

    save_checkpoint(
        target,
        env_config=payload["env"],
        agent=payload["agent"],
        config=payload["config"],
        actor=_StateDict(shrink(payload["actor"])),
        critic=_StateDict(shrink(payload["critic"])),
        progress=payload.get("progress"),
        afterstate=payload.get("afterstate"),
    )


class _StateDict:
    def __init__(self, state):
        self.state = state

    def state_dict(self):
        return self.state
