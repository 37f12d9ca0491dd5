"""What every discrete packing policy shares: masking, acting, the critic hook.

Subclasses implement :meth:`DiscretePolicy.logits` (masked logits, (N, A)); ``forward``
honours ``set_exploration_type``: ``RANDOM`` samples the categorical, ``DETERMINISTIC`` takes
the argmax. Writes ``action``, ``logits`` and ``action_log_prob``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, exploration_type

MASKED_LOGIT = -1e9  # finite: -inf makes NaN in masked softmax / SAC targets

MASK_MODES = ("true", "predicted", "both")


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``logits`` with infeasible actions at a large finite negative (never -inf)."""
    return logits.masked_fill(~mask, MASKED_LOGIT)


def is_deterministic() -> bool:
    return exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN)


class DiscretePolicy(TensorDictModuleBase):
    """Base of the actors. ``mask_mode``: ``"true"`` uses the env's mask; ``"predicted"`` the
    mask predictor's (for deployment without the true mask); ``"both"`` the true mask plus the
    predictor's log-sigmoid feasibility added to the logits."""

    def __init__(self, action_mode: str, mask_mode: str = "true", mask_predictor: nn.Module | None = None) -> None:
        super().__init__()
        if action_mode not in ("grid", "candidates"):
            raise ValueError(f"unknown action_mode {action_mode!r}; expected 'grid' or 'candidates'")
        if mask_mode not in MASK_MODES:
            raise ValueError(f"unknown mask_mode {mask_mode!r}; expected one of {MASK_MODES}")
        if mask_mode != "true" and mask_predictor is None:
            raise ValueError(f"mask_mode={mask_mode!r} needs a mask_predictor")
        self.action_mode = action_mode
        self.mask_mode = mask_mode
        self.mask_predictor = mask_predictor
        self.in_keys = ["state", "action_mask"] + (["candidates"] if action_mode == "candidates" else [])
        self.out_keys = ["action", "logits", "action_log_prob"]

    def logits_and_features(self, td: TensorDictBase, **chain) -> tuple[torch.Tensor, torch.Tensor]:
        """Masked logits (N, A) and the flat state embedding (N, E) they came from."""
        raise NotImplementedError

    def logits(self, td: TensorDictBase, *chain, **options) -> torch.Tensor:
        return self.logits_and_features(td, *chain, **options)[0]

    def features(self, td: TensorDictBase) -> torch.Tensor:
        """The flat state embedding (N, E) the mask predictor reads."""
        raise NotImplementedError

    def apply_mask(self, logits: torch.Tensor, td: TensorDictBase, flat: torch.Tensor | None = None) -> torch.Tensor:
        if self.mask_mode == "true":
            return masked_logits(logits, td["action_mask"])
        feasibility = self.mask_predictor(self.features(td) if flat is None else flat)
        if self.mask_mode == "both":
            return masked_logits(logits + nn.functional.logsigmoid(feasibility), td["action_mask"])
        predicted = (feasibility > 0).scatter(1, feasibility.argmax(-1, keepdim=True), True)
        return masked_logits(logits, predicted)

    def act(self, td: TensorDictBase, logits: torch.Tensor) -> TensorDictBase:
        action = logits.argmax(-1) if is_deterministic() else torch.distributions.Categorical(logits=logits).sample()
        td.set("action", action)
        td.set("logits", logits)
        td.set("action_log_prob", torch.log_softmax(logits, -1).gather(1, action.unsqueeze(1)).squeeze(1))
        return td

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        return self.act(td, self.logits(td))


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
        self.net = nn.Sequential(nn.Linear(embedding, hidden), nn.ReLU(), nn.Linear(hidden, actions))

    def forward(self, flat: torch.Tensor) -> torch.Tensor:
        return self.net(flat)
