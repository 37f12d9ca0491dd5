"""TorchRL's ``ClipPPOLoss`` with the search teacher's term (expert iteration on-policy).

:class:`PackingPPOLoss` is ``ClipPPOLoss`` (``loss_objective``, ``loss_critic``,
``loss_entropy``) plus, with ``teacher_weight`` > 0 and a ``teacher_action`` in the batch,
``loss_teacher``: ``teacher_weight`` x :func:`binpack.objectives.teacher.teacher_loss` of the
current policy's log-probability of each labelled state's teacher action (and
``teacher_agreement``, logged). That log-probability
comes from the same distribution the clipped objective's ratio is built from (for the diffusion
actor: its chain run with the transition's stored noise), so the term costs no second actor
pass. With ``teacher_weight`` 0 the loss is ``ClipPPOLoss``'s exactly.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from binpack.modules import CategoricalLogits, ValueNetwork, make_actor
    >>> shape = dict(container=(4, 4, 4), orientations=1, channels=(8,), embedding=16)
    >>> actor, critic = make_actor(CategoricalLogits(**shape)), ValueNetwork(**shape)
    >>> loss = PackingPPOLoss(actor, critic, teacher_weight=1.0)
    >>> mask = torch.ones(3, 16, dtype=torch.bool)
    >>> batch = actor(TensorDict({"height_map": torch.zeros(3, 4, 4, dtype=torch.long),
    ...     "items": torch.ones(3, 1, 3, dtype=torch.long), "action_mask": mask}, batch_size=[3]))
    >>> batch["advantage"], batch["value_target"] = torch.randn(3, 1), torch.randn(3, 1)
    >>> batch["teacher_action"] = torch.tensor([5, -1, 2])
    >>> terms = loss(batch.detach())
    >>> sorted(key for key in terms.keys() if key.startswith("loss_"))
    ['loss_critic', 'loss_entropy', 'loss_objective', 'loss_teacher']
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import ClipPPOLoss

from binpack.objectives.teacher import check_confidence, teacher_agreement, teacher_loss


class PackingPPOLoss(ClipPPOLoss):
    """See the module docstring; the other keywords are ``ClipPPOLoss``'s."""

    def __init__(self, actor, critic, teacher_weight: float = 0.0, teacher_confidence: float = 1.0, **kwargs) -> None:
        super().__init__(actor, critic, **kwargs)
        self.teacher_weight = float(teacher_weight)
        self.teacher_log_confidence = check_confidence(teacher_confidence)
        self._teacher_terms: dict[str, torch.Tensor] = {}

    def _log_weight(self, tensordict: TensorDictBase, adv_shape: torch.Size):
        log_weight, dist, kl_approx, log_is_weight = super()._log_weight(tensordict, adv_shape)
        teacher = tensordict.get("teacher_action", None)
        if self.teacher_weight and teacher is not None:
            teacher = teacher.long()
            # an unlabelled state reads the (feasible) action it took; teacher_loss leaves it out
            label = torch.where(teacher >= 0, teacher, tensordict["action"])
            self._teacher_terms = {
                "loss_teacher": self.teacher_weight * teacher_loss(dist.log_prob(label), teacher,
                                                                   self.teacher_log_confidence),
                "teacher_agreement": teacher_agreement(dist.logits, teacher)}
        return log_weight, dist, kl_approx, log_is_weight

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._teacher_terms = {}
        out = super().forward(tensordict)
        for key, value in self._teacher_terms.items():
            out.set(key, value)
        self._teacher_terms = {}
        return out
