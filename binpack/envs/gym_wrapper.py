"""A single-bin gymnasium view of :class:`~binpack.envs.packing.PackingEnv`.

Registered as ``"binpack/Packing-v0"`` when :mod:`binpack.envs` is imported; every keyword of
``PackingEnv`` (but ``batch_size`` and ``device``) passes through ``gymnasium.make``. Without
importing binpack first, name the module in the id: ``gymnasium.make("binpack.envs:binpack/Packing-v0")``
(gymnasium imports ``binpack.envs``, which registers). That is gymnasium 1.x's mechanism: 1.0
removed the ``gymnasium.envs`` entry-point plugins of 0.26-0.29, so a ``[project.entry-points]``
registration would never run (gymnasium >= 1.0 is a dependency). The
observation is a ``Dict`` of numpy arrays holding ``action_mask`` (int8, 1 = feasible) and, when
the items have weights, ``item_weight`` (what ``load_order`` feasibility depends on); ``info``
carries ``utilization``, ``num_items``, ``placement`` and ``sequence_index``. An action is an
int, a numpy integer or a 0-d integer array (what ``action_space.sample()`` returns).

Example:
    >>> import gymnasium as gym
    >>> env = gym.make("binpack.envs:binpack/Packing-v0", items="cut1", orientations=2, support="zhao")
    >>> observation, info = env.reset(seed=0)
    >>> observation["action_mask"].shape
    (200,)
    >>> action = int(observation["action_mask"].argmax())
    >>> observation, reward, terminated, truncated, info = env.step(action)
    >>> reward > 0, info["num_items"]
    (True, 1)
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from binpack.envs.packing import PackingEnv

ENV_ID = "binpack/Packing-v0"


class PackingGymEnv(gym.Env):
    """One bin of :class:`PackingEnv` behind the gymnasium API (numpy in, numpy out)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, render_mode: str | None = None, **env_kwargs) -> None:
        for key in ("batch_size", "device"):
            if key in env_kwargs:
                raise ValueError(f"{key!r} is fixed for the gymnasium env (one bin on the CPU)")
        self.env = PackingEnv(batch_size=1, **env_kwargs)
        self.render_mode = render_mode
        L, W, H = self.env.container
        side = max(self.env.container)
        la = self.env.lookahead
        observation = {
            "height_map": spaces.Box(0, H, (L, W), dtype=np.int64),
            "item": spaces.Box(0, side, (3,), dtype=np.int64),
            "items": spaces.Box(0, side, (la, 3), dtype=np.int64),
            "state": spaces.Box(0.0, max(1.0, side / min(L, W, H)), (1 + 3 * la, L, W), dtype=np.float32),
            "action_mask": spaces.MultiBinary(self.env.num_actions),
        }
        if self.env.action_mode == "candidates":
            observation["candidates"] = spaces.Box(0, side, (self.env.num_candidates, 6), dtype=np.int64)
        if self.env.source.weighted:
            # 0 past the sequence's end; a weight is at most float32's largest (validate_sequences)
            observation["item_weight"] = spaces.Box(0.0, np.finfo(np.float32).max, (la,), dtype=np.float32)
        self.observation_space = spaces.Dict(observation)
        self.action_space = spaces.Discrete(self.env.num_actions)
        self._td = None

    def _convert(self, td):
        observation = {key: td[key][0].cpu().numpy() for key in self.observation_space.spaces}
        observation["action_mask"] = observation["action_mask"].astype(np.int8)
        info = {
            "utilization": float(td["utilization"][0]),
            "num_items": int(td["num_items"][0]),
            "placement": td["placement"][0].tolist(),
            "sequence_index": int(td["sequence_index"][0]),
        }
        return observation, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        self._td = self.env.reset()
        return self._convert(self._td)

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        integer = isinstance(action, (int, np.integer)) or (
            isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer)
        )
        if not integer or isinstance(action, bool):  # int() would read 1.9, True and "3"
            raise TypeError(f"action must be an int, a numpy integer or a 0-d integer array, got {action!r}")
        if not 0 <= int(action) < self.action_space.n:
            raise ValueError(f"action {action!r} is outside Discrete({self.action_space.n})")
        self._td.set("action", torch.tensor([int(action)]))
        result = self.env.step(self._td)["next"]
        self._td = result.exclude("reward", "done", "terminated", "truncated")
        observation, info = self._convert(result)
        return observation, float(result["reward"][0, 0]), bool(result["terminated"][0, 0]), False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from binpack.render import render_rgb

        return render_rgb(self.env.container, self.env.placed_boxes(0))


def register_envs() -> None:
    """Register ``binpack/Packing-v0`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="binpack.envs.gym_wrapper:PackingGymEnv")
