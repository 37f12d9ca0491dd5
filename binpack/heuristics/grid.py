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
from torch.nn import functional as F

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
    neighbouring column of height h, the overlap of [z, z + lz) with [0, h), which is
    min(h, z + lz) - min(h, z) (walls count as columns of height H). Columns are assumed solid,
    as the height map cannot show overhangs. Defined for placements inside the container.

    How it is fast: both parts are window sums of per-threshold planes -- the cells equal to
    each height v for the bottom, min(h, t) for each threshold t for the sides -- read from
    cumulative sums with a few gathers per placement, instead of a pass per footprint cell
    (the loop form is ``contact_area_reference`` in ``tests/reference.py``).
    """
    n, L, W = p.height_map.shape
    H = p.container[2]
    device = p.z.device
    heights = p.height_map.long()
    levels = torch.arange(H + 1, device=device).view(1, -1, 1, 1)
    # rows vary along x (…, L, 1), columns along y (…, 1, W): index sums stay small until the end
    x, y = p.grid("x"), p.grid("y")
    lx, ly, lz = p.lx, p.ly, p.lz
    z = p.z.clamp(0, H)
    top = (z + lz).clamp(max=H)

    def reader(table: torch.Tensor):
        """table[n, level, row, col] for level (N, O, L, W), row (…, L, 1), col (…, 1, W)."""
        _, levels_, rows, cols = table.shape
        flat = table.reshape(n, -1)
        offsets = {}

        def read(level: torch.Tensor, row: torch.Tensor, col: torch.Tensor) -> torch.Tensor:
            key = id(level)
            if key not in offsets:
                offsets[key] = level * (rows * cols)
            index = offsets[key] + row.clamp(0, rows - 1) * cols + col.clamp(0, cols - 1)
            return flat.gather(1, index.reshape(n, -1)).view(index.shape)

        return read

    x1, y1 = x + lx, y + ly
    # bottom: cells at height z in the footprint, from the integral image of (h == v) planes
    equal = reader(F.pad((heights.unsqueeze(1) == levels).int().cumsum(2).cumsum(3), (1, 0, 1, 0)))
    bottom = equal(z, x1, y1) - equal(z, x, y1) - equal(z, x1, y) + equal(z, x, y)
    # sides: sums of min(h, t) along the four neighbouring strips (walls at H), t = z + lz and z
    clamped = torch.minimum(F.pad(heights, (1, 1, 1, 1), value=H).unsqueeze(1), levels)
    along_y = reader(F.pad(clamped.cumsum(3), (1, 0)))  # [.., row, j] = sum of columns < j
    along_x = reader(F.pad(clamped.cumsum(2), (0, 0, 1, 0)))  # [.., i, col] = sum of rows < i
    sides = 0
    for level, sign in ((top, 1), (z, -1)):
        strips = 0
        for row in (x, x1 + 1):  # the columns before and after the box in x, over its y extent
            strips = strips + along_y(level, row, y1 + 1) - along_y(level, row, y + 1)
        for col in (y, y1 + 1):  # the rows before and after it in y, over its x extent
            strips = strips + along_x(level, x1 + 1, col) - along_x(level, x + 1, col)
        sides = sides + sign * strips
    return (bottom + sides).long()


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
