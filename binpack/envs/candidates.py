"""Placement candidates: a fixed-length, ranked set of feasible placements (the action set).

Built from the grid feasibility mask of :class:`~binpack.envs.geometry.FeasibilityKernel`, so
both action modes share one kernel. A placement is a *corner* when the box touches a wall or
another box on its -x side and on its -y side:
``x == 0 or max(h[x-1, y:y+ly]) > z``, and ``y == 0 or max(h[x:x+lx, y-1]) > z``.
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
    """(N, O, L, W) bool: the placement touches something on its -x and on its -y side."""
    n, L, W = height_map.shape
    num_orient = sizes.shape[1]
    h = height_map.to(z.dtype)
    lx, ly = sizes[..., 0], sizes[..., 1]
    max_side = int(sizes[..., :2].max())
    wall = torch.iinfo(z.dtype).max
    padded = torch.full((n, L + max_side, W + max_side), wall, dtype=z.dtype, device=h.device)
    padded[:, 1 : L + 1, 1 : W + 1] = h
    # along_y[k][:, i, j] = max(padded[i, j .. j+k-1]); along_x likewise over rows
    along_y, along_x = [None], [None]
    run_y, run_x = padded[:, :, : W + 1], padded[:, : L + 1, :]
    along_y.append(run_y)
    along_x.append(run_x)
    for k in range(2, max_side + 1):
        run_y = torch.maximum(run_y, padded[:, :, k - 1 : k - 1 + W + 1])
        run_x = torch.maximum(run_x, padded[:, k - 1 : k - 1 + L + 1, :])
        along_y.append(run_y)
        along_x.append(run_x)
    left = torch.stack([along_y[k][:, 0:L, 1 : W + 1] for k in range(1, max_side + 1)], 1)
    back = torch.stack([along_x[k][:, 1 : L + 1, 0:W] for k in range(1, max_side + 1)], 1)
    rows = (torch.arange(n, device=h.device).unsqueeze(1) * max_side).reshape(n, 1)

    def select(stack, size):
        index = (rows + (size.clamp(1, max_side) - 1)).reshape(-1)
        return stack.reshape(n * max_side, L * W).index_select(0, index).view(n, num_orient, L, W)

    return (select(left, ly) > z) & (select(back, lx) > z)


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
