"""The evaluation harness: every sequence once, well-formed files that replay, clear errors."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from helpers import run_python

from binpack.envs import PackingEnv
from binpack.envs.geometry import oriented_sizes
from binpack.evaluate import evaluate, write_evaluation
from binpack.heuristics import make_heuristic
from binpack.rollout import EpisodeRecord, run_episodes, summarize

ROOT = Path(__file__).resolve().parents[1]
CUT1 = ROOT / "data" / "test" / "cut1.npz"
SETTING = {"orientations": 2, "support": "zhao"}


@pytest.mark.parametrize("batch", [1, 3, 16])
def test_every_sequence_is_played_once_whatever_the_batch(batch):
    env = PackingEnv(batch_size=batch, items=str(CUT1), **SETTING)
    records, _ = run_episodes(make_heuristic("hm", env), env, num_sequences=10, progress=False)
    assert [r.index for r in records] == list(range(10))
    reference_env = PackingEnv(batch_size=10, items=str(CUT1), **SETTING)
    expected, _ = run_episodes(make_heuristic("hm", reference_env), reference_env, num_sequences=10, progress=False)
    assert [r.placements for r in records] == [r.placements for r in expected]


def replay(container, items, placements, orientations, support):
    """Step a fresh env through recorded placements; returns the placements it made."""
    env = PackingEnv(items=[items], container=tuple(container), orientations=orientations, support=support)
    td = env.reset()
    L, W, _ = container
    made = []
    for x, y, z, lx, ly, lz in placements:
        sizes = oriented_sizes(td["item"], orientations)[0].tolist()
        orientation = sizes.index([lx, ly, lz])
        td["action"] = torch.tensor([orientation * L * W + x * W + y])
        td = env.step(td)["next"]
        made.append(td["placement"][0].tolist())
    return made, td


def test_evaluation_writes_well_formed_files_that_replay(tmp_path):
    summary, records = evaluate("online_bph", SETTING, CUT1, num_sequences=12, batch_size=5,
                                latency_decisions=20, progress=False)
    write_evaluation(tmp_path, summary, records)
    written = json.loads((tmp_path / "summary.json").read_text())
    for key in ("policy", "env", "num_sequences", "utilization_mean", "utilization_std", "items_mean",
                "items_per_s", "decision_ms_p50", "decision_ms_p99", "wall_s"):
        assert key in written
    assert written["num_sequences"] == 12 and written["decisions"] >= 20
    assert written["env"]["container"] == [10, 10, 10]
    lines = (tmp_path / "placements.jsonl").read_text().splitlines()
    assert len(lines) == 12
    for line in lines:
        record = json.loads(line)
        made, td = replay((10, 10, 10), record["items"], record["placements"], **SETTING)
        assert made == record["placements"]
        assert td["utilization"].item() == pytest.approx(record["utilization"])
        assert record["items"] == [list(map(int, i)) for i in record["items"]]
    assert "| utilisation |" in (tmp_path / "table.md").read_text()


def _contents(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_failed_rewrite_leaves_the_previous_results_byte_for_byte(tmp_path, monkeypatch):
    import binpack.evaluate as module

    first = [EpisodeRecord(0, [[2, 2, 2]], [[0, 0, 0, 2, 2, 2]], 0.008, 1)]
    second = [EpisodeRecord(0, [[3, 3, 3]], [[0, 0, 0, 3, 3, 3]], 0.027, 1)] * 2
    summaries = [{"policy": "dbl", "env": SETTING, **summarize(records, 1.0), "decision_ms_p50": 0.1,
                  "decision_ms_p99": 0.2, "wall_s": 1.0} for records in (first, second)]
    write_evaluation(tmp_path / "out", summaries[0], first, extra={".hydra/config.yaml": "a: 1\n"})
    before = _contents(tmp_path / "out")
    write_atomic = module.write_atomic

    def disk_full_at_the_table(path, content):
        if Path(path).name == "table.md":
            raise OSError(28, "No space left on device")
        return write_atomic(path, content)

    monkeypatch.setattr(module, "write_atomic", disk_full_at_the_table)
    with pytest.raises(OSError, match="No space left"):
        write_evaluation(tmp_path / "out", summaries[1], second, extra={".hydra/config.yaml": "a: 2\n"})
    assert _contents(tmp_path / "out") == before
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".hydra", "placements.jsonl", "summary.json",
                                                                    "table.md"], "no staging folder left"
    with pytest.raises(OSError):
        write_evaluation(tmp_path / "new", summaries[1], second)
    assert not (tmp_path / "new").exists(), "a folder the failed write made is removed again"


def test_an_interruption_among_the_renames_leaves_no_summary(tmp_path, monkeypatch):
    import binpack.evaluate as module

    records = [EpisodeRecord(0, [[2, 2, 2]], [[0, 0, 0, 2, 2, 2]], 0.008, 1)]
    summary = {"policy": "dbl", "env": SETTING, **summarize(records, 1.0),
               "decision_ms_p50": 0.1, "decision_ms_p99": 0.2, "wall_s": 1.0}
    write_evaluation(tmp_path, summary, records)
    assert (tmp_path / "summary.json").exists()
    replace = module.os.replace

    def interrupted_at_the_table(source, target):
        if Path(target) == tmp_path / "table.md":
            raise KeyboardInterrupt
        replace(source, target)

    monkeypatch.setattr(module.os, "replace", interrupted_at_the_table)
    with pytest.raises(KeyboardInterrupt):
        write_evaluation(tmp_path, summary, records)
    assert not (tmp_path / "summary.json").exists(), "a stale summary must not describe a mix"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["placements.jsonl", "table.md"], "no temporary files"


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["policy=nope"], "unknown policy 'nope'"),
        (["data.path=missing.npz"], "not found"),
        (["eval.unknown=1"], "Key 'unknown' is not in struct"),
        (["env.support=glue"], "unknown support rule"),
        (["env.container=[3,3,3]"], "does not fit"),
        (["env.test_file=null"], "env.test_file is not set (the sequence file evaluation plays): give it in the env "
                                 "preset, as env.test_file=FILE or data.path=FILE"),
    ],
)
def test_cli_rejects_bad_input_clearly(tmp_path, overrides, message):
    result = run_python(
        ["-m", "binpack.evaluate", f"eval.out={tmp_path / 'out'}", "eval.num_sequences=3",
         "eval.progress=false", *overrides],
    )
    assert result.returncode != 0
    assert message in result.stderr + result.stdout
    assert not (tmp_path / "out" / "summary.json").exists()


def test_cli_reads_and_writes_relative_paths_from_the_launch_folder_under_hydra_chdir(tmp_path):
    # hydra.job.chdir=true starts the job in the scratch run folder, which the app removes: the
    # results written there were lost, and relative inputs were looked for there
    shutil.copy(ROOT / "data" / "test" / "cut1.npz", tmp_path / "mine.npz")
    result = run_python(
        ["-m", "binpack.evaluate", "policy=dbl", "data.path=mine.npz", "eval.out=results", "eval.num_sequences=3",
         "eval.latency_decisions=0", "eval.progress=false", "hydra.job.chdir=true"],
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "results" / "summary.json").read_text())
    assert summary["data_file"] == str((tmp_path / "mine.npz").resolve()) and summary["num_sequences"] == 3
    assert (tmp_path / "results" / "evaluate.log").is_file() and (tmp_path / "results" / ".hydra").is_dir()


def test_cli_warns_when_it_replaces_an_earlier_evaluation(tmp_path):
    command = ["-m", "binpack.evaluate", "policy=dbl", f"eval.out={tmp_path / 'out'}", "eval.num_sequences=2",
               "eval.latency_decisions=0", "eval.progress=false"]
    first = run_python(command)
    assert first.returncode == 0 and "held an earlier evaluation" not in first.stdout + first.stderr
    second = run_python([*command, "eval.num_sequences=3"])
    assert second.returncode == 0 and f"{tmp_path / 'out'} held an earlier evaluation: replaced" in second.stdout + second.stderr
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["num_sequences"] == 3


def test_cli_malformed_file_fails_clearly(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("[[[2, 2]]]")
    result = run_python(
        ["-m", "binpack.evaluate", f"data.path={bad}", f"eval.out={tmp_path / 'out'}",
         "eval.num_sequences=1", "eval.progress=false"],
    )
    assert result.returncode == 2 and "must be a non-empty list" in result.stderr


def test_cli_end_to_end(tmp_path):
    out = tmp_path / "eval"
    result = run_python(
        ["-m", "binpack.evaluate", "policy=dbl", "env=cut2", "env.orientations=1",
         "env.support=zhao", f"eval.out={out}", "eval.num_sequences=6", "eval.latency_decisions=10",
         "eval.progress=false"],
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policy"] == "dbl" and summary["env"]["support"] == "zhao" and summary["policy_options"] == {}
    assert len((out / "placements.jsonl").read_text().splitlines()) == 6
    shipped = ROOT / "data" / "test" / "cut2.npz"
    assert summary["data"] == "data/test/cut2.npz" and summary["data_file"] == str(shipped.resolve())
    assert summary["data_sha256"] == hashlib.sha256(shipped.read_bytes()).hexdigest()


def test_a_relative_path_naming_two_different_files_is_refused(tmp_path, monkeypatch):
    """Here and in binpack's own resources: a file of one's own must not stand in for the benchmark's."""
    from binpack.envs.sequences import save_sequences
    from binpack.evaluate import resolve_path

    monkeypatch.chdir(tmp_path)
    own = tmp_path / "data" / "test"
    own.mkdir(parents=True)
    shutil.copy(CUT1, own / "cut1.npz")
    assert resolve_path("data/test/cut1.npz") == Path("data/test/cut1.npz")  # the same bytes: either will do
    save_sequences(own / "rs.npz", [[[2, 2, 2]]], container=(10, 10, 10))
    with pytest.raises(ValueError, match=r"data/test/rs.npz names two different files, .* here and .* of binpack's own"):
        resolve_path("data/test/rs.npz")
    assert resolve_path(own / "rs.npz") == own / "rs.npz"
    assert resolve_path("data/test/cut2.npz") == ROOT / "data" / "test" / "cut2.npz"  # only binpack's


def test_the_batched_pass_runs_on_the_threads_asked_for_and_leaves_the_setting_as_it_was():
    before = torch.get_num_threads()
    summary, _ = evaluate("dbl", SETTING, CUT1, num_sequences=2, latency_decisions=0, progress=False, threads=1)
    assert summary["machine"]["torch_threads"] == 1 and torch.get_num_threads() == before
    with pytest.raises(ValueError, match="threads must be an int >= 1"):
        evaluate("dbl", SETTING, CUT1, num_sequences=2, progress=False, threads=0)


def test_placements_carry_the_items_weights_for_the_physics_check(tmp_path):
    """Load-order runs: the weights the env played with travel in placements.jsonl, one per item."""
    from binpack.placements import read_placements

    summary, records = evaluate("dbl", {**SETTING, "weights": "random", "load_order": True}, CUT1, num_sequences=3,
                                latency_decisions=0, progress=False)
    write_evaluation(tmp_path, summary, records)
    read = read_placements(tmp_path / "placements.jsonl", (10, 10, 10))
    env = PackingEnv(batch_size=1, items=str(CUT1), **SETTING, weights="random", load_order=True)
    env.reset()
    assert [len(r["weights"]) for r in read] == [len(r["items"]) for r in read]
    assert read[0]["weights"] == pytest.approx(env.current_weights(0)) and read[0]["items"] == env.current_sequence(0)
    _, unweighted = evaluate("dbl", SETTING, CUT1, num_sequences=1, latency_decisions=0, progress=False)
    assert "weights" not in unweighted[0].to_json()


def test_summary_records_the_policy_options():
    summary, _ = evaluate("lookahead", SETTING, CUT1, num_sequences=2, latency_decisions=0,
                          policy_options={"top_k": 2}, progress=False)
    assert summary["policy_options"] == {"top_k": 2}


def test_too_many_sequences_requested_fails():
    with pytest.raises(ValueError, match=r"holds 2000 sequences, fewer than the 2001 asked for \(eval.num_sequences\)"):
        evaluate("dbl", SETTING, CUT1, num_sequences=2001, progress=False)


def test_run_episodes_never_plays_a_sequence_of_a_file_twice(tmp_path):
    """The env cycles a file (for training); a library rollout past its end used to replay its
    first sequences as if they were new ones."""
    from binpack.envs.sequences import save_sequences

    path = tmp_path / "three.json"
    save_sequences(path, [[[2, 2, 2]], [[3, 3, 3]], [[4, 4, 4]]])
    env = PackingEnv(batch_size=2, items=str(path))
    policy = make_heuristic("dbl", env)
    records, _ = run_episodes(policy, env, num_sequences=2, first_sequence=1, progress=False)
    assert [r.items for r in records] == [[[3, 3, 3]], [[4, 4, 4]]]
    with pytest.raises(ValueError, match=r"holds 3 sequences, fewer than first_sequence \+ num_sequences = 2 \+ 2"):
        run_episodes(policy, env, num_sequences=2, first_sequence=2, progress=False)


@pytest.mark.parametrize("switch", [["eval.physics=true"], ["eval.physics.enabled=true", "eval.physics.workers=1"]])
def test_cli_physics_switch_adds_the_stability_check(tmp_path, switch):
    pytest.importorskip("mujoco")
    result = run_python(
        ["-m", "binpack.evaluate", "policy=dbl", f"eval.out={tmp_path / 'out'}", "eval.num_sequences=2",
         "eval.latency_decisions=5", "eval.progress=false", *switch],
    )
    assert result.returncode == 0, result.stderr[-2000:]
    physics = json.loads((tmp_path / "out" / "summary.json").read_text())["physics"]
    assert physics["n_packings"] == 2 and 0.0 <= physics["stable_fraction"] <= 1.0


def test_cli_physics_config_reaches_the_simulation_and_unknown_fields_are_named(tmp_path):
    pytest.importorskip("mujoco")
    command = ["-m", "binpack.evaluate", "policy=dbl", "eval.num_sequences=2", "eval.latency_decisions=0",
               "eval.progress=false", "eval.physics.enabled=true", "eval.physics.workers=1"]
    stable = {}
    for name, config in (("default", []), ("strict", ["+eval.physics.config.disp_tol=1e-9"])):
        result = run_python([*command, f"eval.out={tmp_path / name}", *config])
        assert result.returncode == 0, result.stderr[-2000:]
        stable[name] = json.loads((tmp_path / name / "summary.json").read_text())["physics"]["stable_fraction"]
    # a displacement tolerance below the boxes' settling by their margin: every packing moves
    assert stable == {"default": 1.0, "strict": 0.0}
    result = run_python([*command, f"eval.out={tmp_path / 'bad'}", "+eval.physics.config.frictoin=0.3"])
    assert result.returncode == 2 and "unknown eval.physics.config fields ['frictoin']" in result.stderr
    assert not (tmp_path / "bad").exists()


def test_a_terminated_evaluation_leaves_neither_results_nor_its_scratch_folder(tmp_path):
    env = {**os.environ, "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    process = subprocess.Popen([sys.executable, "-m", "binpack.evaluate", "policy=best_fit", "env=cut1",
                                "eval.num_sequences=2000", "eval.progress=false", f"eval.out={tmp_path / 'out'}"],
                               cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    scratch = tmp_path / "tmp" / "binpack-evaluate"
    deadline = time.monotonic() + 120
    while not (scratch.exists() and any(scratch.rglob("evaluate.log"))) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert process.poll() is None, "the evaluation ended before it could be terminated"
    process.terminate()
    assert process.wait(timeout=120) == 128 + signal.SIGTERM, process.stderr.read().decode()[-3000:]
    assert not (tmp_path / "out").exists()
    assert not any(scratch.iterdir()), "the scratch run folder is removed"



def test_a_checkpoint_policy_keeps_an_explicit_entry_of_a_nested_env_setting_and_adopts_the_rest():
    from binpack.evaluate import trained_env

    env = {"support": "zhao", "orientations": 2,
           "support_params": {"zhao_thresholds": [0.9, 0.8, 0.4], "com_min_fraction": 0.5}}
    checkpoint = str(ROOT / "checkpoints/paper-rs.pt")
    got = trained_env(env, checkpoint, explicit={"support_params.com_min_fraction"})
    assert got["support_params"] == {"zhao_thresholds": [0.95, 0.85, 0.5], "com_min_fraction": 0.5}
    assert (got["support"], got["orientations"]) == ("com", 6)
    assert trained_env(env, checkpoint, explicit={"support_params"})["support_params"] == env["support_params"]
    assert trained_env(env, checkpoint)["support_params"]["com_min_fraction"] == 0.0
    deleted = {**env, "support_params": {"zhao_thresholds": [0.9, 0.8, 0.4]}}  # ~env.support_params.com_min_fraction
    got = trained_env(deleted, checkpoint, explicit={"support_params.com_min_fraction"})
    assert got["support_params"] == {"zhao_thresholds": [0.95, 0.85, 0.5]}
