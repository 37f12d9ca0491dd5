"""Tests of binpack.render: PNG / step-strip / HTML renders, loaders and the CLI."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from binpack import render as R

REPO = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
CONTAINER = (10, 10, 10)
# A 6x4x3 box on the floor and a 4x4x5 box standing on it, flush at the origin.
TWO = [[0, 0, 0, 6, 4, 3], [0, 0, 3, 4, 4, 5]]
# 8 boxes: a full 10x10x3 bottom layer of four and four boxes above.
EIGHT = [
    [0, 0, 0, 5, 5, 3], [5, 0, 0, 5, 5, 3], [0, 5, 0, 5, 5, 3], [5, 5, 0, 5, 5, 3],
    [0, 0, 3, 4, 4, 4], [4, 0, 3, 6, 3, 2], [0, 4, 3, 3, 6, 5], [6, 6, 3, 4, 4, 7],
]


def _assert_png(path: Path, min_side: int = 100) -> np.ndarray:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path} is not a PNG"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] >= min_side and img.shape[1] >= min_side
    rgb = img[..., :3]
    assert (rgb < 0.9).any(), "image is blank"
    return img


def _greedy_packing(container, n, seed):
    """A dense, valid packing (random boxes dropped on a height map): these contain
    cyclic occlusions at most view angles, which the painter must cut."""
    rng = np.random.default_rng(seed)
    L, W, H = container
    hm = np.zeros((L, W), dtype=int)
    boxes = []
    for _ in range(5 * n):
        lx, ly, lz = (int(v) for v in rng.integers(1, 6, 3))
        best = None
        for x in range(L - lx + 1):
            for y in range(W - ly + 1):
                z = int(hm[x:x + lx, y:y + ly].max())
                if z + lz <= H and (best is None or (z, x + y) < best[0]):
                    best = ((z, x + y), x, y, z)
        if best is not None:
            _, x, y, z = best
            hm[x:x + lx, y:y + ly] = z + lz
            boxes.append([x, y, z, lx, ly, lz])
        if len(boxes) >= n:
            break
    return boxes


# --------------------------------------------------------------------------- palette


def test_palette_is_deterministic_and_distinct():
    colors = [R.box_color(i) for i in range(60)]
    assert colors == [R.box_color(i) for i in range(60)]
    assert len(set(colors)) == 60
    assert all(re.fullmatch(r"#[0-9a-f]{6}", c) for c in colors)


def test_validate_placements():
    assert R.validate_placements([[0, 0, 0, 1.0, 2, 3]]) == [(0, 0, 0, 1, 2, 3)]
    with pytest.raises(ValueError, match="box 0"):
        R.validate_placements([[0, 0, 0, 1, 2]])
    with pytest.raises(ValueError, match="positive"):
        R.validate_placements([[0, 0, 0, 0, 2, 3]])
    with pytest.raises(ValueError, match="integer"):
        R.validate_placements([[0, 0, 0.5, 1, 2, 3]])
    with pytest.raises(ValueError, match=r"box 0: expected an integer, got '0'"):
        R.validate_placements([["0", 0, 0, 1, 2, 3]])
    with pytest.raises(ValueError, match="outside the container"):
        R.validate_placements([[8, 0, 0, 3, 1, 1]], CONTAINER)


# --------------------------------------------------------------------------- PNG


def test_render_png_is_valid(tmp_path):
    out = R.render_png(CONTAINER, EIGHT, tmp_path / "sub" / "p.png", title="eight")
    assert out == tmp_path / "sub" / "p.png"
    _assert_png(out, min_side=300)
    # empty packing, highlight, explicit colours, custom view
    _assert_png(R.render_png(CONTAINER, [], tmp_path / "empty.png"))
    _assert_png(R.render_png(CONTAINER, TWO, tmp_path / "hl.png", highlight=1,
                             colors=["red", "#00ff00"], elev=60, azim=30, dpi=80))


def test_boxes_appear_where_they_are(tmp_path):
    """Pixel check of a 2-box stack: each box's visible faces show its own colour at
    the projected positions (right placement, right occlusion)."""
    from mpl_toolkits.mplot3d import proj3d

    ax = R.draw_packing(CONTAINER, TWO)
    fig = ax.figure
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(float) / 255.0
    height = img.shape[0]

    def pixel(p):
        xs, ys, _ = proj3d.proj_transform([p[0]], [p[1]], [p[2]], ax.get_proj())
        x, y = ax.transData.transform([[xs[0], ys[0]]])[0]
        return img[int(round(height - y)), int(round(x))]

    blue, orange = (np.array(R._shade(R._resolve_colors(None, 2)[i], f))
                    for i, f in ((0, 1.0), (1, 1.0)))
    blue_front = np.array(R._shade(R._resolve_colors(None, 2)[0], R._SHADE["y"]))
    orange_front = np.array(R._shade(R._resolve_colors(None, 2)[1], R._SHADE["y"]))
    checks = {
        "top box, top face": ((2, 2, 8), orange),
        "top box, front face": ((2, 0, 5.5), orange_front),
        "bottom box, uncovered top": ((5, 2, 3), blue),
        "bottom box, front face": ((3, 0, 1.5), blue_front),
    }
    for name, (point, color) in checks.items():
        got = pixel(point)
        assert np.abs(got - color).max() < 0.03, f"{name}: pixel {got} != {color}"
    # empty floor behind the boxes is neither box colour
    floor = pixel((8, 8, 0))
    assert np.abs(floor - blue).max() > 0.2 and np.abs(floor - orange).max() > 0.2


def test_draw_packing_rejects_bad_arguments():
    with pytest.raises(ValueError, match="highlight"):
        R.draw_packing(CONTAINER, TWO, highlight=5)
    with pytest.raises(ValueError, match="colours"):
        R.draw_packing(CONTAINER, TWO, colors=["red"])
    from matplotlib.figure import Figure

    with pytest.raises(TypeError, match="3D"):
        R.draw_packing(CONTAINER, TWO, ax=Figure().add_subplot())


@pytest.mark.parametrize("elev,azim", [(28, -58), (60, 30), (15, 140), (40, -150), (90, 0)])
def test_painter_order_matches_ray_casting(elev, azim):
    """The painted-last piece at a screen point is the box a ray hits first."""
    boxes = _greedy_packing(CONTAINER, 45, seed=0)
    d = R._view_dir(elev, azim)
    pieces = R._paint_order([tuple(b) for b in boxes], d)
    assert sorted({i for i, _ in pieces}) == list(range(len(boxes)))
    u, v = R._screen_basis(d)
    arr = np.asarray(boxes, dtype=float)
    lo, hi = arr[:, :3], arr[:, :3] + arr[:, 3:]
    plo = np.array([p[0] for _, p in pieces])
    phi = np.array([p[1] for _, p in pieces])
    owner = np.array([i for i, _ in pieces])
    rng = np.random.default_rng(0)

    def slabs(lo_, hi_, origin):
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo_ - origin) / d, (hi_ - origin) / d
        t1 = np.where(np.isnan(t1), -np.inf, t1)
        t2 = np.where(np.isnan(t2), np.inf, t2)
        return np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)

    checked = 0
    center = np.array(CONTAINER) / 2.0
    for s, t in rng.uniform(-8, 8, (500, 2)):
        origin = center + s * u + t * v  # a line of sight through this screen point
        t0, t1 = slabs(lo, hi, origin)
        inside = np.nonzero(t1 - t0 > 0.05)[0]
        if len(inside) == 0 or len(inside) != len(np.nonzero(t1 - t0 > -0.05)[0]):
            continue  # a miss, or too close to an edge to decide
        nearest = inside[np.argmax(t1[inside])]
        p0, p1 = slabs(plo, phi, origin)
        painted_last = owner[np.nonzero(p1 - p0 > 1e-9)[0].max()]
        assert painted_last == nearest, f"wrong occlusion at screen point {(s, t)}"
        checked += 1
    assert checked > 200


def test_cyclic_occlusion_is_resolved_by_cutting():
    boxes = [tuple(b) for b in _greedy_packing(CONTAINER, 45, seed=0)]
    pieces = R._paint_order(boxes, R._view_dir(28, -58))
    assert len(pieces) > len(boxes)  # this packing has occlusion cycles at this view
    vol = {i: 0.0 for i in range(len(boxes))}
    for i, (lo, hi) in pieces:
        vol[i] += float(np.prod(hi - lo))
    assert all(vol[i] == np.prod(boxes[i][3:]) for i in vol)  # pieces tile each box


# --------------------------------------------------------------------------- steps


def test_step_strip_panels(tmp_path):
    boxes = _greedy_packing(CONTAINER, 22, seed=1)
    assert len(boxes) == 22
    assert R.default_steps(22) == [1, 6, 12, 17, 22]
    assert R.default_steps(3) == [1, 2, 3]
    fig = R.draw_steps(CONTAINER, boxes)
    assert len(fig.axes) == 5
    captions = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert captions == ["(a) Step 1", "(b) Step 6", "(c) Step 12", "(d) Step 17", "(e) Step 22"]
    fig = R.draw_steps(CONTAINER, boxes, steps=[2, 4, 8], cols=2)
    assert len(fig.axes) == 3
    assert fig.axes[2].get_subplotspec().rowspan.start == 1  # wrapped to a 2nd row

    out = R.render_steps(CONTAINER, boxes, tmp_path / "steps.png", steps=[1, 11, 22], dpi=50)
    img = _assert_png(out)
    assert img.shape[1] > 2 * img.shape[0]  # a strip of 3 panels in one row
    with pytest.raises(ValueError, match="step 23"):
        R.draw_steps(CONTAINER, boxes, steps=[1, 23])
    with pytest.raises(ValueError, match="step 0"):
        R.draw_steps(CONTAINER, boxes, steps=[0])


# --------------------------------------------------------------------------- HTML


def _embedded(page: str) -> dict:
    m = re.search(r'<script id="packing-data" type="application/json">(.*?)</script>',
                  page, re.S)
    assert m, "no embedded packing data"
    return json.loads(m.group(1))


def test_html_is_self_contained(tmp_path):
    title = 'evil </script><b>&amp; "x"'
    out = R.render_html(CONTAINER, EIGHT, tmp_path / "p.html", title=title)
    page = out.read_text(encoding="utf-8")
    assert page.startswith("<!DOCTYPE html>")
    assert not re.search(r"<script[^>]*\bsrc\s*=", page, re.I)
    assert not re.search(r"<link[^>]*\bhref\s*=", page, re.I)
    assert "http://" not in page and "https://" not in page
    assert "<canvas" in page and 'type="range"' in page
    data = _embedded(page)
    assert data["container"] == list(CONTAINER)
    assert data["boxes"] == EIGHT
    assert data["colors"] == [R.box_color(i) for i in range(len(EIGHT))]
    assert data["title"] == title
    assert page.count("</script>") == 2  # the title did not close a script


NODE_HARNESS = r"""
const fs = require('fs');
const html = fs.readFileSync(process.argv[2], 'utf8');
const data = html.match(/<script id="packing-data" type="application\/json">([\s\S]*?)<\/script>/)[1];
const code = html.match(/<script>([\s\S]*?)<\/script>/)[1];
let fills = 0;
const ctx = new Proxy({}, {get(t, k) { if (k in t) return t[k]; return k === 'fill' ? () => fills++ : () => {}; },
                           set(t, k, v) { t[k] = v; return true; }});
const els = {};
function el(id) { return {value: '0', max: '0', checked: true, textContent: id === 'packing-data' ? data : '',
  listeners: {}, classList: {add() {}, remove() {}}, setPointerCapture() {},
  addEventListener(t, f) { (this.listeners[t] = this.listeners[t] || []).push(f); },
  getContext() { return ctx; }, getBoundingClientRect() { return {width: 900, height: 620}; }}; }
global.document = {getElementById: id => els[id] || (els[id] = el(id)), addEventListener() {}};
global.window = {devicePixelRatio: 1, addEventListener() {}};
eval(code);
const V = window.binpackViewer, D = JSON.parse(data), N = D.boxes.length;
function fire(id, type, ev) { (els[id].listeners[type] || []).forEach(f => f(Object.assign({preventDefault() {}, pointerId: 1}, ev))); }
const out = {max: els.step.max, infoFull: els.info.textContent};
fire('view', 'pointerdown', {clientX: 10, clientY: 10}); fire('view', 'pointermove', {clientX: 90, clientY: 40});
fire('view', 'pointerup', {}); fire('view', 'wheel', {deltaY: 300});
els.step.value = '1'; fire('step', 'input', {}); out.infoStep1 = els.info.textContent;
fire('next', 'click', {}); out.afterNext = els.step.value;
// painter's order vs. ray casting under the perspective camera, at several views
let seed = 7, bad = 0, checked = 0;
const rand = () => (seed = (seed * 1103515245 + 12345) % 2147483648) / 2147483648;
function inHull(h, p) { for (let i = 0; i < h.length; i++) { const a = h[i], b = h[(i + 1) % h.length];
  if ((p[0] - a[0]) * (b[1] - a[1]) - (p[1] - a[1]) * (b[0] - a[0]) >= 0) return false; } return true; }
for (let view = 0; view < 8; view++) {
  V.setView(rand() * 6.28, (rand() * 2 - 1) * 1.4); V.setStep(N);
  const order = V.drawOrder(N), c = V.camera();
  for (let s = 0; s < 200; s++) {
    const px = [rand() * c.W, rand() * c.H], dx = (px[0] - c.W / 2) / c.focal, dy = -(px[1] - c.H / 2) / c.focal;
    const dir = [0, 1, 2].map(i => c.fwd[i] + dx * c.right[i] + dy * c.up[i]);
    let best = -1, bt = Infinity, near = 0, strict = 0;
    D.boxes.forEach((b, i) => { let t0 = -Infinity, t1 = Infinity;
      for (let k = 0; k < 3; k++) { let a = (b[k] - c.pos[k]) / dir[k], z = (b[k] + b[k + 3] - c.pos[k]) / dir[k];
        if (a > z) [a, z] = [z, a]; t0 = Math.max(t0, a); t1 = Math.min(t1, z); }
      if (t1 - t0 > -0.03) near++; if (t1 - t0 > 0.03) { strict++; if (t0 < bt) { bt = t0; best = i; } } });
    if (near !== strict || best < 0) continue;
    let painted = -1; order.forEach(p => { if (inHull(p.hull, px)) painted = p.b; });
    checked++; if (painted !== best) bad++;
  }
}
out.bad = bad; out.checked = checked; out.fills = fills;
console.log(JSON.stringify(out));
"""


@pytest.mark.skipif(shutil.which("node") is None, reason="node not installed")
def test_html_viewer_script_runs(tmp_path):
    """Run the viewer's JS under node with a stub DOM: UI events work and the
    painter's order agrees with ray casting (perspective camera)."""
    boxes = _greedy_packing(CONTAINER, 40, seed=5)
    page = R.render_html(CONTAINER, boxes, tmp_path / "v.html")
    harness = tmp_path / "harness.js"
    harness.write_text(NODE_HARNESS)
    res = subprocess.run(["node", str(harness), str(page)], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    n = len(boxes)
    assert out["max"] == str(n)
    assert out["infoFull"].startswith(f"Step {n} / {n}")
    assert out["infoStep1"].startswith(f"Step 1 / {n}")
    assert out["afterNext"] == "2"
    assert out["fills"] > n
    assert out["checked"] > 200 and out["bad"] == 0


# --------------------------------------------------------------------------- loading


def _write_jsonl(path: Path, records, extra_lines=()):
    lines = [json.dumps(r) for r in records] + list(extra_lines)
    path.write_text("\n".join(lines) + "\n")
    return path


def _records():
    return [
        {"index": 0, "items": [[6, 4, 3], [4, 4, 5]], "placements": TWO},
        {"index": 1, "items": [b[3:] for b in EIGHT], "placements": EIGHT},
    ]


def test_load_placements(tmp_path):
    path = _write_jsonl(tmp_path / "placements.jsonl", _records())
    items, boxes = R.load_placements(path, 1)
    assert boxes == EIGHT and len(items) == 8
    items, boxes = R.load_placements(path, 0, container=CONTAINER)
    assert boxes == TWO and items == [[6, 4, 3], [4, 4, 5]]
    # like binpack.physics: no "index" means the record number; no "items" means []
    bare = _write_jsonl(tmp_path / "bare.jsonl", [{"placements": TWO}, {"placements": EIGHT}])
    assert R.load_placements(bare, 1) == ([], EIGHT)


def test_load_placements_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        R.load_placements(tmp_path / "missing.jsonl", 0)
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps(_records()[0]) + "\n\n{not json\n")
    with pytest.raises(R.PlacementsFileError, match=r"bad\.jsonl:3: malformed JSON"):
        R.load_placements(bad, 1)
    path = _write_jsonl(tmp_path / "p.jsonl", _records())
    with pytest.raises(R.PlacementsFileError, match=r"index 7 not found \(2 records"):
        R.load_placements(path, 7)
    with pytest.raises(R.PlacementsFileError, match=r"p\.jsonl:2: box 7 .* outside the container"):
        R.load_placements(path, 1, container=(10, 10, 9))
    noplace = _write_jsonl(tmp_path / "n.jsonl", [{"index": 0, "items": []}])
    with pytest.raises(R.PlacementsFileError, match="placements"):
        R.load_placements(noplace, 0)
    assert issubclass(R.PlacementsFileError, ValueError)


def test_load_container_from_summary(tmp_path):
    path = _write_jsonl(tmp_path / "placements.jsonl", _records())
    assert R.load_container(path) is None
    (tmp_path / "summary.json").write_text(json.dumps({"env": {"container": [12, 10, 8]}}))
    assert R.load_container(path) == (12, 10, 8)
    (tmp_path / "summary.json").write_text(json.dumps({"metrics": {}}))
    assert R.load_container(path) is None


# --------------------------------------------------------------------------- env / dispatch


class _FakeEnv:
    """Stand-in for the environment's render interface."""

    container = (10, 10, 10)

    def placed_boxes(self, index):
        return {0: TWO, 1: EIGHT}[index]


def test_render_env(tmp_path):
    env = _FakeEnv()
    _assert_png(R.render_env(env, 1, path=tmp_path / "env.png"))
    page = R.render_env(env, index=0, path=tmp_path / "env.html").read_text()
    assert _embedded(page)["boxes"] == TWO


def test_render_dispatch(tmp_path):
    _assert_png(R.render(CONTAINER, TWO, tmp_path / "a.png"))
    assert _embedded(R.render(CONTAINER, TWO, tmp_path / "a.html").read_text())["boxes"] == TWO
    assert R.render(CONTAINER, [], tmp_path / "a.svg").read_text().lstrip().startswith("<?xml")
    with pytest.raises(ValueError, match="unsupported output format"):
        R.render(CONTAINER, TWO, tmp_path / "a.gif")


# --------------------------------------------------------------------------- CLI


def test_cli_in_process(tmp_path, capsys):
    path = _write_jsonl(tmp_path / "placements.jsonl", _records())
    out, steps, page = tmp_path / "o.png", tmp_path / "s.png", tmp_path / "o.html"
    rc = R.main([str(path), "--index", "1", "--out", str(out), "--steps", str(steps),
                 "--step-list", "1", "8", "--html", str(page), "--title", "run 1"])
    assert rc == 0
    _assert_png(out)
    _assert_png(steps)
    assert _embedded(page.read_text())["boxes"] == EIGHT
    assert capsys.readouterr().out.split() == [str(out), str(steps), str(page)]
    # --out .html gives the viewer
    assert R.main([str(path), "--out", str(tmp_path / "x.html")]) == 0
    assert _embedded((tmp_path / "x.html").read_text())["boxes"] == TWO


@pytest.mark.parametrize(
    "args, message",
    [
        (["missing.jsonl", "--out", "o.png"], "not found"),
        (["bad.jsonl", "--index", "1", "--out", "o.png"], "bad.jsonl:2: malformed JSON"),
        (["placements.jsonl", "--index", "9", "--out", "o.png"], "index 9 not found"),
        (["placements.jsonl", "--index", "1", "--container", "10", "10", "6", "--out", "o.png"],
         "outside the container"),
        (["placements.jsonl", "--out", "o.gif"], "unsupported suffix"),
        (["placements.jsonl", "--out", "folder.png"], "is a directory, not a file"),
        (["placements.jsonl", "--out", "o.png", "--steps", "folder.png"], "--steps"),
        (["placements.jsonl", "--out", "bad.jsonl/o.png"], "bad.jsonl is a file, not a folder"),
        (["placements.jsonl", "--container", "0", "10", "10", "--out", "o.png"], "container sizes must be positive"),
    ],
)
def test_cli_errors(tmp_path, capsys, args, message):
    _write_jsonl(tmp_path / "placements.jsonl", _records())
    _write_jsonl(tmp_path / "bad.jsonl", _records()[:1], extra_lines=['{"index": 1,'])
    (tmp_path / "folder.png").mkdir()
    argv = [str(tmp_path / a) if a.endswith((".jsonl", ".png", ".gif")) else a for a in args]
    assert R.main(argv) == 2  # a user error, as in binpack.physics, evaluate and train
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("binpack.render: error:")
    assert message in err
    assert not (tmp_path / "o.png").exists()


@pytest.mark.parametrize(
    "lines, message",
    [
        ([{"index": 0, "items": [[2, 2, 2], [3, 3, 3]], "placements": [[0, 0, 0, 2, 2, 2], [1, 0, 0, 3, 3, 3]]}],
         ":1: box 0 [0, 0, 0, 2, 2, 2] and box 1 [1, 0, 0, 3, 3, 3] overlap (index 0)"),
        ([{"index": 0, "items": [[2, 2, 2], [3, 3, 4]], "placements": [[0, 0, 0, 2, 2, 2], [2, 0, 0, 3, 3, 3]]}],
         ":1: box 1 has oriented size [3, 3, 3], not a rotation of item [3, 3, 4] (index 0)"),
        ([{"index": "0", "placements": [[0, 0, 0, 2, 2, 2]]}], ":1: index: expected an integer, got '0'"),
        ([{"index": 0, "placements": [[0, 0, 0, 2, 2, 2]]}, {"index": 1, "placements": []},
          {"index": 0, "placements": [[0, 0, 0, 2, 2, 2]]}], ":3: duplicate index 0 (line 1 has it too)"),
    ],
)
def test_cli_and_physics_refuse_a_bad_record_alike(tmp_path, capsys, lines, message):
    """One validation (binpack.placements) behind both CLIs: the same refusal, exit status 2."""
    from binpack import physics

    path = _write_jsonl(tmp_path / "p.jsonl", lines)
    assert R.main([str(path), "--out", str(tmp_path / "o.png")]) == 2
    assert capsys.readouterr().err == f"binpack.render: error: {path}{message}\n"
    assert not (tmp_path / "o.png").exists()
    with pytest.raises(SystemExit) as exc:
        physics.main([str(path), "--container", "10", "10", "10", "--workers", "1"])
    assert exc.value.code == 2
    assert capsys.readouterr().err == f"{physics._build_parser().prog}: error: {path}{message}\n"


def test_cli_container_from_summary(tmp_path, capsys):
    path = _write_jsonl(tmp_path / "placements.jsonl", _records())
    (tmp_path / "summary.json").write_text(json.dumps({"env": {"container": [10, 10, 6]}}))
    assert R.main([str(path), "--index", "1", "--out", str(tmp_path / "o.png")]) == 2
    assert "outside the container [10, 10, 6]" in capsys.readouterr().err
    # the packings were made in summary.json's container: another one is refused, by both CLIs
    from binpack import physics

    refusal = f"--container [10, 10, 10] differs from the container [10, 10, 6] of {tmp_path / 'summary.json'}"
    assert R.main([str(path), "--index", "1", "--container", "10", "10", "10",
                   "--out", str(tmp_path / "o.png")]) == 2
    assert capsys.readouterr().err == f"binpack.render: error: {refusal}\n"
    with pytest.raises(SystemExit) as exc:
        physics.main([str(path), "--container", "10", "10", "10", "--workers", "1"])
    assert exc.value.code == 2 and capsys.readouterr().err.endswith(f"error: {refusal}\n")
    assert not (tmp_path / "o.png").exists()


def test_cli_subprocess(tmp_path):
    """The real ``python -m binpack.render`` entry point: one render, one failure."""
    path = _write_jsonl(tmp_path / "placements.jsonl", _records())
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
    script = (
        "import sys, runpy\n"
        "for argv in sys.argv[1:]:\n"
        "    sys.argv = ['binpack.render'] + argv.split('|')\n"
        "    try:\n"
        "        runpy.run_module('binpack.render', run_name='__main__', alter_sys=True)\n"
        "    except SystemExit as e:\n"
        "        print('rc', e.code, file=sys.stderr)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", script,
         f"{path}|--index|0|--out|{tmp_path / 'cli.png'}",
         f"{path}|--index|5|--out|{tmp_path / 'none.png'}"],
        capture_output=True, text=True, cwd=REPO, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    _assert_png(tmp_path / "cli.png")
    assert not (tmp_path / "none.png").exists()
    assumed = f"{path}: no summary.json beside it names its container; assuming the benchmark's 10 x 10 x 10"
    lines = res.stderr.strip().splitlines()
    assert [line for line in lines if line.startswith(assumed)] == [lines[0], lines[2]]  # each run warns once
    assert [line for line in lines if not line.startswith(assumed)] == [
        "rc 0",
        f"binpack.render: error: {path}: index 5 not found (2 records, indices 0..1)",
        "rc 2",
    ]


def test_the_render_cli_checks_its_steps_before_writing_and_warns_of_an_assumed_container(tmp_path, caplog):
    from binpack.render import main

    lone = tmp_path / "lone.jsonl"
    lone.write_text(json.dumps({"index": 0, "utilization": 0.008, "placements": [[0, 0, 0, 2, 2, 2]]}) + "\n")
    with caplog.at_level("WARNING", logger="binpack.placements"):
        assert main([str(lone), "--out", str(tmp_path / "a.png"), "--steps", str(tmp_path / "s.png"),
                     "--step-list", "0"]) == 2
    assert not (tmp_path / "a.png").exists() and not (tmp_path / "s.png").exists()
    assert main([str(lone), "--out", str(tmp_path / "a.png"), "--step-list", "1"]) == 2  # panels of no --steps
    assert not (tmp_path / "a.png").exists()
    assert "no summary.json beside it names its container; assuming the benchmark's 10 x 10 x 10" in caplog.text
