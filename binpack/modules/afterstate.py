"""The value of an afterstate: a height map before the next item is known.

:class:`AfterstateValue` W(h) estimates ``E_item V(h, item)``, the critic's value of the state
an afterstate ``h`` becomes once the next item arrives, averaged over the next item: over the item
distribution, or over the generator's own order given ``h`` when fitted to episodes' real next items.
It stands in for the probe items of :class:`~binpack.modules.search.CriticLookahead`: with
``afterstate=W`` the search scores each of the actor's top candidates by
``reward + gamma * W(afterstate)`` (plus the actor weight's term) instead of building and
valuing every probe item's state, one small CNN pass over ``top_k`` maps per decision instead
of ``top_k * samples`` feasibility kernels, candidate rankings and critic passes.
``experiments/afterstate_fit.py`` fits W to a trained agent's critic (the probe mean over fresh
probe draws, or the value with the episode's real next item, on states the agent visits) and stores
it in a copy of the agent's checkpoint. :class:`AfterstateEnsemble` is the mean of several such
networks fitted to the same critic (``experiments/afterstate_ensemble.py``), for members fitted to
different targets, which err differently (tried on 2-orientation CUT-1: higher on validation, level
on the test files; the experiments report).

Example:
    >>> import torch
    >>> value = AfterstateValue(container=(10, 10, 10), channels=(8,), embedding=16, hidden=16)
    >>> value(torch.zeros(3, 10, 10, dtype=torch.long)).shape
    torch.Size([3])
    >>> AfterstateValue(**value.config()).config() == value.config()
    True
    >>> other = AfterstateValue(container=(10, 10, 10), channels=(8,), embedding=16, hidden=16)
    >>> maps = torch.randint(0, 10, (3, 10, 10))
    >>> torch.allclose(AfterstateEnsemble([value, other])(maps), (value(maps) + other(maps)) / 2)
    True
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from binpack.modules.encoder import StateEncoder


class AfterstateValue(nn.Module):
    """See the module docstring: (..., L, W) integer height maps -> (...,) values."""

    def __init__(self, container: Sequence[int], channels: Sequence[int] = (16, 32), embedding: int = 128,
                 hidden: int = 64) -> None:
        super().__init__()
        self.container = tuple(int(c) for c in container)
        self.channels, self.embedding, self.hidden = tuple(int(c) for c in channels), int(embedding), int(hidden)
        self.encoder = StateEncoder(1, self.container[:2], self.channels, self.embedding)
        self.value = nn.Sequential(nn.Linear(self.embedding, self.hidden), nn.ReLU(), nn.Linear(self.hidden, 1))

    def config(self) -> dict:
        """The constructor's arguments (a checkpoint stores them beside the weights)."""
        return {"container": list(self.container), "channels": list(self.channels), "embedding": self.embedding,
                "hidden": self.hidden}

    def forward(self, height_maps: torch.Tensor) -> torch.Tensor:
        L, W, H = self.container
        if tuple(height_maps.shape[-2:]) != (L, W):
            raise ValueError(f"AfterstateValue was built for a {L}x{W} grid, got height maps of shape "
                             f"{tuple(height_maps.shape)}")
        batch = height_maps.shape[:-2]
        planes = height_maps.reshape(-1, 1, L, W).float() / float(H)
        return self.value(self.encoder(planes)[1]).view(batch)


class AfterstateEnsemble(nn.Module):
    """The mean of the ``members``' values (:class:`AfterstateValue` networks of one container)."""

    def __init__(self, members: Sequence[AfterstateValue]) -> None:
        super().__init__()
        if not members:
            raise ValueError("AfterstateEnsemble needs at least one member")
        containers = {member.container for member in members}
        if len(containers) != 1:
            raise ValueError(f"AfterstateEnsemble members were built for different containers: {sorted(containers)}")
        self.members = nn.ModuleList(members)
        self.container = members[0].container

    def forward(self, height_maps: torch.Tensor) -> torch.Tensor:
        return torch.stack([member(height_maps) for member in self.members]).mean(0)
