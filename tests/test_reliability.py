"""Reliability: exhausted sequences in candidates mode, bad input failing clearly (a ValueError
naming the problem; for the CLIs one line on stderr and exit status 2), and an existing
``eval.out`` that only a completed run changes."""

import base64
import functools
import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

import binpack.evaluate as harness
from binpack.checkpoint import CheckpointError, load_checkpoint, policy_from_checkpoint, save_checkpoint
from binpack.envs import PackingEnv
from binpack.envs.candidates import rank_candidates
from binpack.envs.sequences import SequenceFileError, load_sequences, save_sequences
from binpack.envs.geometry import FeasibilityKernel, oriented_sizes
from binpack.heuristics import make_heuristic

ROOT = Path(__file__).resolve().parents[1]
UNEQUAL = {"container": [10, 10, 10], "sequences": [[[5, 5, 5]] * 8, [[2, 2, 2]] * 20]}
CANDIDATES = {"orientations": 1, "support": "zhao", "action_mode": "candidates"}


# --------------------------------------------------------------------------- 1. exhausted sequences
@pytest.mark.parametrize("batch", [1, 2])
def test_candidates_mode_plays_sequences_of_unequal_length_to_their_end(tmp_path, batch):
    data = tmp_path / "unequal.json"
    data.write_text(json.dumps(UNEQUAL))
    summary, records = harness.evaluate("dbl", CANDIDATES, data, num_sequences=2, batch_size=batch,
                                        latency_decisions=5, progress=False)
    assert [r.num_items for r in records] == [8, 20]
    assert records[0].utilization == pytest.approx(1.0)
    assert summary["num_sequences"] == 2


def test_an_exhausted_item_has_an_all_infeasible_candidate_set():
    kernel = FeasibilityKernel((4, 4, 4), orientations=2, support="none", side_range=(1, 4))
    hmap = torch.zeros(1, 4, 4, dtype=torch.int64)
    sizes = oriented_sizes(torch.zeros(1, 3, dtype=torch.int64), 2)  # the padding past a sequence's end
    mask, z = kernel(hmap, sizes)
    features, valid, action = rank_candidates(mask, z, sizes, hmap, num_candidates=3)
    assert not valid.any() and (action == -1).all() and (features == 0).all()


def test_an_ended_episode_in_candidates_mode_shows_an_all_true_mask():
    env = PackingEnv(batch_size=2, container=(4, 4, 4), items=[[[2, 2, 2]], [[2, 2, 2]] * 3], **CANDIDATES,
                     num_candidates=16)
    td = env.reset()
    assert not td["action_mask"][1, -1], "9 placements of a 2 x 2 x 2 box: the last candidates are padding"
    # slot 0 places its last item while slot 1 picks padding (infeasible): slot 0 is then the only
    # row whose candidates are recomputed, for the zero-size item past its sequence's end
    td["action"] = torch.tensor([0, 15])
    td = env.step(td)["next"]
    assert td["done"].squeeze(1).tolist() == [True, True]
    assert td["num_items"].tolist() == [1, 0]
    assert td["action_mask"].all(), "an ended episode's mask row is all True"
    assert (td["candidates"][0] == 0).all()


# --------------------------------------------------------------------------- 5. items and env options
BAD_SIDES = [1e30, float("inf"), float("nan"), 2**63, 2.5, 0, -3]


def write_sequences(path: Path, sequences, container=None):
    """Write ``sequences`` as they are (no validation) in the format of ``path``'s suffix."""
    if path.suffix == ".json":
        payload = {"sequences": sequences} if container is None else {"container": container, "sequences": sequences}
        path.write_text(json.dumps(payload))
    elif path.suffix == ".pt":
        torch.save(sequences, path)
    else:
        length = max(len(s) for s in sequences)
        items = np.zeros((len(sequences), length, 3), dtype=np.float64)
        for s, sequence in enumerate(sequences):
            items[s, : len(sequence)] = sequence
        arrays = {"items": items, "lengths": np.array([len(s) for s in sequences])}
        if container is not None:
            arrays["container"] = np.array(container)
        np.savez(path, **arrays)


@pytest.mark.parametrize("suffix", [".json", ".npz", ".pt"])
@pytest.mark.parametrize("side", BAD_SIDES)
def test_a_bad_item_side_in_a_file_is_refused_naming_file_sequence_and_item(tmp_path, suffix, side):
    path = tmp_path / f"bad{suffix}"
    write_sequences(path, [[[2, 2, 2]], [[2, 2, 2], [3, 3, 3], [2, side, 2]]])
    with pytest.raises(SequenceFileError, match=rf"bad{suffix}: sequence 1 item 2 has size"):
        PackingEnv(items=str(path))


@pytest.mark.parametrize("side", BAD_SIDES)
def test_a_bad_item_side_in_an_explicit_list_is_refused(side):
    with pytest.raises(ValueError, match=r"sequence 0 item 1 has size"):
        PackingEnv(items=[[[2, 2, 2], [2, 2, side]]])


def test_integer_valued_sides_of_a_file_are_still_read(tmp_path):
    path = tmp_path / "floats.json"
    path.write_text(json.dumps({"sequences": [[[2.0, 3.0, 4.0]]]}))
    assert PackingEnv(items=str(path)).source.items[0, 0].tolist() == [2, 3, 4]


@pytest.mark.parametrize("weight", ["NaN", "Infinity", "-Infinity", "1e39"])
def test_a_non_finite_weight_is_refused(tmp_path, weight):
    path = tmp_path / "weights.json"
    path.write_text('{"sequences": [[[2, 2, 2, 1.5], [2, 2, 2, %s]]]}' % weight)
    with pytest.raises(SequenceFileError, match=r"weights.json: sequence 0 item 1 has weight"):
        PackingEnv(items=str(path))
    archive = tmp_path / "weights.npz"
    np.savez(archive, items=np.full((1, 2, 3), 2), lengths=np.array([2]), weights=np.array([[1.0, float(weight)]]))
    with pytest.raises(SequenceFileError, match=r"weights.npz: sequence 0 item 1 has weight"):
        PackingEnv(items=str(archive))


def test_a_side_beyond_int16_survives_an_npz_round_trip(tmp_path):
    path = tmp_path / "long.npz"
    save_sequences(path, [[[40000, 1, 1]]])
    assert load_sequences(path) == [[[40000, 1, 1]]]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"reward_scale": float("nan")}, "reward_scale must be a finite number"),
        ({"reward_scale": float("inf")}, "reward_scale must be a finite number"),
        ({"reward_scale": True}, "reward_scale must be a finite number"),
        ({"reward_scale": "2"}, "reward_scale must be a finite number"),
        ({"reward_scale": -1.0}, "reward_scale must be a finite number > 0, got -1"),
        ({"reward_scale": 0}, "reward_scale must be a finite number > 0, got 0"),
        ({"device": "gpu"}, "device must be a torch device .* got 'gpu'"),
        ({"device": "cuda:63"}, "device=cuda:63: torch finds no such CUDA device"),
        ({"orientations": 6.0}, "orientations must be one of the ints"),
        ({"orientations": True}, "orientations must be one of the ints"),
        ({"batch_size": 2.0}, "batch_size must be a positive int"),
        ({"batch_size": True}, "batch_size must be a positive int"),
        ({"item_options": {"foo": 1}}, r"unknown item_options \['foo'\] for 'rs'"),
        ({"items": "cut1", "item_options": {"sequence_length": 5}}, r"unknown item_options \['sequence_length'\]"),
        ({"item_options": {"sequence_length": 2.5}}, "sequence_length must be an int"),
        ({"item_options": {"sequence_length": True}}, "sequence_length must be an int"),
        ({"item_options": {"sides": [2.0, 3]}}, "sides must hold ints"),
        ({"item_options": {"size_types": [[2, 2, 2.5]]}}, "size_types must hold ints"),
        ({"items": "cut1", "item_options": {"min_side": 2.0}}, "min_side must be an int"),
        ({"items": "cut2", "item_options": {"max_side": True}}, "max_side must be an int"),
        ({"seed": 1.5}, "seed must be an int"),
        ({"seed": True}, "seed must be an int"),
        ({"seed": -1}, "seed must be an int >= 0"),
        ({"lookahead": True}, "lookahead must be an int"),
        ({"num_candidates": 8.0}, "num_candidates must be an int"),
        ({"load_order": "yes"}, "load_order must be a bool"),
        ({"container": 10}, "container must be three positive ints"),
        ({"items": [[[2, 2, "2"]]]}, "sequence 0 is not a list of numeric items"),
    ],
)
def test_bad_env_options_are_refused_naming_the_key(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PackingEnv(**kwargs)


def test_integer_options_of_numpy_type_are_still_accepted():
    env = PackingEnv(batch_size=np.int64(2), orientations=np.int64(2), seed=np.int64(3), items="rs")
    assert env.batch_size == torch.Size([2]) and env.num_orientations == 2 and type(env.num_orientations) is int


@pytest.mark.parametrize("action", [torch.tensor([0.0, 1.0]), torch.tensor([1.0, 1.0]), torch.tensor([True, False])])
def test_float_and_bool_actions_are_refused(action):
    env = PackingEnv(batch_size=2, items="rs", orientations=1, support="none")
    td = env.reset()
    td["action"] = action
    with pytest.raises(ValueError, match="actions must be integer indices"):
        env.step(td)
    td["action"] = torch.tensor([0, 1], dtype=torch.int32)  # any integer dtype is fine
    assert env.step(td)["next", "num_items"].tolist() == [1, 1]


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_a_files_own_container_must_match_the_envs(tmp_path, suffix):
    path = tmp_path / f"eight{suffix}"
    write_sequences(path, [[[2, 2, 2]]], container=[8, 8, 8])
    with pytest.raises(ValueError, match=r"eight\S*: its sequences were written for the container \[8, 8, 8\], "
                                         r"but the env's container is \[10, 10, 10\]"):
        PackingEnv(items=str(path))
    assert PackingEnv(items=str(path), container=(8, 8, 8)).container == (8, 8, 8)
    write_sequences(tmp_path / "none.json", [[[2, 2, 2]]])  # a file without a container fits any
    PackingEnv(items=str(tmp_path / "none.json"), container=(8, 8, 8))


def test_a_malformed_file_container_is_refused(tmp_path):
    path = tmp_path / "odd.json"
    path.write_text(json.dumps({"container": [10, 10], "sequences": [[[2, 2, 2]]]}))
    with pytest.raises(SequenceFileError, match=r"odd.json: 'container' must be three positive ints"):
        load_sequences(path)


# --------------------------------------------------------------------------- 6. harness and checkpoints
def test_zero_latency_decisions_skips_the_latency_pass(tmp_path):
    summary, records = harness.evaluate("dbl", {"orientations": 2, "support": "zhao"}, ROOT / "data/test/cut1.npz",
                                        num_sequences=3, batch_size=3, latency_decisions=0, progress=False)
    assert summary["decisions"] == 0
    assert summary["decision_ms_p50"] is None and summary["decision_ms_p99"] is None
    harness.write_evaluation(tmp_path, summary, records)
    assert json.loads((tmp_path / "summary.json").read_text())["decision_ms_p99"] is None
    assert "| decision ms p50 / p99 | n/a / n/a |" in (tmp_path / "table.md").read_text()


@pytest.mark.parametrize(
    "options, message",
    [
        ({"latency_decisions": -1}, "latency_decisions must be an int >= 0"),
        ({"latency_decisions": 2.5}, "latency_decisions must be an int"),
        ({"num_sequences": True}, "num_sequences must be an int"),
        ({"batch_size": 0}, "batch_size must be an int >= 1"),
        ({"progress": "no"}, "progress must be true or false"),
        ({"physics": {"enabled": True, "speed": 2}}, r"unknown eval.physics options \['speed'\]"),
        ({"physics": {"enabled": True, "mode": "fast"}}, "eval.physics.mode must be one of"),
        ({"policy_options": {"foo": 1}}, r"unknown options \['foo'\] for heuristic 'dbl'"),
        ({"policy_options": 3}, "policy_options must be a mapping"),
        ({"policy_options": {"seed": -5}}, "heuristic option seed must be an int >= 0, got -5"),
    ],
)
def test_bad_evaluation_options_fail_before_anything_is_played(monkeypatch, options, message):
    def never(*args, **kwargs):
        raise AssertionError("played despite a bad option")

    monkeypatch.setattr(harness, "run_episodes", never)
    with pytest.raises(ValueError, match=message):
        harness.evaluate("dbl", {"orientations": 2, "support": "zhao"}, ROOT / "data/test/cut1.npz",
                         **{"num_sequences": 2, "progress": False, **options})


def test_unknown_heuristic_options_are_a_value_error():
    env = PackingEnv(batch_size=1, items="rs")
    with pytest.raises(ValueError, match=r"unknown options \['foo'\] for heuristic 'hm'; it takes \['seed'\]"):
        make_heuristic("hm", env, foo=1)
    assert make_heuristic("macs", env, candidates=4).candidates == 4


def test_physics_without_mujoco_fails_before_anything_is_played(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` raises ImportError
    monkeypatch.setattr(harness, "run_episodes", lambda *a, **k: pytest.fail("played without MuJoCo"))
    with pytest.raises(ValueError, match="eval.physics is on, but binpack.physics needs the MuJoCo simulator"):
        harness.evaluate("dbl", {"orientations": 2, "support": "zhao"}, ROOT / "data/test/cut1.npz", num_sequences=2,
                         progress=False, physics={"enabled": True})


def tiny_checkpoint(path: Path, **changes):
    """A valid checkpoint of a tiny categorical agent for a 4 x 4 x 4 env, with ``changes``
    applied to its payload (a value None removes the entry)."""
    from binpack.factory import agent_dims, build_agent

    env = PackingEnv(batch_size=1, container=(4, 4, 4), items=[[[2, 2, 2]]], orientations=1)
    agent = {"name": "categorical", "channels": [4], "embedding": 8, "hidden": 8, "mask_predictor": False}
    actor, critic = build_agent(agent, agent_dims(env))
    save_checkpoint(path, env_config={"container": [4, 4, 4], "orientations": 1, "action_mode": "grid",
                                      "num_candidates": 64, "lookahead": 1}, agent=agent, config={},
                    actor=actor, critic=critic)
    payload = torch.load(path, weights_only=False)
    for key, value in changes.items():
        if value is None:
            payload.pop(key)
        else:
            payload[key] = value
    torch.save(payload, path)
    return env


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"env": None}, "the checkpoint has no 'env' entry"),
        ({"agent": None}, "the checkpoint has no 'agent' entry"),
        ({"actor": {}}, "the checkpoint's 'actor' state dict is empty"),
        ({"critic": {}}, "the checkpoint's 'critic' state dict is empty"),
        ({"env": [4, 4, 4]}, "the checkpoint's 'env' entry is a list, not a mapping"),
        ({"env": {"container": [4, 4, 4], "orientations": 1, "action_mode": "grid"}},
         "the checkpoint's env settings lack 'lookahead'"),
        ({"actor": {"bogus": torch.zeros(2)}}, "its actor weights do not fit its agent config"),
        ({"agent": {"name": "categorical", "channels": "x"}}, "cannot build its agent 'categorical'"),
    ],
)
def test_a_malformed_checkpoint_is_a_checkpoint_error(tmp_path, changes, message):
    path = tmp_path / "tiny.pt"
    env = tiny_checkpoint(path, **changes)
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(path)
        policy_from_checkpoint(path, env)


def test_a_checkpoint_with_a_non_finite_weight_is_refused_with_the_weight_named(tmp_path):
    path = tmp_path / "tiny.pt"
    tiny_checkpoint(path)
    payload = torch.load(path, weights_only=True)
    name = next(iter(payload["critic"]))
    payload["critic"][name] = payload["critic"][name].clone().fill_(float("nan"))
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=f"the checkpoint's critic weight '{re.escape(name)}' is not finite"):
        load_checkpoint(path)


def test_bytes_changed_inside_a_checkpoints_weights_are_refused_not_evaluated(tmp_path):
    """torch.load reads such a file without complaint (its weights are simply other numbers);
    the archive's CRC-32s catch it."""
    path = tmp_path / "tiny.pt"
    tiny_checkpoint(path)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:  # the first tensor record's bytes
        record = next(info for info in archive.infolist() if "/data/" in info.filename)
    # after the record's local header: 30 bytes, then its name and its own extra field
    name_length, extra_length = (int.from_bytes(data[record.header_offset + at:][:2], "little") for at in (26, 28))
    start = record.header_offset + 30 + name_length + extra_length
    data[start] ^= 0x01  # one bit of the first weight
    path.write_bytes(bytes(data))
    torch.load(path, weights_only=True)  # what the check guards against: this alone loads
    with pytest.raises(CheckpointError, match=f"the file is damaged \\(its record '{re.escape(record.filename)}' "
                                              "fails its CRC-32 check\\)"):
        load_checkpoint(path)


def test_a_sound_tiny_checkpoint_still_loads(tmp_path):
    env = tiny_checkpoint(tmp_path / "tiny.pt")
    assert policy_from_checkpoint(tmp_path / "tiny.pt", env)(env.reset())["action"].shape == (1,)


# --------------------------------------------------------------------------- the CLIs
# Runs many command lines of one CLI in one fresh interpreter (the entry point each `python -m`
# runs, with Hydra's global state cleared in between), capturing their output and exit status.
RUNNER = r"""
import base64, contextlib, io, json, sys, traceback
from pathlib import Path
from hydra.core.global_hydra import GlobalHydra
program = sys.argv[1]
module = __import__(f"binpack.{program}", fromlist=["_"])
entry = module._hydra_main if program == "evaluate" else module.main
results = []
for argv in json.loads(sys.stdin.read()):
    if argv[0] == "SNAPSHOT":  # every file under a folder, for byte-for-byte comparisons
        folder = Path(argv[1])
        files = sorted(p for p in folder.rglob("*") if p.is_file())
        results.append({str(p.relative_to(folder)): base64.b64encode(p.read_bytes()).decode() for p in files})
        continue
    GlobalHydra.instance().clear()
    sys.argv = [f"binpack.{program}", *argv]
    out, err, code = io.StringIO(), io.StringIO(), 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            entry()
        except SystemExit as stop:
            code = stop.code if isinstance(stop.code, int) else 1
        except BaseException:
            code = "exception"
            err.write(traceback.format_exc())
    results.append({"argv": argv, "code": code, "stdout": out.getvalue(), "stderr": err.getvalue()})
print("RESULTS " + json.dumps(results))
"""


def run_cli(program: str, command_lines: list[list[str]], cwd: Path) -> list[dict]:
    result = subprocess.run([sys.executable, "-c", RUNNER, program], input=json.dumps(command_lines),
                            capture_output=True, text=True, cwd=cwd, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout.rsplit("RESULTS ", 1)[1])


def assert_one_line_error(result: dict, program: str, message: str) -> None:
    lines = result["stderr"].strip().splitlines()
    assert result["code"] == 2, result
    assert len(lines) == 1 and lines[0].startswith(f"binpack.{program}: error: "), result
    assert message in lines[0], result


@pytest.fixture(scope="module")
def cli_inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    (folder / "huge.json").write_text('{"sequences": [[[2, 2, 2], [1e30, 2, 2]]]}')
    (folder / "eight.json").write_text(json.dumps({"container": [8, 8, 8], "sequences": [[[2, 2, 2]]]}))
    (folder / "unequal.json").write_text(json.dumps(UNEQUAL))
    (folder / "a_file").write_text("not a folder")
    (folder / "three.json").write_text(json.dumps({"sequences": [[[2, 2, 2]]] * 3}))
    tiny_checkpoint(folder / "no-env.pt", env=None)
    tiny_checkpoint(folder / "empty.pt", actor={}, critic={})
    return folder


EVALUATE_BAD = [
    (["policy=nope"], "unknown policy 'nope'"),
    (["eval.unknown=1"], "Key 'unknown' is not in struct"),
    (["env=nope"], "Could not find 'env/nope'"),
    (["policy=dbl,hm"], "Ambiguous value for argument 'policy=dbl,hm'"),
    (["eval.num_sequences=[1"], "no viable alternative at input '[1'"),
    (["eval.latency_decisions=-1"], "eval.latency_decisions must be an int >= 0"),
    (["eval.num_sequences=2.5"], "eval.num_sequences must be an int"),
    (["eval.batch_size=2.0"], "eval.batch_size must be an int"),
    (["eval.threads=0"], "eval.threads must be an int >= 1, got 0"),
    (["policy=random", "+policy_options.seed=-5"], "heuristic option seed must be an int >= 0, got -5"),
    (["env.orientations=6.0"], "orientations must be one of the ints [1, 2, 6], got 6.0"),
    (["env.orientations=true"], "orientations must be one of the ints [1, 2, 6], got True"),
    (["env.reward_scale=nan"], "reward_scale must be a finite number"),
    (["+env.item_options.foo=1", "data.path=null"], "env.item_options.foo shapes generated items; it does not "
                                                     "apply to the sequence file data/test/cut1.npz"),
    (["+policy_options.foo=1"], "unknown options ['foo'] for heuristic 'dbl'"),
    (["+env.orientation=1"], "+env.orientation=1: the config has no key 'env.orientation'"),
    (["+eval.bogus=1"], "+eval.bogus=1: the config has no key 'eval.bogus' (eval takes no new keys"),
    (["+bogus=1"], "+bogus=1: the config has no key 'bogus' (the top level takes no new keys"),
    (["++env.orientation=1"], "++env.orientation=1: the config has no key 'env.orientation'"),
    (["eval.physics=3"], "eval.physics must be true, false or a mapping"),
    (["policy={inputs}/no-env.pt"], "no-env.pt: the checkpoint has no 'env' entry"),
    (["policy={inputs}/empty.pt"], "empty.pt: the checkpoint's 'actor' state dict is empty"),
    (["data.path={inputs}/huge.json"], "huge.json: sequence 0 item 1 has size [1e+30, 2.0, 2.0]"),
    (["data.path={inputs}/eight.json"], "eight.json: its sequences were written for the container [8, 8, 8]"),
    (["eval.out={inputs}/a_file"], "eval.out must name a folder"),
    (["eval.out={inputs}/a_file/below"], "eval.out {inputs}/a_file/below: {inputs}/a_file is a file, not a folder"),
    (["+env.support_param.com_min_fraction=0.5"], "+env.support_param.com_min_fraction=0.5: the config has no key "
                                                   "'env.support_param.com_min_fraction' (env takes no new keys"),
    (["+experiment=scale"], "+experiment=scale adds the config group experiment, whose settings this command"),
    (["data.path={inputs}/three.json", "eval.num_sequences=4"],
     "three.json holds 3 sequences, fewer than the 4 asked for (eval.num_sequences)"),
]


def test_every_bad_input_to_evaluate_is_one_line_and_status_2(tmp_path, cli_inputs):
    common = [f"eval.out={tmp_path / 'out'}", f"data.path={cli_inputs / 'unequal.json'}", "env=cut1",
              "env.orientations=1", "eval.num_sequences=2", "eval.progress=false", "eval.latency_decisions=0"]
    lines = [common + [o.format(inputs=cli_inputs) for o in overrides] for overrides, _ in EVALUATE_BAD]
    for result, (_, message) in zip(run_cli("evaluate", lines, tmp_path), EVALUATE_BAD):
        assert_one_line_error(result, "evaluate", message.format(inputs=cli_inputs))
    assert not (tmp_path / "out").exists()
    assert (cli_inputs / "a_file").read_text() == "not a folder"


COMPARE_BAD = [
    (["eval.foo=1"], "Key 'foo' is not in struct"),
    (["+eval.foo=1"], "+eval.foo=1: the config has no key 'eval.foo'"),
    (["policies=[nope]"], "unknown policy 'nope'"),
    (["policies=dbl"], "policies must be a list"),
    (["datasets=[xx]"], "unknown dataset 'xx'"),
    (["setting=nope"], "unknown setting 'nope'"),
    (["eval.latency_decisions=0"], "eval.latency_decisions must be an int >= 1"),
    (["eval.num_sequences=0"], "num_sequences must be an int >= 1"),
    (["out=a_file/table"], "out a_file/table: a_file is a file, not a folder"),
    (["+evl.num_sequences=3"], "+evl.num_sequences=3: the config has no key 'evl.num_sequences' (the top level"),
    (["+settings.paper.orientaton=2"], "settings.paper has keys ['orientaton'] that no env reads"),
]


def test_an_added_key_is_taken_only_where_a_mapping_is_open_to_new_keys():
    base = OmegaConf.create({"env": {"orientations": 6, "item_options": {}}, "policy_options": {},
                             "settings": {"paper": {}}})
    cfg = OmegaConf.create({"env": {"orientations": 6, "item_options": {"sides": [2, 5]},
                                    "support_param": {"com_min_fraction": 0.5}},
                            "policy_options": {"search": {"top_k": 3}}, "settings": {"paper": {}, "mine": {}},
                            "bogus": 1})
    taken = ["+policy_options.search.top_k=3", "+env.item_options.sides=[2,5]", "+experiment=scale",
             "+hydra.job.chdir=true", "++env.orientations=6", "env.orientations=6"]
    harness.check_added_keys(cfg, taken, base)
    harness.check_added_keys(cfg, ["+settings.mine={}"], base, open_mappings=("settings",))
    for override, parent in (("+settings.mine={}", "settings"), ("+env.orientations=6", "env"),
                             ("+bogus=1", "the top level"), ("+env.support_param.com_min_fraction=0.5", "env")):
        with pytest.raises(ValueError, match=re.escape(f"{override}: the config has no key "
                                                       f"'{override[1:].split('=')[0]}' ({parent} takes no new keys")):
            harness.check_added_keys(cfg, [override], base)
    with pytest.raises(ValueError, match=re.escape("++bogus=1: the config has no key 'bogus'")):
        harness.check_added_keys(cfg, ["++bogus=1"], base, adding=["++bogus=1"])  # a ++ that adds its key
    with pytest.raises(ValueError, match=re.escape("+experiment=scale adds the config group experiment, whose settings")):
        harness.check_added_keys(cfg, ["+experiment=scale"], base, groups=False)


def test_a_forced_override_is_checked_only_where_it_adds_a_key():
    """``++key=value`` sets an existing key (as key=value) or adds a new one (as +key=value)."""
    harness.register_resolvers()  # as the command line does first
    assert harness._check_overrides(["++env.orientations=2"], "evaluate").env.orientations == 2
    assert harness._check_overrides(["++policy_options.top_k=2", "policy=lookahead"], "evaluate").policy_options.top_k == 2
    with pytest.raises(ValueError, match=re.escape("++env.orientation=1: the config has no key 'env.orientation'")):
        harness._check_overrides(["++env.orientation=1"], "evaluate")


def test_every_bad_input_to_compare_is_one_line_and_status_2(tmp_path):
    common = ["policies=[dbl]", "datasets=[cut1]", "eval.num_sequences=2", "eval.latency_decisions=2",
              f"runs_dir={tmp_path / 'runs'}", f"out={tmp_path / 'out'}"]
    (tmp_path / "a_file").write_text("not a folder")
    for result, (_, message) in zip(run_cli("compare", [common + o for o, _ in COMPARE_BAD], tmp_path), COMPARE_BAD):
        assert_one_line_error(result, "compare", message)
    assert not (tmp_path / "out").exists()


def test_physics_without_mujoco_is_one_line_from_the_real_command(tmp_path):
    (tmp_path / "sitecustomize.py").write_text("import sys\nsys.modules['mujoco'] = None  # import mujoco fails\n")
    result = subprocess.run(
        [sys.executable, "-m", "binpack.evaluate", "policy=dbl", "env=cut1", "eval.physics=true",
         "eval.num_sequences=2", "eval.progress=false", f"eval.out={tmp_path / 'out'}"],
        capture_output=True, text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(tmp_path)},
    )
    assert result.returncode == 2, result.stderr[-3000:]
    assert result.stderr.strip().splitlines() == [
        "binpack.evaluate: error: eval.physics is on, but binpack.physics needs the MuJoCo simulator, which is "
        "not installed. Install the 'physics' extra: pip install 'binpack[physics]' (from a checkout: pip install -e "
        "'.[physics]')"
    ]
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- 7. eval.out
def test_only_a_completed_run_changes_eval_out(tmp_path, cli_inputs):
    out = tmp_path / "eval"
    common = [f"eval.out={out}", f"data.path={cli_inputs / 'unequal.json'}", "env=cut1", "env.orientations=1",
              "eval.num_sequences=2", "eval.progress=false", "eval.latency_decisions=2"]
    failing = [["policy=nope"], ["env.support=glue"], ["eval.latency_decisions=-1"], ["+policy_options.foo=1"],
               ["eval.unknown=1"], [f"policy={cli_inputs / 'empty.pt'}"]]
    snap = ["SNAPSHOT", str(out)]
    lines = [common + ["policy=dbl"], snap, *[common + f for f in failing], snap,
             common + ["policy=hm", "env.support=none"], snap]
    first, before, *failed, unchanged, second, after = run_cli("evaluate", lines, tmp_path)
    assert first["code"] == 0, first
    assert {".hydra/config.yaml", ".hydra/hydra.yaml", ".hydra/overrides.yaml", "evaluate.log", "summary.json",
            "placements.jsonl", "table.md"} <= set(before)
    assert [result["code"] for result in failed] == [2] * len(failing), failed
    assert unchanged == before, "a failed run changed eval.out"

    assert second["code"] == 0, second
    after = {name: base64.b64decode(data) for name, data in after.items()}
    summary = json.loads(after["summary.json"])
    overrides = after[".hydra/overrides.yaml"].decode()
    config = after[".hydra/config.yaml"].decode()
    assert summary["policy"] == "hm" and summary["env"]["support"] == "none"
    assert "- policy=hm" in overrides and "- env.support=none" in overrides and "policy=dbl" not in overrides
    assert "policy: hm" in config and "support: none" in config
    assert "placements" in json.loads(after["placements.jsonl"].splitlines()[0])
    assert "| policy | hm |" in after["table.md"].decode()
    assert not [p for p in after if Path(p).name.startswith(".") and Path(p).parent == Path(".")], "temporary files"


def test_compare_reuses_a_kept_run_only_when_it_is_the_evaluation_asked_for(tmp_path, monkeypatch):
    """A kept summary of 2 sequences (or of another setting) no longer stands in for 3."""
    import binpack.compare as compare

    calls = []

    @functools.wraps(compare.evaluate)  # its signature too: compare checks the options against it
    def counted(*args, **kwargs):
        calls.append(args)
        return evaluate(*args, **kwargs)

    evaluate = compare.evaluate
    monkeypatch.setattr(compare, "evaluate", counted)
    options = {"num_sequences": 2, "latency_decisions": 2, "progress": False}
    zhao = {"orientations": 1, "support": "zhao"}
    first = compare.run_comparison(["dbl"], ["cut1"], zhao, options, tmp_path)
    compare.run_comparison(["dbl"], ["cut1"], zhao, options, tmp_path)
    assert len(calls) == 1
    more = compare.run_comparison(["dbl"], ["cut1"], zhao, {**options, "num_sequences": 3}, tmp_path)
    other = compare.run_comparison(["dbl"], ["cut1"], {**zhao, "orientations": 2}, {**options, "num_sequences": 3},
                                   tmp_path)
    assert len(calls) == 3
    assert first["dbl"]["cut1"]["num_sequences"] == 2 and more["dbl"]["cut1"]["num_sequences"] == 3
    assert other["dbl"]["cut1"]["env"]["orientations"] == 2


def test_compare_evaluates_a_checkpoint_again_when_its_file_changes_and_logs_what_it_kept(tmp_path, caplog):
    """A kept result of ``ck.pt`` used to stand in for whatever agent the file held later."""
    import logging
    import shutil

    import binpack.compare as compare

    checkpoint = tmp_path / "ck.pt"
    shutil.copy(ROOT / "checkpoints" / "zhao-rs.pt", checkpoint)
    options = {"num_sequences": 2, "latency_decisions": 2, "progress": False}
    zhao = {"orientations": 1, "support": "zhao"}

    def compared():
        rows = compare.run_comparison([str(checkpoint)], ["rs"], zhao, options, tmp_path / "runs")
        return rows[str(checkpoint)]["rs"]

    first = compared()
    with caplog.at_level(logging.INFO, logger="binpack.compare"):
        assert compared() == first
    assert "(kept: " in caplog.text
    shutil.copy(ROOT / "checkpoints" / "zhao-cut1.pt", checkpoint)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="binpack.compare"):
        changed = compared()
    assert "(kept: " not in caplog.text
    assert changed["policy_sha256"] != first["policy_sha256"]
    assert changed["policy_sha256"] == harness.policy_sha256(str(ROOT / "checkpoints" / "zhao-cut1.pt"))


def test_a_preset_with_defaults_is_merged_as_hydra_merges_it_and_its_name_heads_the_column(tmp_path, monkeypatch):
    import binpack.compare as compare

    (tmp_path / "env").mkdir()
    for name in ("rs", "cut1"):
        (tmp_path / "env" / f"{name}.yaml").write_text((ROOT / "conf" / "env" / f"{name}.yaml").read_text())
    (tmp_path / "env" / "small.yaml").write_text("defaults: [rs]\ndataset: small\norientations: 2\n")
    (tmp_path / "env" / "loop.yaml").write_text("defaults: [loop]\n")
    monkeypatch.setattr(compare, "CONFIG_DIR", tmp_path)
    small = compare.env_preset("small")
    assert small == {**compare.env_preset("rs"), "dataset": "small", "orientations": 2}
    with pytest.raises(ValueError, match="defaults entry 'loop' is not another preset"):
        compare.env_preset("loop")
    with pytest.raises(ValueError, match=r"unknown dataset 'nope'; expected one of \['cut1', 'loop', 'rs', 'small'\]"):
        compare.env_preset("nope")
    summary = {"items_mean": 10.0, "utilization_mean": 0.5, "decision_ms_p99": 1.0}
    assert compare.comparison_table({"dbl": {"small": summary}}, ["small"], "other").startswith("| method | small |")


def test_a_presets_item_options_are_left_out_on_a_sequence_file():
    """A training preset's generator options used to make every evaluation of it exit 2 (the
    training app's final one too, after the whole run); on the command line they are refused
    (EVALUATE_BAD)."""
    summary, _ = harness.evaluate("dbl", {"orientations": 1, "item_options": {"sides": [2, 3]}}, "data/test/rs.npz",
                                  num_sequences=2, latency_decisions=0, progress=False)
    assert "item_options" not in summary["env"] and summary["num_sequences"] == 2


def test_compare_evaluates_a_shipped_checkpoint_in_the_env_it_was_trained_in(tmp_path):
    """The preset's grid env used to refuse it ("built for action_mode=candidates"); the
    comparison's setting still holds, so another orientation count is refused by name."""
    import binpack.compare as compare
    from binpack.checkpoint import CheckpointError

    checkpoint = "checkpoints/zhao-rs.pt"
    options = {"num_sequences": 2, "latency_decisions": 2, "progress": False}
    rows = compare.run_comparison([checkpoint], ["rs"], {"orientations": 1, "support": "zhao"}, options, tmp_path)
    env = rows[checkpoint]["rs"]["env"]
    assert env["action_mode"] == "candidates" and env["num_candidates"] == 64
    assert env["orientations"] == 1 and env["support"] == "zhao"
    assert (tmp_path / "rs" / "checkpoints__zhao-rs.pt" / "summary.json").is_file()
    with pytest.raises(CheckpointError, match="built for orientations=1, but the env has orientations=2"):
        compare.run_comparison([checkpoint], ["rs"], {"orientations": 2, "support": "zhao"}, options, tmp_path)


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc, where no file can be made")
def test_an_output_where_no_file_can_be_made_is_refused_before_any_work(tmp_path):
    from binpack.io import check_output_file, check_output_folder

    with pytest.raises(ValueError, match=re.escape("out /proc/binpack-out: no file can be written in /proc")):
        check_output_folder("/proc/binpack-out", "out")
    with pytest.raises(ValueError, match=re.escape("--out /proc/binpack.json: no file can be written in /proc")):
        check_output_file("/proc/binpack.json", "--out")
    assert check_output_folder(tmp_path / "not" / "made", "out") == tmp_path / "not" / "made"
    assert list(tmp_path.iterdir()) == []  # checked by a temporary file in tmp_path, made nothing
