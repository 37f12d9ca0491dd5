"""Discrete soft actor-critic for masked packing actions, with diffusion-chain gradients.

:class:`PackingSACLoss` (a TorchRL ``LossModule``) returns

* ``loss_qvalue``: twin critics against the soft target
  ``r + gamma^k (1 - terminated) sum_a' pi(a'|s') (min Q_target(s', a') - alpha log pi(a'|s'))``,
  the sum over feasible actions only (pi is 0 elsewhere); ``k`` is the transition's
  ``steps_to_next_obs`` (n-step transitions, :func:`binpack.objectives.n_step_transitions`;
  1 when absent) and ``r`` its discounted reward sum;
* ``loss_actor``: ``sum_a pi(a|s) (alpha log pi(a|s) - min Q(s, a))``, the gradient going
  through the actor's training computation (for the diffusion actor its reverse chain,
  ``train_steps`` steps);
* ``loss_alpha``: automatic temperature, the target entropy ``target_entropy_ratio *
  log(#feasible actions)`` per state (states with a single feasible action carry no
  information about the temperature and are left out);
* ``loss_mask``: BCE of the feasibility-mask predictor against the true mask;
* ``loss_denoise`` (weight ``denoise_weight``, 0 = off): the DDPM loss on replay actions,
  each encoded as a logit vector (+1 on the action, -1 elsewhere);
* ``loss_teacher`` (weight ``teacher_weight``, 0 = off): the policy's cross-entropy on the
  actions a search teacher chose, hinged at ``teacher_confidence``
  (:func:`binpack.objectives.teacher.teacher_loss`, the policy-improvement step of expert
  iteration);

Everything is finite for any mask, an all-False one included (such a row contributes
nothing): infeasible logits sit at a finite -1e9 and their log-probabilities are zeroed before
any product. Any leading batch shape. Target critics follow ``SoftUpdate``. The transition's
keys are TorchRL's ``set_keys`` ones (``action``, ``reward``, ``terminated`` under ``"next"``,
``steps_to_next_obs``, ``teacher_action``); ``in_keys`` lists what a batch must hold. The soft
target is the loss's own (an expectation over the feasible actions): it takes no TorchRL value
estimator.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from binpack.modules import CategoricalLogits, TwinQCritic, make_actor
    >>> shape = dict(container=(4, 4, 4), orientations=1, channels=(8,), embedding=16)
    >>> loss = PackingSACLoss(make_actor(CategoricalLogits(**shape)), TwinQCritic(**shape))
    >>> mask = torch.zeros(3, 16, dtype=torch.bool); mask[:, 0] = True
    >>> obs = {"height_map": torch.zeros(3, 4, 4, dtype=torch.long), "items": torch.ones(3, 1, 3, dtype=torch.long),
    ...        "action_mask": mask}
    >>> batch = TensorDict({**obs, "action": torch.zeros(3, dtype=torch.long),
    ...     "next": {**obs, "reward": torch.ones(3, 1), "terminated": torch.zeros(3, 1, dtype=torch.bool)}},
    ...     batch_size=[3])
    >>> losses = loss(batch)
    >>> all(torch.isfinite(v).all() for v in losses.values())
    True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictParams
from torch import nn
from torch.nn import functional as F
from torchrl.objectives import LossModule

from binpack.modules.features import candidate_placement_features
from binpack.modules.policy import logits_module_of
from binpack.objectives.teacher import check_confidence, teacher_agreement, teacher_loss


class PackingSACLoss(LossModule):
    """See the module docstring. ``actor``: a binpack actor (:func:`~binpack.modules.make_actor`
    of a logits module) or the logits module; ``critic``: a :class:`~binpack.modules.TwinQCritic`."""

    @dataclass
    class _AcceptedKeys:
        """The transition's keys (``reward`` and ``terminated`` are read under ``"next"``)."""

        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        steps_to_next_obs: NestedKey = "steps_to_next_obs"
        teacher_action: NestedKey = "teacher_action"

    default_keys = _AcceptedKeys
    qvalue_network: nn.Module
    qvalue_network_params: TensorDictParams
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        gamma: float = 0.99,
        alpha_init: float = 0.1,
        target_entropy_ratio: float = 0.3,
        mask_weight: float = 1.0,
        denoise_weight: float = 0.0,
        teacher_weight: float = 0.0,
        teacher_confidence: float = 1.0,
        min_alpha: float = 1e-4,
        max_alpha: float = 10.0,
    ) -> None:
        super().__init__()
        self.actor = logits_module_of(actor)
        self.convert_to_functional(critic, "qvalue_network", create_target_params=True)
        self.gamma = gamma
        self.target_entropy_ratio = target_entropy_ratio
        self.mask_weight = mask_weight if self.actor.mask_predictor is not None else 0.0
        self.denoise_weight = denoise_weight if hasattr(self.actor, "denoising_loss") else 0.0
        self.teacher_weight = teacher_weight
        self.teacher_log_confidence = check_confidence(teacher_confidence)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(alpha_init)))
        self.log_alpha_bounds = (math.log(min_alpha), math.log(max_alpha))

    @property
    def in_keys(self) -> list:
        """What a batch must hold: the actor's observation keys now and under ``"next"``, the
        action, reward and termination (``candidate_features``, computed when absent,
        ``steps_to_next_obs`` and ``teacher_action`` are optional)."""
        observation = [key for key in self.actor.in_keys if key != "candidate_features"]
        keys = self.tensor_keys
        return [*observation, keys.action, *(("next", key) for key in observation), ("next", keys.reward),
                ("next", keys.terminated)]

    def make_value_estimator(self, value_type=None, **hyperparams):
        raise NotImplementedError(
            "PackingSACLoss computes its own soft target (an expectation over the feasible actions, n-step "
            "through steps_to_next_obs: binpack.objectives.n_step_transitions); it takes no value estimator")

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().clamp(*self.log_alpha_bounds).exp()

    def _observation(self, td: TensorDictBase) -> TensorDictBase:
        return td.select(*self.actor.in_keys, strict=False)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = tensordict.reshape(-1)
        observation = self._observation(tensordict)
        following = self._observation(tensordict["next"])
        if self.actor.action_mode == "candidates":  # once for every network reading these states
            for states in (observation, following):
                if "candidate_features" not in states.keys():
                    states.set("candidate_features", candidate_placement_features(
                        states["height_map"], states["candidates"], self.actor.container, self.actor.max_side))
        mask = observation["action_mask"]
        with torch.no_grad():  # projected descent: a clamp in the loss would pass no gradient back from a bound
            self.log_alpha.clamp_(*self.log_alpha_bounds)
        alpha = self.alpha

        with torch.no_grad():
            next_log_p = torch.log_softmax(self.actor.compute(following, train=True)["logits"], -1)
            next_mask = following["action_mask"]
            next_log_p = next_log_p.masked_fill(~next_mask, 0.0)
            with self.target_qvalue_network_params.to_module(self.qvalue_network):
                next_q = self.qvalue_network.q_values(following).min(1).values
            next_value = (next_log_p.exp() * next_mask * (next_q - alpha * next_log_p)).sum(-1)
            keys = self.tensor_keys
            reward = tensordict["next", keys.reward].view(-1)
            ongoing = ~tensordict["next", keys.terminated].view(-1)
            steps = tensordict.get(keys.steps_to_next_obs, None)
            discount = self.gamma if steps is None else self.gamma ** steps.view(-1).float()
            # where, not a product: a terminal state's value must not leak (0 * nan is nan)
            target = reward + torch.where(ongoing, discount * next_value, 0.0)

        q = self.qvalue_network.q_values(observation)
        action = tensordict[self.tensor_keys.action].view(-1, 1, 1).expand(-1, q.shape[1], 1)
        q_taken = q.gather(2, action).squeeze(2)
        loss_qvalue = 0.5 * (q_taken - target.unsqueeze(1)).pow(2).sum(1).mean()

        outputs = self.actor.compute(observation, train=True)
        log_p = torch.log_softmax(outputs["logits"], -1).masked_fill(~mask, 0.0)
        p = log_p.exp() * mask
        q_min = q.detach().min(1).values.masked_fill(~mask, 0.0)
        loss_actor = (p * (alpha * log_p - q_min)).sum(-1).mean()
        entropy = -(p * log_p).sum(-1)
        feasible = mask.sum(-1)
        informative = feasible > 1
        target_entropy = self.target_entropy_ratio * feasible.clamp(min=1).float().log()
        gap = torch.where(informative, target_entropy - entropy, 0.0).detach()
        loss_alpha = -(self.log_alpha * gap).sum() / informative.sum().clamp(min=1)

        out = {
            "loss_qvalue": loss_qvalue,
            "loss_actor": loss_actor,
            "loss_alpha": loss_alpha,
            "alpha": alpha,
            "entropy": entropy.detach().mean(),
            "q_taken": q_taken.detach().mean(),
            "target_value": target.mean(),
        }
        if self.mask_weight:
            out["loss_mask"] = self.mask_weight * F.binary_cross_entropy_with_logits(
                outputs["feasibility_logits"], mask.float()
            )
        teacher = tensordict.get(self.tensor_keys.teacher_action, None)
        if self.teacher_weight and teacher is not None:
            teacher = teacher.view(-1).long()
            chosen = log_p.gather(1, teacher.clamp(min=0).unsqueeze(1)).squeeze(1)
            out["loss_teacher"] = self.teacher_weight * teacher_loss(chosen, teacher, self.teacher_log_confidence)
            out["teacher_agreement"] = teacher_agreement(log_p.masked_fill(~mask, -torch.inf), teacher)
        if self.denoise_weight:
            x0 = torch.full(mask.shape, -1.0, device=mask.device)
            x0.scatter_(1, tensordict[self.tensor_keys.action].view(-1, 1), 1.0)
            out["loss_denoise"] = self.denoise_weight * self.actor.denoising_loss(observation, x0)
        return TensorDict(out, batch_size=[])
