"""Mask-aware warm-up for collectors.

TorchRL's ``init_random_frames`` uses a random policy built from the action spec, which
ignores the per-step mask. :class:`RandomWarmup` wraps a policy and, while its ``warmup``
buffer is True, acts uniformly among the feasible actions, or with a ``teacher`` policy (a
heuristic, e.g. best fit, to fill the replay buffer with good transitions); the training loop
clears the buffer after the warm-up frames, and because it is a buffer the change reaches
collector workers with the weights.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from tensordict.nn import TensorDictModule
    >>> greedy = TensorDictModule(lambda m: m.float().argmax(-1), ["action_mask"], ["action"])
    >>> policy = RandomWarmup(greedy)
    >>> td = TensorDict({"action_mask": torch.tensor([[False, True, True]])}, batch_size=[1])
    >>> int(policy(td)["action"]) in (1, 2)
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn


class RandomWarmup(TensorDictModuleBase):
    """``policy`` after the warm-up; during it a uniformly random feasible action, or the
    ``teacher``'s."""

    def __init__(self, policy: nn.Module, warmup: bool = True, teacher: nn.Module | None = None) -> None:
        super().__init__()
        self.policy = policy
        object.__setattr__(self, "teacher", teacher)  # not a submodule: it has no weights to sync
        self.in_keys = list(getattr(policy, "in_keys", ["action_mask"]))
        self.out_keys = list(getattr(policy, "out_keys", ["action"]))
        self.register_buffer("warmup", torch.tensor(bool(warmup)))

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if not bool(self.warmup):
            return self.policy(td)
        if self.teacher is not None:
            return self.teacher(td)
        mask = td["action_mask"]
        scores = torch.rand(mask.shape, device=mask.device).masked_fill_(~mask, -1.0)
        td.set("action", scores.argmax(-1))
        return td
