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

from typing import Sequence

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


def encoder_input(td, planes: nn.Module | None) -> torch.Tensor:
    """The encoder's input: the env ``state`` and, when given, the placement planes
    (:class:`~binpack.modules.features.PlacementPlanes`)."""
    if planes is None:
        return td["state"]
    return torch.cat([td["state"], planes(td)], 1)


def candidate_features(
    fmap: torch.Tensor, candidates: torch.Tensor, container: Sequence[int]
) -> torch.Tensor:
    """Per candidate: the feature map at its (x, y) and its normalised (x, y, z, lx, ly, lz).

    ``fmap`` (N, C, L, W), ``candidates`` (N, K, 6) -> (N, K, C + 6).
    """
    n, channels, L, W = fmap.shape
    x = candidates[..., 0].clamp(0, L - 1)
    y = candidates[..., 1].clamp(0, W - 1)
    index = (x * W + y).unsqueeze(1).expand(n, channels, -1)
    local = fmap.flatten(2).gather(2, index).transpose(1, 2)
    scale = torch.tensor([*container, *container], dtype=fmap.dtype, device=fmap.device)
    return torch.cat([local, candidates.to(fmap.dtype) / scale], -1)
