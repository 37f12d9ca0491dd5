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
    (-x or +x) and on one of its y sides (-y or +y), at its resting height z.

    The neighbouring strips' maxima come from running window maxima of the wall-padded height
    map, one stack per axis, read with one gather per side."""
    n, L, W = height_map.shape
    num_orient = sizes.shape[1]
    wall = 1 << 30  # taller than any box (pad's fill value goes through a float: no int64 max)
    # at least 1: an exhausted sequence's current item is the zero-size padding (its
    # placements are all infeasible; the planes built for a 1 x 1 footprint serve it)
    max_side = max(int(sizes[..., :2].max()) if sizes.numel() else 0, 1)
    rows, cols = L + 2, W + 2
    # walls around the grid, and max_side more beyond its far sides so every window exists
    # (windows that run past the grid read as walls: those placements are out of bounds)
    padded = torch.nn.functional.pad(height_map.long(), (1, 1 + max_side, 1, 1 + max_side), value=wall)
    # along_y[:, k - 1, i, j] = max(padded[i, j : j + k]); along_x likewise down the rows
    along_y, along_x = [padded], [padded]
    for k in range(2, max_side + 1):
        along_y.append(torch.maximum(along_y[-1][:, :, :-1], padded[:, :, k - 1 :]))
        along_x.append(torch.maximum(along_x[-1][:, :-1, :], padded[:, k - 1 :, :]))
    along_y = torch.stack([m[:, :rows, :cols] for m in along_y], 1)
    along_x = torch.stack([m[:, :rows, :cols] for m in along_x], 1)
    x = torch.arange(L, device=z.device).view(1, 1, L, 1)
    y = torch.arange(W, device=z.device).view(1, 1, 1, W)
    lx = sizes[..., 0].clamp(1, max_side).view(n, num_orient, 1, 1)
    ly = sizes[..., 1].clamp(1, max_side).view(n, num_orient, 1, 1)

    def neighbour(stack: torch.Tensor, window: torch.Tensor, row: torch.Tensor, col: torch.Tensor) -> torch.Tensor:
        index = ((window - 1) * rows + row.clamp(0, rows - 1)) * cols + col.clamp(0, cols - 1)
        return stack.reshape(n, -1).gather(1, index.expand(n, num_orient, L, W).reshape(n, -1)).view(z.shape)

    # padded index i + 1 is cell i: the column before the box in x is padded row x, after it x + lx + 1
    touches_x = (neighbour(along_y, ly, x, y + 1) > z) | (neighbour(along_y, ly, x + lx + 1, y + 1) > z)
    touches_y = (neighbour(along_x, lx, x + 1, y) > z) | (neighbour(along_x, lx, x + 1, y + ly + 1) > z)
    return touches_x & touches_y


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
