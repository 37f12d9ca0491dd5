"""Heuristic baselines as batched TensorDict policies (read the env's tensordict, write ``action``).

Example:
    >>> from binpack.envs import PackingEnv
    >>> from binpack.heuristics import HEURISTICS, make_heuristic
    >>> sorted(HEURISTICS)
    ['best_fit', 'boundary_rule', 'dbl', 'first_fit', 'hm', 'lsah', 'macs', 'online_bph', 'random']
    >>> env = PackingEnv(batch_size=4, items="cut2", orientations=2, support="zhao")
    >>> make_heuristic("online_bph", env)(env.reset())["action"].shape
    torch.Size([4])
"""

from binpack.heuristics.base import Heuristic, Placements, item_types_of
from binpack.heuristics.ems import LSAH, MACS, BoundaryRule, OnlineBPH, Spaces, empty_maximal_spaces
from binpack.heuristics.grid import BestFit, DeepestBottomLeft, FirstFit, HeightMapMinimization, RandomFeasible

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
    )
}


def make_heuristic(name: str, env, **kwargs) -> Heuristic:
    """The heuristic called ``name`` (see ``HEURISTICS``), built for ``env``."""
    if name not in HEURISTICS:
        raise ValueError(f"unknown heuristic {name!r}; expected one of {sorted(HEURISTICS)}")
    return HEURISTICS[name].from_env(env, **kwargs)


__all__ = [
    "HEURISTICS",
    "LSAH",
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
    "item_types_of",
    "make_heuristic",
]
