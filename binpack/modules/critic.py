"""The CNN critic: twin heads giving Q(s, .) for every action at once.

Grid mode: a 1x1-conv head on the encoder's feature map gives one value per (orientation,
cell), plus a linear read-out of the flat embedding for global context; the flattened
(O, L, W) order is the env's action order. Candidates mode: an MLP scores each candidate
from the feature map at its cell, its features and the flat embedding.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> critic = TwinQCritic(in_channels=4, container=(10, 10, 10), orientations=6)
    >>> td = TensorDict({"state": torch.zeros(3, 4, 10, 10),
    ...                  "action_mask": torch.ones(3, 600, dtype=torch.bool)}, batch_size=[3])
    >>> critic(td)["action_value"].shape
    torch.Size([3, 2, 600])
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from binpack.modules.encoder import Observation, StateEncoder, candidate_features, prepare_observation
from binpack.modules.features import PlacementPlanes


def make_planes(container, orientations: int, action_mode: str, names, side_range=None) -> PlacementPlanes | None:
    """The placement planes an encoder reads (None when there are none). The ``mask`` plane
    exists in grid mode only (in candidates mode the mask is per candidate) and is skipped."""
    names = tuple(n for n in (names or ()) if action_mode == "grid" or n != "mask")
    if not names:
        return None
    return PlacementPlanes(container, orientations, names, grid_mask=action_mode == "grid", side_range=side_range)


def input_keys(action_mode: str, planes: PlacementPlanes | None) -> list[str]:
    keys = ["state", "action_mask"] + (["candidates"] if action_mode == "candidates" else [])
    needed = list(planes.in_keys if planes is not None else [])
    if planes is not None and action_mode == "candidates":
        needed.append("item")
    return keys + [k for k in dict.fromkeys(needed) if k not in keys]


class CandidateScorer(nn.Module):
    """One score per candidate from its features and the state embedding: an MLP whose first
    layer is split so the embedding's part is computed once per state, not per candidate."""

    def __init__(self, features: int, embedding: int, hidden: int, layers: int = 2) -> None:
        super().__init__()
        self.per_candidate = nn.Linear(features, hidden)
        self.per_state = nn.Linear(embedding, hidden, bias=False)
        body: list[nn.Module] = []
        for _ in range(layers - 1):
            body += [nn.ReLU(), nn.Linear(hidden, hidden)]
        self.body = nn.Sequential(*body, nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, candidates: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
        hidden = self.per_candidate(candidates) + self.per_state(flat).unsqueeze(1)
        return self.body(hidden).squeeze(-1)


class QNetwork(nn.Module):
    """One Q(s, .) network: its own encoder and an action head."""

    def __init__(
        self,
        in_channels: int,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        channels: Sequence[int] = (32, 64, 64),
        embedding: int = 256,
        hidden: int = 128,
        candidate_extra: int = 0,
    ) -> None:
        super().__init__()
        L, W, _ = container
        self.container = tuple(container)
        self.action_mode = action_mode
        self.encoder = StateEncoder(in_channels, (L, W), channels, embedding)
        width = self.encoder.out_channels
        if action_mode == "grid":
            self.local = nn.Sequential(nn.Conv2d(width, hidden, 1), nn.ReLU(), nn.Conv2d(hidden, orientations, 1))
            self.global_ = nn.Linear(embedding, orientations * L * W)
        else:
            self.score = CandidateScorer(width + 6 + candidate_extra, embedding, hidden, layers=2)

    def forward(self, observation: Observation) -> torch.Tensor:
        fmap, flat = self.encoder(observation.planes)
        if self.action_mode == "grid":
            return self.local(fmap).flatten(1) + self.global_(flat)
        return self.score(candidate_features(fmap, observation, self.container), flat)


class TwinQCritic(TensorDictModuleBase):
    """Two independent :class:`QNetwork` s reading the env's tensordict; writes
    ``action_value`` (N, 2, A). ``planes``: placement feature planes fed to the encoders
    (:mod:`binpack.modules.features`)."""

    def __init__(
        self,
        in_channels: int,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        planes: Sequence[str] = ("mask",),
        side_range: tuple[int, int] | None = None,
        **network,
    ) -> None:
        super().__init__()
        self.orientations = orientations
        self.action_mode = action_mode
        self.planes = make_planes(container, orientations, action_mode, planes, side_range)
        channels = in_channels + (self.planes.channels if self.planes is not None else 0)
        extra = len(self.planes.names) if self.planes is not None else 0
        self.q1 = QNetwork(channels, container, orientations, action_mode, candidate_extra=extra, **network)
        self.q2 = QNetwork(channels, container, orientations, action_mode, candidate_extra=extra, **network)
        self.in_keys = input_keys(action_mode, self.planes)
        self.out_keys = ["action_value"]

    def q_values(self, td: TensorDictBase) -> torch.Tensor:
        """(N, 2, A) twin Q(s, .) for the states of ``td``."""
        observation = prepare_observation(td, self.planes, self.action_mode, self.orientations)
        return torch.stack([self.q1(observation), self.q2(observation)], 1)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set("action_value", self.q_values(td))
        return td
