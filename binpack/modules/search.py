"""Decision-time search: the actor proposes, one expectimax step over the next item decides.

:class:`CriticLookahead` wraps a trained actor and its critic. For each state the actor's
``top_k`` candidates are expanded exactly: the afterstate height map (the env's own update),
then for each of ``samples`` probe items (a fixed, seeded draw of distinct item types the
source emits, without replacement and unweighted by frequency: the search is online, it never
sees the real next item) the env's candidate set for that item (its
first ``next_candidates`` in the env's ranking; all K for V) is built with the env's kernels
and valued by the critic: ``max_a' min(Q1, Q2)(s', a')`` for a twin Q critic (SAC), ``V(s')`` for a
state-value critic (PPO's :class:`~binpack.modules.ValueNetwork`); 0 where the item fits
nowhere (the episode would end). The chosen candidate maximises

    reward(a) + gamma * mean over probes of that value,

the critic's own one-step backup with the transition computed instead of predicted, plus
``actor_weight`` x the actor's log-probability of the candidate (0, the default: the backup alone;
larger values trust the actor more, and as it grows the search reduces to the actor's own
choice). With ``afterstate`` (an :class:`~binpack.modules.afterstate.AfterstateValue` fitted to
the critic) the mean over probes is replaced by that network's value of the afterstate map: no
probe states are built. Candidates mode only; deterministic (the same decision for a state
whatever the batch) wherever its actor is (a best-of-n diffusion actor is not). The probe states
are built with the env's support rule but not its ``load_order`` (probe items carry no weight).

Example:
    >>> import torch
    >>> from binpack.envs import PackingEnv
    >>> from binpack.modules import CategoricalLogits, TwinQCritic, make_actor
    >>> env = PackingEnv(batch_size=2, items="rs", action_mode="candidates", num_candidates=16)
    >>> shape = dict(container=(10, 10, 10), orientations=6, action_mode="candidates", num_candidates=16,
    ...              channels=(8,), embedding=16, side_range=(2, 5))
    >>> search = CriticLookahead.from_env(env, make_actor(CategoricalLogits(**shape)), TwinQCritic(**shape))
    >>> td = search(env.reset())
    >>> bool(td["action_mask"].gather(1, td["action"].unsqueeze(1)).all())
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from binpack.batched import PackingModule
from binpack.envs.candidates import rank_candidates
from binpack.envs.geometry import FeasibilityKernel, oriented_sizes, place_boxes
from binpack.checks import require_int
from binpack.heuristics.base import item_types_of, probe_items
from binpack.modules.policy import logits_module_of


def critic_state_values(critic: nn.Module, td: TensorDictBase, valid: torch.Tensor) -> torch.Tensor:
    """(n,) a critic's value of the states ``td``: V for a state-value critic
    (:class:`~binpack.modules.ValueNetwork`), the max over the ``valid`` (n, K) candidates of the
    twin-min Q for a :class:`~binpack.modules.TwinQCritic`; 0 where no candidate is valid (the
    episode ends there).

    Example:
        >>> import torch
        >>> from binpack.envs import PackingEnv
        >>> from binpack.modules import ValueNetwork
        >>> env = PackingEnv(batch_size=2, items="rs", action_mode="candidates", num_candidates=16)
        >>> critic = ValueNetwork(container=(10, 10, 10), orientations=6, action_mode="candidates",
        ...                       num_candidates=16, channels=(8,), embedding=16, side_range=(2, 5))
        >>> td = env.reset()
        >>> valid = td["action_mask"].clone()
        >>> valid[1] = False
        >>> with torch.no_grad():
        ...     values = critic_state_values(critic, td, valid)
        >>> values.shape, float(values[1])
        (torch.Size([2]), 0.0)
    """
    if hasattr(critic, "q_values"):
        value = critic.q_values(td).min(1).values.masked_fill(~valid, -torch.inf).amax(1)
    else:
        value = critic.compute(td)["state_value"].squeeze(-1)
    return torch.where(valid.any(1), value, 0.0)


class CriticLookahead(PackingModule):
    """See the module docstring. ``actor``: a binpack actor (or its logits module);
    ``critic``: its :class:`~binpack.modules.TwinQCritic` or
    :class:`~binpack.modules.ValueNetwork`; ``item_types`` (T, 3): the sizes
    the source emits; ``support``, ``support_params``: the env's rule; ``reward_scale`` and
    ``gamma``: those the critic was trained with; ``actor_weight`` (>= 0): the weight of the
    actor's log-probability in the score; ``afterstate``: a module from (n, L, W) afterstate
    height maps to (n,) values that replaces the probe mean."""

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        item_types: torch.Tensor,
        support: str,
        support_params=None,
        reward_scale: float = 1.0,
        gamma: float = 0.99,
        top_k: int = 3,
        samples: int = 4,
        next_candidates: int | None = None,
        seed: int = 0,
        actor_weight: float = 0.0,
        afterstate: nn.Module | None = None,
    ) -> None:
        super().__init__()
        if not actor_weight >= 0:
            raise ValueError(f"actor_weight must be >= 0, got {actor_weight!r}")
        for name, value in (("top_k", top_k), ("samples", samples), ("next_candidates", next_candidates)):
            if value is not None:
                require_int(name, value, minimum=1)
        self.logits = logits_module_of(actor)
        if self.logits.action_mode != "candidates":
            raise ValueError("CriticLookahead needs candidates actions")
        if self.logits.env_shape.lookahead != 1:
            raise ValueError("CriticLookahead values single-item states (lookahead 1)")
        self.critic = critic
        self.env_shape = self.logits.env_shape
        self.container = self.logits.container
        self.orientations = self.logits.orientations
        self.num_candidates = self.logits.num_actions
        self.next_candidates = next_candidates or self.num_candidates
        side_range = (1, self.logits.max_side or max(self.container))
        self.kernel = FeasibilityKernel(self.container, self.orientations, support, support_params, side_range)
        self.reward_scale, self.gamma, self.top_k = float(reward_scale), float(gamma), top_k
        self.actor_weight = float(actor_weight)
        self.afterstate = afterstate
        self.register_buffer("probes", probe_items(item_types, samples, seed), persistent=False)
        self.in_keys = ["height_map", "items", "action_mask", "candidates"]
        self.out_keys = ["action"]

    @classmethod
    def from_env(cls, env, actor, critic, reward_scale: float | None = None, **options) -> "CriticLookahead":
        return cls(actor, critic, item_types_of(env.source), env.support, env.support_params,
                   env.reward_scale if reward_scale is None else reward_scale, **options)

    def next_state_values(self, height_maps: torch.Tensor, probes: torch.Tensor | None = None) -> torch.Tensor:
        """(n, m) the critic's value of the state of probe item ``probes[j]`` in
        ``height_maps[i]``: the max over the env's candidates of the twin-min Q, or V (0 where
        it fits nowhere). ``probes``: (m, 3) items for every map (default: the search's own) or
        (n, m, 3), items of each map's own."""
        with torch.inference_mode():
            values = self._next_state_values(height_maps, probes)
        return values.clone()  # a normal tensor, outside inference mode

    def _next_state_values(self, height_maps: torch.Tensor, probes: torch.Tensor | None = None) -> torch.Tensor:
        q_critic = hasattr(self.critic, "q_values")
        n = len(height_maps)
        probes = (self.probes if probes is None else probes).expand(n, -1, -1)
        m = probes.shape[1]
        sizes = oriented_sizes(probes, self.orientations)
        # one kernel pass per height map: the window statistics depend on the map only, and the
        # kernel takes the m probes' O orientations as m * O size rows
        mask, z = self.kernel.compute(height_maps, sizes.reshape(n, -1, 3))
        shape = (n * m, self.orientations, *self.container[:2])
        maps = height_maps.repeat_interleave(m, 0)
        sizes = sizes.reshape(n * m, self.orientations, 3)
        # V reads the state as it was trained on it: all K candidates
        features, valid, _ = rank_candidates(mask.view(shape), z.view(shape), sizes, maps,
                                             self.next_candidates if q_critic else self.num_candidates)
        states = TensorDict({"height_map": maps, "items": probes.reshape(n * m, 1, 3), "candidates": features,
                             "action_mask": valid | ~valid.any(1, keepdim=True)}, batch_size=[n * m])
        return critic_state_values(self.critic, states, valid).view(n, m)

    def compute(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        # the search acts, it is never differentiated: inference mode skips autograd's
        # bookkeeping on its many small ops (about a tenth of a decision at batch 1)
        with torch.inference_mode():
            action = self._search(td)
        return {"action": action.clone()}

    def top_afterstates(self, td: TensorDictBase, logits: torch.Tensor):
        """The afterstates the search values: for the ``k = min(top_k, K)`` highest ``logits``
        (n, K) of each state, ``chosen`` (n, k) candidate indices, ``feasible`` (n, k), the placed
        boxes (n * k, 6: x, y, z, lx, ly, lz) and the afterstate height maps (n * k, L, W)."""
        k = min(self.top_k, logits.shape[1])
        _, chosen = logits.topk(k, 1)
        feasible = td["action_mask"].gather(1, chosen)
        box = td["candidates"].long().gather(1, chosen.unsqueeze(-1).expand(-1, -1, 6)).reshape(-1, 6)
        x, y, z, lx, ly, lz = box.unbind(-1)
        after = place_boxes(td["height_map"].long().repeat_interleave(k, 0), x, y, lx, ly, z + lz)
        return chosen, feasible, box, after

    def _search(self, td: TensorDictBase) -> torch.Tensor:
        n = td.shape[0]
        logits = self.logits.compute(td)["logits"]
        chosen, feasible, box, after = self.top_afterstates(td, logits)
        k = chosen.shape[1]
        lx, ly, lz = box[:, 3:].unbind(-1)
        if self.afterstate is None:
            values = self._next_state_values(after).mean(-1)
        else:
            values = self.afterstate(after)
        volume = (lx * ly * lz).float().view(n, k) / float(torch.tensor(self.container).prod())
        backup = self.reward_scale * volume + self.gamma * values.view(n, k)
        if self.actor_weight:
            backup = backup + self.actor_weight * torch.log_softmax(logits, 1).gather(1, chosen)
        backup = torch.where(feasible, backup, -torch.inf)
        return chosen.gather(1, backup.argmax(1, keepdim=True)).squeeze(1)
