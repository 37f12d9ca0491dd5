"""What the actors share: logits modules under TorchRL's ``ProbabilisticActor``.

An actor here is a *logits module* (:class:`LogitsModule`: the categorical head or the
diffusion chain) that writes ``logits`` (..., A), infeasible actions already at a large finite
negative, wrapped by :func:`make_actor` in a ``ProbabilisticActor`` with a
``MaskedCategorical`` (``neg_inf=-1e9``, never ``-inf``). So ``get_dist``, ``log_prob`` and
TorchRL's losses (``DiscreteSACLoss``, ``ClipPPOLoss``) take binpack's actors unchanged, and
exploration follows ``set_exploration_type``: ``RANDOM`` samples, ``DETERMINISTIC`` (and the
default) takes the most likely action.

Options every logits module has:

* ``mask_predictor``: the paper's feasibility MLP on the flat state embedding; its logits are
  written as ``feasibility_logits`` (the loss trains it with BCE against the true mask). With
  ``mask_mode="predicted"`` the policy masks with its prediction (``predicted_mask``, never
  empty) instead of the env's ``action_mask``, for deployment without the true mask.
* ``prior_scale`` (candidates mode): ``prior_scale`` times each candidate's contact area
  (best fit's score, over the box's surface) is added to the logits; the heads' last layers
  then start near zero, so a fresh network acts like a soft best fit and learning corrects it (0 = off).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from binpack.modules import CategoricalLogits
    >>> actor = make_actor(CategoricalLogits(container=(10, 10, 10), orientations=2, channels=(8,), embedding=16))
    >>> td = TensorDict({"height_map": torch.zeros(3, 10, 10, dtype=torch.long),
    ...                  "items": torch.full((3, 1, 3), 2),
    ...                  "action_mask": torch.ones(3, 200, dtype=torch.bool)}, batch_size=[3])
    >>> out = actor(td)
    >>> out["action"].shape, out["action_log_prob"].shape, out["logits"].shape
    (torch.Size([3]), torch.Size([3]), torch.Size([3, 200]))
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from binpack.batched import EnvShape, PackingModule
from binpack.envs.packing import num_actions
from binpack.modules.encoder import observation_in_keys, prepare_observation
from binpack.modules.features import CANDIDATE_FEATURES, PlacementPlanes
from binpack.modules.precision import OutputLinear

MASKED_LOGIT = -1e9  # finite: -inf makes NaN in masked softmax / SAC targets
MASK_MODES = ("true", "predicted")
CONTACT_AREA = CANDIDATE_FEATURES.index("contact_area")


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``logits`` with infeasible actions at a large finite negative (never -inf)."""
    return logits.masked_fill(~mask, MASKED_LOGIT)


def is_random() -> bool:
    """True when actions are sampled (``ExplorationType.RANDOM``, as in TorchRL collectors)."""
    return exploration_type() == ExplorationType.RANDOM


def make_planes(container, orientations: int, action_mode: str, names, side_range=None) -> PlacementPlanes | None:
    """The grid placement planes an encoder reads (None when there are none). In candidates
    mode placements are described per candidate instead (:mod:`binpack.modules.features`)."""
    names = tuple(names or ())
    if not names:
        return None
    if action_mode != "grid":
        raise ValueError(f"placement planes {list(names)} need grid actions; candidates carry their own features")
    return PlacementPlanes(container, orientations, names, side_range=side_range)


class LogitsModule(PackingModule):
    """Base of the logits networks: the shared options (see the module docstring) and
    masking. Subclasses implement :meth:`raw_logits` (unmasked logits and the flat embedding)."""

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        action_mode: str = "grid",
        num_candidates: int = 64,
        lookahead: int = 1,
        planes: Sequence[str] = (),
        side_range: tuple[int, int] | None = None,
        mask_mode: str = "true",
        mask_predictor: nn.Module | None = None,
        prior_scale: float = 0.0,
    ) -> None:
        super().__init__()
        self.num_actions = num_actions(container, orientations, action_mode, num_candidates)
        if mask_mode not in MASK_MODES:
            raise ValueError(f"unknown mask_mode {mask_mode!r}; expected one of {MASK_MODES}")
        if mask_mode == "predicted" and mask_predictor is None:
            raise ValueError("mask_mode='predicted' needs a mask_predictor")
        if prior_scale and action_mode != "candidates":
            raise ValueError("prior_scale needs candidates actions (the prior is each candidate's contact area)")
        self.container = tuple(int(v) for v in container)
        self.orientations = orientations
        self.action_mode = action_mode
        self.env_shape = EnvShape(self.container, orientations, action_mode, self.num_actions, lookahead)
        self.planes = make_planes(container, orientations, action_mode, planes, side_range)
        self.max_side = int(side_range[1]) if side_range is not None else None
        self.in_channels = 1 + 3 * lookahead + (self.planes.channels if self.planes is not None else 0)
        self.mask_mode = mask_mode
        self.mask_predictor = mask_predictor
        self.prior_scale = float(prior_scale)
        self.mask_key = "action_mask" if mask_mode == "true" else "predicted_mask"
        self.in_keys = observation_in_keys(action_mode)
        self.out_keys = ["logits"] + (["feasibility_logits"] if mask_predictor is not None else [])
        if mask_mode == "predicted":
            self.out_keys.append("predicted_mask")

    def observe(self, td: TensorDictBase):
        return prepare_observation(td, self.container, self.planes, self.action_mode, self.max_side)

    def raw_logits(self, td: TensorDictBase, observation, train: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Unmasked logits (N, A) and the flat embedding (N, E) of a flat tensordict (the
        embedding feeds the mask predictor only: a network without one may return None).
        ``observation`` (:class:`~binpack.modules.encoder.Observation`): ``planes`` (N, C, L, W),
        and in candidates mode ``candidates`` (N, K, 6: position and oriented sides) and
        ``candidate_features`` (N, K, F), None in grid mode; ``train``: the call is the
        loss's (for the diffusion actor, the chain gradients go through), not acting."""
        raise NotImplementedError

    def compute(self, td: TensorDictBase, train: bool = False) -> dict[str, torch.Tensor]:
        """Outputs for a flat tensordict; ``train``: the training computation (for the
        diffusion actor, the chain that gradients go through)."""
        observation = self.observe(td)
        raw, flat = self.raw_logits(td, observation, train)
        return self.finish(td, observation, raw, flat)

    def finish(self, td: TensorDictBase, observation, raw: torch.Tensor, flat: torch.Tensor | None) -> dict:
        """Prior, mask prediction and masking of the raw logits."""
        mask = td["action_mask"]
        if not isinstance(raw, torch.Tensor) or raw.shape != mask.shape:
            got = tuple(raw.shape) if isinstance(raw, torch.Tensor) else type(raw).__name__
            raise ValueError(f"{type(self).__name__}.raw_logits returned logits of shape {got}; "
                             f"the env's actions need {tuple(mask.shape)} (a batch of {self.num_actions} actions)")
        if self.mask_predictor is not None and flat is None:
            raise ValueError(f"{type(self).__name__}.raw_logits returned no embedding (None), which its mask "
                             f"predictor reads: build it without one (agent.mask_predictor=false)")
        if self.prior_scale:
            raw = raw + self.prior_scale * observation.candidate_features[..., CONTACT_AREA]
        out = {}
        if self.mask_predictor is not None:
            out["feasibility_logits"] = self.mask_predictor(flat)
            if self.mask_mode == "predicted":
                feasibility = out["feasibility_logits"].detach()
                mask = (feasibility > 0).scatter(-1, feasibility.argmax(-1, keepdim=True), True)
                out["predicted_mask"] = mask
        out["logits"] = masked_logits(raw, mask)
        return out


def start_near_zero(*layers: nn.Module, gain: float = 0.01) -> None:
    """Shrink the output layers of a logits head, so a fresh actor's logits are the prior's
    (uniform without one) up to a small perturbation that still passes gradients back."""
    with torch.no_grad():
        for layer in layers:
            layer.weight.mul_(gain)
            if layer.bias is not None:
                layer.bias.zero_()


def make_actor(logits_module: LogitsModule) -> ProbabilisticActor:
    """``logits_module`` under a ``ProbabilisticActor`` with a masked categorical (finite
    fill value), writing ``action`` and ``action_log_prob``."""
    return ProbabilisticActor(
        logits_module,
        in_keys={"logits": "logits", "mask": logits_module.mask_key},
        distribution_class=MaskedCategorical,
        distribution_kwargs={"neg_inf": MASKED_LOGIT},
        return_log_prob=True,
    )


def logits_module_of(actor: nn.Module) -> LogitsModule:
    """The logits module of a ``make_actor`` actor (or the module itself)."""
    if isinstance(actor, LogitsModule):
        return actor
    first = actor.module[0] if hasattr(actor, "module") else None
    if isinstance(first, LogitsModule):
        return first
    raise TypeError(f"expected a binpack actor (make_actor(...)) or its logits module, got {type(actor).__name__}")


class MaskPredictor(nn.Module):
    """Feasibility logits for every action from the flat state embedding (the paper's MLP),
    trained with BCE against the env's true mask.

    Example:
        >>> import torch
        >>> MaskPredictor(embedding=256, actions=600)(torch.zeros(2, 256)).shape
        torch.Size([2, 600])
    """

    def __init__(self, embedding: int, actions: int, hidden: int = 256) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(embedding, hidden), nn.ReLU(), OutputLinear(hidden, actions))

    def forward(self, flat: torch.Tensor) -> torch.Tensor:
        return self.net(flat)
