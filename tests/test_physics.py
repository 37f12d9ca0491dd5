"""Tests of binpack.physics: MuJoCo stability check of packings."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from binpack import physics  # noqa: E402
from binpack.physics import (  # noqa: E402
    PackingStability,
    PhysicsConfig,
    build_mjcf,
    check_packings,
    main,
    render_packing,
    simulate_packing,
    validate_packing,
)
from binpack.placements import read_placements as load_placements_jsonl  # noqa: E402

C = (10, 10, 10)
REPO = Path(__file__).resolve().parents[1]
TOL = PhysicsConfig().displacement_tolerance(C)  # 0.2 units for a 10-container

TOWER = [[3, 3, 2 * i, 3, 3, 2] for i in range(5)]
# a 4x4x2 box on a 1x4x2 pedestal: 25 % supported, its centre of mass 1 unit beyond the edge
OVERHANG = [[3, 3, 0, 1, 4, 2], [3, 3, 2, 4, 4, 2]]
# a 5x5x1 plank balanced on a 1x1x3 pedestal under its centre: 4 % contact area
NARROW = [[4, 4, 0, 1, 1, 3], [2, 2, 3, 5, 5, 1]]
# four 2x2x2 boxes side by side, a 4x4x1 lid on them, a 2x2x2 box on the lid
SMALL = [[2, 2, 0, 2, 2, 2], [4, 2, 0, 2, 2, 2], [2, 4, 0, 2, 2, 2], [4, 4, 0, 2, 2, 2],
         [2, 2, 2, 4, 4, 1], [3, 3, 3, 2, 2, 2]]


def _sim(placements, mode="sequential", **kw):
    seed = kw.pop("seed", 0)
    return simulate_packing(C, placements, mode=mode, config=PhysicsConfig(**kw), seed=seed)


@pytest.mark.parametrize("mode", ["sequential", "all"])
def test_single_box_on_floor_is_stable(mode):
    r = _sim([[3, 4, 0, 2, 3, 2]], mode)
    assert isinstance(r, PackingStability)
    assert r.stable and r.settled
    assert r.moved.tolist() == [False]
    # it only drops by the shrink margin and the (tiny) soft-contact penetration
    assert r.max_displacement < 0.01
    assert r.tilt[0] < 0.1
    assert r.sim_time > 0


@pytest.mark.parametrize("mode", ["sequential", "all"])
def test_box_75_percent_over_a_gap_falls(mode):
    r = _sim(OVERHANG, mode)
    assert not r.stable
    assert r.moved[1]
    # it tips over the pedestal edge until it rests on the floor, leaning ~40 degrees
    assert r.tilt[1] > 20.0
    assert r.displacement[1] > TOL
    if mode == "sequential":
        assert r.first_failure == 1


@pytest.mark.parametrize("mode", ["sequential", "all"])
def test_square_tower_stays(mode):
    r = _sim(TOWER, mode)
    assert r.stable and not r.moved.any()
    assert r.max_displacement < 0.05  # top box sinks < 0.5 mm per contact in total
    assert np.all(r.tilt < 0.5)
    # the boxes only sink, monotonically more towards the top
    assert np.all(np.diff(r.displacement) > 0)


def test_little_contact_area_but_centre_of_mass_over_support():
    # What physics does: the plank stays.  Rigid-body statics only asks that the
    # centre of mass be above the support polygon; the size of the contact area
    # does not enter.  So a plank touching its pedestal with 4 % of its base does not
    # move (a height-map rule asking for, e.g., 60 % support area would reject this
    # placement: it is conservative, not physical).  It is even robust to a small
    # random kick (seeded): tipping needs the centre of mass to be pushed past the
    # pedestal edge, half a unit away.
    for mode in ("sequential", "all"):
        r = _sim(NARROW, mode)
        assert r.stable and r.settled
        assert r.max_displacement < 0.01 and r.tilt.max() < 0.1
    kicked = _sim(NARROW, noise_velocity=0.2, seed=1)
    assert kicked.stable
    # Contrast: the same pedestal, the plank shifted by one unit so that its centre
    # of mass is half a unit beyond the pedestal edge: it topples off.
    for mode in ("sequential", "all"):
        off = _sim([[4, 4, 0, 1, 1, 3], [1, 2, 3, 5, 5, 1]], mode)
        assert not off.stable and off.moved[1] and off.tilt[1] > 45.0


def test_results_repeat_exactly_for_a_seed():
    kw = dict(noise_velocity=0.5)
    a = _sim(SMALL + [[6, 6, 0, 3, 3, 3]], seed=7, **kw)
    b = _sim(SMALL + [[6, 6, 0, 3, 3, 3]], seed=7, **kw)
    for name in ("displacement", "tilt", "tilt_z", "final_position", "final_quat", "moved"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name
    assert a.sim_time == b.sim_time and a.n_steps == b.n_steps
    c = _sim(SMALL + [[6, 6, 0, 3, 3, 3]], seed=8, **kw)
    assert c.final_position.tobytes() != a.final_position.tobytes()  # the seed is used


def test_sequential_and_all_modes_on_a_small_packing():
    seq, allm = _sim(SMALL, "sequential"), _sim(SMALL, "all")
    for r in (seq, allm):
        assert r.stable and r.settled and r.n_boxes == len(SMALL)
        assert r.max_displacement < 0.02
    assert seq.mode == "sequential" and allm.mode == "all"
    # sequential settles once per box, so it simulates longer
    assert seq.sim_time > allm.sim_time
    # a box placed on nothing (nothing below it yet) falls in both modes
    floating = [[0, 0, 0, 2, 2, 2], [5, 5, 3, 2, 2, 2]]
    for mode in ("sequential", "all"):
        r = _sim(floating, mode)
        assert r.moved.tolist() == [False, True]
        assert abs(r.displacement[1] - 3.0) < 0.05  # dropped 3 units to the floor
    # in sequential mode a later box cannot hold up an earlier one: the overhanging
    # box falls before its "counterweight" arrives; all at once it is held.
    propped = [[3, 3, 0, 1, 4, 2], [3, 3, 2, 4, 4, 2], [4, 3, 0, 3, 4, 2]]
    assert not _sim(propped, "sequential").stable
    assert _sim(propped, "all").stable


def test_mjcf_scene():
    cfg = PhysicsConfig(margin=0.01)
    masses = [1.0, 2.5]
    xml = build_mjcf(C, OVERHANG, config=cfg, masses=masses)
    m = mujoco.MjModel.from_xml_string(xml)
    assert m.nbody == 3 and m.njnt == 2 and m.nq == 14
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) for i in range(m.ngeom)]
    assert {"floor", "wall_x0", "wall_x1", "wall_y0", "wall_y1"} <= set(names)
    for w in ("wall_x0", "wall_x1", "wall_y0", "wall_y1"):
        g = names.index(w)
        assert 2 * m.geom_size[g, 2] >= C[2] * cfg.scale  # walls at least as tall
    g = names.index("box1")  # 4x4x2 box, shrunk by the margin, 0.1 m per unit
    np.testing.assert_allclose(2 * m.geom_size[g], np.array([4, 4, 2]) * 0.1 - 0.01 * 0.1)
    np.testing.assert_allclose(m.body_mass[1:], masses)
    assert m.opt.gravity[2] < 0
    # per-box masses change nothing for this verdict
    r = simulate_packing(C, OVERHANG, masses=masses)
    assert not r.stable


def test_validation_messages():
    with pytest.raises(ValueError, match="outside the container"):
        validate_packing(C, [[8, 0, 0, 3, 2, 2]])
    with pytest.raises(ValueError, match="overlap"):
        validate_packing(C, [[0, 0, 0, 3, 3, 3], [2, 2, 2, 2, 2, 2]])
    with pytest.raises(ValueError, match="shape"):
        validate_packing(C, [[0, 0, 0, 3, 3]])
    with pytest.raises(ValueError, match="not a rotation"):
        validate_packing(C, [[0, 0, 0, 2, 3, 4]], items=[[2, 3, 5]])
    with pytest.raises(ValueError, match="mode"):
        simulate_packing(C, TOWER, mode="sideways")
    with pytest.raises(ValueError, match="masses must be positive"):
        simulate_packing(C, OVERHANG, masses=[1.0, 0.0])
    with pytest.raises(ValueError, match="packing 1: placement 0 .* outside the container"):
        check_packings(C, [TOWER, [[9, 9, 9, 2, 2, 2]]], workers=1)
    empty = simulate_packing(C, [])
    assert empty.stable and empty.n_boxes == 0


def test_missing_mujoco_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # makes `import mujoco` fail
    with pytest.raises(ImportError, match=r"binpack\[physics\]"):
        physics._import_mujoco()


def test_module_imports_without_mujoco_loaded():
    code = "import sys, binpack.physics; assert 'mujoco' not in sys.modules"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env=env)


def test_check_packings_pool_matches_in_process():
    packs = [TOWER, OVERHANG, SMALL, NARROW, [[0, 0, 0, 5, 5, 5]]]
    res1, agg1 = check_packings(C, packs, workers=1, mode="sequential")
    res2, agg2 = check_packings(C, packs, workers=2, mode="sequential", chunksize=1)
    assert [r.stable for r in res1] == [True, False, True, True, True]
    for a, b in zip(res1, res2):
        assert a.displacement.tobytes() == b.displacement.tobytes()
        assert a.tilt.tobytes() == b.tilt.tobytes()
    for agg in (agg1, agg2):
        assert agg["stable_fraction"] == pytest.approx(4 / 5)
        n_boxes = sum(len(p) for p in packs)
        assert agg["moved_box_fraction"] == pytest.approx(1 / n_boxes)
        assert agg["mean_displacement"] == pytest.approx(
            np.concatenate([r.displacement for r in res1]).mean())
        assert agg["n_packings"] == 5 and agg["n_boxes"] == n_boxes


def _write_jsonl(path: Path, packs, masses=None) -> Path:
    with path.open("w") as fh:
        for i, plc in enumerate(packs):
            rec = {"index": i, "items": [sorted(p[3:]) for p in plc], "placements": plc}
            if masses is not None:
                rec["masses"] = masses[i]
            fh.write(json.dumps(rec) + "\n")
    return path


def test_cli_replays_a_file_and_writes_summary_and_render(tmp_path, capsys):
    src = _write_jsonl(tmp_path / "p.jsonl", [TOWER, OVERHANG])
    out, png = tmp_path / "summary.json", tmp_path / "r.png"
    rc = main([str(src), "--container", "10", "10", "10", "--mode", "all", "--workers", "1",
               "--out", str(out), "--render-index", "1", "--render-out", str(png)])
    assert rc == 0
    summary = json.loads(out.read_text())
    agg = summary["aggregate"]
    assert agg["stable_fraction"] == 0.5 and agg["n_packings"] == 2
    assert {"moved_box_fraction", "mean_displacement"} <= set(agg)
    assert [p["index"] for p in summary["packings"]] == [0, 1]
    assert summary["packings"][1]["moved"] == [False, True]
    assert "stable 0.500" in capsys.readouterr().out
    # the render shows the moved box in red
    img = __import__("matplotlib.image", fromlist=["imread"]).imread(png)
    red = (img[..., 0] > 0.75) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)
    assert red.sum() > 100


@pytest.mark.parametrize("recorded", [None, [12, 12, 12]])
def test_cli_takes_the_container_from_the_evaluation_summary(tmp_path, recorded):
    """No --container: summary.json's beside the file (as binpack.evaluate writes it), else 10^3."""
    src = _write_jsonl(tmp_path / "p.jsonl", [TOWER])
    if recorded is not None:
        (tmp_path / "summary.json").write_text(json.dumps({"env": {"container": recorded}}))
    out = tmp_path / "physics.json"
    assert main([str(src), "--workers", "1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["container"] == (recorded or [10, 10, 10])


def test_cli_weighs_boxes_by_the_items_weights_of_a_load_order_run(tmp_path, monkeypatch):
    import binpack.physics as physics

    seen = {}

    def recording(container, packings, **options):
        seen.update(options)
        return [], {
            "n_packings": 0, "n_boxes": 0, "stable_fraction": 1.0, "moved_box_fraction": 0.0,
            "mean_displacement": 0.0, "wall_time": 0.0}

    monkeypatch.setattr(physics, "check_packings", recording)
    record = {"index": 0, "items": [[2, 2, 2], [2, 2, 2], [3, 3, 3]], "weights": [1.0, 3.0, 5.0],
              "placements": [[0, 0, 0, 2, 2, 2], [0, 0, 2, 2, 2, 2]]}
    path = tmp_path / "p.jsonl"
    path.write_text(json.dumps(record) + "\n")
    assert main([str(path), "--workers", "1"]) == 0
    # 16 units^3 of boxes at 200 kg/m^3 and 0.1 m per unit: 3.2 kg, split 1 : 3
    assert seen["masses"] == [pytest.approx([0.8, 2.4])]
    record["weights"] = [1.0, -3.0, 5.0]
    path.write_text(json.dumps(record) + "\n")
    with pytest.raises(SystemExit):
        main([str(path), "--workers", "1"])


def test_cli_as_module(tmp_path):
    src = _write_jsonl(tmp_path / "p.jsonl", [SMALL], masses=[[1.0, 2.0, 3.0, 4.0, 0.5, 9.0]])
    out = tmp_path / "s.json"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-m", "binpack.physics", str(src), "--container", "10", "10", "10",
         "--workers", "1", "--out", str(out)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["aggregate"]["stable_fraction"] == 1.0


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "placements file not found"),
        ('{"index": 0, "placements": [[0, 0, 0, 2, 2, 2]]}\n{"index": 1, "placements": [[0, 0\n',
         ":2: malformed JSON"),
        ('{"index": 0, "placements": [[9, 0, 0, 2, 2, 2]]}\n', "outside the container"),
        ('{"index": 0, "items": [[2, 2, 2]]}\n', "missing key 'placements'"),
        ('{"index": 0, "placements": [[0, 0, 0, 2, 2]]}\n', "[x, y, z, lx, ly, lz]"),
        ('{"index": 3, "items": [[2, 2, 3]], "placements": [[0, 0, 0, 2, 2, 2]]}\n', "index 3"),
        ("[1, 2, 3]\n", "expected a JSON object"),
        ('{"placements": [[0, 0, 0, 2, 2, 2]], "masses": [-1]}\n', "'masses' must be a list of positive"),
    ],
)
def test_cli_bad_input_fails_clearly(tmp_path, capsys, content, message):
    path = tmp_path / "bad.jsonl"
    if content is not None:
        path.write_text(content)
    with pytest.raises(SystemExit) as exc:
        main([str(path), "--container", "10", "10", "10", "--workers", "1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "error" in err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--timestep", "0"], "--timestep must be a finite number > 0, got 0.0"),
        (["--timestep", "nan"], "--timestep must be a finite number > 0, got nan"),
        (["--scale", "0"], "--scale must be a finite number > 0"),
        (["--scale", "inf"], "--scale must be a finite number > 0"),
        (["--disp-tol", "-0.1"], "--disp-tol must be a finite number > 0"),
        (["--tilt-tol", "-5"], "--tilt-tol must be a finite number > 0"),
        (["--friction", "-0.5"], "--friction must be a finite number >= 0"),
        (["--workers", "0"], "--workers must be a finite number > 0"),
        (["--seed", "-1"], "--seed must be a finite number >= 0"),
        (["--container", "10.5", "10", "10"], "--container must be three positive integers"),
        (["--container", "nan", "10", "10"], "--container must be three positive integers"),
        (["--out", "folder"], "--out {folder} is a directory"),
        (["--render-index", "0", "--render-out", "folder"], "--render-out {folder} is a directory"),
        (["--out", "{src}"], "--out {src} is an input of this command"),
        (["--out", "{src}/summary.json"], "--out {src}/summary.json: {src} is a file, not a folder"),
    ],
)
def test_cli_bad_options_are_refused_up_front(tmp_path, capsys, args, message):
    src = _write_jsonl(tmp_path / "p.jsonl", [TOWER])
    folder = tmp_path / "folder"
    folder.mkdir()
    argv = [str(src), "--container", "10", "10", "10", "--workers", "1"]
    argv += [str(folder) if a == "folder" else a.format(src=src) for a in args]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    out, err = capsys.readouterr()
    assert err.splitlines()[-1].startswith(f"python -m binpack.physics: error: {message.format(folder=folder, src=src)}")
    assert out == ""  # nothing simulated


@pytest.mark.parametrize("field, value, message", [
    ("timestep", 0.0, "timestep must be a finite number > 0, got 0.0"),
    ("scale", float("nan"), "scale must be a finite number > 0, got nan"),
    ("friction", -0.5, "friction must be a finite number >= 0, got -0.5"),
    ("check_every", 0, "check_every must be a finite number > 0, got 0"),
    ("disp_tol", True, "disp_tol must be a finite number > 0, got True"),
])
def test_a_physics_config_out_of_range_is_refused_by_field(field, value, message):
    """The library's own check (the CLI's options go through the same one): simulate_packing
    with PhysicsConfig(timestep=0) used to divide by zero."""
    with pytest.raises(ValueError, match=re.escape(message)):
        PhysicsConfig(**{field: value})
    PhysicsConfig(disp_tol=None, gravity=0.0, noise_velocity=0.0)


def test_load_and_render_helpers(tmp_path):
    src = _write_jsonl(tmp_path / "p.jsonl", [OVERHANG])
    recs = load_placements_jsonl(src, C)
    assert recs[0]["index"] == 0 and recs[0]["placements"] == OVERHANG
    r = simulate_packing(C, OVERHANG)
    fig = render_packing(C, OVERHANG, r, tmp_path / "x" / "o.png", title="overhang")
    assert (tmp_path / "x" / "o.png").stat().st_size > 1000
    assert len(fig.axes) == 2  # before and after
    assert len(render_packing(C, OVERHANG).axes) == 1  # before only
