"""The installable package: a built wheel, installed outside the repository, runs every app.

The wheel is built from a copy of the sources (no build artefacts in the tree, none shared with a
parallel test run) and installed with ``pip install --no-deps --target``, which reuses this
interpreter's heavy dependencies; the apps then run with ``PYTHONPATH=<target>`` from a folder
outside the repository, and a probe checks that every ``binpack`` module they import comes from
the target, not from the source tree.
"""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "LICENSE", "binpack", "conf", "data/test")
TINY = [
    "agent.channels=[8]", "agent.embedding=32", "agent.hidden=32", "agent.critic_hidden=32",
    "agent.diffusion.steps=10", "agent.diffusion.train_steps=2", "collector.envs=4", "collector.steps=16",
    "collector.init_frames=64", "collector.total_frames=128", "optim.replay_ratio=2.0", "validation.every_frames=128",
    "validation.num_sequences=4", "checkpoint.every_updates=4", "progress_bar=false", "logger.wandb=false",
]
FAST_EVAL = ["eval.num_sequences=2", "eval.latency_decisions=2", "eval.progress=false"]

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("package")]  # one worker builds the wheel once


class Installed:
    def __init__(self, wheel: Path, target: Path, cwd: Path):
        self.wheel, self.target, self.cwd = wheel, target, cwd
        self.env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        self.env["PYTHONPATH"] = str(target)

    def run(self, *args, timeout=120):
        command = [str(self.target / "bin" / args[0]), *args[1:]] if args[0].startswith("binpack-") else [
            sys.executable, *args]
        return subprocess.run(command, capture_output=True, text=True, cwd=self.cwd, env=self.env, timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("package")
    source = base / "source"
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    built = subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(base / "dist"), str(source)],
                           capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
    (wheel,) = (base / "dist").glob("binpack-*.whl")
    target = base / "site"
    done = subprocess.run([*pip, "install", "--no-deps", "--target", str(target), str(wheel)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    cwd = base / "elsewhere"
    cwd.mkdir()
    return Installed(wheel, target, cwd)


def test_the_wheel_holds_every_module_the_configs_the_test_sets_and_the_scripts(installed):
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    for path in (ROOT / "binpack").rglob("*.py"):
        assert path.relative_to(ROOT).as_posix() in names
    for folder, pattern in (("conf", "*.yaml"), ("data/test", "*.npz")):
        for path in (ROOT / folder).rglob(pattern):
            assert "binpack/" + path.relative_to(ROOT).as_posix() in names
    (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    scripts = zipfile.ZipFile(installed.wheel).read(entry_points).decode()
    for script in ("binpack-train = binpack.train:main", "binpack-evaluate = binpack.evaluate:_hydra_main",
                   "binpack-compare = binpack.compare:main"):
        assert script in scripts
    (metadata,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    assert "License-Expression: MIT" in zipfile.ZipFile(installed.wheel).read(metadata).decode()
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert "binpack/py.typed" in names  # the package's type hints are for its users too (PEP 561)


PROBE = """
import json, sys
import gymnasium
assert not any(m == "binpack" or m.startswith("binpack.") for m in sys.modules), "binpack imported early"
env = gymnasium.make("binpack.envs:binpack/Packing-v0", items="cut1", orientations=2, support="zhao")
observation, info = env.reset(seed=0)
observation, reward, terminated, truncated, info = env.step(int(observation["action_mask"].argmax()))
import binpack, binpack.compare, binpack.evaluate, binpack.train
print(json.dumps({
    "modules": {m: getattr(mod, "__file__", None) for m, mod in sys.modules.items() if m.split(".")[0] == "binpack"},
    "config_dir": str(binpack.evaluate.CONFIG_DIR), "num_items": info["num_items"], "reward": reward,
}))
"""


def test_the_installed_package_is_imported_and_gymnasium_makes_its_env_without_a_binpack_import(installed):
    result = installed.run("-c", PROBE)
    assert result.returncode == 0, result.stderr[-3000:]
    probe = json.loads(result.stdout.strip().splitlines()[-1])
    target = str(installed.target)
    assert probe["modules"]["binpack"].startswith(target)
    outside = {m: f for m, f in probe["modules"].items() if f is not None and not f.startswith(target)}
    assert not outside, f"imported from outside the installed package: {outside}"
    assert probe["config_dir"] == str(installed.target / "binpack" / "conf")
    assert probe["num_items"] == 1 and probe["reward"] > 0


def test_the_installed_training_app_runs_from_another_folder(installed):
    run = installed.cwd / "train-run"
    result = installed.run("-m", "binpack.train", *TINY, f"hydra.run.dir={run}", "final_evaluation.num_sequences=2",
                           "final_evaluation.latency_decisions=2")
    assert result.returncode == 0, result.stderr[-3000:]
    for name in ("checkpoint.pt", "best.pt", "final.pt", "progress.json", "train.log"):
        assert (run / name).exists(), name
    assert list((run / "logs").rglob("*.csv"))
    # the final evaluation plays the preset's test file, env.test_file=data/test/rs.npz, from the package
    summary = json.loads((run / "evaluation" / "summary.json").read_text())
    assert (summary["data"], summary["num_sequences"]) == ("data/test/rs.npz", 2)


def test_the_installed_evaluation_app_runs_on_the_shipped_test_file(installed):
    out = installed.cwd / "eval-dbl"
    result = installed.run("-m", "binpack.evaluate", "policy=dbl", "env=cut2", *FAST_EVAL, f"eval.out={out}")
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["data"], summary["num_sequences"]) == ("data/test/cut2.npz", 2)
    assert "wrote" in (out / "evaluate.log").read_text()  # progress lines go through logging


def test_the_console_scripts_run_from_another_folder(installed):
    out = installed.cwd / "eval-hm"
    result = installed.run("binpack-evaluate", "policy=hm", "env=cut1", *FAST_EVAL, f"eval.out={out}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads((out / "summary.json").read_text())["policy"] == "hm"
    runs, table = installed.cwd / "compare-runs", installed.cwd / "compare-table"
    result = installed.run("binpack-compare", "policies=[dbl]", "datasets=[cut1]", "eval.num_sequences=2",
                           "eval.latency_decisions=2", f"runs_dir={runs}", f"out={table}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| dbl |" in (table / "table.md").read_text()
    assert "CUT-1  dbl" in (runs / "compare.log").read_text()
    result = installed.run("binpack-train", "--cfg", "job", *TINY)  # composes the packaged config, runs nothing
    assert result.returncode == 0, result.stderr[-3000:]
    assert "total_frames: 128" in result.stdout and "test_file: data/test/rs.npz" in result.stdout


def test_a_missing_test_file_is_one_clear_line(installed):
    result = installed.run("binpack-evaluate", "policy=dbl", "env.test_file=data/test/absent.npz", *FAST_EVAL,
                           f"eval.out={installed.cwd / 'absent'}")
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("binpack.evaluate: error: ") and "data/test/absent.npz" in line and "not found" in line
