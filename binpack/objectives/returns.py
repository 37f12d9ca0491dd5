"""n-step transitions from collected trajectories (the targets' horizon as one config value).

:func:`n_step_transitions` turns a collector batch ``[envs, T]`` (TorchRL layout: the root
holds s_t and a_t, ``"next"`` holds r_t, the done flags and s_{t+1}) into transitions
``(s_t, a_t, R_t, s_{t+k})`` with ``R_t = sum_{i<k} gamma^i r_{t+i}`` and ``k = min(n, steps
to the end of the episode, steps to the end of the batch)``; ``("next", *)`` then holds the
observation and the done flags of step ``t + k - 1`` and ``steps_to_next_obs`` is ``k`` (the
key TorchRL's ``MultiStep`` writes), so a loss bootstraps with ``gamma^k`` unless
``("next", "terminated")``. ``n = 1`` returns the batch's own transitions.

TorchRL's ``MultiStep`` does the same job, but it materialises one copy of the batch per
trajectory in it (``[num_trajectories, envs, T]``): thousands of short packing episodes per
batch make that the most expensive step of the loop. This is one pass per look-ahead step.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> done = torch.tensor([[False, True, False]]).unsqueeze(-1)
    >>> batch = TensorDict({"observation": torch.arange(3.).view(1, 3, 1), "next": {
    ...     "observation": torch.arange(1., 4.).view(1, 3, 1), "reward": torch.ones(1, 3, 1),
    ...     "done": done, "terminated": done.clone()}}, batch_size=[1, 3])
    >>> out = n_step_transitions(batch, n=2, gamma=0.5)
    >>> out["next", "reward"].view(-1).tolist(), out["steps_to_next_obs"].view(-1).tolist()
    ([1.5, 1.0, 1.0], [2, 1, 1])
    >>> out["next", "observation"].view(-1).tolist(), out["next", "terminated"].view(-1).tolist()
    ([2.0, 2.0, 3.0], [True, True, False])
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase


def n_step_transitions(batch: TensorDictBase, n: int, gamma: float) -> TensorDictBase:
    """See the module docstring; ``batch`` has batch dims ``[envs, T]`` (time last)."""
    if n < 1:
        raise ValueError(f"n_steps must be >= 1, got {n}")
    if n == 1:
        return batch
    if batch.batch_dims != 2:
        raise ValueError(f"n-step transitions need a [envs, T] batch, got batch dims {tuple(batch.batch_size)}")
    envs, T = batch.batch_size
    reward = batch["next", "reward"].reshape(envs, T)
    done = batch["next", "done"].reshape(envs, T)
    time = torch.arange(T, device=reward.device).expand(envs, T)
    total = torch.zeros_like(reward)
    steps = torch.zeros(envs, T, dtype=torch.int64, device=reward.device)
    alive = torch.ones(envs, T, dtype=torch.bool, device=reward.device)
    for i in range(n):
        index = (time + i).clamp(max=T - 1)
        valid = alive & (time + i < T)
        total = total + torch.where(valid, gamma**i * reward.gather(1, index), 0.0)
        steps = steps + valid
        alive = valid & ~done.gather(1, index)
    last = time + steps - 1
    flat = (torch.arange(envs, device=reward.device).unsqueeze(1) * T + last).reshape(-1)
    out = batch.clone(False)
    following = batch["next"].reshape(-1)[flat].reshape(envs, T)
    following.set("reward", total.reshape(batch["next", "reward"].shape))
    out.set("next", following)
    out.set("steps_to_next_obs", steps.unsqueeze(-1))
    return out
