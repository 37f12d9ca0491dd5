"""Placement candidates: a fixed-length, ranked set of feasible placements (the action set).

Built from the grid feasibility mask of :class:`~binpack.envs.geometry.FeasibilityKernel`, so
both action modes share one kernel. A placement is a *corner* when the box touches a wall or a
taller column on one of its x sides and on one of its y sides: (``x == 0`` or
``max(h[x-1, y:y+ly]) > z`` or ``x + lx == L`` or ``max(h[x+lx, y:y+ly]) > z``) and the same
in y. (Corners of all four kinds, so the snug placements that heuristics such as best fit
choose are candidates.)
Feasible placements are ranked by ``(not corner, z, x, y, o)``; the first ``K`` are kept, and
missing ones are padding (features 0, mask False).

Example:
    >>> import torch
    >>> from binpack.envs.geometry import FeasibilityKernel, oriented_sizes
    >>> kernel = FeasibilityKernel((3, 3, 3), orientations=1, support="none", side_range=(1, 3))
    >>> hmap = torch.zeros(1, 3, 3, dtype=torch.int64)
    >>> sizes = oriented_sizes(torch.tensor([[2, 2, 1]]), 1)
    >>> mask, z = kernel(hmap, sizes)
    >>> features, valid, action = rank_candidates(mask, z, sizes, hmap, num_candidates=2)
    >>> features[0].tolist(), valid[0].tolist()
    ([[0, 0, 0, 2, 2, 1], [0, 1, 0, 2, 2, 1]], [True, True])
"""

from __future__ import annotations

import torch


def corner_placements(height_map: torch.Tensor, sizes: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """(N, O, L, W) bool: the box touches a wall or a taller column on one of its x sides
    (-x or +x) and on one of its y sides (-y or +y), at its resting height z."""
    n, L, W = height_map.shape
    num_orient = sizes.shape[1]
    wall = torch.iinfo(torch.int64).max
    padded = torch.full((n, L + 2, W + 2), wall, dtype=torch.int64, device=height_map.device)
    padded[:, 1 : L + 1, 1 : W + 1] = height_map
    lx, ly = sizes[..., 0], sizes[..., 1]
    # at least 1: an exhausted sequence's current item is the zero-size padding (its
    # placements are all infeasible; the planes built for a 1 x 1 footprint serve it)
    max_side = max(int(sizes[..., :2].max()) if sizes.numel() else 0, 1)
    # along_y[k - 1][:, i, j] = max(padded[i, j : j + k]); along_x likewise down the rows
    along_y, along_x = [padded], [padded]
    for k in range(2, max_side + 1):
        along_y.append(torch.maximum(along_y[-1][:, :, :-1], padded[:, :, k - 1 :]))
        along_x.append(torch.maximum(along_x[-1][:, :-1, :], padded[:, k - 1 :, :]))
    sides = {
        # the column before / after the footprint in x, over its y extent: planes (a, b)
        "-x": [along_y[b - 1][:, 0:L, 1 : W + 1] for a in range(1, max_side + 1) for b in range(1, max_side + 1)],
        "+x": [along_y[b - 1][:, a + 1 : a + 1 + L, 1 : W + 1] for a in range(1, max_side + 1)
               for b in range(1, max_side + 1)],
        "-y": [along_x[a - 1][:, 1 : L + 1, 0:W] for a in range(1, max_side + 1) for b in range(1, max_side + 1)],
        "+y": [along_x[a - 1][:, 1 : L + 1, b + 1 : b + 1 + W] for a in range(1, max_side + 1)
               for b in range(1, max_side + 1)],
    }
    plane = (lx.clamp(1, max_side) - 1) * max_side + (ly.clamp(1, max_side) - 1)
    rows = (torch.arange(n, device=z.device).unsqueeze(1) * max_side**2 + plane).reshape(-1)

    def touches(side: str) -> torch.Tensor:
        stack = _fit(sides[side], L, W)
        neighbour = stack.reshape(n * max_side**2, L * W).index_select(0, rows).view(n, num_orient, L, W)
        return neighbour > z

    return (touches("-x") | touches("+x")) & (touches("-y") | touches("+y"))


def _fit(planes: list, L: int, W: int) -> torch.Tensor:
    """Stack (N, L, W) planes; slices that run past the padded grid are completed with walls
    (those placements are out of bounds, so any value will do)."""
    n = planes[0].shape[0]
    out = torch.full((n, len(planes), L, W), torch.iinfo(torch.int64).max, dtype=torch.int64, device=planes[0].device)
    for i, plane in enumerate(planes):
        out[:, i, : plane.shape[1], : plane.shape[2]] = plane
    return out


def rank_candidates(
    mask: torch.Tensor,
    z: torch.Tensor,
    sizes: torch.Tensor,
    height_map: torch.Tensor,
    num_candidates: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The K best feasible placements.

    Returns ``features`` (N, K, 6) int64 (x, y, z, lx, ly, lz), ``valid`` (N, K) bool and
    ``grid_action`` (N, K) int64 (the grid action index, -1 for padding).
    """
    n, num_orient, L, W = mask.shape
    # an item with a zero side (the padding past a sequence's end) has no placement
    mask = mask & (sizes > 0).all(-1).view(n, num_orient, 1, 1)
    H1 = int(z.max()) + 2 if z.numel() else 2
    corner = corner_placements(height_map, sizes, z)
    o = torch.arange(num_orient, device=mask.device).view(1, num_orient, 1, 1)
    x = torch.arange(L, device=mask.device).view(1, 1, L, 1)
    y = torch.arange(W, device=mask.device).view(1, 1, 1, W)
    key = ((((~corner).long() * H1 + z.long()) * L + x) * W + y) * num_orient + o
    infeasible = 2 * H1 * L * W * num_orient
    key = torch.where(mask, key, infeasible).view(n, -1)
    k = min(num_candidates, key.shape[1])
    best, grid_action = torch.topk(key, k, dim=1, largest=False, sorted=True)
    valid = best < infeasible
    if k < num_candidates:
        pad = num_candidates - k
        valid = torch.cat([valid, valid.new_zeros(n, pad)], 1)
        grid_action = torch.cat([grid_action, grid_action.new_zeros(n, pad)], 1)
    grid_action = torch.where(valid, grid_action, -1)
    safe = grid_action.clamp(min=0)
    cell = safe % (L * W)
    orient = safe // (L * W)
    chosen = sizes.gather(1, orient.unsqueeze(-1).expand(n, num_candidates, 3))
    features = torch.stack(
        [cell // W, cell % W, z.reshape(n, -1).gather(1, safe).long(), *chosen.unbind(-1)], -1
    )
    features = features * valid.unsqueeze(-1)
    return features, valid, grid_action
