"""Heuristic baselines as batched TensorDict policies (read the env's tensordict, write ``action``).

A rule of one's own needs no change here: subclass :class:`Heuristic` (its ``score``), and name
it by import path, ``"package.module:ClassName"``, wherever a heuristic's name goes
(:func:`make_heuristic`, ``policy=`` of ``binpack.evaluate``, ``policies=`` of ``binpack.compare``;
the module must be importable, e.g. on ``PYTHONPATH``).

Example:
    >>> from binpack.envs import PackingEnv
    >>> from binpack.heuristics import HEURISTICS, make_heuristic
    >>> sorted(HEURISTICS)
    ['best_fit', 'boundary_rule', 'dbl', 'first_fit', 'hm', 'lookahead', 'lsah', 'macs', 'online_bph', 'random']
    >>> env = PackingEnv(batch_size=4, items="cut2", orientations=2, support="zhao")
    >>> make_heuristic("online_bph", env)(env.reset())["action"].shape
    torch.Size([4])
"""

import inspect

from binpack.checks import class_from_path, is_import_path
from binpack.heuristics.base import Heuristic, Placements, item_types_of
from binpack.heuristics.ems import LSAH, MACS, BoundaryRule, OnlineBPH, Spaces, empty_maximal_spaces
from binpack.heuristics.grid import BestFit, DeepestBottomLeft, FirstFit, HeightMapMinimization, RandomFeasible
from binpack.heuristics.lookahead import LookaheadBestFit

HEURISTICS = {
    cls.name: cls
    for cls in (
        DeepestBottomLeft,
        HeightMapMinimization,
        OnlineBPH,
        BoundaryRule,
        LSAH,
        MACS,
        BestFit,
        FirstFit,
        RandomFeasible,
        LookaheadBestFit,
    )
}


def is_heuristic_spec(spec: str) -> bool:
    """Whether ``spec`` names a heuristic: one of ``HEURISTICS``, or an import path
    ``"module:Class"`` (which :func:`heuristic_class` then imports and checks).

    >>> is_heuristic_spec("best_fit"), is_heuristic_spec("mypackage.rules:LowestFirst"), is_heuristic_spec("a.pt")
    (True, True, False)
    """
    return spec in HEURISTICS or is_import_path(spec)


def heuristic_class(spec: str) -> type[Heuristic]:
    """The :class:`Heuristic` subclass ``spec`` names (see :func:`is_heuristic_spec`)."""
    if spec in HEURISTICS:
        return HEURISTICS[spec]
    if not is_heuristic_spec(spec):
        raise ValueError(f"unknown heuristic {spec!r}; expected one of {sorted(HEURISTICS)} or 'module:Class'")
    return class_from_path(spec, Heuristic, "heuristic")


def make_heuristic(name: str, env, **kwargs) -> Heuristic:
    """The heuristic ``name`` names (one of ``HEURISTICS``, or ``"module:Class"``), built for ``env``."""
    cls = heuristic_class(name)
    accepted = heuristic_options(name)
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ValueError(f"unknown options {unknown} for heuristic {name!r}; it takes {sorted(accepted) or 'none'}")
    return cls.from_env(env, **kwargs)


# arguments of Heuristic.__init__ that from_env fills from the env
_FROM_ENV = {"container", "orientations", "action_mode", "item_types", "side_range", "num_candidates"}


def heuristic_options(name: str) -> tuple[str, ...]:
    """The keyword options heuristic ``name`` takes (besides what it reads from the env)."""
    names: list[str] = []
    for cls in heuristic_class(name).__mro__:
        init = cls.__dict__.get("__init__")
        if init is None:
            continue
        parameters = list(inspect.signature(init).parameters.values())[1:]
        names += [p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        if cls is Heuristic or not any(p.kind == p.VAR_KEYWORD for p in parameters):
            break
    return tuple(n for n in dict.fromkeys(names) if n not in _FROM_ENV)


__all__ = [
    "HEURISTICS",
    "LSAH",
    "LookaheadBestFit",
    "MACS",
    "BestFit",
    "BoundaryRule",
    "DeepestBottomLeft",
    "FirstFit",
    "Heuristic",
    "HeightMapMinimization",
    "OnlineBPH",
    "Placements",
    "RandomFeasible",
    "Spaces",
    "empty_maximal_spaces",
    "heuristic_class",
    "heuristic_options",
    "is_heuristic_spec",
    "item_types_of",
    "make_heuristic",
]
