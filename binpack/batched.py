"""TensorDict modules over any batch shape, checked against the env they were built for.

:class:`PackingModule` is the base of binpack's networks and heuristics: it accepts any
leading batch shape (``[B]``, ``[B, T]``, a ``[2, 4]`` batched env), computes on the flattened
batch and restores the caller's shape; :class:`EnvShape` names any mismatch between a
tensordict and the env shape the module was built for (grid, orientations, action count).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> shape = EnvShape((10, 10, 10), orientations=2, action_mode="grid", num_actions=200)
    >>> shape.check(TensorDict({"action_mask": torch.ones(3, 600, dtype=torch.bool)}, [3]), "best_fit")
    Traceback (most recent call last):
    ...
    ValueError: best_fit was built for a 10x10 grid, 2 orientation(s), grid actions (A = 200), lookahead 1, but action_mask has 600 actions
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


class EnvShape(NamedTuple):
    """The env a network is built for; :meth:`check` names any mismatch of a tensordict."""

    container: tuple[int, int, int]
    orientations: int
    action_mode: str
    num_actions: int | None  # None: any (candidates of any K)
    lookahead: int | None = 1  # None: any

    def check(self, td: TensorDictBase, owner: str) -> None:
        L, W, _ = self.container
        built = f"{owner} was built for a {L}x{W} grid, {self.orientations} orientation(s), {self.action_mode} actions"
        if self.num_actions is not None:
            built += f" (A = {self.num_actions})"
        if self.lookahead is not None:
            built += f", lookahead {self.lookahead}"
        mask = td.get("action_mask", None)
        if mask is not None and self.num_actions is not None and mask.shape[-1] != self.num_actions:
            raise ValueError(f"{built}, but action_mask has {mask.shape[-1]} actions")
        height_map = td.get("height_map", None)
        if height_map is not None and tuple(height_map.shape[-2:]) != (L, W):
            raise ValueError(f"{built}, but height_map is {tuple(height_map.shape[-2:])}")
        items = td.get("items", None)
        if items is not None and self.lookahead is not None and items.shape[-2] != self.lookahead:
            raise ValueError(f"{built}, but items holds {items.shape[-2]} item(s)")
        candidates = td.get("candidates", None)
        if (self.action_mode == "candidates" and candidates is not None and self.num_actions is not None
                and candidates.shape[-2] != self.num_actions):
            raise ValueError(f"{built}, but candidates holds {candidates.shape[-2]}")


class PackingModule(TensorDictModuleBase):
    """Base of the networks: any leading batch shape, a named error for a foreign env.

    Subclasses set ``in_keys``, ``out_keys`` and ``env_shape`` and implement
    :meth:`compute` on a tensordict with one batch dimension, returning ``{key: tensor}`` with
    the batch first; :meth:`forward` flattens and restores the caller's batch shape.
    """

    env_shape: EnvShape

    def compute(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def flat(self, td: TensorDictBase) -> TensorDictBase:
        """``td``'s inputs with one batch dimension (checked against the env shape)."""
        self.env_shape.check(td, type(self).__name__)
        inputs = td.select(*self.in_keys, strict=False)
        if inputs.batch_dims == 1:
            return inputs
        return inputs.reshape(inputs.batch_size.numel())  # not -1: ambiguous for an empty batch

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        batch = td.batch_size
        inputs = self.flat(td)
        if inputs.batch_size.numel() == 0:
            # an empty batch: the kernels' reshapes cannot infer a size from no rows, so compute
            # on one all-zero row (finite for any mask) and keep none of it
            blank = inputs.apply(lambda value: value.new_zeros((1, *value.shape[1:])), batch_size=[1])
            outputs = {key: value[:0] for key, value in self.compute(blank).items()}
        else:
            outputs = self.compute(inputs)
        for key, value in outputs.items():
            td.set(key, value.reshape(*batch, *value.shape[1:]))
        return td
