"""The env config: which :class:`~binpack.envs.PackingEnv` keywords a config sets, and what a
checkpoint records, adopts and must match.

:data:`ENV_CONFIG` is the one table: every ``conf/env`` key that reaches the env, with its
role for a trained policy. The lists the rest of binpack uses are derived from it:

* :data:`ENV_KEYS`: the keywords :func:`env_kwargs` passes on (all but the item source, which
  the caller chooses: training items, a test file, ...);
* :data:`SHAPE_KEYS` (role ``shape``): the networks' shapes depend on them, so a checkpoint
  cannot act in an env that differs (:func:`binpack.checkpoint.check_env_compatible`);
* :data:`TRAINED_KEYS` (``shape`` and ``rules``): the MDP a policy was trained in, which
  evaluating a checkpoint adopts unless the command line sets them
  (:func:`binpack.evaluate.trained_env`);
* :data:`RESUME_KEYS` (all but ``option``): what a resumed training run must not change
  (``binpack.train``).

Defaults are the constructor's: :func:`env_kwargs` passes only the keys a config holds.

Example:
    >>> env_kwargs({"dataset": "rs", "items": "rs", "container": [10, 10, 10], "orientations": 2,
    ...             "support_params": None, "test_file": "data/test/rs.npz"})
    {'container': (10, 10, 10), 'orientations': 2, 'support_params': None}
    >>> SHAPE_KEYS
    ('container', 'orientations', 'action_mode', 'num_candidates', 'lookahead')
    >>> [key for key in RESUME_KEYS if key not in TRAINED_KEYS]
    ['items', 'reward_scale']
"""

from __future__ import annotations

from typing import Any

from omegaconf import OmegaConf

# roles of the env keys, weakest tie to a trained policy last
SHAPE = "shape"  # the networks' shapes: a checkpoint must match
RULES = "rules"  # the MDP (support rule, weights, ...): evaluation adopts the checkpoint's
REWARD = "reward"  # what training optimised: a resume must keep it
DATA = "data"  # the item source: a resume must keep it; evaluation plays a test file instead
OPTION = "option"  # options of the item generators: free
ROLES = (SHAPE, RULES, REWARD, DATA, OPTION)

# key -> role, in PackingEnv's keyword order
ENV_CONFIG: dict[str, str] = {
    "container": SHAPE,
    "items": DATA,
    "orientations": SHAPE,
    "support": RULES,
    "support_params": RULES,
    "action_mode": SHAPE,
    "num_candidates": SHAPE,
    "lookahead": SHAPE,
    "weights": RULES,
    "load_order": RULES,
    "reward_scale": REWARD,
    "item_options": OPTION,
}


def keys_with(*roles: str) -> tuple[str, ...]:
    """The keys of :data:`ENV_CONFIG` with one of ``roles``, in table order.

    Example:
        >>> keys_with(REWARD, DATA)
        ('items', 'reward_scale')
    """
    unknown = sorted(set(roles) - set(ROLES))
    if unknown:
        raise ValueError(f"unknown roles {unknown}; expected some of {ROLES}")
    return tuple(key for key, role in ENV_CONFIG.items() if role in roles)


ENV_KEYS = keys_with(SHAPE, RULES, REWARD, OPTION)
SHAPE_KEYS = keys_with(SHAPE)
TRAINED_KEYS = keys_with(SHAPE, RULES)
RESUME_KEYS = keys_with(SHAPE, RULES, REWARD, DATA)


def plain(cfg: Any) -> Any:
    """An OmegaConf config as plain (resolved) dicts and lists; anything else as given."""
    return OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else cfg


def env_kwargs(env_cfg: Any) -> dict:
    """PackingEnv keywords from an ``env`` config (a mapping with ``conf/env`` keys): the
    :data:`ENV_KEYS` it holds, as plain data (``container`` a tuple); other keys (``items``,
    ``dataset``, ``test_file``) are left out, and so are absent ones (the env's defaults apply)."""
    cfg = dict(plain(env_cfg))
    kwargs = {key: cfg[key] for key in ENV_KEYS if key in cfg}
    if "container" in kwargs:
        kwargs["container"] = tuple(kwargs["container"])
    for key in ("support_params", "item_options"):
        if kwargs.get(key) is not None:
            kwargs[key] = dict(kwargs[key])
    return kwargs
