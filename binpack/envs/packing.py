"""The batched online 3D bin packing environment (a TorchRL ``EnvBase``).

``N`` independent bins step together in pure tensor code. Boxes of an item sequence arrive
one at a time; each must be placed at once (see :mod:`binpack.envs.geometry` for the rules).

Observation keys (all with the batch dimension ``N`` first):

* ``height_map`` (N, L, W) int64; ``item`` (N, 3) int64, the current item as given;
  ``items`` (N, lookahead, 3), the current item and the next ``lookahead - 1`` (0 past the end);
* ``state`` (N, 1 + 3 * lookahead, L, W) float32, the paper's planes: height map / H, then
  l / L, w / W, h / H of each item of ``items`` broadcast over the grid;
* ``action_mask`` (N, A) bool; in ``candidates`` mode also ``candidates`` (N, K, 6) int64,
  (x, y, z, lx, ly, lz) of each candidate (padding rows 0);
* ``placement`` (N, 6) int64, the box placed by the last step (x, y, z, lx, ly, lz), -1 where
  none; ``utilization`` (N,) float32; ``num_items`` (N,) int64; ``sequence_index`` (N,) int64;
  ``item_weight`` (N, lookahead) float32 when the items have weights.

Actions: ``grid`` mode A = O * L * W, a = o * L * W + x * W + y; ``candidates`` mode A = K.
Reward: ``reward_scale`` * placed volume / container volume; an infeasible action gives 0 and
ends that episode with its state untouched. An episode ends when the sequence runs out or the
current item fits nowhere; the mask row of an ended episode is all True (never all False).
Stepping an ended episode without a reset leaves its state as it is (its ``placement`` reads -1:
nothing was placed).

Sequences: env slots take global sequence indices 0, 1, 2, ... in the order they are reset
(``set_seed`` restarts the count), and sequence ``i`` of a source is always the same, whatever
the batch size; ``sequence_index`` tells which one a slot is playing.

Example:
    >>> env = PackingEnv(batch_size=4, items="rs", orientations=6, support="com", seed=0)
    >>> td = env.reset()
    >>> td["action_mask"].shape
    torch.Size([4, 600])
    >>> td = env.step(env.rand_action(td))
    >>> bool((td["next", "reward"] > 0).all())
    True
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from binpack.checks import is_int, require_device, require_in_range, require_int
from binpack.envs.candidates import rank_candidates
from binpack.envs.geometry import (
    ORIENTATIONS,
    SUPPORT_RULES,
    FeasibilityKernel,
    SupportParams,
    footprint_mask,
    oriented_sizes,
    place_boxes,
)
from binpack.envs.items import ItemSource, SequenceSet, make_item_source

ACTION_MODES = ("grid", "candidates")


def num_actions(container: Sequence[int], orientations: int, action_mode: str, num_candidates: int | None) -> int:
    """The size of the action space: O * L * W grid actions, or K candidates (refuses an
    unknown ``action_mode``).

    Example:
        >>> num_actions((10, 10, 10), 6, "grid", 64), num_actions((10, 10, 10), 6, "candidates", 64)
        (600, 64)
    """
    if action_mode not in ACTION_MODES:
        raise ValueError(f"unknown action_mode {action_mode!r}; expected one of {ACTION_MODES}")
    L, W, _ = container
    return orientations * L * W if action_mode == "grid" else num_candidates


class PackingEnv(EnvBase):
    """Batched online 3D bin packing; see the module docstring for keys and semantics.

    Args:
        batch_size: number of bins stepped together (an int or a 1-element shape).
        container: (L, W, H), positive ints.
        items: ``"rs"``, ``"cut1"``, ``"cut2"``, a sequence file path, an explicit list of
            sequences of [l, w, h] (or [l, w, h, weight]), or an :class:`ItemSource`.
        orientations: 1, 2 (swap l and w) or 6.
        support: ``"zhao"``, ``"com"``, ``"full"`` or ``"none"``.
        support_params: ``{"zhao_thresholds": (0.95, 0.85, 0.5), "com_min_fraction": 0.0}``.
        action_mode: ``"grid"`` or ``"candidates"``.
        num_candidates: K in ``candidates`` mode.
        lookahead: items shown, the current one included.
        weights: ``None``, ``"volume"`` or ``"random"`` item weights (a file's 4th column is used
            when this is ``None``).
        load_order: forbid resting an item on a lighter one (needs weights).
        reward_scale: multiplies the placed-volume fraction (a finite number > 0).
        item_options: options of the item source (``sides``, ``size_types``,
            ``sequence_length`` for RS; ``min_side``, ``max_side`` for CUT).
        seed: seed of generated item sources (a source given keeps its own); ``set_seed(None)``
            returns to it.
        device: torch device of every tensor.
    """

    batch_locked = True

    def __init__(
        self,
        batch_size: int | Sequence[int] = 1,
        container: Sequence[int] = (10, 10, 10),
        items="rs",
        orientations: int = 6,
        support: str = "com",
        support_params: SupportParams | dict | None = None,
        action_mode: str = "grid",
        num_candidates: int = 64,
        lookahead: int = 1,
        weights: str | None = None,
        load_order: bool = False,
        reward_scale: float = 1.0,
        item_options: dict | None = None,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ) -> None:
        shape = [batch_size] if is_int(batch_size) else batch_size
        try:
            shape = list(shape)
        except TypeError:
            shape = None
        if not shape or len(shape) != 1 or not is_int(shape[0]) or shape[0] < 1:
            raise ValueError(f"batch_size must be a positive int (one batch dimension), got {batch_size!r}")
        batch = torch.Size([int(shape[0])])
        try:
            container = tuple(container)
        except TypeError:
            container = (container,)
        if len(container) != 3 or not all(is_int(v) and v > 0 for v in container):
            raise ValueError(f"container must be three positive ints (L, W, H), got {container!r}")
        container = tuple(int(v) for v in container)  # numpy or tensor ints too
        if not is_int(orientations) or orientations not in ORIENTATIONS:
            raise ValueError(f"orientations must be one of the ints {sorted(ORIENTATIONS)}, got {orientations!r}")
        orientations = int(orientations)
        if support not in SUPPORT_RULES:
            raise ValueError(f"unknown support rule {support!r}; expected one of {SUPPORT_RULES}")
        if action_mode not in ACTION_MODES:
            raise ValueError(f"unknown action_mode {action_mode!r}; expected one of {ACTION_MODES}")
        num_candidates = require_int("num_candidates", num_candidates, minimum=1)
        lookahead = require_int("lookahead", lookahead, minimum=1)
        if not isinstance(load_order, bool):
            raise ValueError(f"load_order must be a bool, got {load_order!r}")
        reward_scale = require_in_range("reward_scale", reward_scale, 0.0, low_allowed=False)
        seed = require_int("seed", seed, minimum=0)
        if item_options is not None and not hasattr(item_options, "keys"):
            raise ValueError(f"item_options must be a mapping, got {item_options!r}")
        super().__init__(batch_size=batch, device=require_device("device", device))
        self.container = container
        self.num_orientations = orientations
        self.support = support
        self.support_params = SupportParams.build(support_params)
        self.action_mode = action_mode
        self.num_candidates = num_candidates
        self.lookahead = lookahead
        self.reward_scale = reward_scale
        self.source: ItemSource = make_item_source(
            items, container=container, seed=seed, weights=weights, **dict(item_options or {})
        )
        self._check_items_fit()
        file_container = self.source.container if isinstance(self.source, SequenceSet) else None
        if file_container is not None and tuple(file_container) != container:
            raise ValueError(
                f"{self.source.name}: its sequences were written for the container {list(file_container)}, "
                f"but the env's container is {list(container)}"
            )
        if load_order and not self.source.weighted:
            raise ValueError("load_order needs item weights: pass weights='volume'/'random' or a file with weights")
        self.load_order = load_order
        self.kernel = FeasibilityKernel(
            container, orientations, support, self.support_params, self.source.side_range, load_order
        )
        L, W, H = container
        self.num_actions = num_actions(container, orientations, action_mode, num_candidates)
        self._volume = float(L * W * H)
        self._next_sequence = 0
        self._seed = self.source.seed
        self._make_specs()
        self._state = self._empty_state(self.batch_size[0])
        self._state["done"].fill_(True)

    # ------------------------------------------------------------------ setup
    def _check_items_fit(self) -> None:
        """Every item must fit the empty container in at least one allowed orientation."""
        source = self.source
        sizes = getattr(source, "size_types", None)
        if sizes is None:
            sizes = getattr(source, "items", None)
        if sizes is None:
            return  # cut pieces fit by construction
        shape = sizes.shape[:-1]  # (S, T) for sequences: the bad item is named by its place
        sizes = sizes.reshape(-1, 3)
        container = torch.tensor(self.container)
        fits = (oriented_sizes(sizes, self.num_orientations) <= container).all(-1).any(-1)
        fits |= ~(sizes > 0).all(1)  # padding
        if not fits.all():
            first = int((~fits).nonzero()[0])
            where = ""
            if len(shape) == 2:
                sequence, item = divmod(first, shape[1])
                where = f"{getattr(source, 'name', 'sequences')}: sequence {sequence} item {item}: "
            raise ValueError(
                f"{where}item {sizes[first].tolist()} does not fit the container {self.container} in any of its "
                f"{self.num_orientations} allowed orientation(s)"
            )

    def _make_specs(self) -> None:
        (n,) = self.batch_size
        L, W, H = self.container
        la = self.lookahead
        side = max(self.container)
        observation = {
            "height_map": Bounded(0, H, (n, L, W), dtype=torch.int64, device=self.device),
            "item": Bounded(0, side, (n, 3), dtype=torch.int64, device=self.device),
            "items": Bounded(0, side, (n, la, 3), dtype=torch.int64, device=self.device),
            "state": Unbounded((n, 1 + 3 * la, L, W), dtype=torch.float32, device=self.device),
            "action_mask": Binary(n=self.num_actions, shape=(n, self.num_actions), dtype=torch.bool, device=self.device),
            "placement": Bounded(-1, side, (n, 6), dtype=torch.int64, device=self.device),
            "utilization": Bounded(0.0, 1.0, (n,), dtype=torch.float32, device=self.device),
            "num_items": Unbounded((n,), dtype=torch.int64, device=self.device),
            "sequence_index": Unbounded((n,), dtype=torch.int64, device=self.device),
        }
        if self.action_mode == "candidates":
            observation["candidates"] = Bounded(
                0, side, (n, self.num_candidates, 6), dtype=torch.int64, device=self.device
            )
        if self.source.weighted:
            observation["item_weight"] = Unbounded((n, la), dtype=torch.float32, device=self.device)
        self.observation_spec = Composite(observation, shape=(n,), device=self.device)
        # the mask follows every reset and step (see _observation), so TorchRL's rand_action,
        # RandomPolicy, Collector(policy=None), batched envs and the ActionMask transform act feasibly
        self.action_spec = Categorical(
            self.num_actions, shape=(n,), dtype=torch.int64, device=self.device,
            mask=torch.ones(n, self.num_actions, dtype=torch.bool, device=self.device),
        )
        self.reward_spec = Unbounded((n, 1), dtype=torch.float32, device=self.device)
        done = Categorical(2, (n, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=done, terminated=done.clone(), truncated=done.clone(), shape=(n,), device=self.device
        )

    def _empty_state(self, n: int) -> TensorDict:
        """State of ``n`` fresh bins (sequences still to be loaded)."""
        L, W, _ = self.container
        S = self.source.max_length
        state = {
            "height_map": torch.zeros(n, L, W, dtype=torch.int64),
            "items": torch.zeros(n, S, 3, dtype=torch.int64),
            "length": torch.zeros(n, dtype=torch.int64),
            "cursor": torch.zeros(n, dtype=torch.int64),
            "sequence_index": torch.zeros(n, dtype=torch.int64),
            "done": torch.zeros(n, dtype=torch.bool),
            "placed_volume": torch.zeros(n, dtype=torch.int64),
            "num_items": torch.zeros(n, dtype=torch.int64),
            "placed": torch.full((n, S, 6), -1, dtype=torch.int64),
            "last_placement": torch.full((n, 6), -1, dtype=torch.int64),
            "mask": torch.ones(n, self.num_actions, dtype=torch.bool),
            "z": torch.zeros(n, self.num_orientations * L * W, dtype=self.kernel.height_dtype),
        }
        if self.action_mode == "candidates":
            state["candidates"] = torch.zeros(n, self.num_candidates, 6, dtype=torch.int64)
            state["candidate_action"] = torch.full((n, self.num_candidates), -1, dtype=torch.int64)
        if self.source.weighted:
            state["weights"] = torch.zeros(n, S)
            state["weight_map"] = torch.zeros(n, L, W)
        return TensorDict(state, batch_size=[n], device=self.device)

    # ------------------------------------------------------------------ public helpers
    @property
    def next_sequence_index(self) -> int:
        """The global sequence index the next reset slot will take."""
        return self._next_sequence

    @next_sequence_index.setter
    def next_sequence_index(self, value: int) -> None:
        self._next_sequence = int(value)

    def placed_boxes(self, index: int = 0) -> list[list[int]]:
        """Placements (x, y, z, lx, ly, lz) of env slot ``index`` so far, in placing order."""
        count = int(self._state["num_items"][index])
        return self._state["placed"][index, :count].tolist()

    def current_sequence(self, index: int = 0) -> list[list[int]]:
        """The whole item sequence env slot ``index`` is playing (hidden from the agent)."""
        length = int(self._state["length"][index])
        return self._state["items"][index, :length].tolist()

    def current_weights(self, index: int = 0) -> list[float] | None:
        """The weights of :meth:`current_sequence`'s items, or None when the items have none."""
        if not self.source.weighted:
            return None
        length = int(self._state["length"][index])
        return self._state["weights"][index, :length].tolist()

    def get_state(self) -> TensorDict:
        """A copy of every slot's full state, the hidden item sequences included: what
        :meth:`set_state` takes (e.g. rows of it repeated, to play several actions on from one state)."""
        return self._state.clone()

    def set_state(self, state: TensorDictBase) -> TensorDictBase:
        """Continue every slot from ``state`` (rows of :meth:`get_state` of an env of the same
        shapes, one per slot of this env); returns the observation, as ``reset`` does. The live
        slots' masks and candidates are recomputed under this env's rules (the same, for a state
        of this env's settings; a state of another support rule continues under this one's).

        Example:
            >>> env = PackingEnv(batch_size=2, items="rs", action_mode="candidates", num_candidates=8)
            >>> td = env.reset()
            >>> copies = PackingEnv(batch_size=4, items="rs", action_mode="candidates", num_candidates=8)
            >>> obs = copies.set_state(env.get_state()[torch.tensor([0, 0, 1, 1])])
            >>> bool((obs["height_map"][2] == td["height_map"][1]).all())
            True
        """
        expected = self._state
        if state.batch_size != expected.batch_size:
            raise ValueError(f"state has batch size {tuple(state.batch_size)}, this env {tuple(expected.batch_size)}")
        if set(state.keys()) != set(expected.keys()):
            raise ValueError(f"state keys {sorted(state.keys())} differ from this env's {sorted(expected.keys())}")
        for key, value in expected.items():
            if state[key].shape != value.shape or state[key].dtype != value.dtype:
                raise ValueError(f"state[{key!r}] is {state[key].dtype} {tuple(state[key].shape)}, "
                                 f"this env's {value.dtype} {tuple(value.shape)} (an env of other settings?)")
        self._state = state.to(self.device).clone()
        live = (~self._state["done"]).nonzero().squeeze(1)
        if len(live):
            self._update_actions(None if len(live) == len(self._state) else live)
        return self._with_done(self._observation())

    # ------------------------------------------------------------------ core
    def _set_seed(self, seed: int | None) -> None:
        self.source.reseed(self._seed if seed is None else int(seed))
        self._next_sequence = 0

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        (n,) = self.batch_size
        reset = None if tensordict is None else tensordict.get("_reset", None)
        rows = torch.arange(n, device=self.device) if reset is None else reset.view(n).nonzero().squeeze(1)
        if len(rows):
            self._start_sequences(rows)
        return self._with_done(self._observation())

    def _reset_proc_data(self, tensordict, tensordict_reset):
        # ``_reset`` returns the complete, current observation of every env, reset or not, so
        # the input is simply updated. (TorchRL's generic merge masks every key with the
        # reset flags, which at large batches costs more than a whole step here.)
        self._reset_check_done(tensordict, tensordict_reset)
        if tensordict is None:
            return tensordict_reset
        for key in self.reset_keys:
            tensordict.pop(key, None)
        return tensordict.update(tensordict_reset)

    def _start_sequences(self, rows: torch.Tensor) -> None:
        indices = torch.arange(len(rows)) + self._next_sequence
        self._next_sequence += len(rows)
        batch = self.source.get(indices)
        fresh = self._empty_state(len(rows))
        fresh["items"] = batch.items.to(self.device)
        fresh["length"] = batch.lengths.to(self.device)
        fresh["sequence_index"] = indices.to(self.device)
        if self.source.weighted:
            fresh["weights"] = batch.weights.to(self.device)
            fresh["weight_map"].fill_(float("inf"))
        self._state[rows] = fresh
        self._update_actions(None if len(rows) == self.batch_size[0] else rows, empty=True)

    def _get(self, key: str, rows: torch.Tensor | None) -> torch.Tensor:
        """``state[key]`` for ``rows`` (None: every env)."""
        value = self._state[key]
        return value if rows is None else value[rows]

    def _set(self, key: str, rows: torch.Tensor | None, value: torch.Tensor) -> None:
        if rows is None:
            self._state[key].copy_(value)
        else:
            self._state[key][rows] = value

    def _current_item(self, rows: torch.Tensor | None):
        """The current item (n, 3) and its weight (n,) (None without weights) of ``rows``."""
        items = self._get("items", rows)
        cursor = self._get("cursor", rows).clamp(max=items.shape[1] - 1)
        item = items.gather(1, cursor.view(-1, 1, 1).expand(-1, 1, 3)).squeeze(1)
        weight = None
        if self.source.weighted:
            weight = self._get("weights", rows).gather(1, cursor.view(-1, 1)).squeeze(1)
        return item, weight

    def _update_actions(self, rows: torch.Tensor | None, empty: bool = False) -> None:
        """Recompute mask, resting heights (and candidates) of ``rows`` (``empty``: their
        containers are empty); end those with no fit."""
        item, weight = self._current_item(rows)
        sizes = oriented_sizes(item, self.num_orientations)
        height_map = self._get("height_map", rows)
        if empty:
            mask, z = self.kernel.empty(sizes)
        else:
            weight_map = self._get("weight_map", rows) if self.source.weighted else None
            mask, z = self.kernel.compute(height_map, sizes, weight, weight_map)
        count = len(sizes)
        exhausted = self._get("cursor", rows) >= self._get("length", rows)
        if exhausted.any():
            mask[exhausted] = False
        if self.action_mode == "candidates":
            grid_shape = (count, self.num_orientations, *self.container[:2])
            features, valid, grid_action = rank_candidates(
                mask.view(grid_shape), z.view(grid_shape), sizes, height_map, self.num_candidates
            )
            self._set("candidates", rows, features)
            self._set("candidate_action", rows, grid_action)
            action_mask = valid
        else:
            action_mask = mask.view(count, -1)
        stuck = action_mask.view(torch.int8).amax(1) == 0  # faster than .any(1) on CPU
        self._set("mask", rows, action_mask)
        if stuck.any():
            self._state["mask"][stuck.nonzero().squeeze(1) if rows is None else rows[stuck]] = True
        self._set("z", rows, z.view(count, -1))
        self._set("done", rows, stuck)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = self._state
        (n,) = self.batch_size
        action = tensordict.get(self.action_key)
        if action.dtype == torch.bool or action.is_floating_point() or action.is_complex():
            raise ValueError(f"actions must be integer indices, got a {action.dtype} tensor")
        if action.numel() != n:
            raise ValueError(f"expected one action per env ({n}), got a tensor of shape {tuple(action.shape)}")
        action = action.reshape(n).long()
        if ((action < 0) | (action >= self.num_actions)).any():
            raise ValueError(f"actions must lie in [0, {self.num_actions}), got {action.tolist()}")
        active = ~state["done"]
        legal = active & state["mask"].gather(1, action.view(n, 1)).squeeze(1)
        if self.action_mode == "candidates":
            grid_action = state["candidate_action"].gather(1, action.view(n, 1)).squeeze(1)
            legal &= grid_action >= 0
            grid_action = grid_action.clamp(min=0)
        else:
            grid_action = action
        reward = torch.zeros(n, device=self.device)
        placement = torch.full((n, 6), -1, dtype=torch.int64, device=self.device)
        if legal.all():
            reward, placement = self._place(None, grid_action)
        elif legal.any():
            rows = legal.nonzero().squeeze(1)
            reward[rows], placement[rows] = self._place(rows, grid_action[rows])
        state["done"] |= active & ~legal
        state["mask"] |= state["done"].unsqueeze(1)
        state["last_placement"] = placement
        out = self._with_done(self._observation())
        out.set("reward", (reward * self.reward_scale).view(n, 1))
        return out

    def _with_done(self, out: TensorDict) -> TensorDict:
        """``out`` with the episodes' ``done`` and ``terminated`` flags (and ``truncated``: never)."""
        done = self._state["done"].view(-1, 1).clone()
        out.update({"done": done, "terminated": done.clone(), "truncated": torch.zeros_like(done)})
        return out

    def _place(self, rows: torch.Tensor | None, grid_action: torch.Tensor):
        """Place the current item of ``rows`` by ``grid_action``; returns the reward (volume
        fraction) and the placements (x, y, z, lx, ly, lz)."""
        L, W, _ = self.container
        item, weight = self._current_item(rows)
        orientation = grid_action // (L * W)
        x = (grid_action % (L * W)) // W
        y = grid_action % W
        sizes = oriented_sizes(item, self.num_orientations)
        lx, ly, lz = sizes.gather(1, orientation.view(-1, 1, 1).expand(-1, 1, 3)).squeeze(1).unbind(-1)
        z = self._get("z", rows).gather(1, grid_action.view(-1, 1)).squeeze(1).long()
        height_map = self._get("height_map", rows)
        if self.source.weighted:
            footprint = footprint_mask(height_map.shape, x, y, lx, ly)
            self._set("weight_map", rows, torch.where(footprint, weight.view(-1, 1, 1), self._get("weight_map", rows)))
        self._set("height_map", rows, place_boxes(height_map, x, y, lx, ly, z + lz))
        box = torch.stack([x, y, z, lx, ly, lz], 1)
        count = self._get("num_items", rows)
        env_rows = torch.arange(len(box), device=self.device) if rows is None else rows
        self._state["placed"][env_rows, count] = box
        volume = lx * ly * lz
        self._set("placed_volume", rows, self._get("placed_volume", rows) + volume)
        self._set("num_items", rows, count + 1)
        self._set("cursor", rows, self._get("cursor", rows) + 1)
        self._update_actions(rows)
        return volume.float() / self._volume, box

    def _observation(self) -> TensorDict:
        state = self._state
        (n,) = self.batch_size
        L, W, H = self.container
        la = self.lookahead
        offsets = torch.arange(la, device=self.device)
        position = state["cursor"].view(n, 1) + offsets
        ahead = position < state["length"].view(n, 1)
        index = position.clamp(max=state["items"].shape[1] - 1)
        items = state["items"].gather(1, index.unsqueeze(-1).expand(n, la, 3)) * ahead.unsqueeze(-1)
        height_map = state["height_map"]
        planes = torch.empty(n, 1 + 3 * la, L, W, device=self.device)
        torch.div(height_map, H, out=planes[:, 0])
        scale = torch.tensor(self.container, dtype=torch.float32, device=self.device)
        planes[:, 1:] = (items / scale).view(n, 3 * la, 1, 1)
        action_mask = state["mask"].clone()
        self.action_spec.update_mask(action_mask)
        observation = {
            "height_map": height_map.clone(),
            "item": items[:, 0].clone(),
            "items": items,
            "state": planes,
            "action_mask": action_mask,
            "placement": state["last_placement"].clone(),
            "utilization": state["placed_volume"].float() / self._volume,
            "num_items": state["num_items"].clone(),
            "sequence_index": state["sequence_index"].clone(),
        }
        if self.action_mode == "candidates":
            observation["candidates"] = state["candidates"].clone()
        if self.source.weighted:
            observation["item_weight"] = state["weights"].gather(1, index) * ahead
        return TensorDict(observation, batch_size=self.batch_size, device=self.device)
