"""A plain categorical actor on the same encoder as the diffusion actor (the ablation).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from binpack.modules import make_actor
    >>> actor = make_actor(CategoricalLogits(container=(10, 10, 10), orientations=2, channels=(8,), embedding=16))
    >>> td = TensorDict({"height_map": torch.zeros(2, 10, 10, dtype=torch.long),
    ...                  "items": torch.full((2, 1, 3), 3),
    ...                  "action_mask": torch.ones(2, 200, dtype=torch.bool)}, batch_size=[2])
    >>> actor(td)["logits"].shape
    torch.Size([2, 200])
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from binpack.modules.critic import CandidateScorer
from binpack.modules.encoder import StateEncoder, candidate_input_size, candidate_inputs
from binpack.modules.policy import LogitsModule, start_near_zero
from binpack.modules.precision import OutputConv2d, OutputLinear


class CategoricalLogits(LogitsModule):
    """Logits straight from the encoder: a 1x1-conv head plus a global read-out (grid), or a
    per-candidate MLP (candidates); options of :class:`~binpack.modules.policy.LogitsModule`."""

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        num_candidates: int = 64,
        lookahead: int = 1,
        channels: Sequence[int] = (32, 64, 64),
        embedding: int = 256,
        hidden: int = 128,
        **options,
    ) -> None:
        super().__init__(container, orientations, action_mode, num_candidates, lookahead, **options)
        L, W, _ = self.container
        self.encoder = StateEncoder(self.in_channels, (L, W), channels, embedding)
        width = self.encoder.out_channels
        if action_mode == "grid":
            self.local = nn.Sequential(nn.Conv2d(width, hidden, 1), nn.ReLU(), OutputConv2d(hidden, orientations, 1))
            self.global_ = OutputLinear(embedding, self.num_actions)
        else:
            self.score = CandidateScorer(candidate_input_size(width), embedding, hidden, layers=1)
            if self.prior_scale:
                start_near_zero(self.score.body[-1])

    def raw_logits(self, td: TensorDictBase, observation, train: bool) -> tuple[torch.Tensor, torch.Tensor]:
        fmap, flat = self.encoder(observation.planes)
        if self.action_mode == "grid":
            return self.local(fmap).flatten(1) + self.global_(flat), flat
        return self.score(candidate_inputs(fmap, observation, self.container), flat), flat
