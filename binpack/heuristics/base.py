"""The common machinery of heuristic policies.

A heuristic scores every grid placement (o, x, y) of the current item, lower is better, and
takes the best feasible one. It reads the env's tensordict (``height_map``, ``item``,
``action_mask``; in ``candidates`` mode ``candidates``) and writes ``action``; every env of
the batch is scored at once. In ``candidates`` mode it takes the best-scoring candidate.
Ties, and placements a heuristic has no opinion on (e.g. not at an empty-maximal-space
corner), fall back to deepest-bottom-left order, so the chosen action is always feasible.

Example:
    >>> from binpack.envs import PackingEnv
    >>> from binpack.heuristics import make_heuristic
    >>> env = PackingEnv(batch_size=2, items="rs", orientations=6, support="com")
    >>> policy = make_heuristic("dbl", env)
    >>> td = policy(env.reset())
    >>> bool(td["action_mask"].gather(1, td["action"].unsqueeze(1)).all())
    True
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from tensordict import TensorDictBase

from binpack.batched import EnvShape, PackingModule
from binpack.checks import require_int
from binpack.envs import PackingEnv
from binpack.envs.geometry import FeasibilityKernel, oriented_sizes
from binpack.envs.packing import num_actions


@dataclass
class Placements:
    """Everything a scoring function may need about the grid placements of a batch.

    ``height_map`` (N, L, W) long; ``sizes`` (N, O, 3) oriented sizes; ``z`` (N, O, L, W)
    resting heights; ``mask`` (N, O, L, W) feasibility; ``x``, ``y``, ``o`` broadcastable
    index grids; ``container`` (L, W, H).
    """

    height_map: torch.Tensor
    sizes: torch.Tensor
    z: torch.Tensor
    mask: torch.Tensor
    container: tuple[int, int, int]

    @property
    def shape(self) -> torch.Size:
        return self.z.shape

    @property
    def lx(self) -> torch.Tensor:
        return self.sizes[..., 0, None, None]

    @property
    def ly(self) -> torch.Tensor:
        return self.sizes[..., 1, None, None]

    @property
    def lz(self) -> torch.Tensor:
        return self.sizes[..., 2, None, None]

    def grid(self, dim: str) -> torch.Tensor:
        """Index grids broadcastable to (N, O, L, W): ``"o"``, ``"x"`` or ``"y"``."""
        _, num_orient, L, W = self.z.shape
        device = self.z.device
        if dim == "o":
            return torch.arange(num_orient, device=device).view(1, num_orient, 1, 1)
        if dim == "x":
            return torch.arange(L, device=device).view(1, 1, L, 1)
        return torch.arange(W, device=device).view(1, 1, 1, W)

    def dbl_key(self) -> torch.Tensor:
        """Deepest-bottom-left order: z, then x, then y, then orientation (float64, exact)."""
        _, num_orient, L, W = self.z.shape
        return (((self.z.double() * L + self.grid("x")) * W + self.grid("y")) * num_orient + self.grid("o"))


class Heuristic(PackingModule):
    """Base class: subclasses implement :meth:`score` (N, O, L, W), lower is better. Any
    leading batch shape; a tensordict of another env shape fails with the mismatch named.

    Args:
        container, orientations: the env's.
        action_mode: ``"grid"`` or ``"candidates"``; num_candidates: K in candidates mode
            (None: any).
        item_types: (T, 3) sizes of the item types of the source (used by some rules).
        side_range: (min, max) of every item side (default 1 .. the largest container side).
        seed: for randomised heuristics.
    """

    name = "heuristic"

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        item_types: torch.Tensor | None = None,
        side_range: tuple[int, int] | None = None,
        seed: int = 0,
        num_candidates: int | None = None,
    ) -> None:
        super().__init__()
        self.container = tuple(int(v) for v in container)
        self.orientations = orientations
        self.action_mode = action_mode
        actions = num_actions(self.container, orientations, action_mode, num_candidates)
        self.env_shape = EnvShape(self.container, orientations, action_mode, actions, lookahead=None)
        self.in_keys = ["height_map", "item", "action_mask"] + (["candidates"] if action_mode == "candidates" else [])
        self.out_keys = ["action"]
        self.item_types = item_types
        self.seed = require_int("heuristic option seed", seed, minimum=0)  # as the env checks its own seed
        side_range = side_range or (1, max(self.container))
        self._resting = FeasibilityKernel(self.container, orientations, "none", side_range=side_range)

    @classmethod
    def from_env(cls, env, **kwargs) -> "Heuristic":
        """Build for ``env`` (a :class:`~binpack.envs.PackingEnv`)."""
        if not isinstance(env, PackingEnv):
            raise TypeError(f"{cls.__name__} is built for a binpack PackingEnv, got {type(env).__name__}: for a "
                            "SerialEnv or ParallelEnv of PackingEnvs, build it for one of its envs (they share the "
                            "settings) and run it on the batched env's tensordicts")
        return cls(
            env.container,
            env.num_orientations,
            env.action_mode,
            item_types=item_types_of(env.source),
            side_range=env.source.side_range,
            num_candidates=env.num_candidates if env.action_mode == "candidates" else None,
            **kwargs,
        )

    def score(self, placements: Placements) -> torch.Tensor:
        raise NotImplementedError

    def placements(self, tensordict: TensorDictBase) -> Placements:
        height_map = tensordict["height_map"]
        sizes = oriented_sizes(tensordict["item"], self.orientations)
        _, z = self._resting(height_map, sizes)
        z = z.long()
        n = height_map.shape[0]
        L, W, _ = self.container
        if self.action_mode == "grid":
            mask = tensordict["action_mask"].view(n, self.orientations, L, W)
        else:
            grid_action, valid = self._candidate_actions(tensordict, sizes)
            # the valid candidates' cells only: a padding candidate reads as grid action 0, and
            # scattering its False would hide a feasible placement at the origin
            flat = torch.zeros(n, z[0].numel() + 1, dtype=torch.bool, device=z.device)
            flat.scatter_(1, torch.where(valid, grid_action, flat.shape[1] - 1), True)
            mask = flat[:, :-1].view_as(z)
        return Placements(height_map.long(), sizes, z, mask, self.container)

    def _candidate_actions(self, tensordict: TensorDictBase, sizes: torch.Tensor):
        """Grid action (N, K) of each candidate (the first orientation with its sizes)."""
        features = tensordict["candidates"]
        L, W, _ = self.container
        same = (features[..., None, 3:6] == sizes[:, None, :, :]).all(-1)  # (N, K, O)
        orientation = same.int().argmax(-1)
        grid_action = orientation * (L * W) + features[..., 0] * W + features[..., 1]
        return grid_action, tensordict["action_mask"] & same.any(-1)

    def compute(self, tensordict: TensorDictBase) -> dict[str, torch.Tensor]:
        placements = self.placements(tensordict)
        n = placements.z.shape[0]
        score = self.score(placements)
        name = type(self).__name__
        if not isinstance(score, torch.Tensor) or not _broadcasts_to(score.shape, placements.shape):
            got = tuple(score.shape) if isinstance(score, torch.Tensor) else type(score).__name__
            raise ValueError(f"{name}.score returned {got}; it must score every placement: a tensor of the "
                             f"placements' shape {tuple(placements.shape)} (N, orientations, L, W) or one that "
                             f"broadcasts to it")
        score = score.double().expand(placements.shape).reshape(n, -1)
        dbl = placements.dbl_key().expand(placements.shape).reshape(n, -1)
        if self.action_mode == "grid":
            feasible = placements.mask.view(n, -1)
        else:
            grid_action, feasible = self._candidate_actions(tensordict, placements.sizes)
            score, dbl = score.gather(1, grid_action), dbl.gather(1, grid_action)
        if torch.isnan(score[feasible]).any():  # NaN ties with nothing: the choice would be action 0, infeasible
            raise ValueError(f"{name}.score is NaN at a feasible placement (a 0/0 in the rule?); scores must be "
                             "numbers wherever the placement is feasible")
        return {"action": _best(score, dbl, feasible)}


def _broadcasts_to(shape: torch.Size, target: torch.Size) -> bool:
    try:
        return torch.broadcast_shapes(shape, target) == target
    except RuntimeError:
        return False


def _best(score: torch.Tensor, tie_break: torch.Tensor, feasible: torch.Tensor) -> torch.Tensor:
    """Per row, the feasible entry of lowest score; ties (relative 1e-9) by lowest tie_break."""
    score = torch.where(feasible, score, torch.inf)
    best = score.min(1, keepdim=True).values
    tied = feasible & (score <= best + 1e-9 * best.abs().clamp(min=1.0))
    return torch.where(tied, tie_break, torch.inf).argmin(1)


def item_types_of(source) -> torch.Tensor:
    """(T, 3) distinct item sizes a source can emit (best effort: RS types, CUT ranges, file items)."""
    types = getattr(source, "size_types", None)
    if types is not None:
        return types
    items = getattr(source, "items", None)
    if items is not None:
        flat = items.reshape(-1, 3)
        return flat[(flat > 0).all(1)].unique(dim=0)
    return all_item_types(source.side_range)


def all_item_types(side_range: tuple[int, int]) -> torch.Tensor:
    """(T, 3) every size with sides in ``side_range`` (inclusive)."""
    low, high = side_range
    sides = torch.arange(low, high + 1)
    return torch.cartesian_prod(sides, sides, sides)


def probe_items(item_types: torch.Tensor, samples: int, seed: int) -> torch.Tensor:
    """(min(samples, T), 3) int64: a fixed, seeded draw of item types, the search policies'
    stand-ins for the unseen next item (the same draw whatever the batch)."""
    draw = torch.randperm(len(item_types), generator=torch.Generator().manual_seed(seed))[:samples]
    return item_types[draw].long().clone()
