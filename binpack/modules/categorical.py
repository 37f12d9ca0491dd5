"""A plain categorical actor on the same encoder as the diffusion actor (the ablation).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> actor = CategoricalActor(in_channels=4, container=(10, 10, 10), orientations=2)
    >>> td = TensorDict({"state": torch.zeros(2, 4, 10, 10),
    ...                  "action_mask": torch.ones(2, 200, dtype=torch.bool)}, batch_size=[2])
    >>> actor(td)["logits"].shape
    torch.Size([2, 200])
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from binpack.modules.critic import CandidateScorer, input_keys, make_planes
from binpack.modules.encoder import StateEncoder, candidate_features, prepare_observation
from binpack.modules.policy import DiscretePolicy


class CategoricalActor(DiscretePolicy):
    """Logits straight from the encoder: a 1x1-conv head plus a global read-out (grid), or a
    per-candidate MLP (candidates), then the same masked softmax as the diffusion actor."""

    def __init__(
        self,
        in_channels: int,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        num_candidates: int = 64,
        channels: Sequence[int] = (32, 64, 64),
        embedding: int = 256,
        hidden: int = 256,
        planes: Sequence[str] = ("mask",),
        side_range: tuple[int, int] | None = None,
        mask_mode: str = "true",
        mask_predictor: nn.Module | None = None,
    ) -> None:
        super().__init__(action_mode, mask_mode, mask_predictor)
        L, W, _ = container
        self.container = tuple(container)
        self.orientations = orientations
        self.num_actions = orientations * L * W if action_mode == "grid" else num_candidates
        self.planes = make_planes(container, orientations, action_mode, planes, side_range)
        self.in_keys = input_keys(action_mode, self.planes)
        encoder_channels = in_channels + (self.planes.channels if self.planes is not None else 0)
        self.encoder = StateEncoder(encoder_channels, (L, W), channels, embedding)
        width = self.encoder.out_channels
        extra = len(self.planes.names) if self.planes is not None else 0
        if action_mode == "grid":
            self.local = nn.Sequential(nn.Conv2d(width, hidden, 1), nn.ReLU(), nn.Conv2d(hidden, orientations, 1))
            self.global_ = nn.Linear(embedding, self.num_actions)
        else:
            self.score = CandidateScorer(width + 6 + extra, embedding, hidden, layers=1)

    def _encode(self, td: TensorDictBase):
        observation = prepare_observation(td, self.planes, self.action_mode, self.orientations)
        return (*self.encoder(observation.planes), observation)

    def features(self, td: TensorDictBase) -> torch.Tensor:
        return self._encode(td)[1]

    def logits_and_features(self, td: TensorDictBase, **unused):
        fmap, flat, observation = self._encode(td)
        if self.action_mode == "grid":
            raw = self.local(fmap).flatten(1) + self.global_(flat)
        else:
            raw = self.score(candidate_features(fmap, observation, self.container), flat)
        return self.apply_mask(raw, td, flat), flat
