"""Best fit with a one-step lookahead over the next item: a search heuristic.

Online packing shows one item at a time, but the item *distribution* is known (the size types
of the source). :class:`LookaheadBestFit` scores the ``top_k`` feasible placements by best
fit's contact, each by

    contact(a) / surface + weight * mean over probe items i of best(afterstate(a), i)

with ``best(s, i)`` the largest contact fraction any feasible placement of item ``i`` reaches
in state ``s`` (-1 where it fits nowhere), over ``samples`` probe items drawn once from the
size types (a fixed, seeded draw: decisions are reproducible and independent of the batch).
It is one expectimax step of search with best fit as the leaf value, computed for the whole
batch at once with the env's own kernels. It beats best fit by about three points on the test
files (experiments/README.md); its decision cost is ``top_k * samples`` feasibility and
contact evaluations.

Example:
    >>> from binpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, items="rs", orientations=6, support="com")
    >>> td = LookaheadBestFit.from_env(env)(env.reset())
    >>> bool(td["action_mask"].gather(1, td["action"].unsqueeze(1)).all())
    True
"""

from __future__ import annotations

from typing import Sequence

import torch

from binpack.envs.geometry import FeasibilityKernel, SupportParams, oriented_sizes, place_boxes
from binpack.heuristics.base import Heuristic, Placements, all_item_types, probe_items
from binpack.heuristics.ems import NO_OPINION
from binpack.heuristics.grid import contact_area


def surface(sizes: torch.Tensor) -> torch.Tensor:
    """The whole surface 2 (lw + wh + lh) of boxes (..., 3), the same in every orientation."""
    lx, ly, lz = sizes.unbind(-1)
    return 2 * (lx * ly + ly * lz + lx * lz)


class LookaheadBestFit(Heuristic):
    """Best fit plus one expectimax step over the next item (see the module docstring).

    Args (beyond :class:`~binpack.heuristics.base.Heuristic`'s): support, support_params: the
    env's support rule (the next item's placements must be feasible); top_k: placements
    expanded; samples: probe items; weight: of the next step's best contact.
    """

    name = "lookahead"

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        item_types: torch.Tensor | None = None,
        side_range: tuple[int, int] | None = None,
        seed: int = 0,
        num_candidates: int | None = None,
        support: str = "com",
        support_params: SupportParams | dict | None = None,
        top_k: int = 4,
        samples: int = 8,
        weight: float = 0.5,
    ) -> None:
        super().__init__(container, orientations, action_mode, item_types, side_range, seed, num_candidates)
        if top_k < 1 or samples < 1:
            raise ValueError(f"top_k and samples must be >= 1, got {top_k} and {samples}")
        self.top_k, self.weight = top_k, float(weight)
        side_range = side_range or (1, max(self.container))
        self._kernel = FeasibilityKernel(self.container, orientations, support, support_params, side_range)
        types = item_types if item_types is not None else all_item_types(side_range)
        self.register_buffer("probes", probe_items(types, samples, seed), persistent=False)

    @classmethod
    def from_env(cls, env, **kwargs) -> "LookaheadBestFit":
        return super().from_env(env, support=env.support, support_params=env.support_params, **kwargs)

    def best_contact(self, height_maps: torch.Tensor, items: torch.Tensor) -> torch.Tensor:
        """(n,) the largest contact fraction of item ``items[i]`` in ``height_maps[i]`` (-1 where
        it fits nowhere)."""
        sizes = oriented_sizes(items, self.orientations)
        mask, z = self._kernel(height_maps, sizes)
        contact = contact_area(Placements(height_maps, sizes, z.long(), mask, self.container)).float()
        best = torch.where(mask, contact, -1.0).flatten(1).amax(1)
        return torch.where(best < 0, -1.0, best / surface(items).float())

    def score(self, p: Placements) -> torch.Tensor:
        n = p.height_map.shape[0]
        now = contact_area(p).float() / surface(p.sizes[:, 0]).float().view(n, 1, 1, 1)
        now = torch.where(p.mask, now, -1.0).view(n, -1)
        k = min(self.top_k, now.shape[1])
        value, chosen = now.topk(k, 1)  # (n, k) grid actions, best contact first
        L, W, _ = self.container
        orientation, cell = chosen // (L * W), chosen % (L * W)
        lx, ly, lz = p.sizes.gather(1, orientation.unsqueeze(-1).expand(-1, -1, 3)).unbind(-1)
        z = p.z.view(n, -1).gather(1, chosen)
        after = place_boxes(p.height_map.repeat_interleave(k, 0), (cell // W).reshape(-1), (cell % W).reshape(-1),
                            lx.reshape(-1), ly.reshape(-1), (z + lz).reshape(-1))
        m = len(self.probes)
        following = self.best_contact(after.repeat_interleave(m, 0), self.probes.repeat(n * k, 1))
        total = torch.where(value >= 0, value + self.weight * following.view(n, k, m).mean(-1), -NO_OPINION)
        return torch.full_like(now, NO_OPINION).scatter(1, chosen, -total).view(p.shape)
