"""Heuristics that score every grid placement directly: DBL, HM, first fit, best fit, random.

Example:
    >>> from binpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=3, items="cut1", orientations=2, support="zhao")
    >>> td = HeightMapMinimization.from_env(env)(env.reset())
    >>> td["action"].shape
    torch.Size([3])
"""

from __future__ import annotations

import torch

from binpack.heuristics.base import Heuristic, Placements


def lookup(padded: torch.Tensor, x: torch.Tensor, y: torch.Tensor, shape: torch.Size) -> torch.Tensor:
    """``padded[n, x, y]`` for index grids ``x``, ``y`` broadcastable to ``shape`` (N, O, L, W)."""
    n, rows, cols = padded.shape
    index = (x.clamp(0, rows - 1) * cols + y.clamp(0, cols - 1)).expand(shape).reshape(n, -1)
    return padded.reshape(n, -1).gather(1, index).view(shape)


def footprint_sum(height_map: torch.Tensor, p: Placements) -> torch.Tensor:
    """Sum of the height map over each placement's footprint, (N, O, L, W)."""
    n, L, W = height_map.shape
    integral = torch.zeros(n, L + 1, W + 1, dtype=torch.long, device=height_map.device)
    integral[:, 1:, 1:] = height_map.long().cumsum(1).cumsum(2)
    x, y = p.grid("x"), p.grid("y")
    x1, y1 = x + p.lx, y + p.ly
    shape = p.shape
    return (
        lookup(integral, x1, y1, shape)
        - lookup(integral, x, y1, shape)
        - lookup(integral, x1, y, shape)
        + lookup(integral, x, y, shape)
    )


def contact_area(p: Placements) -> torch.Tensor:
    """Unit faces of the placed box touching the floor, walls or boxes below and beside it.

    Bottom: footprint cells at the resting height (all of them on the floor). Sides: for each
    neighbouring column, the overlap of [z, z + lz) with [0, column height) (walls count as
    columns of height H). Columns are assumed solid, as the height map cannot show overhangs.
    """
    n, L, W = p.height_map.shape
    H = p.container[2]
    padded = torch.full((n, L + 2, W + 2), H, dtype=torch.long, device=p.z.device)
    padded[:, 1:-1, 1:-1] = p.height_map
    x, y, z = p.grid("x"), p.grid("y"), p.z
    lx, ly, lz = p.lx, p.ly, p.lz
    shape = p.shape
    max_side = int(p.sizes[..., :2].max())
    contact = torch.zeros(shape, dtype=torch.long, device=z.device)
    for d in range(max_side):
        along_y, along_x = d < ly, d < lx
        for dx in range(max_side):
            inside = along_y & (dx < lx)
            contact += inside * (lookup(padded, x + 1 + dx, y + 1 + d, shape) == z)
        for column in (x, x + lx + 1):
            contact += along_y * (lookup(padded, column, y + 1 + d, shape) - z).clamp(min=0).minimum(lz)
        for row in (y, y + ly + 1):
            contact += along_x * (lookup(padded, x + 1 + d, row, shape) - z).clamp(min=0).minimum(lz)
    return contact


class DeepestBottomLeft(Heuristic):
    """DBL, deepest-bottom-left: the lowest z, then the lowest x, then the lowest y
    (the classic bottom-left rule of Baker, Coffman & Rivest 1980, in 3D as in Zhao et al. 2021)."""

    name = "dbl"

    def score(self, p: Placements) -> torch.Tensor:
        return torch.zeros(p.shape, device=p.z.device)


class HeightMapMinimization(Heuristic):
    """HM (Wang & Hauser 2019, "Stable bin packing of non-convex 3D objects with a robot
    manipulator"): minimise the sum of the resulting height map; ties to the lowest x + y."""

    name = "hm"

    def score(self, p: Placements) -> torch.Tensor:
        area = (p.lx * p.ly).expand(p.shape)
        increase = area * (p.z + p.lz) - footprint_sum(p.height_map, p)
        L, W, _ = p.container
        return increase + (p.grid("x") + p.grid("y")) / (2 * (L + W))


class FirstFit(Heuristic):
    """First fit: the first feasible placement in action order (orientation, x, y)."""

    name = "first_fit"

    def score(self, p: Placements) -> torch.Tensor:
        _, num_orient, L, W = p.shape
        return ((p.grid("o") * L + p.grid("x")) * W + p.grid("y")).expand(p.shape).double()


class BestFit(Heuristic):
    """Best fit by contact: the placement whose box touches the most floor, wall and box
    surface (cf. the maximum-touching-perimeter rule of Lodi, Martello & Vigo 1999, in 3D)."""

    name = "best_fit"

    def score(self, p: Placements) -> torch.Tensor:
        return -contact_area(p).double()


class RandomFeasible(Heuristic):
    """A uniformly random feasible placement (seeded)."""

    name = "random"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.generator = torch.Generator().manual_seed(self.seed)

    def score(self, p: Placements) -> torch.Tensor:
        return torch.rand(p.shape, generator=self.generator, dtype=torch.float64).to(p.z.device)
