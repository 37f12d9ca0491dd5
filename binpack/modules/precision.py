"""Output layers that keep float32 under bfloat16 autocast (``precision=bfloat16``).

With ``torch.autocast(dtype=torch.bfloat16)`` (the learner's option: AMX units on recent x86
CPUs, tensor cores on GPUs) every linear and conv layer computes in bfloat16, whose 8-bit
mantissa rounds a Q value of 8 to steps of 0.06, coarser than the gaps between the candidates
the actor must rank. The networks' output layers (Q, V, logits, feasibility logits, the
denoiser's output) are these subclasses instead: the same parameters (state dicts are
unchanged), computed in float32 under autocast, so bfloat16 speeds up the hidden layers and the
scores are not rounded to bfloat16 (they still carry the hidden layers' rounding error).
Without autocast they are the plain layers.

Example:
    >>> import torch
    >>> layer = OutputLinear(4, 1)
    >>> with torch.autocast("cpu", dtype=torch.bfloat16):
    ...     layer(torch.ones(2, 4, dtype=torch.bfloat16)).dtype
    torch.float32
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def _in_float32(x: torch.Tensor, layer):
    """``layer(x)``; under autocast, with autocast off and ``x`` in float32 (float64 stays)."""
    if not torch.is_autocast_enabled(x.device.type):  # acting: no context to enter per call
        return layer(x)
    with torch.autocast(x.device.type, enabled=False):
        return layer(x if x.dtype == torch.float64 else x.float())


class OutputLinear(nn.Linear):
    """``nn.Linear`` computed in float32 (float64 stays float64) under any autocast."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _in_float32(x, lambda v: F.linear(v, self.weight, self.bias))


class OutputConv2d(nn.Conv2d):
    """``nn.Conv2d`` computed in float32 (float64 stays float64) under any autocast."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _in_float32(x, lambda v: self._conv_forward(v, self.weight, self.bias))


def output_addmm(bias: torch.Tensor, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``bias + x @ weight.t()`` in float32 under any autocast (a functional output layer)."""
    return _in_float32(x, lambda v: torch.addmm(bias, v, weight.t()))
