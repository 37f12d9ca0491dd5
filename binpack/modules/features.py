"""Per-orientation placement feature planes for the encoders.

Besides the paper's L x W x 4 state, the encoders can read, for every orientation o and cell
(x, y), planes describing the placement (o, x, y) of the current item:

* ``mask``: feasible (the env's ``action_mask``);
* ``height``: resting height z / H;
* ``contact``: the fraction of the box's bottom and side faces touching the floor, walls or
  boxes (:func:`binpack.heuristics.grid.contact_area`);
* ``waste``: the volume left empty under the box, area * z - (sum of heights under it), over
  area * H.

They are exact functions of ``height_map`` and ``item``, computed with the env's own kernels;
the non-mask planes are zero where the placement is infeasible (grid mode) or out of the
container (candidates mode, whose mask is per candidate, so there is no ``mask`` plane), and
finite for the empty item (0, 0, 0) of an episode whose sequence has run out.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> planes = PlacementPlanes((4, 4, 4), orientations=1, names=("mask", "height", "contact"))
    >>> td = TensorDict({"height_map": torch.zeros(1, 4, 4, dtype=torch.long),
    ...                  "item": torch.tensor([[2, 2, 2]]),
    ...                  "action_mask": torch.ones(1, 16, dtype=torch.bool)}, batch_size=[1])
    >>> planes(td).shape, round(float(planes(td)[0, 2, 0, 0]), 3)  # corner: floor 4 + walls 2*4 of 20 faces
    (torch.Size([1, 3, 4, 4]), 0.6)
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from binpack.envs.geometry import FeasibilityKernel, oriented_sizes

PLANES = ("mask", "height", "contact", "waste")


class PlacementPlanes(nn.Module):
    """Feature planes (N, len(names) * O, L, W) of the current item's placements."""

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        names: Sequence[str] = ("mask",),
        grid_mask: bool = True,
        side_range: tuple[int, int] | None = None,
    ) -> None:
        super().__init__()
        unknown = set(names) - set(PLANES)
        if unknown:
            raise ValueError(f"unknown placement planes {sorted(unknown)}; expected some of {PLANES}")
        if "mask" in names and not grid_mask:
            raise ValueError("the 'mask' plane needs grid actions (in candidates mode the mask is per candidate)")
        self.grid_mask = grid_mask
        self.container = tuple(int(v) for v in container)
        self.orientations = orientations
        self.names = tuple(names)
        self.channels = len(self.names) * orientations
        side_range = side_range or (1, max(self.container))
        self._kernel = FeasibilityKernel(self.container, orientations, "none", side_range=tuple(side_range))
        self.cache_key = "placement_planes_" + "_".join(self.names)

    @property
    def in_keys(self) -> list[str]:
        keys = ["action_mask"] if self.grid_mask else []
        return keys + (["height_map", "item"] if set(self.names) - {"mask"} else [])

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        """The planes of ``td``'s states, cached in ``td`` (networks reading the same states
        share one computation)."""
        cached = td.get(self.cache_key, None)
        if cached is None:
            cached = self.compute(td)
            td.set(self.cache_key, cached)
        return cached

    def compute(self, td: TensorDictBase) -> torch.Tensor:
        from binpack.heuristics.base import Placements
        from binpack.heuristics.grid import contact_area, footprint_sum

        L, W, H = self.container
        n = td.shape[0]
        planes = []
        placements = None
        if set(self.names) - {"mask"}:
            height_map = td["height_map"].long()
            sizes = oriented_sizes(td["item"].long(), self.orientations)
            z = self._kernel(height_map, sizes)[1].long()
            placements = Placements(height_map, sizes, z, z <= H, self.container)
        feasible = td["action_mask"].view(n, self.orientations, L, W) if self.grid_mask else None
        for name in self.names:
            if name == "mask":
                planes.append(feasible.float())
                continue
            if name == "height":
                value = placements.z.float() / H
            elif name == "contact":
                faces = placements.lx * placements.ly + 2 * placements.lz * (placements.lx + placements.ly)
                value = contact_area(placements).float() / faces.clamp(min=1)
            else:
                area = placements.lx * placements.ly
                waste = area * placements.z - footprint_sum(placements.height_map, placements)
                value = waste.float() / (area * H).clamp(min=1)
            planes.append(value * feasible if feasible is not None else value * (placements.z <= H))
        return torch.cat(planes, 1)
