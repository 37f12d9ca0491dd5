"""Physical stability check of 3D bin packings in a rigid-body simulator (MuJoCo).

The height-map support rules used by the environments only *approximate* physics.
This module measures what real boxes do: it builds a MuJoCo scene from a container
and a list of placed boxes, lets gravity act and reports, per box, how far its
centre moved and how much it rotated, plus a packing-level verdict.

Conventions
-----------
* A placement is ``(x, y, z, lx, ly, lz)`` in integer grid units: ``(x, y, z)`` is the
  front-left-bottom corner, ``lx, ly, lz`` the *oriented* sizes along x, y, z.
* The container is ``(L, W, H)`` grid units with its corner at the origin.
* One grid unit is ``PhysicsConfig.scale`` metres (default 0.1 m, so a 10^3
  container is a 1 m cube).

Modes
-----
``"sequential"``
    Boxes arrive in placing order; box ``k`` is dropped into its slot once boxes
    ``0..k-1`` have settled.  All boxes live in one compiled model; boxes not yet
    placed are *parked* far above the scene and initialised asleep (MuJoCo's
    sleeping islands), so they cost almost nothing until they are moved into place.
``"all"``
    All boxes start at their placed poses at once.

Settling
--------
Speeds are ``|v| + |omega| * half_diagonal`` of each box (grid units / s).  MuJoCo's
sleeping islands freeze an island of touching boxes once all its velocities
(rotations scaled by body size) stayed below ``sleep_velocity`` for
``mujoco.mjMINAWAKE`` (10) steps; contact with a moving box wakes it again.  A
sequential phase before the last one ends once every placed box is asleep or
slower than ``settle_velocity`` for ``settle_time``; the last phase (and the single
``"all"`` phase) ends only when every box is asleep, i.e. below the stricter
``sleep_velocity``; any phase ends after ``max_settle_time``.  The strict sleep
tolerance matters: a box balanced with its centre of mass right above a support
edge starts tipping very slowly, and a looser tolerance freezes it in place.
With ``use_sleep=False`` nothing is frozen and the last phase ends once all boxes
stayed below ``sleep_velocity`` for ``settle_time`` (slower; kept to cross-check).

MuJoCo is imported lazily; install it with ``pip install binpack[physics]``.

Command line::

    python -m binpack.physics placements.jsonl [--container L W H] \\
        [--mode sequential|all] [--out physics.json] \\
        [--render-index i --render-out file.png]

The file (``binpack.evaluate``'s ``placements.jsonl``) is read and checked by
:func:`binpack.placements.read_placements`, item rotations and overlaps included, in the
container of the evaluation's ``summary.json`` beside it (a ``--container`` must match it;
:func:`binpack.placements.packing_container`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from binpack.checks import require_in_range
from binpack.io import check_output_file, write_atomic
from binpack.placements import PlacementsFileError, packing_container, read_placements, validate_placements

__all__ = [
    "PhysicsConfig",
    "PackingStability",
    "build_mjcf",
    "validate_packing",
    "simulate_packing",
    "check_packings",
    "aggregate",
    "render_packing",
    "main",
]

MODES = ("sequential", "all")


# --------------------------------------------------------------------------- mujoco
def _import_mujoco():
    """Import mujoco lazily, with an actionable message when it is missing."""
    try:
        import mujoco  # noqa: PLC0415
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "binpack.physics needs the MuJoCo simulator, which is not installed. "
            "Install the 'physics' extra: pip install 'binpack[physics]' (from a checkout: pip install -e '.[physics]')"
        ) from exc
    return mujoco


# --------------------------------------------------------------------------- config
# PhysicsConfig's numbers: finite, and positive (">") or not negative (">="); disp_tol may be None
NUMBER_FIELDS = {
    "scale": ">", "timestep": ">", "gravity": ">=", "density": ">", "friction": ">=", "torsional_friction": ">=",
    "rolling_friction": ">=", "impratio": ">", "solver_iterations": ">", "solver_tolerance": ">", "margin": ">=",
    "wall_height_factor": ">", "wall_thickness": ">", "settle_velocity": ">", "sleep_velocity": ">",
    "settle_time": ">=", "check_every": ">", "max_settle_time": ">", "disp_tol": ">", "disp_tol_frac": ">",
    "tilt_tol": ">", "noise_velocity": ">=",
}


def check_number(label: str, value, sign: str) -> None:
    """``ValueError`` naming ``label`` unless ``value`` is a finite number ``sign`` 0."""
    require_in_range(label, value, 0.0, low_allowed=sign == ">=")


@dataclass(frozen=True)
class PhysicsConfig:
    """Simulation and verdict settings (lengths in grid units unless noted).

    The defaults were tuned for speed on 10^3 containers with boxes of side 2..5
    (see ``benchmarks/bench_physics.py``) while keeping the unit tests' physics.
    """

    scale: float = 0.1  # metres per grid unit
    timestep: float = 0.005  # seconds
    gravity: float = 9.81  # m/s^2, pointing -z
    density: float = 200.0  # kg/m^3, used when no per-box masses are given
    friction: float = 0.5  # sliding friction coefficient (box-box, box-wall, box-floor)
    torsional_friction: float = 0.005
    rolling_friction: float = 0.0001
    solref: tuple[float, float] = (0.02, 1.0)  # contact (timeconst [s], dampratio)
    solimp: tuple[float, ...] = (0.9, 0.95, 0.001, 0.5, 2.0)  # contact impedance
    cone: str = "pyramidal"  # or "elliptic"
    impratio: float = 10.0  # frictional-to-normal impedance ratio; >1 stops slow soft-contact creep
    solver_iterations: int = 50
    solver_tolerance: float = 1e-8
    margin: float = 1e-3  # each box is shrunk by this much along every axis (grid units)
    wall_height_factor: float = 1.5  # walls are this times the container height (>= 1)
    wall_thickness: float = 1.0  # grid units
    # settling
    use_sleep: bool = True  # freeze resting islands (MuJoCo sleeping islands): fast
    settle_velocity: float = 0.01  # grid units / s: a sequential phase may end below this
    sleep_velocity: float = 0.001  # grid units / s: freeze below this; the last phase ends below this
    settle_time: float = 0.05  # s a phase must stay below its velocity threshold
    check_every: int = 4  # steps between settle checks
    max_settle_time: float = 2.0  # s per settling phase (per box in sequential mode)
    # verdict
    disp_tol: float | None = None  # absolute tolerance (grid units); None -> disp_tol_frac
    disp_tol_frac: float = 0.02  # fraction of the smallest horizontal container side
    tilt_tol: float = 5.0  # degrees (full rotation angle)
    # optional seeded perturbation: random initial velocity of each box when placed
    noise_velocity: float = 0.0  # std, grid units / s (0: no perturbation)

    def __post_init__(self) -> None:
        for name, sign in NUMBER_FIELDS.items():
            if getattr(self, name) is not None:
                check_number(name, getattr(self, name), sign)

    def displacement_tolerance(self, container: Sequence[float]) -> float:
        if self.disp_tol is not None:
            return float(self.disp_tol)
        return float(self.disp_tol_frac * min(container[0], container[1]))


@dataclass
class PackingStability:
    """Outcome of one simulated packing (lengths in grid units, angles in degrees)."""

    stable: bool  # every box within tolerance
    displacement: np.ndarray  # (n,) distance the box centre moved
    tilt: np.ndarray  # (n,) full rotation angle of each box
    moved: np.ndarray  # (n,) bool, displacement > disp_tol or tilt > tilt_tol
    max_displacement: float
    mean_displacement: float
    sim_time: float  # simulated seconds
    mode: str = "sequential"
    settled: bool = True  # every phase came to rest before max_settle_time
    tilt_z: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (n,) angle box z axis vs world z
    final_position: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (n, 3) centres
    final_quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # (n, 4) w, x, y, z
    first_failure: int | None = None  # sequential: placement after which a box first left tolerance
    diverged: bool = False  # the integrator blew up (NaN / huge accelerations); verdict: unstable
    n_steps: int = 0
    wall_time: float = 0.0

    @property
    def n_boxes(self) -> int:
        return int(self.displacement.shape[0])

    @property
    def n_moved(self) -> int:
        return int(np.count_nonzero(self.moved))

    def summary(self) -> dict[str, Any]:
        """JSON-friendly dictionary (numbers and lists only)."""
        return {
            "stable": bool(self.stable),
            "n_boxes": self.n_boxes,
            "n_moved": self.n_moved,
            "max_displacement": _num(self.max_displacement),
            "mean_displacement": _num(self.mean_displacement),
            "max_tilt": _num(np.nanmax(self.tilt)) if self.n_boxes and not np.all(np.isnan(self.tilt)) else None,
            "sim_time": float(self.sim_time),
            "settled": bool(self.settled),
            "first_failure": self.first_failure,
            "diverged": bool(self.diverged),
            "mode": self.mode,
            "displacement": [_num(v) for v in self.displacement],
            "tilt": [_num(v) for v in self.tilt],
            "moved": [bool(v) for v in self.moved],
        }


def _num(v: float) -> float | None:
    """A float for JSON, None for NaN (diverged runs)."""
    v = float(v)
    return v if math.isfinite(v) else None


# --------------------------------------------------------------------------- validation
def validate_packing(
    container: Sequence[float],
    placements: Any,
    items: Any = None,
    *,
    check_overlap: bool = True,
) -> np.ndarray:
    """Check a packing and return it as a float ``(n, 6)`` array.

    The check is :func:`binpack.placements.validate_placements` (the one shared with the
    placements files and the render): integer grid units, positive sizes, inside the
    container, no two boxes overlapping (unless ``check_overlap=False``), and with ``items``
    oriented sizes that are rotations of the item sizes. Raises ``ValueError`` naming the
    first problem (``placement i ...``).
    """
    boxes = validate_placements(placements, container, items, check_overlap=check_overlap, noun="placement")
    return np.asarray(boxes, dtype=float).reshape(-1, 6)


# --------------------------------------------------------------------------- MJCF
def _park_position(i: int, container: Sequence[float], scale: float) -> tuple[float, float, float]:
    """Where not-yet-placed box ``i`` waits (asleep): far above the scene, spread out."""
    side = 2.0 * max(container) * scale
    return (i * side, 0.0, 10.0 * max(container) * scale + 10.0)


def build_mjcf(
    container: Sequence[float],
    placements: Any,
    *,
    config: PhysicsConfig | None = None,
    masses: Sequence[float] | None = None,
    parked: bool = False,
) -> str:
    """MJCF (XML string) of the container and the boxes.

    The floor (a plane) and four walls (boxes, ``wall_height_factor`` times the
    container height) are static; every box is a free body with a box geom shrunk
    by ``config.margin`` per axis, centred at its placed pose.  Boxes get uniform
    ``config.density`` or the given per-box ``masses`` (kg).  With ``parked=True``
    the boxes start far above the scene and asleep (used by sequential mode).
    """
    cfg = config or PhysicsConfig()
    arr = np.asarray(placements, dtype=float).reshape(-1, 6)
    s = cfg.scale
    L, W, H = (float(c) * s for c in container)
    t = cfg.wall_thickness * s
    hw = max(1.0, cfg.wall_height_factor) * H
    if masses is not None:
        if len(masses) != arr.shape[0]:
            raise ValueError(f"{len(masses)} masses for {arr.shape[0]} boxes")
        if not all(math.isfinite(float(m)) and float(m) > 0 for m in masses):
            raise ValueError(f"box masses must be positive, got {list(masses)}")
    f = f"{cfg.friction:g} {cfg.torsional_friction:g} {cfg.rolling_friction:g}"
    solref = " ".join(f"{v:g}" for v in cfg.solref)
    solimp = " ".join(f"{v:g}" for v in cfg.solimp)
    sleep_tol = 0.0 if not cfg.use_sleep else cfg.sleep_velocity * s
    lines = [
        '<mujoco model="binpack_packing">',
        '  <compiler angle="radian"/>',
        f'  <option timestep="{cfg.timestep:g}" gravity="0 0 {-cfg.gravity:g}" cone="{cfg.cone}"'
        f' impratio="{cfg.impratio:g}" iterations="{int(cfg.solver_iterations)}" tolerance="{cfg.solver_tolerance:g}"'
        f' sleep_tolerance="{sleep_tol:g}">',
        '    <flag sleep="enable" autoreset="disable"/>',
        "  </option>",
        "  <default>",
        f'    <geom condim="3" friction="{f}" solref="{solref}" solimp="{solimp}"/>',
        "  </default>",
        "  <worldbody>",
        f'    <geom name="floor" type="plane" pos="{L / 2:g} {W / 2:g} 0" size="{L:g} {W:g} 0.1"/>',
        # walls: outside the container, overlapping at the corners, floor to hw
        f'    <geom name="wall_x0" type="box" pos="{-t / 2:g} {W / 2:g} {hw / 2:g}" size="{t / 2:g} {W / 2 + t:g} {hw / 2:g}"/>',
        f'    <geom name="wall_x1" type="box" pos="{L + t / 2:g} {W / 2:g} {hw / 2:g}" size="{t / 2:g} {W / 2 + t:g} {hw / 2:g}"/>',
        f'    <geom name="wall_y0" type="box" pos="{L / 2:g} {-t / 2:g} {hw / 2:g}" size="{L / 2 + t:g} {t / 2:g} {hw / 2:g}"/>',
        f'    <geom name="wall_y1" type="box" pos="{L / 2:g} {W + t / 2:g} {hw / 2:g}" size="{L / 2 + t:g} {t / 2:g} {hw / 2:g}"/>',
    ]
    for i, (x, y, z, lx, ly, lz) in enumerate(arr):
        half = [max(v - cfg.margin, 0.5 * v) * s / 2 for v in (lx, ly, lz)]
        if parked:
            pos = _park_position(i, container, s)
        else:
            pos = ((x + lx / 2) * s, (y + ly / 2) * s, (z + lz / 2) * s)
        inertial = f'mass="{float(masses[i]):.17g}"' if masses is not None else f'density="{cfg.density:.17g}"'
        sleep = ' sleep="init"' if parked else ""
        lines.append(
            f'    <body name="box{i}" pos="{pos[0]:.17g} {pos[1]:.17g} {pos[2]:.17g}"{sleep}>'
            f'<freejoint name="box{i}"/>'
            f'<geom name="box{i}" type="box" size="{half[0]:.17g} {half[1]:.17g} {half[2]:.17g}" {inertial}/>'
            "</body>"
        )
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- simulation
def _rotation_angles(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Full rotation angle and z-axis tilt (degrees) of unit quaternions (w, x, y, z)."""
    q = np.asarray(quat, dtype=float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    full = 2.0 * np.arctan2(np.sqrt(x * x + y * y + z * z), np.abs(w))
    zz = 1.0 - 2.0 * (x * x + y * y)  # world-z component of the body z axis
    tilt_z = np.arccos(np.clip(zz, -1.0, 1.0))
    return np.degrees(full), np.degrees(tilt_z)


def simulate_packing(
    container: Sequence[float],
    placements: Any,
    *,
    mode: str = "sequential",
    config: PhysicsConfig | None = None,
    masses: Sequence[float] | None = None,
    seed: int = 0,
    validate: bool = True,
) -> PackingStability:
    """Simulate one packing and report how every box moved.

    ``mode="sequential"`` adds the boxes one by one in placing order, each once
    the earlier ones have settled; ``mode="all"`` releases all boxes at once.
    Displacements and tilts are measured at the end, relative to the placed poses.
    The result is a deterministic function of the inputs, the config and ``seed``
    (the seed only matters when ``config.noise_velocity > 0``).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    cfg = config or PhysicsConfig()
    arr = validate_packing(container, placements) if validate else np.asarray(placements, float).reshape(-1, 6)
    n = arr.shape[0]
    t_wall = time.perf_counter()
    if n == 0:
        z = np.zeros(0)
        return PackingStability(True, z, z, z.astype(bool), 0.0, 0.0, 0.0, mode=mode, tilt_z=z)

    mujoco = _import_mujoco()
    s = cfg.scale
    sequential = mode == "sequential"
    model = mujoco.MjModel.from_xml_string(build_mjcf(container, arr, config=cfg, masses=masses, parked=sequential))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed) if cfg.noise_velocity > 0 else None

    target = (arr[:, :3] + arr[:, 3:] / 2) * s  # placed centres, metres
    qpos = data.qpos.reshape(n, 7)  # views into MjData (free joints only, in body order)
    qvel = data.qvel.reshape(n, 6)
    half_diag = np.linalg.norm(arr[:, 3:], axis=1) * s / 2
    tol_d = cfg.displacement_tolerance(container)
    max_steps = max(1, int(math.ceil(cfg.max_settle_time / cfg.timestep)))
    chunk = max(1, int(cfg.check_every))
    settle_steps = max(1, int(math.ceil(cfg.settle_time / cfg.timestep)))

    def place(idx: np.ndarray) -> None:
        qpos[idx, :3] = target[idx]
        qpos[idx, 3:] = (1.0, 0.0, 0.0, 0.0)
        qvel[idx] = 0.0
        if rng is not None:
            qvel[idx, :3] = rng.normal(0.0, cfg.noise_velocity * s, size=(len(idx), 3))
        if cfg.use_sleep:
            # waking is triggered by touching qvel; -0.0 wakes without adding motion
            qvel[idx, 0] = np.where(qvel[idx, 0] == 0.0, -0.0, qvel[idx, 0])

    bad_warnings = [int(getattr(mujoco.mjtWarning, w)) for w in ("mjWARN_BADQACC", "mjWARN_BADQVEL", "mjWARN_BADQPOS")]

    def settle(active: int, final: bool) -> tuple[int, bool]:
        """Step until the first ``active`` boxes are at rest; returns (steps, settled)."""
        steps, calm = 0, 0
        threshold = (cfg.sleep_velocity if final else cfg.settle_velocity) * s
        speed_check = not (final and cfg.use_sleep)
        while steps < max_steps:
            k = min(chunk, max_steps - steps)
            mujoco.mj_step(model, data, k)
            steps += k
            if any(data.warning[w].number for w in bad_warnings):
                raise _Diverged(steps)
            if cfg.use_sleep and data.ntree_awake == 0:
                return steps, True
            if speed_check:
                v = qvel[:active]  # sleeping boxes have zero velocity
                speed = np.sqrt(np.einsum("ij,ij->i", v[:, :3], v[:, :3]))
                speed += np.sqrt(np.einsum("ij,ij->i", v[:, 3:], v[:, 3:])) * half_diag[:active]
                calm = calm + k if speed.max() < threshold else 0
                if calm >= settle_steps:
                    return steps, True
        return steps, False

    def measure(active: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        disp = np.linalg.norm(qpos[:active, :3] - target[:active], axis=1) / s
        full, tz = _rotation_angles(qpos[:active, 3:])
        return disp, full, tz

    total_steps, settled, first_failure, diverged, k = 0, True, None, False, 0
    try:
        if sequential:
            for k in range(n):
                place(np.array([k]))
                st, ok = settle(k + 1, final=k == n - 1)
                total_steps += st
                settled &= ok
                if first_failure is None:
                    d_, r_, _ = measure(k + 1)
                    if np.any(d_ > tol_d) or np.any(r_ > cfg.tilt_tol):
                        first_failure = k
        else:
            if rng is not None:
                place(np.arange(n))
            total_steps, settled = settle(n, final=True)
    except _Diverged as exc:
        total_steps += exc.steps
        diverged, settled = True, False

    disp, full, tz = measure(n)
    bad = ~(np.isfinite(disp) & np.isfinite(full))
    disp[bad], full[bad], tz[~np.isfinite(tz)] = np.nan, np.nan, np.nan
    moved = (disp > tol_d) | (full > cfg.tilt_tol) | bad
    if diverged and first_failure is None and sequential:
        first_failure = k
    finite = disp[~bad]
    return PackingStability(
        stable=not (bool(moved.any()) or diverged),
        displacement=disp,
        tilt=full,
        moved=moved,
        max_displacement=float(finite.max()) if finite.size else float("nan"),
        mean_displacement=float(finite.mean()) if finite.size else float("nan"),
        sim_time=float(total_steps * cfg.timestep),
        mode=mode,
        settled=bool(settled),
        tilt_z=tz,
        final_position=qpos[:, :3] / s,
        final_quat=qpos[:, 3:].copy(),
        first_failure=first_failure,
        diverged=diverged,
        n_steps=int(total_steps),
        wall_time=time.perf_counter() - t_wall,
    )


class _Diverged(Exception):
    def __init__(self, steps: int):
        super().__init__(steps)
        self.steps = steps


# --------------------------------------------------------------------------- batch
def aggregate(results: Sequence[PackingStability]) -> dict[str, float]:
    """Aggregate statistics over packings.

    ``stable_fraction``: packings with every box in tolerance; ``moved_box_fraction``:
    boxes out of tolerance over all boxes; ``mean_displacement``: over all boxes of
    the packings that did not diverge (``diverged_fraction``, normally 0).
    """
    n = len(results)
    if n == 0:
        return {"n_packings": 0, "n_boxes": 0, "stable_fraction": float("nan"),
                "moved_box_fraction": float("nan"), "mean_displacement": float("nan")}
    moved = np.concatenate([r.moved for r in results])
    nb = int(moved.shape[0])
    # displacement statistics leave out diverged runs (their boxes fly off)
    ok = [r for r in results if not r.diverged]
    disp = np.concatenate([r.displacement for r in ok]) if ok else np.zeros(0)
    finite = disp[np.isfinite(disp)]
    maxd = [r.max_displacement for r in ok if math.isfinite(r.max_displacement)]
    return {
        "n_packings": n,
        "n_boxes": nb,
        "stable_fraction": float(np.mean([r.stable for r in results])),
        "moved_box_fraction": float(moved.mean()) if nb else 0.0,
        "mean_displacement": float(finite.mean()) if finite.size else 0.0,
        "mean_max_displacement": float(np.mean(maxd)) if maxd else 0.0,
        "settled_fraction": float(np.mean([r.settled for r in results])),
        "diverged_fraction": float(np.mean([r.diverged for r in results])),
        "mean_sim_time": float(np.mean([r.sim_time for r in results])),
    }


def _check_chunk(args: tuple) -> list[PackingStability]:
    container, chunk, mode, config, seed, validate = args
    out = []
    for idx, placements, masses in chunk:
        r = simulate_packing(
            container, placements, mode=mode, config=config, masses=masses,
            seed=_packing_seed(seed, idx), validate=validate,
        )
        out.append(r)
    return out


def _packing_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def masses_from_weights(weights: Sequence[float], placements: Sequence[Sequence[float]],
                        config: PhysicsConfig | None = None) -> list[float]:
    """Box masses (kg) in proportion to the item weights of the placed boxes (an env's weights
    have no unit), scaled so that they total what ``config.density`` gives the same boxes: a
    load-order packing is simulated with its own weight distribution at the usual mass scale.

    >>> [round(m, 6) for m in masses_from_weights([1.0, 3.0, 9.0], [[0, 0, 0, 1, 1, 1], [1, 0, 0, 1, 1, 1]])]
    [0.1, 0.3]
    """
    cfg = config or PhysicsConfig()
    placed = [float(w) for w in weights[: len(placements)]]
    volume = sum(lx * ly * lz for *_, lx, ly, lz in placements) * cfg.scale**3
    total = cfg.density * volume
    return [total * w / sum(placed) for w in placed]


def packing_masses(records: Sequence[dict], config: PhysicsConfig | None = None) -> list[list[float] | None] | None:
    """The box masses each packing of ``records`` is simulated with (``check_packings``'s
    ``masses``): a record's own ``masses`` (kg) when it has them, else masses in proportion to its
    items' ``weights`` (:func:`masses_from_weights`), else None (``config.density``); None when no
    record has either.

    >>> masses = packing_masses([{"placements": [[0, 0, 0, 1, 1, 1]], "weights": [2.0]}, {"placements": []}])
    >>> [round(masses[0][0], 6)], masses[1]
    ([0.2], None)
    """
    masses = [record["masses"] if record.get("masses") is not None
              else None if record.get("weights") is None
              else masses_from_weights(record["weights"], record["placements"], config) for record in records]
    return None if all(m is None for m in masses) else masses


def check_packings(
    container: Sequence[float],
    packings: Sequence[Any],
    *,
    workers: int = 2,
    mode: str = "sequential",
    config: PhysicsConfig | None = None,
    masses: Sequence[Sequence[float] | None] | None = None,
    seed: int = 0,
    chunksize: int | None = None,
    validate: bool = True,
    mp_context: str | None = "spawn",
) -> tuple[list[PackingStability], dict[str, float]]:
    """Simulate many packings (each a list of placements) with a process pool.

    Returns the per-packing results (input order) and ``aggregate(results)`` with
    ``stable_fraction``, ``moved_box_fraction``, ``mean_displacement`` and more,
    plus ``wall_time`` and ``packings_per_s``.  ``workers <= 1`` runs in-process.
    Packing ``i`` uses the seed ``SeedSequence([seed, i])``, so results do not
    depend on ``workers`` or ``chunksize``.  The default ``"spawn"`` start method is
    safe in processes that already run torch threads; it requires the usual
    ``if __name__ == "__main__":`` guard in scripts.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    cfg = config or PhysicsConfig()
    _import_mujoco()  # fail early, in the parent
    n = len(packings)
    if masses is not None and len(masses) != n:
        raise ValueError(f"{len(masses)} mass lists for {n} packings")
    t0 = time.perf_counter()
    if validate:  # in the parent, so that a bad packing is named before any work starts
        for i, plc in enumerate(packings):
            try:
                validate_packing(container, plc)
                if masses is not None and masses[i] is not None and len(masses[i]) != len(plc):
                    raise ValueError(f"{len(masses[i])} masses for {len(plc)} boxes")
            except ValueError as exc:
                raise ValueError(f"packing {i}: {exc}") from None
    jobs = [(i, packings[i], None if masses is None else masses[i]) for i in range(n)]
    workers = max(1, min(int(workers), n)) if n else 1
    if workers <= 1:
        results = _check_chunk((tuple(container), jobs, mode, cfg, seed, False))
    else:
        import concurrent.futures as cf  # noqa: PLC0415
        import multiprocessing as mp  # noqa: PLC0415

        if chunksize is None:
            chunksize = max(1, min(64, n // (workers * 8)))
        chunks = [jobs[i: i + chunksize] for i in range(0, n, chunksize)]
        ctx = mp.get_context(mp_context) if mp_context else None
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            args = [(tuple(container), c, mode, cfg, seed, False) for c in chunks]
            results = [r for part in pool.map(_check_chunk, args) for r in part]
    wall = time.perf_counter() - t0
    agg = aggregate(results)
    agg["wall_time"] = wall
    agg["packings_per_s"] = n / wall if wall > 0 else float("inf")
    agg["mode"] = mode
    agg["workers"] = workers
    return results, agg


# --------------------------------------------------------------------------- render
_BOX_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def _box_corners(center: np.ndarray, size: np.ndarray, quat: np.ndarray | None) -> np.ndarray:
    signs = np.array([[i, j, k] for i in (-0.5, 0.5) for j in (-0.5, 0.5) for k in (-0.5, 0.5)])
    local = signs * size
    if quat is not None:
        w, x, y, z = np.asarray(quat, float) / np.linalg.norm(quat)
        rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        local = local @ rot.T
    return local + center


def render_packing(
    container: Sequence[float],
    placements: Any,
    result: PackingStability | None = None,
    path: str | os.PathLike | None = None,
    *,
    title: str | None = None,
    dpi: int = 110,
):
    """Render a packing before and (with ``result``) after settling.

    Moved boxes are red, the others muted; the container frame is drawn.  Uses the
    Agg canvas directly (no pyplot, no global backend change).  Returns the
    matplotlib ``Figure``; writes a PNG when ``path`` is given.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: PLC0415

    arr = np.asarray(placements, dtype=float).reshape(-1, 6)
    n = arr.shape[0]
    L, W, H = (float(c) for c in container)
    panels = [("placed", None)] if result is None else [("placed", None), ("after settling", result)]
    fig = Figure(figsize=(5.2 * len(panels), 5.0), dpi=dpi)
    FigureCanvasAgg(fig)
    muted = [(0.55, 0.63, 0.72), (0.62, 0.72, 0.62), (0.75, 0.70, 0.58), (0.68, 0.62, 0.74),
             (0.58, 0.70, 0.72), (0.74, 0.66, 0.62)]
    moved = np.zeros(n, bool) if result is None else np.asarray(result.moved, bool)
    for p, (label, res) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), p + 1, projection="3d")
        for i in range(n):
            size = arr[i, 3:]
            if res is None:
                corners = _box_corners(arr[i, :3] + size / 2, size, None)
            else:
                corners = _box_corners(res.final_position[i], size, res.final_quat[i])
            red = moved[i]
            color = (0.86, 0.12, 0.10) if red else muted[i % len(muted)]
            poly = Poly3DCollection([[corners[j] for j in f] for f in _BOX_FACES],
                                    facecolor=color, edgecolor=(0.2, 0.2, 0.2),
                                    linewidths=0.4, alpha=0.95 if red else 0.55)
            ax.add_collection3d(poly)
        # container frame
        c = np.array([[x, y, z] for x in (0, L) for y in (0, W) for z in (0, H)])
        for a in range(8):
            for b in range(a + 1, 8):
                if np.count_nonzero(c[a] != c[b]) == 1:
                    ax.plot(*zip(c[a], c[b]), color="k", linewidth=0.8)
        m = max(L, W, H)
        ax.set_xlim(0, m)
        ax.set_ylim(0, m)
        ax.set_zlim(0, m)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
        sub = label
        if res is not None:
            sub += (f": {'stable' if res.stable else 'UNSTABLE'}, {res.n_moved}/{res.n_boxes} moved, "
                    f"max disp {res.max_displacement:.2f}")
        ax.set_title(sub, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    if path is not None:
        write_atomic(path, lambda temporary: fig.savefig(str(temporary), format="png"))
    return fig


# --------------------------------------------------------------------------- CLI
# the PhysicsConfig fields the CLI sets (--disp-tol for disp_tol, ...)
CONFIG_OPTIONS = ("scale", "friction", "timestep", "disp_tol", "tilt_tol")


def _build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m binpack.physics",
        description="Replay packings from a placements .jsonl file in MuJoCo and report their physical stability.",
    )
    ap.add_argument("placements", help="JSONL file: one {'index', 'items', 'placements'} object per line")
    ap.add_argument("--container", nargs=3, type=float, default=None, metavar=("L", "W", "H"),
                    help="container size (default: summary.json's beside the jsonl, which it must match, "
                         "else 10 10 10)")
    ap.add_argument("--mode", choices=MODES, default="sequential")
    ap.add_argument("--out", default=None, help="write a JSON summary here")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scale", type=float, default=PhysicsConfig.scale, help="metres per grid unit")
    ap.add_argument("--friction", type=float, default=PhysicsConfig.friction)
    ap.add_argument("--timestep", type=float, default=PhysicsConfig.timestep)
    ap.add_argument("--disp-tol", type=float, default=None, help="displacement tolerance (grid units)")
    ap.add_argument("--tilt-tol", type=float, default=PhysicsConfig.tilt_tol, help="tilt tolerance (degrees)")
    ap.add_argument("--render-index", type=int, default=None, help="index (the record's 'index') to render")
    ap.add_argument("--render-out", default=None, help="PNG path for --render-index")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = _build_parser()
    args = ap.parse_args(argv)
    if (args.render_index is None) != (args.render_out is None):
        ap.error("--render-index and --render-out must be given together")
    try:
        container = packing_container(args.placements, args.container)
    except PlacementsFileError as error:
        ap.exit(2, f"{ap.prog}: error: {error}\n")
    except ValueError:
        ap.error(f"--container must be three positive integers, got {args.container}")
    options = {"workers": ">", "seed": ">=", **{name: NUMBER_FIELDS[name] for name in CONFIG_OPTIONS}}
    for name, sign in options.items():
        value = getattr(args, name)
        if value is not None:
            try:
                check_number("--" + name.replace("_", "-"), value, sign)
            except ValueError as error:
                ap.error(str(error))
    for option, value in (("--out", args.out), ("--render-out", args.render_out)):
        if value is not None:
            try:
                check_output_file(value, option, inputs=[args.placements])
            except ValueError as error:
                ap.error(str(error))
    try:
        records = read_placements(args.placements, container)
    except (PlacementsFileError, FileNotFoundError) as exc:
        ap.exit(2, f"{ap.prog}: error: {exc}\n")
    if not records:
        ap.exit(2, f"{ap.prog}: error: {args.placements}: no packings in file\n")
    try:
        _import_mujoco()
    except ImportError as exc:
        ap.exit(2, f"{ap.prog}: error: {exc}\n")
    cfg = PhysicsConfig(**{name: getattr(args, name) for name in CONFIG_OPTIONS})
    if args.render_index is not None and args.render_index not in {r["index"] for r in records}:
        ap.exit(2, f"{ap.prog}: error: --render-index {args.render_index} is not an index in {args.placements}\n")
    results, agg = check_packings(container, [r["placements"] for r in records], workers=args.workers,
                                  mode=args.mode, config=cfg, seed=args.seed, validate=False,
                                  masses=packing_masses(records, cfg))
    summary = {
        "file": str(args.placements),
        "container": list(container),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "aggregate": agg,
        "packings": [{"index": rec["index"], **res.summary()} for rec, res in zip(records, results)],
    }
    print(f"{agg['n_packings']} packings, {agg['n_boxes']} boxes ({args.mode}): "
          f"stable {agg['stable_fraction']:.3f}, moved boxes {agg['moved_box_fraction']:.3f}, "
          f"mean displacement {agg['mean_displacement']:.4f}, {agg['wall_time']:.1f} s")
    if args.out:
        write_atomic(args.out, json.dumps(summary, indent=1) + "\n")
        print(f"summary written to {args.out}")
    if args.render_index is not None:
        k = next(i for i, r in enumerate(records) if r["index"] == args.render_index)
        render_packing(container, records[k]["placements"], results[k], args.render_out,
                       title=f"{Path(args.placements).name} index {args.render_index} ({args.mode})")
        print(f"render written to {args.render_out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
