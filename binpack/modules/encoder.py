"""The CNN state encoder over the paper's L x W planes, and what the networks read of a state.

The networks read compact keys of the env's tensordict: ``height_map`` (..., L, W),
``items`` (..., lookahead, 3), ``action_mask`` (..., A) and in ``candidates`` mode
``candidates`` (..., K, 6). From them :func:`state_planes` builds the paper's state planes
(height map / H, then l / L, w / W, h / H of each item broadcast: the env's ``state`` key), so a
replay buffer stores small integers, not float planes. :class:`StateEncoder` maps the planes
(optionally followed by placement planes, :mod:`binpack.modules.features`) to a feature map
(N, channels[-1], L, W) and a flat embedding (N, embedding).
Every network here is a :class:`~binpack.batched.PackingModule` (any leading batch shape).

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
from tensordict import TensorDictBase
from torch import nn

from binpack.modules.features import CANDIDATE_FEATURES, candidate_placement_features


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


def state_planes(height_map: torch.Tensor, items: torch.Tensor, container: Sequence[int]) -> torch.Tensor:
    """The paper's planes (N, 1 + 3 * lookahead, L, W) from ``height_map`` (N, L, W) and
    ``items`` (N, lookahead, 3): the env's ``state`` key, rebuilt from integers."""
    n, L, W = height_map.shape
    scale = torch.tensor(container, dtype=torch.float32, device=height_map.device)
    sizes = (items.float() / scale).reshape(n, -1, 1, 1).expand(-1, -1, L, W)
    return torch.cat([height_map.float().unsqueeze(1) / float(container[2]), sizes], 1)


class Observation(NamedTuple):
    """What the networks read of a (flat) tensordict: the encoder planes (N, C, L, W), and in
    candidates mode the candidates (N, K, 6) with their placement features (N, K, F)."""

    planes: torch.Tensor
    candidates: torch.Tensor | None = None
    candidate_features: torch.Tensor | None = None


def observation_in_keys(action_mode: str) -> list[str]:
    """The keys the networks read; ``candidate_features`` is optional (computed when absent,
    so a loss computes it once for every network reading the same states)."""
    keys = ["height_map", "items", "action_mask"]
    return keys + (["candidates", "candidate_features"] if action_mode == "candidates" else [])


def prepare_observation(td: TensorDictBase, container, planes: nn.Module | None, action_mode: str,
                        max_side: int | None = None) -> Observation:
    """The state planes followed by the placement planes (:mod:`binpack.modules.features`);
    in candidates mode also the candidates and their placement features (``td``'s own
    ``candidate_features`` when present)."""
    height_map = td["height_map"].long()
    items = td["items"].long()
    inputs = state_planes(height_map, items, container)
    if planes is not None:
        inputs = torch.cat([inputs, planes(height_map, items[:, 0], td.get("action_mask", None))], 1)
    if action_mode != "candidates":
        return Observation(inputs)
    candidates = td["candidates"].long()
    features = td.get("candidate_features", None)
    if features is None:
        features = candidate_placement_features(height_map, candidates, container, max_side)
    return Observation(inputs, candidates, features)


def candidate_input_size(channels: int) -> int:
    """Width of :func:`candidate_inputs` for an encoder of ``channels`` output channels."""
    return 2 * channels + 6 + len(CANDIDATE_FEATURES)


def candidate_inputs(fmap: torch.Tensor, observation: Observation, container: Sequence[int]) -> torch.Tensor:
    """Per candidate: the feature map at its front-left and back-right footprint cells (so the
    scorer sees the box's whole neighbourhood), its normalised (x, y, z, lx, ly, lz) and its
    placement features: ``fmap`` (N, C, L, W) -> (N, K, :func:`candidate_input_size`)."""
    candidates = observation.candidates
    n, channels, L, W = fmap.shape
    k = candidates.shape[1]
    x, y, _, lx, ly, _ = candidates.long().unbind(-1)
    near = x * W + y
    # the candidates' front-left cells, then their back-right ones (padding candidates, all
    # zeros, read cell 0)
    cells = torch.cat([near, near + (lx * W + ly - (W + 1))], 1).clamp(0, L * W - 1)
    # whole rows of a cell-major copy: a row gather (and its backward, a row scatter) is
    # cheaper than gathering each channel along the cells
    rows = fmap.flatten(2).transpose(1, 2).reshape(n * L * W, channels)
    cells = cells + torch.arange(n, device=cells.device).unsqueeze(1) * (L * W)
    near, far = rows.index_select(0, cells.view(-1)).view(n, 2 * k, channels).chunk(2, 1)
    features = observation.candidate_features.to(fmap.dtype)
    return torch.cat([near, far, candidates.to(fmap.dtype) / _scale(container, fmap), features], -1)


_SCALES: dict[tuple, torch.Tensor] = {}


def _scale(container: Sequence[int], fmap: torch.Tensor) -> torch.Tensor:
    """(L, W, H, L, W, H) in ``fmap``'s dtype and device: the scale of a box (x, y, z, lx, ly, lz)."""
    key = (tuple(container), fmap.dtype, str(fmap.device))
    if key not in _SCALES:
        with torch.inference_mode(False):  # a cache built in inference mode must serve outside it too
            _SCALES[key] = torch.tensor([*container, *container], dtype=fmap.dtype, device=fmap.device)
    return _SCALES[key]
