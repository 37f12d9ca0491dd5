"""The CNN critics: Q(s, .) for every action at once, twin Q, and a state value V(s).

Grid mode: a 1x1-conv head on the encoder's feature map gives one value per (orientation,
cell), plus a linear read-out of the flat embedding for global context; the flattened
(O, L, W) order is the env's action order. Candidates mode: an MLP scores each candidate
from the feature map at its cell, its placement features and the flat embedding.

* :class:`QValueNetwork` writes ``action_value`` (..., A): TorchRL's ``QValueActor`` /
  ``DQNLoss`` / ``DiscreteSACLoss`` take it as their value network.
* :class:`TwinQCritic` writes ``action_value`` (..., 2, A) from two independent networks
  (:class:`~binpack.objectives.PackingSACLoss` takes the twin minimum).
* :class:`ValueNetwork` writes ``state_value`` (..., 1) (TorchRL's ``GAE`` / ``ClipPPOLoss``).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> critic = TwinQCritic(container=(10, 10, 10), orientations=6, channels=(8,), embedding=16)
    >>> td = TensorDict({"height_map": torch.zeros(3, 10, 10, dtype=torch.long),
    ...                  "items": torch.full((3, 1, 3), 2),
    ...                  "action_mask": torch.ones(3, 600, dtype=torch.bool)}, batch_size=[3])
    >>> critic(td)["action_value"].shape
    torch.Size([3, 2, 600])
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from binpack.batched import EnvShape, PackingModule
from binpack.envs.packing import num_actions
from binpack.modules.encoder import (
    Observation,
    StateEncoder,
    candidate_input_size,
    candidate_inputs,
    observation_in_keys,
    prepare_observation,
)
from binpack.modules.policy import make_planes
from binpack.modules.precision import OutputConv2d, OutputLinear


class CandidateScorer(nn.Module):
    """One score per candidate from its inputs and the state embedding: an MLP whose first
    layer is split so the embedding's part is computed once per state, not per candidate."""

    def __init__(self, features: int, embedding: int, hidden: int, layers: int = 2) -> None:
        super().__init__()
        self.per_candidate = nn.Linear(features, hidden)
        self.per_state = nn.Linear(embedding, hidden, bias=False)
        body: list[nn.Module] = []
        for _ in range(layers - 1):
            body += [nn.ReLU(), nn.Linear(hidden, hidden)]
        self.body = nn.Sequential(*body, nn.ReLU(), OutputLinear(hidden, 1))

    def forward(self, candidates: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
        hidden = self.per_candidate(candidates) + self.per_state(flat).unsqueeze(1)
        return self.body(hidden).squeeze(-1)


class _CriticBase(PackingModule):
    """Env shape, planes and input keys shared by the critics."""

    def __init__(self, container, orientations, action_mode, num_candidates, lookahead, planes, side_range) -> None:
        super().__init__()
        self.container = tuple(int(v) for v in container)
        self.orientations = orientations
        self.action_mode = action_mode
        self.num_actions = num_actions(container, orientations, action_mode, num_candidates)
        self.env_shape = EnvShape(self.container, orientations, action_mode, self.num_actions, lookahead)
        self.planes = make_planes(container, orientations, action_mode, planes, side_range)
        self.max_side = int(side_range[1]) if side_range is not None else None
        self.in_channels = 1 + 3 * lookahead + (self.planes.channels if self.planes is not None else 0)
        self.in_keys = observation_in_keys(action_mode)

    def observe(self, td: TensorDictBase) -> Observation:
        return prepare_observation(td, self.container, self.planes, self.action_mode, self.max_side)


class QHead(nn.Module):
    """Q(s, .) of one network from its encoder's outputs."""

    def __init__(self, encoder: StateEncoder, container, orientations: int, action_mode: str, hidden: int) -> None:
        super().__init__()
        L, W, _ = container
        self.container = tuple(container)
        self.action_mode = action_mode
        width, embedding = encoder.out_channels, encoder.embedding
        if action_mode == "grid":
            self.local = nn.Sequential(nn.Conv2d(width, hidden, 1), nn.ReLU(), OutputConv2d(hidden, orientations, 1))
            self.global_ = OutputLinear(embedding, orientations * L * W)
        else:
            self.score = CandidateScorer(candidate_input_size(width), embedding, hidden, layers=2)

    def forward(self, fmap: torch.Tensor, flat: torch.Tensor, observation: Observation,
                inputs: torch.Tensor | None = None) -> torch.Tensor:
        """``inputs``: the candidates' :func:`candidate_inputs`, when the caller has them."""
        if self.action_mode == "grid":
            return self.local(fmap).flatten(1) + self.global_(flat)
        if inputs is None:
            inputs = candidate_inputs(fmap, observation, self.container)
        return self.score(inputs, flat)


class QValueNetwork(_CriticBase):
    """One Q(s, .) network (its own encoder and action head), writing ``action_value``."""

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        num_candidates: int = 64,
        lookahead: int = 1,
        planes: Sequence[str] = (),
        side_range: tuple[int, int] | None = None,
        channels: Sequence[int] = (32, 64, 64),
        embedding: int = 256,
        hidden: int = 128,
    ) -> None:
        super().__init__(container, orientations, action_mode, num_candidates, lookahead, planes, side_range)
        self.encoder = StateEncoder(self.in_channels, self.container[:2], channels, embedding)
        self.head = QHead(self.encoder, self.container, orientations, action_mode, hidden)
        self.out_keys = ["action_value"]

    def q_values(self, observation: Observation) -> torch.Tensor:
        fmap, flat = self.encoder(observation.planes)
        return self.head(fmap, flat, observation)

    def compute(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        return {"action_value": self.q_values(self.observe(td))}


class TwinQCritic(_CriticBase):
    """Two Q(s, .) estimates; writes ``action_value`` (..., 2, A). Two independent
    :class:`QValueNetwork` s, or with ``shared_encoder`` one encoder and two action heads
    (about half the cost: the encoder dominates; the heads still disagree where it matters,
    on the actions)."""

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        num_candidates: int = 64,
        lookahead: int = 1,
        planes: Sequence[str] = (),
        side_range: tuple[int, int] | None = None,
        shared_encoder: bool = False,
        **network,
    ) -> None:
        super().__init__(container, orientations, action_mode, num_candidates, lookahead, planes, side_range)
        shape = dict(container=container, orientations=orientations, action_mode=action_mode,
                     num_candidates=num_candidates, lookahead=lookahead, planes=planes, side_range=side_range)
        self.shared_encoder = shared_encoder
        if shared_encoder:
            hidden = network.pop("hidden", 128)
            self.encoder = StateEncoder(self.in_channels, self.container[:2], **network)
            self.heads = nn.ModuleList(
                QHead(self.encoder, self.container, orientations, action_mode, hidden) for _ in range(2))
        else:
            self.q1 = QValueNetwork(**shape, **network)
            self.q2 = QValueNetwork(**shape, **network)
        self.out_keys = ["action_value"]

    def q_values(self, td: TensorDictBase) -> torch.Tensor:
        """(N, 2, A) twin Q(s, .) for a flat tensordict."""
        observation = self.observe(td)
        if self.shared_encoder:
            fmap, flat = self.encoder(observation.planes)
            inputs = candidate_inputs(fmap, observation, self.container) if self.action_mode == "candidates" else None
            return torch.stack([head(fmap, flat, observation, inputs) for head in self.heads], 1)
        return torch.stack([self.q1.q_values(observation), self.q2.q_values(observation)], 1)

    def compute(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        return {"action_value": self.q_values(td)}


class ValueNetwork(_CriticBase):
    """V(s): the encoder's flat embedding, plus (candidates mode) a pooled read-out of the
    candidates' inputs, through an MLP; writes ``state_value`` (..., 1)."""

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        num_candidates: int = 64,
        lookahead: int = 1,
        planes: Sequence[str] = (),
        side_range: tuple[int, int] | None = None,
        channels: Sequence[int] = (32, 64, 64),
        embedding: int = 256,
        hidden: int = 128,
    ) -> None:
        super().__init__(container, orientations, action_mode, num_candidates, lookahead, planes, side_range)
        self.encoder = StateEncoder(self.in_channels, self.container[:2], channels, embedding)
        pooled = 0
        if action_mode == "candidates":
            self.candidate = nn.Sequential(nn.Linear(candidate_input_size(self.encoder.out_channels), hidden),
                                           nn.ReLU())
            pooled = hidden
        self.value = nn.Sequential(nn.Linear(embedding + pooled, hidden), nn.ReLU(), OutputLinear(hidden, 1))
        self.out_keys = ["state_value"]

    def compute(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        observation = self.observe(td)
        fmap, flat = self.encoder(observation.planes)
        parts = [flat]
        if self.action_mode == "candidates":
            hidden = self.candidate(candidate_inputs(fmap, observation, self.container))
            valid = td["action_mask"].unsqueeze(-1)
            parts.append(hidden.masked_fill(~valid, 0.0).amax(1))
        return {"state_value": self.value(torch.cat(parts, -1))}
