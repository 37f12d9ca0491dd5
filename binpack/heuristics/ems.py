"""Empty maximal spaces of a height map, and the heuristics built on them: OnlineBPH, BR,
LSAH and MACS.

Above a height map the free space is {(x, y, z): z >= h(x, y)}. An *empty maximal space*
(EMS) is a box [x0, x1) x [y0, y1) x [z0, H) inside it that cannot grow: z0 is the max of h
over the rectangle, and extending the rectangle by one row or column on any side either
leaves the container or meets a cell higher than z0. All rectangles of every env are examined
at once from running window maxima; no loop over envs or cells.

Each heuristic scores placements of the item with its front-left-bottom corner at an EMS
corner (x0, y0); other placements are fallbacks in deepest-bottom-left order.

Example:
    >>> import torch
    >>> hmap = torch.tensor([[[2, 0], [0, 0]]])
    >>> ems = empty_maximal_spaces(hmap, height=3)
    >>> sorted(ems.boxes()[0])
    [(0, 0, 2, 2, 2, 3), (0, 1, 0, 2, 2, 3), (1, 0, 0, 2, 2, 3)]
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from binpack.heuristics.base import Heuristic, Placements

NO_OPINION = 1e12  # score of placements a heuristic does not rank (DBL order decides among them)


@dataclass
class Spaces:
    """EMSs of a batch, ``E`` slots per env: corners and level (N, E) long, ``valid`` (N, E)."""

    x0: torch.Tensor
    y0: torch.Tensor
    x1: torch.Tensor
    y1: torch.Tensor
    z0: torch.Tensor
    valid: torch.Tensor
    height: int

    def boxes(self) -> list[list[tuple[int, int, int, int, int, int]]]:
        """Per env, the valid EMSs as (x0, y0, z0, x1, y1, H)."""
        out = []
        for n in range(self.valid.shape[0]):
            keep = self.valid[n].nonzero().squeeze(1).tolist()
            out.append(
                [(int(self.x0[n, e]), int(self.y0[n, e]), int(self.z0[n, e]), int(self.x1[n, e]), int(self.y1[n, e]),
                  self.height) for e in keep]
            )
        return out

    @property
    def dx(self) -> torch.Tensor:
        return self.x1 - self.x0

    @property
    def dy(self) -> torch.Tensor:
        return self.y1 - self.y0

    @property
    def dz(self) -> torch.Tensor:
        return self.height - self.z0


def _rectangles(L: int, W: int, device) -> tuple[torch.Tensor, ...]:
    """Every rectangle as (x0, kx, y0, ky) with sides kx + 1, ky + 1 inside the grid."""
    x0, kx, y0, ky = torch.meshgrid(
        torch.arange(L, device=device), torch.arange(L, device=device),
        torch.arange(W, device=device), torch.arange(W, device=device), indexing="ij",
    )
    inside = (x0 + kx < L) & (y0 + ky < W)
    return x0[inside], kx[inside], y0[inside], ky[inside]


def empty_maximal_spaces(height_map: torch.Tensor, height: int, limit: int | None = None) -> Spaces:
    """All EMSs of each height map (N, L, W); with ``limit``, the ``limit`` largest in area."""
    n, L, W = height_map.shape
    device = height_map.device
    dtype = torch.int8 if height < 120 else torch.int32
    wall = height + 1
    h = height_map.to(dtype)
    # row_max[n, x, y0, k] = max h[x, y0 : y0 + k + 1]; col_max[n, x0, k, y] likewise down x
    row_max = torch.full((n, L + 2, W, W), wall, dtype=dtype, device=device)
    col_max = torch.full((n, L, L, W + 2), wall, dtype=dtype, device=device)
    run = h
    row_max[:, 1 : L + 1, :, 0] = h
    for k in range(1, W):
        run = torch.maximum(run[:, :, :-1], h[:, :, k:])
        row_max[:, 1 : L + 1, : W - k, k] = run
    run = h
    col_max[:, :, 0, 1 : W + 1] = h
    for k in range(1, L):
        run = torch.maximum(run[:, :-1], h[:, k:])
        col_max[:, : L - k, k, 1 : W + 1] = run
    # rect_max[n, x0, kx, y0, ky] = max over rows x0 .. x0 + kx of row_max
    rows = row_max[:, 1 : L + 1]
    rect_max = torch.empty((n, L, L, W, W), dtype=dtype, device=device)
    run = rows
    rect_max[:, :, 0] = rows
    for k in range(1, L):
        run = torch.maximum(run[:, :-1], rows[:, k:])
        rect_max[:, : L - k, k] = run
    x0, kx, y0, ky = _rectangles(L, W, device)
    z0 = rect_max[:, x0, kx, y0, ky].long()
    left = row_max[:, x0, y0, ky]
    right = row_max[:, x0 + kx + 2, y0, ky]
    back = col_max[:, x0, kx, y0]
    front = col_max[:, x0, kx, y0 + ky + 2]
    valid = (z0 < height) & (left > z0) & (right > z0) & (back > z0) & (front > z0)
    x1, y1 = x0 + kx + 1, y0 + ky + 1
    x0, y0, x1, y1 = (t.expand(n, -1) for t in (x0, y0, x1, y1))
    if limit is not None and limit < valid.shape[1]:
        area = ((x1 - x0) * (y1 - y0)).double()
        keep = torch.topk(torch.where(valid, area, -1.0), limit, dim=1).indices
        x0, y0, x1, y1, z0, valid = (t.gather(1, keep) for t in (x0, y0, x1, y1, z0, valid))
    return Spaces(x0, y0, x1, y1, z0, valid, height)


class EMSHeuristic(Heuristic):
    """Base of the EMS-corner rules: :meth:`corner_score` (N, E, O), lower is better."""

    max_spaces = 128

    def score(self, p: Placements) -> torch.Tensor:
        spaces = empty_maximal_spaces(p.height_map, p.container[2], self.max_spaces)
        n, num_orient, L, W = p.shape
        sizes = p.sizes[:, None, :, :]  # (N, 1, O, 3)
        corner = (spaces.x0 * W + spaces.y0)[..., None]  # (N, E, 1)
        grid_index = p.grid("o").view(1, 1, num_orient) * (L * W) + corner
        feasible = p.mask.view(n, -1).gather(1, grid_index.reshape(n, -1)).view(grid_index.shape)
        fits = (
            spaces.valid[..., None]
            & feasible
            & (sizes[..., 0] <= spaces.dx[..., None])
            & (sizes[..., 1] <= spaces.dy[..., None])
            & (sizes[..., 2] <= spaces.dz[..., None])
        )
        resting = p.z.view(n, -1).gather(1, grid_index.reshape(n, -1)).view(grid_index.shape)
        score = torch.where(fits, self.corner_score(p, spaces, fits, resting).double(), torch.inf)
        grid = torch.full((n, num_orient * L * W), torch.inf, dtype=torch.float64, device=p.z.device)
        grid.scatter_reduce_(1, grid_index.reshape(n, -1), score.reshape(n, -1), reduce="amin")
        return torch.where(torch.isinf(grid), NO_OPINION, grid).view(p.shape)

    def corner_score(self, p: Placements, spaces: Spaces, fits: torch.Tensor, resting: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    @staticmethod
    def orientation_fit(p: Placements, spaces: Spaces) -> torch.Tensor:
        """Tightest footprint in the space first (smallest x + y margin), then the flattest."""
        H = p.container[2]
        margin = (spaces.dx[..., None] - p.sizes[:, None, :, 0]) + (spaces.dy[..., None] - p.sizes[:, None, :, 1])
        return margin * (H + 1) + p.sizes[:, None, :, 2]

    def fit_range(self) -> int:
        L, W, H = self.container
        return (L + W + 1) * (H + 1)


class OnlineBPH(EMSHeuristic):
    """OnlineBPH (Ha, Nguyen, Bui, Ryu & Lai, "An online packing heuristic for the
    three-dimensional container loading problem in dynamic environments and the Physical
    Internet", EvoApplications 2017): the first EMS in deepest-bottom-left order (lowest z0,
    then x0, then y0) that takes the item, placed at its corner, in the best-fitting
    orientation."""

    name = "online_bph"

    def corner_score(self, p, spaces, fits, resting):
        L, W, _ = p.container
        order = (spaces.z0 * L + spaces.x0) * W + spaces.y0
        return order[..., None] * self.fit_range() + self.orientation_fit(p, spaces)


class BoundaryRule(EMSHeuristic):
    """BR, the boundary rule used as a baseline by Zhao et al. (AAAI 2021): the EMS that
    maximises its volume (as a fraction of the container) plus the fraction of the item
    types that still fit in it, item at its corner, best-fitting orientation."""

    name = "boundary_rule"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        L, W, H = self.container
        types = self.item_types if self.item_types is not None else torch.tensor([[1, 1, 1]])
        from binpack.envs.geometry import oriented_sizes

        oriented = oriented_sizes(types, self.orientations)  # (T, O, 3)
        dx = torch.arange(L + 1).view(-1, 1, 1, 1, 1)
        dy = torch.arange(W + 1).view(1, -1, 1, 1, 1)
        dz = torch.arange(H + 1).view(1, 1, -1, 1, 1)
        fit = (oriented[..., 0] <= dx) & (oriented[..., 1] <= dy) & (oriented[..., 2] <= dz)
        self.type_fraction = fit.any(-1).float().mean(-1)  # (L+1, W+1, H+1)

    def corner_score(self, p, spaces, fits, resting):
        L, W, H = p.container
        table = self.type_fraction.to(p.z.device)
        types = table[spaces.dx, spaces.dy, spaces.dz]
        volume = (spaces.dx * spaces.dy * spaces.dz).double() / (L * W * H)
        return -(volume + types)[..., None] * 1e6 + self.orientation_fit(p, spaces)


class LSAH(EMSHeuristic):
    """LSAH, least surface area heuristic (Hu, Zhang, Yan, Wang, Xu & Lu, "Solving a new 3D
    bin packing problem with deep reinforcement learning method", 2017): the EMS-corner
    placement that minimises the surface area of the bounding box of the packed items; ties
    to the tightest EMS."""

    name = "lsah"

    def corner_score(self, p, spaces, fits, resting):
        L, W, H = p.container
        occupied = p.height_map > 0
        extent_x = (occupied.any(2) * torch.arange(1, L + 1, device=p.z.device)).amax(1)
        extent_y = (occupied.any(1) * torch.arange(1, W + 1, device=p.z.device)).amax(1)
        extent_z = p.height_map.flatten(1).amax(1)
        size = p.sizes[:, None]
        bx = torch.maximum(extent_x[:, None, None], spaces.x0[..., None] + size[..., 0])
        by = torch.maximum(extent_y[:, None, None], spaces.y0[..., None] + size[..., 1])
        bz = torch.maximum(extent_z[:, None, None], resting + size[..., 2])
        surface = 2 * (bx * by + by * bz + bx * bz)
        tightness = (spaces.dx * spaces.dy * spaces.dz)[..., None]
        return surface * (L * W * H + 1) + tightness


class MACS(EMSHeuristic):
    """MACS, maximise accessible convex space (Hu, Xu, Cheng, Zhang, Chen & Lu, "TAP-Net:
    transport-and-pack using reinforcement learning", 2020): the placement that maximises the
    sum over height levels of the largest empty rectangle left after placing. Scored exactly
    for the ``candidates`` best EMS-corner placements in deepest-bottom-left order.

    After placing a box of footprint F and top t, levels z >= t keep their free region; below
    t the free region loses F, and its largest rectangle is the largest of the old EMSs (at
    levels <= z) cut by F into their parts left, right, behind and in front of F.
    """

    name = "macs"

    def __init__(self, *args, candidates: int = 16, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.candidates = candidates

    def corner_score(self, p, spaces, fits, resting):
        n, E, num_orient = fits.shape
        L, W, H = p.container
        order = (resting * L + spaces.x0[..., None]) * W + spaces.y0[..., None]
        order = order * num_orient + p.grid("o").view(1, 1, num_orient)
        k = min(self.candidates, E * num_orient)
        chosen = torch.topk(torch.where(fits, order.double(), torch.inf).view(n, -1), k, largest=False).indices
        e, o = chosen // num_orient, chosen % num_orient
        fx0 = spaces.x0.gather(1, e)
        fy0 = spaces.y0.gather(1, e)
        size = p.sizes.gather(1, o[..., None].expand(n, k, 3))
        fx1, fy1 = fx0 + size[..., 0], fy0 + size[..., 1]
        top = resting.view(n, -1).gather(1, chosen) + size[..., 2]
        value = self._level_sum(spaces, fx0, fy0, fx1, fy1, top)  # (N, k)
        value = torch.where(fits.view(n, -1).gather(1, chosen), value, -torch.inf)
        score = torch.full((n, E * num_orient), NO_OPINION / 2, dtype=torch.float64, device=p.z.device)
        score.scatter_(1, chosen, -value.double())
        return score.view(n, E, num_orient)

    @staticmethod
    def _level_sum(spaces: Spaces, fx0, fy0, fx1, fy1, top) -> torch.Tensor:
        """Sum over levels z < H of the largest empty rectangle after each candidate placement."""
        H = spaces.height
        x0, y0, x1, y1 = (t[:, None, :] for t in (spaces.x0, spaces.y0, spaces.x1, spaces.y1))  # (N, 1, E)
        level = torch.where(spaces.valid, spaces.z0, H + 1)[:, None, :]
        fx0, fy0, fx1, fy1, top = (t[..., None] for t in (fx0, fy0, fx1, fy1, top))  # (N, k, 1)
        area = (x1 - x0) * (y1 - y0)
        overlaps = (x0 < fx1) & (fx0 < x1) & (y0 < fy1) & (fy0 < y1)
        pieces = torch.stack(
            [
                (fx0 - x0).clamp(min=0) * (y1 - y0),
                (x1 - fx1).clamp(min=0) * (y1 - y0),
                (fy0 - y0).clamp(min=0) * (x1 - x0),
                (y1 - fy1).clamp(min=0) * (x1 - x0),
            ],
            -1,
        ).amax(-1)
        cut_area = torch.where(overlaps, pieces, area)  # (N, k, E)
        total = torch.zeros(cut_area.shape[:2], dtype=torch.long, device=cut_area.device)
        for z in range(H):
            reachable = level <= z
            before = torch.where(reachable, area, 0).amax(-1)  # (N, 1)
            after = torch.where(reachable, cut_area, 0).amax(-1)  # (N, k)
            total += torch.where(top.squeeze(-1) <= z, before, after)
        return total
