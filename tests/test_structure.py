"""The package's structure: every module imports on its own, no import cycles, one env config."""

from __future__ import annotations

import ast
import inspect
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "binpack"
# third-party packages the fresh interpreter loads once before importing each binpack module alone
HEAVY = ("numpy", "torch", "tensordict", "tensordict.nn", "torchrl", "torchrl.envs", "torchrl.modules",
         "torchrl.objectives", "torchrl.collectors", "torchrl.data", "omegaconf", "gymnasium")


def module_files() -> dict[str, Path]:
    """``{dotted name: file}`` of every module of the package (packages by their ``__init__``)."""
    modules = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def binpack_imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The binpack modules ``name`` imports anywhere in its file (function-local imports too):
    ``from binpack.x import y`` counts as ``binpack.x.y`` when that is a module, else ``binpack.x``."""

    def module_of(dotted: str) -> str | None:
        while dotted and dotted not in modules:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(module_of(alias.name) for alias in node.names if alias.name.split(".")[0] == "binpack")
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from . import x / from ..y import z
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([node.module] if node.module else []))
            if base.split(".")[0] != "binpack":
                continue
            for alias in node.names:
                found.add(f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else module_of(base))
    found.discard(None)
    found.discard(name)
    return found


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in sorted(graph.get(node, ())):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                other = stack.pop()
                on_stack.discard(other)
                component.append(other)
                if other == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return cycles


def test_the_cycle_finder_finds_cycles():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_among_binpack_modules():
    modules = module_files()
    graph = {name: binpack_imports(name, path, modules) for name, path in modules.items()}
    assert graph["binpack.factory"] and "binpack.evaluate" not in graph["binpack.factory"]
    cycles = find_cycles(graph)
    details = [" -> ".join(cycle) + f"  ({', '.join(f'{m} imports {sorted(graph[m] & set(cycle))}' for m in cycle)})"
               for cycle in cycles]
    assert not cycles, "import cycles (function-local imports included):\n" + "\n".join(details)


ISOLATED_IMPORT = r"""
import importlib, os, sys, traceback
for heavy in {heavy!r}:
    try:
        importlib.import_module(heavy)
    except ImportError:
        pass
failed = []
for name in sys.argv[1:]:
    pid = os.fork()
    if pid == 0:  # a child that has loaded no binpack module yet
        code = 0
        try:
            importlib.import_module(name)
        except BaseException:
            print(f"--- import {{name}} failed:", file=sys.stderr)
            traceback.print_exc()
            code = 1
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    if status:
        failed.append(name)
print("failed:", " ".join(failed))
sys.exit(1 if failed else 0)
"""


def test_every_module_imports_alone_in_a_fresh_interpreter():
    """Each module imported first, before any other binpack module: an import that works only
    after another module was imported (or through a cycle) fails here. (The optional MuJoCo is
    checked by tests/test_physics.py; torchrl.envs itself imports it when installed.)"""
    names = sorted(module_files())
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    if hasattr(os, "fork"):
        script = ISOLATED_IMPORT.format(heavy=HEAVY)
        result = subprocess.run([sys.executable, "-c", script, *names], capture_output=True, text=True, cwd=ROOT,
                                env=env, timeout=600)
        assert result.returncode == 0, result.stdout + result.stderr
        return
    for name in names:  # pragma: no cover - no fork: one interpreter per module
        result = subprocess.run([sys.executable, "-c", f"import {name}"], capture_output=True, text=True, cwd=ROOT,
                                env=env)
        assert result.returncode == 0, f"import {name}:\n{result.stderr}"


# ------------------------------------------------------------------ one env config


def test_the_env_config_table_names_packing_env_keywords_and_every_preset_key():
    from binpack.config import DATA, ENV_CONFIG, ENV_KEYS, RESUME_KEYS, ROLES, SHAPE_KEYS, TRAINED_KEYS
    from binpack.envs import PackingEnv

    parameters = list(inspect.signature(PackingEnv.__init__).parameters)
    assert set(ENV_CONFIG) <= set(parameters), sorted(set(ENV_CONFIG) - set(parameters))
    assert list(ENV_CONFIG) == [p for p in parameters if p in ENV_CONFIG]  # the constructor's order
    assert set(ENV_CONFIG.values()) <= set(ROLES)
    assert set(SHAPE_KEYS) <= set(TRAINED_KEYS) <= set(RESUME_KEYS) <= set(ENV_CONFIG)
    assert set(ENV_KEYS) == {key for key, role in ENV_CONFIG.items() if role != DATA}
    presets = sorted((ROOT / "conf" / "env").glob("*.yaml"))
    assert presets
    for preset in presets:
        keys = set(yaml.safe_load(preset.read_text()))
        assert keys - {"dataset", "test_file"} == set(ENV_CONFIG), preset.name


def test_env_kwargs_passes_only_what_the_config_sets():
    from binpack.config import env_kwargs

    assert env_kwargs({"items": "rs", "dataset": "rs", "test_file": "data/test/rs.npz"}) == {}
    assert env_kwargs({"container": [4, 5, 6], "item_options": {"sides": [2, 3]}}) == {
        "container": (4, 5, 6), "item_options": {"sides": [2, 3]}}


def test_presets_hold_the_constructor_defaults_but_for_the_dataset():
    """conf/env sets every env keyword; the values are PackingEnv's defaults (the papers'
    setting), so a config and a plain ``PackingEnv(...)`` agree."""
    from binpack.config import env_kwargs
    from binpack.envs import PackingEnv, SupportParams

    defaults = {name: p.default for name, p in inspect.signature(PackingEnv.__init__).parameters.items()}
    for preset in sorted((ROOT / "conf" / "env").glob("*.yaml")):
        cfg = yaml.safe_load(preset.read_text())
        for key, value in env_kwargs(cfg).items():
            if key == "support_params":  # None means SupportParams()
                value, default = SupportParams.build(value), SupportParams.build(defaults[key])
            elif key == "item_options":  # None means {}
                value, default = value or None, defaults[key]
            else:
                default = defaults[key]
            assert value == default, (preset.name, key, value, default)


# ------------------------------------------------------------------ one placements file module


@pytest.mark.parametrize("module", ["binpack.render", "binpack.physics"])
def test_render_and_physics_share_the_placements_module(module):
    import importlib

    import binpack.placements as placements

    loaded = importlib.import_module(module)
    source = Path(loaded.__file__).read_text()
    assert "json.loads(" not in source, f"{module} parses placements files itself"
    assert "class Placement" not in source, f"{module} defines its own placements error"
    assert "from binpack.placements import" in source
    if module == "binpack.render":
        assert loaded.load_placements is placements.load_placements
        assert loaded.validate_placements is placements.validate_placements
        assert loaded.PlacementsFileError is placements.PlacementsFileError


def test_harness_placements_read_back_with_the_physics_checks(tmp_path):
    """What binpack.evaluate writes is what binpack.placements reads, item rotations and
    overlaps checked (the sequence played is longer than the boxes placed)."""
    from binpack.evaluate import evaluate, write_evaluation
    from binpack.placements import load_container, load_placements, read_placements

    summary, records = evaluate("dbl", {"orientations": 2, "support": "zhao"}, ROOT / "data/test/cut1.npz",
                                num_sequences=3, batch_size=3, latency_decisions=0, progress=False)
    write_evaluation(tmp_path, summary, records)
    path = tmp_path / "placements.jsonl"
    container = load_container(path)
    assert container == (10, 10, 10)
    read = read_placements(path, container)
    assert [r["placements"] for r in read] == [r.placements for r in records]
    assert load_placements(path, 2, container) == (records[2].items, records[2].placements)


def test_one_atomic_writer():
    """Results, checkpoints and sequence files are written through binpack.io.write_atomic only."""
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "io.py":
            continue
        assert "mkstemp(" not in path.read_text(), f"{path.relative_to(ROOT)} writes its own temporary files"


def test_the_readme_layout_names_every_module():
    readme = (ROOT / "README.md").read_text()
    layout = readme.split("## Layout", 1)[1].split("```", 2)[1]
    unnamed = [str(path.relative_to(ROOT)) for path in module_files().values()
               if path.name != "__init__.py" and path.name not in layout]
    assert not unnamed, f"README 'Layout' does not name {unnamed}"
