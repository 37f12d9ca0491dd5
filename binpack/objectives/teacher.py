"""The search teacher's term, shared by the SAC and PPO losses (expert iteration).

``teacher_action`` holds, per state, the action a decision-time search chose
(:class:`~binpack.modules.search.CriticLookahead`; ``binpack.train`` labels a share of the
collected states) or -1 where the state was not labelled. The term is the mean over labelled
states of ``max(0, log c - log pi(label|s))``: plain cross-entropy for a confidence ``c`` of 1;
below 1 a label stops pulling once the policy gives it probability ``c`` (a hinge, so the labels
cannot drive the logits into saturation or the entropy to zero). :func:`teacher_agreement`, the
share of labelled states whose label is the policy's likeliest action, is what the losses log
beside it (``teacher_agreement``).

Example:
    >>> import math, torch
    >>> log_p = torch.log(torch.tensor([0.5, 0.9, 0.2]))   # log pi(label|s) of three states
    >>> labels = torch.tensor([3, 1, -1])                   # the third was not labelled
    >>> round(float(teacher_loss(log_p, labels, math.log(0.8))), 4)   # (log 0.8 - log 0.5) / 2
    0.235
    >>> float(teacher_agreement(torch.tensor([[0.0, 2.0], [1.0, 0.0], [0.0, 1.0]]), torch.tensor([1, 1, -1])))
    0.5
"""

from __future__ import annotations

import math

import torch


def check_confidence(confidence: float) -> float:
    """``log(confidence)``, for a confidence in (0, 1]."""
    if not 0.0 < confidence <= 1.0:
        raise ValueError(f"teacher_confidence must be in (0, 1], got {confidence}")
    return math.log(confidence)


def teacher_loss(label_log_prob: torch.Tensor, teacher_action: torch.Tensor, log_confidence: float) -> torch.Tensor:
    """See the module docstring. ``label_log_prob`` (n,): the policy's log-probability of each
    state's label (any value where ``teacher_action`` is -1); ``teacher_action`` (n,)."""
    labelled = teacher_action.view(-1) >= 0
    shortfall = (log_confidence - label_log_prob.view(-1)).clamp(min=0)
    return torch.where(labelled, shortfall, 0.0).sum() / labelled.sum().clamp(min=1)


def teacher_agreement(logits: torch.Tensor, teacher_action: torch.Tensor) -> torch.Tensor:
    """The share of labelled states (``teacher_action`` >= 0) whose label is the argmax of
    ``logits`` (n, A), masked as the policy's; 0 without labels."""
    teacher_action = teacher_action.view(-1)
    labelled = teacher_action >= 0
    agree = logits.detach().argmax(-1).view(-1) == teacher_action
    return (agree & labelled).sum() / labelled.sum().clamp(min=1)
