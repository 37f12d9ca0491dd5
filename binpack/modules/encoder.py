"""The CNN state encoder over the paper's L x W planes, and per-action features.

Input: ``state`` (N, C, L, W), the height map / H and the item sizes broadcast (the env's
``state`` key), optionally followed by placement planes (the feasibility mask and more, per
orientation: :mod:`binpack.modules.features`). Output: a feature map (N, channels[-1], L, W)
and a flat embedding (N, embedding).

Example:
    >>> import torch
    >>> encoder = StateEncoder(in_channels=4, grid=(10, 10), channels=(32, 64), embedding=128)
    >>> fmap, flat = encoder(torch.zeros(2, 4, 10, 10))
    >>> fmap.shape, flat.shape
    (torch.Size([2, 64, 10, 10]), torch.Size([2, 128]))
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import nn


class StateEncoder(nn.Module):
    """Conv3x3 stack (ReLU) on the state planes; the flat embedding reads the whole map
    through a 1x1 squeeze to ``squeeze`` channels (keeps the linear layer small)."""

    def __init__(
        self,
        in_channels: int,
        grid: Sequence[int],
        channels: Sequence[int] = (32, 64, 64),
        embedding: int = 256,
        squeeze: int = 16,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        previous = in_channels
        for width in channels:
            layers += [nn.Conv2d(previous, width, 3, padding=1), nn.ReLU()]
            previous = width
        self.conv = nn.Sequential(*layers)
        self.out_channels = previous
        L, W = grid
        self.flat = nn.Sequential(
            nn.Conv2d(previous, squeeze, 1), nn.ReLU(), nn.Flatten(), nn.Linear(squeeze * L * W, embedding), nn.ReLU()
        )
        self.embedding = embedding

    def forward(self, planes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fmap = self.conv(planes)
        return fmap, self.flat(fmap)


class Observation(NamedTuple):
    """What the networks read of a tensordict: the encoder planes (N, C, L, W), and in
    candidates mode the candidates (N, K, 6) with their placement-plane values (N, K, k)."""

    planes: torch.Tensor
    candidates: torch.Tensor | None = None
    candidate_planes: torch.Tensor | None = None


def prepare_observation(td, planes: nn.Module | None, action_mode: str, orientations: int) -> Observation:
    """The env ``state`` followed by the placement planes (:mod:`binpack.modules.features`);
    in candidates mode also each candidate's own values of those planes."""
    values = planes(td) if planes is not None else None
    inputs = td["state"] if values is None else torch.cat([td["state"], values], 1)
    if action_mode != "candidates":
        return Observation(inputs)
    extra = None if values is None else candidate_plane_values(values, td["candidates"], td["item"], orientations)
    return Observation(inputs, td["candidates"], extra)


def candidate_plane_values(values: torch.Tensor, candidates: torch.Tensor, item: torch.Tensor, orientations: int):
    """Per candidate, the value of each plane kind at its own (orientation, x, y): (N, K, k)."""
    from binpack.envs.geometry import oriented_sizes

    n, channels, L, W = values.shape
    kinds = channels // orientations
    sizes = oriented_sizes(item.long(), orientations)  # (N, O, 3)
    same = (candidates[..., None, 3:6] == sizes[:, None]).all(-1)  # (N, K, O)
    orientation = same.int().argmax(-1)
    cell = candidates[..., 0].clamp(0, L - 1) * W + candidates[..., 1].clamp(0, W - 1)
    kind = torch.arange(kinds, device=values.device).view(1, 1, kinds)
    index = ((kind * orientations + orientation.unsqueeze(-1)) * (L * W) + cell.unsqueeze(-1)).view(n, -1)
    return values.reshape(n, -1).gather(1, index).view(n, -1, kinds) * same.any(-1, keepdim=True)


def candidate_features(fmap: torch.Tensor, observation: Observation, container: Sequence[int]) -> torch.Tensor:
    """Per candidate: the feature map at its (x, y), its normalised (x, y, z, lx, ly, lz) and
    its placement-plane values: ``fmap`` (N, C, L, W) -> (N, K, C + 6 + k)."""
    candidates = observation.candidates
    n, channels, L, W = fmap.shape
    x = candidates[..., 0].clamp(0, L - 1)
    y = candidates[..., 1].clamp(0, W - 1)
    index = (x * W + y).unsqueeze(1).expand(n, channels, -1)
    local = fmap.flatten(2).gather(2, index).transpose(1, 2)
    scale = torch.tensor([*container, *container], dtype=fmap.dtype, device=fmap.device)
    parts = [local, candidates.to(fmap.dtype) / scale]
    if observation.candidate_planes is not None:
        parts.append(observation.candidate_planes.to(fmap.dtype))
    return torch.cat(parts, -1)
