"""The training app: runs that checkpoint, resume, refuse changed settings, and learn."""

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from helpers import logits_made_by, run_python

from binpack.checkpoint import CheckpointError, load_checkpoint
from binpack.envs import PackingEnv

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "agent.channels=[8]", "agent.embedding=32", "agent.hidden=32", "agent.critic_hidden=32",
    "collector.envs=4", "collector.steps=16", "collector.init_frames=64", "optim.replay_ratio=2",
    "validation.every_frames=128", "validation.num_sequences=4", "logger.wandb=false", "checkpoint.every_updates=4",
    "progress_bar=false", "threads=1",
]
DIFFUSION = ["agent.diffusion.steps=10", "agent.diffusion.train_steps=2"]
ZHAO = ["env=cut1", "env.orientations=2", "env.support=zhao"]
CANDIDATES = ["env.action_mode=candidates", "env.num_candidates=16", "agent.planes=[]"]


def experiment_script(name: str):
    """A module of experiments/ (the scripts import each other by name, as when run)."""
    import importlib

    sys.path.insert(0, str(ROOT / "experiments"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(ROOT / "experiments"))


def train(run_dir, *overrides, timeout=300, env=None):
    return run_python(["-m", "binpack.train", f"hydra.run.dir={run_dir}", *TINY, *overrides], timeout=timeout, env=env)


@pytest.mark.slow
def test_tiny_training_run_writes_a_checkpoint_that_round_trips_and_resumes(tmp_path):
    run = tmp_path / "run"
    result = train(run, *ZHAO, *DIFFUSION, "collector.total_frames=256")
    assert result.returncode == 0, result.stderr[-3000:]
    for name in ("checkpoint.pt", "best.pt", "final.pt", "progress.json"):
        assert (run / name).exists(), name
    assert "validation utilisation" in (run / "train.log").read_text()  # progress goes through logging
    first = json.loads((run / "progress.json").read_text())
    assert first["frames"] >= 256
    evaluation = run_python(
        ["-m", "binpack.evaluate", f"policy={run / 'final.pt'}", "env=cut1", "eval.num_sequences=5",
         "eval.latency_decisions=5", "eval.progress=false", f"eval.out={tmp_path / 'eval'}"], timeout=300)
    assert evaluation.returncode == 0, evaluation.stderr[-3000:]
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert summary["num_sequences"] == 5
    # the preset says 6 orientations and `com`: the checkpoint's own settings win unless set explicitly
    assert (summary["env"]["orientations"], summary["env"]["support"]) == (2, "zhao")
    resumed = train(run, *ZHAO, *DIFFUSION, "collector.total_frames=512")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resuming from" in (run / "train.log").read_text()
    second = json.loads((run / "progress.json").read_text())
    assert second["frames"] >= 512
    assert second["wall_s"] > first["wall_s"]  # wall time accumulates over the resume
    steps = [int(line.split(",")[0]) for line in (run / "logs" / "csv" / "scalars" / "updates.csv").read_text().split()]
    assert steps == sorted(set(steps)), "a resumed run logs each step once"
    best = (run / "best.pt").read_bytes()
    fresh = train(run, *ZHAO, *DIFFUSION, "collector.total_frames=256", "resume=false")
    assert fresh.returncode == 2 and f"{run} holds a run (checkpoint.pt, best.pt, final.pt) that a fresh start " \
        "would overwrite" in fresh.stderr, fresh.stderr[-3000:]
    assert (run / "best.pt").read_bytes() == best


@pytest.mark.slow
def test_the_app_trains_and_evaluates_a_network_of_ones_own_named_by_import_path(tmp_path):
    """``agent.name=module:Class`` (a LogitsModule) with its own ``agent.options``; the checkpoint
    records the path, so evaluating it needs the module importable, and says so when it is not."""
    own = {**os.environ, "PYTHONPATH": str(ROOT / "tests")}
    run = tmp_path / "run"
    result = train(run, "env=rs", "agent=categorical", "agent.name=helpers:CandidateMLP", "+agent.options.width=4",
                   "agent.mask_predictor=false", *CANDIDATES, "collector.total_frames=64",
                   "final_evaluation.num_sequences=2", "final_evaluation.latency_decisions=2", env=own)
    assert result.returncode == 0, result.stderr[-3000:]
    agent = load_checkpoint(run / "final.pt")["agent"]
    assert (agent["name"], agent["options"]) == ("helpers:CandidateMLP", {"width": 4})
    assert json.loads((run / "evaluation" / "summary.json").read_text())["num_sequences"] == 2
    evaluate = ["-m", "binpack.evaluate", f"policy={run / 'final.pt'}", "env=rs", "eval.num_sequences=2",
                "eval.latency_decisions=0", "eval.progress=false"]
    assert run_python([*evaluate, f"eval.out={tmp_path / 'own'}"], env=own, timeout=300).returncode == 0
    without = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    refused = run_python([*evaluate, f"eval.out={tmp_path / 'without'}"], env=without, timeout=300)
    assert refused.returncode == 2
    assert "agent 'helpers:CandidateMLP': cannot import 'helpers'" in refused.stderr
    assert not (tmp_path / "without").exists()
    # the same folder with other networks: refused, the run's files untouched
    before = (run / "checkpoint.pt").read_bytes()
    other = train(run, "env=rs", "agent=categorical", "agent.name=helpers:CandidateMLP", "+agent.options.width=3",
                  "agent.mask_predictor=false", *CANDIDATES, "collector.total_frames=128", env=own)
    assert other.returncode == 2
    assert ("the run was trained with another agent (checkpoint vs now): agent.options.width (4 vs 3)"
            in other.stderr.splitlines()[-1])
    assert (run / "checkpoint.pt").read_bytes() == before
    grid = train(tmp_path / "grid", "env=rs", "agent=categorical", "agent.name=helpers:CandidateMLP",
                 "agent.mask_predictor=false", "agent.planes=[]", "collector.total_frames=64", env=own)
    assert grid.returncode == 2
    assert "agent CandidateMLP fails on the env's first observation (AttributeError" in grid.stderr.splitlines()[-1]


@pytest.mark.slow
def test_a_run_on_a_generator_of_its_own_options_ends_with_its_final_evaluation_on_the_test_file(tmp_path):
    """The item options shape the training items only: the final evaluation plays the test file
    (it used to exit 2 there, after the whole run)."""
    run = tmp_path / "run"
    result = train(run, "env=rs", "env.orientations=1", "agent=categorical", "+env.item_options.sides=[2,3]",
                   "collector.total_frames=64", "final_evaluation.num_sequences=2",
                   "final_evaluation.latency_decisions=2")
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((run / "evaluation" / "summary.json").read_text())
    assert summary["data"] == "data/test/rs.npz" and summary["num_sequences"] == 2
    assert load_checkpoint(run / "best.pt")["env"]["item_options"] == {"sides": [2, 3]}


@pytest.mark.slow
def test_a_resume_with_other_env_settings_is_refused(tmp_path):
    run = tmp_path / "run"
    assert train(run, *ZHAO, "agent=categorical", "collector.total_frames=64").returncode == 0
    refused = train(run, "env=cut1", "env.orientations=2", "env.support=com", "agent=categorical",
                    "collector.total_frames=128")
    assert refused.returncode == 2
    assert "env.support='zhao'" in refused.stderr and "Traceback" not in refused.stderr


@pytest.mark.slow
def test_a_run_killed_after_its_last_frame_completes_on_rerun(tmp_path):
    """The final validation was interrupted: only checkpoint.pt (at the last frame) is left."""
    run = tmp_path / "run"
    assert train(run, *ZHAO, "agent=categorical", "collector.total_frames=128").returncode == 0
    for name in ("best.pt", "final.pt", "progress.json"):
        (run / name).unlink()
    (run / ".checkpoint.pt.killed").write_bytes(b"half a checkpoint")
    rerun = train(run, *ZHAO, "agent=categorical", "collector.total_frames=128")
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    for name in ("best.pt", "final.pt", "progress.json"):
        assert (run / name).exists(), name
    assert not list(run.glob(".checkpoint.pt.*")), "temporary files of killed writes are removed"


@pytest.mark.slow
def test_a_killed_run_has_a_recent_checkpoint_and_resumes_deterministically(tmp_path):
    """Checkpoints by wall time; a resume restores the RNG state, so two resumes of one
    checkpoint train the same weights."""
    run = tmp_path / "run"
    slow = [*ZHAO, "agent=categorical", "collector.total_frames=100000", "checkpoint.every_updates=1000000",
            "checkpoint.every_minutes=0.001", "validation.every_frames=1000000"]
    with pytest.raises(subprocess.TimeoutExpired):
        train(run, *slow, timeout=15)
    frames = load_checkpoint(run / "checkpoint.pt")["progress"]["frames"]
    assert 0 < frames < 100000
    copies = []
    for name in ("a", "b"):
        copy = tmp_path / name
        copy.mkdir()
        (copy / "checkpoint.pt").write_bytes((run / "checkpoint.pt").read_bytes())
        result = train(copy, *slow[:-3], "validation.every_frames=1000000", f"collector.total_frames={frames + 128}")
        assert result.returncode == 0, result.stderr[-3000:]
        copies.append(load_checkpoint(copy / "final.pt")["critic"])
    assert all(torch.equal(copies[0][key], copies[1][key]) for key in copies[0])


def test_a_run_that_fails_keeps_its_last_periodic_checkpoint_and_shows_the_failure(tmp_path, monkeypatch):
    """Weights that go bad just before an error never replace the last good checkpoint.pt, whose
    progress counts only learned batches; the error is a RuntimeError naming the frames, not bad input."""
    from hydra import compose, initialize_config_dir

    import binpack.train as train_module

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose("train", overrides=[*TINY, *ZHAO, "agent=categorical", "collector.total_frames=640",
                                          "validation.every_frames=100000", "checkpoint.every_updates=1"])
    learn, calls, saved = train_module.SACLearner.learn, [], {}

    def failing_learn(self, batch, progress):
        calls.append(progress["frames"])
        out = learn(self, batch, progress)
        if len(calls) == 6:
            saved.update(load_checkpoint(tmp_path / "checkpoint.pt")["progress"])
            with torch.no_grad():
                for parameter in self.loss.actor.parameters():
                    parameter.fill_(float("nan"))
            raise ValueError("an update went wrong")
        return out

    monkeypatch.setattr(train_module.SACLearner, "learn", failing_learn)
    with pytest.raises(RuntimeError, match=r"training failed after 384 frames \(ValueError: an update went wrong\); "
                                           r"checkpoint.pt keeps the run at 320 frames"):
        train_module.train(cfg, tmp_path)
    kept = load_checkpoint(tmp_path / "checkpoint.pt")  # its weights are finite, or it would not load
    assert kept["progress"]["frames"] == saved["frames"] == calls[4] == 320


def wait_for_a_logged_batch(log: Path, process: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not (log.exists() and re.search(r"frames \d+  updates", log.read_text())):
        assert time.monotonic() < deadline and process.poll() is None, "the run never logged a batch"
        time.sleep(0.2)


@pytest.mark.slow
def test_sigterm_to_the_process_group_stops_a_run_after_its_batch_with_a_checkpoint_that_resumes(tmp_path):
    """The group's SIGTERM reaches the learner and its two collection workers, which leave it to
    the learner. No periodic checkpoint is due: the one left is the stop's own, of its batch."""
    run = tmp_path / "run"
    overrides = [*ZHAO, "agent=categorical", "collector.workers=2", "checkpoint.every_updates=1000000",
                 "checkpoint.every_minutes=1000", "validation.every_frames=1000000"]
    with open(tmp_path / "stderr", "w") as stderr:
        process = subprocess.Popen(
            [sys.executable, "-m", "binpack.train", f"hydra.run.dir={run}", *TINY, *overrides,
             "collector.total_frames=1000000"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=stderr,
            start_new_session=True)
        wait_for_a_logged_batch(run / "train.log", process)
        os.killpg(process.pid, signal.SIGTERM)
        assert process.wait(timeout=120) == 143, (tmp_path / "stderr").read_text()[-3000:]
    stopped_at = re.search(r"stopped by SIGTERM at (\d+) frames", (run / "train.log").read_text())
    frames = load_checkpoint(run / "checkpoint.pt")["progress"]["frames"]
    assert stopped_at and int(stopped_at.group(1)) == frames > 0
    assert not (run / "progress.json").exists(), "a stopped run is not finished"
    resumed = train(run, *overrides, f"collector.total_frames={frames + 256}")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert json.loads((run / "progress.json").read_text())["frames"] >= frames + 256


@pytest.mark.slow
def test_train_all_passes_a_sigterm_on_to_its_runs_and_exits_143(tmp_path):
    run = tmp_path / "outputs" / "runs" / "tiny"
    overrides = [*TINY, *ZHAO, "agent=categorical", "checkpoint.every_minutes=1000", "collector.total_frames=1000000"]
    script = (f"import sys; sys.path.insert(0, {str(ROOT / 'experiments')!r}); import pathlib, train_all; "
              f"train_all.ROOT = pathlib.Path({str(tmp_path)!r}); train_all.runs = lambda: {{'tiny': {overrides!r}}}; "
              "sys.argv = ['train_all']; train_all.main()")
    process = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True)
    wait_for_a_logged_batch(run / "train.log", process)
    os.killpg(process.pid, signal.SIGTERM)  # the runs have sessions of their own: only train_all gets it
    output, _ = process.communicate(timeout=120)
    assert process.returncode == 143 and "finished tiny (exit 143)" in output, output[-3000:]
    assert "stopped by SIGTERM" in (run / "train.log").read_text()


def test_stop_on_sigterm_sets_its_event_once_then_restores_the_previous_handler():
    from binpack.train import stop_on_sigterm

    received = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: received.append(signum))
    try:
        with stop_on_sigterm() as stop:
            assert not stop.is_set()
            os.kill(os.getpid(), signal.SIGTERM)
            assert stop.wait(5) and received == []
            os.kill(os.getpid(), signal.SIGTERM)  # the second goes to the handler that was there before
            deadline = time.monotonic() + 5
            while not received and time.monotonic() < deadline:
                time.sleep(0.01)
            assert received == [signal.SIGTERM]
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
        assert received == [signal.SIGTERM] * 2
    finally:
        signal.signal(signal.SIGTERM, previous)


@pytest.mark.parametrize("override, message", [
    ("optim.lr=1", "Key 'lr' is not in struct"),
    # Hydra's own advice for the line above: an added key no one reads, refused by name
    ("+optim.lr=1", "+optim.lr=1: the config has no key 'optim.lr' (optim takes no new keys; a typo?)"),
])
def test_unknown_config_key_fails_in_one_line_with_status_2(tmp_path, override, message):
    result = train(tmp_path / "run", override)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("binpack.train: error: "), result.stderr
    assert message in lines[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("override, message", [
    ("optim.replay_ratio=-1", "optim.replay_ratio must be a finite number > 0, got -1"),
    ("optim.replay_ratio=nan", "optim.replay_ratio must be a finite number > 0, got nan"),
    ("collector.total_frames=-5", "collector.total_frames must be an int >= 0, got -5"),
    ("loss.gamma=1.5", "loss.gamma must be a finite number in [0, 1], got 1.5"),
    ("optim.batch_size=0", "optim.batch_size must be an int >= 1, got 0"),
    ("collector.steps=0", "collector.steps must be an int >= 1, got 0"),
    ("collector.workers=0", "collector.workers must be an int >= 1, got 0"),
    ("replay.size=0", "replay.size must be an int >= 1, got 0"),
    ("threads=0", "threads must be an int >= 1, got 0"),
    ("validation.num_sequences=-1", "validation.num_sequences must be an int >= 1, got -1"),
    ("optim.grad_clip=0", "optim.grad_clip must be a finite number > 0, got 0"),
    ("loss=ppo loss.epochs=0", "loss.epochs must be an int >= 1, got 0"),
    ("device=foo", "device must be a torch device (cpu, cuda, cuda:1, ...), got 'foo'"),
    ("device=cuda:63", "device=cuda:63: torch finds no such CUDA device"),
    # updates wait for max(batch, init_frames) stored transitions: a smaller replay never holds them
    ("replay.size=32", "replay.size=32 is smaller than what updates wait for, max(optim.batch_size, "
                       "collector.init_frames) = 64: the run would never update"),
])
def test_a_count_or_rate_out_of_range_is_refused_by_name(override, message):
    from hydra import compose, initialize_config_dir

    from binpack.train import check_run_options

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose("train", overrides=[*TINY, *override.split()])
    with pytest.raises(ValueError, match=re.escape(message)):
        check_run_options(cfg)


def test_a_fresh_start_drops_the_log_rows_of_a_start_killed_before_its_first_checkpoint(tmp_path):
    from binpack.train import start_fresh

    run = tmp_path / "run"
    scalars = run / "logs" / "csv" / "scalars"
    scalars.mkdir(parents=True)
    (scalars / "updates.csv").write_text("32,1.0\n64,2.0\n")
    (run / ".checkpoint.pt.killed").write_bytes(b"half a checkpoint")
    start_fresh(run)
    assert (scalars / "updates.csv").read_text() == ""
    assert not list(run.glob(".checkpoint.pt.*"))
    (run / "final.pt").write_text("a finished run's")
    with pytest.raises(ValueError, match=re.escape(f"{run} holds a run (final.pt) that a fresh start would")):
        start_fresh(run)
    assert (run / "final.pt").read_text() == "a finished run's"


def test_a_run_on_a_sequence_file_warns_that_validation_is_not_held_out_and_a_short_one_fails_first(tmp_path, caplog):
    from binpack.envs.sequences import save_sequences
    from binpack.train import train as run_training

    sequences = tmp_path / "train.json"
    save_sequences(sequences, [[[2, 2, 2], [3, 3, 3]]] * 6)
    short = tmp_path / "validation.json"
    save_sequences(short, [[[2, 2, 2]]] * 2)
    cfg = tiny_config("agent=categorical", f"env.items={sequences}", f"validation.items={short}",
                      "collector.total_frames=64")
    with pytest.raises(ValueError, match=re.escape(f"validation.num_sequences=4, but {short} holds 2 sequences")):
        run_training(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "checkpoint.pt").exists()
    cfg = tiny_config("agent=categorical", f"env.items={sequences}", "collector.total_frames=64",
                      "final_evaluation.num_sequences=0")
    with caplog.at_level("WARNING", logger="binpack.train"):
        run_training(cfg, tmp_path / "file-run")
    assert "validation plays the file's first 4 sequences, which training plays too" in caplog.text


def test_validation_items_longer_than_the_training_items_are_refused_before_training(tmp_path):
    """The networks are built for the training items' longest side (their features clamp to it)."""
    from binpack.envs.sequences import save_sequences
    from binpack.train import train as run_training

    sequences, longer = tmp_path / "train.json", tmp_path / "validation.json"
    save_sequences(sequences, [[[2, 2, 2], [3, 3, 3]]] * 6)
    save_sequences(longer, [[[2, 2, 2], [5, 2, 2]]] * 4)
    cfg = tiny_config("agent=categorical", f"env.items={sequences}", f"validation.items={longer}",
                      "collector.total_frames=64", "final_evaluation.num_sequences=0")
    with pytest.raises(ValueError, match=re.escape("validation.items holds items with sides up to 5, longer than "
                                                   "the training items' 3")):
        run_training(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_a_final_evaluation_without_a_test_file_is_refused_before_training(tmp_path):
    from binpack.train import train as run_training

    cfg = tiny_config("agent=categorical", "env.test_file=null", "final_evaluation.num_sequences=2")
    with pytest.raises(ValueError, match=re.escape("env.test_file is not set (the sequence file evaluation plays)")):
        run_training(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


@pytest.mark.parametrize("overrides, message", [
    (["env.test_file=missing.npz"], "missing.npz: sequence file not found"),
    (["final_evaluation.num_sequences=5000"], "final_evaluation.num_sequences=5000, but the test file"),
    (["env.container=[8,12,6]"], "its sequences were written for the container [10, 10, 10]"),
])
def test_a_final_evaluation_that_cannot_be_played_is_refused_before_training(tmp_path, overrides, message):
    # the test file was read only after training: a whole run, then the error
    from binpack.train import train as run_training

    cfg = tiny_config("agent=categorical", "final_evaluation.num_sequences=2", *overrides)
    with pytest.raises(ValueError, match=re.escape(message)):
        run_training(cfg, tmp_path / "run")
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_diffusion_settings_for_an_agent_of_ones_own_are_refused_not_ignored():
    from binpack.train import check_run_options

    cfg = OmegaConf.create({"agent": {"name": "helpers:CandidateMLP", "diffusion": {"steps": 7}}})
    with pytest.raises(ValueError, match=r"agent.diffusion holds the diffusion agent's settings, which an agent of "
                                         r"one's own \(helpers:CandidateMLP\) does not read: start from agent=categorical"):
        check_run_options(cfg)
    check_run_options(OmegaConf.create({"agent": {"name": "diffusion", "diffusion": {"steps": 7}}}))
    check_run_options(OmegaConf.create({"agent": {"name": "helpers:CandidateMLP"}}))


def test_a_bad_count_exits_2_before_the_run_folder_is_made(tmp_path):
    result = train(tmp_path / "run", "optim.batch_size=0")
    assert result.returncode == 2 and "optim.batch_size must be an int >= 1, got 0" in result.stderr, result.stderr
    assert not (tmp_path / "run").exists()


def test_a_run_refused_once_its_folder_is_made_leaves_no_folder_but_a_failed_resume_keeps_its_run(tmp_path):
    result = train(tmp_path / "run", "env.orientations=3")
    assert result.returncode == 2 and "orientations must be one of the ints" in result.stderr, result.stderr
    assert not (tmp_path / "run").exists()
    kept = tmp_path / "kept"
    (kept / "logs").mkdir(parents=True)
    (kept / "checkpoint.pt").write_text("not a checkpoint")
    result = train(kept, "agent=categorical")
    assert result.returncode == 2 and "checkpoint" in result.stderr, result.stderr
    assert (kept / "checkpoint.pt").read_text() == "not a checkpoint"


@pytest.mark.slow
def test_a_multiruns_job_refuses_an_added_key_by_name(tmp_path):
    result = run_python(["-m", "binpack.train", "-m", *TINY, "+env.orientation=1,2",
                         f"hydra.sweep.dir={tmp_path / 'sweep'}"])
    assert result.returncode == 2 and "+env.orientation=1: the config has no key 'env.orientation'" in result.stderr
    assert not list((tmp_path / "sweep").rglob("checkpoint.pt"))


def small_problem(agent: str, loss: str):
    """Eight 2x2x2 cubes in a 4x4x4 box fill it exactly; random play leaves gaps."""
    from hydra import compose, initialize_config_dir

    overrides = [
        f"agent={agent}", f"loss={loss}", "env.container=[4,4,4]", "env.orientations=1", "env.support=full",
        "env.dataset=cubes", "optim.actor_lr=1e-3", "optim.critic_lr=1e-3", "optim.replay_ratio=8",
        "collector.envs=8", "collector.steps=8", "collector.total_frames=2560", "collector.init_frames=256",
        "replay.size=5000", "logger.wandb=false", "logger.log_every=10", "progress_bar=false",
        "validation.every_frames=1000000000", "validation.num_sequences=1", "validation.seed=0",
        "agent.channels=[16,16]", "agent.embedding=64", "agent.hidden=64", "agent.critic_hidden=64",
        "threads=1",  # in-process: 2 threads in each of the 2 test workers made these runs 10 to 17 times slower
    ]
    if loss == "ppo":
        overrides += ["optim.batch_size=32", "loss.epochs=4", "loss.entropy_coeff=0.003", "collector.total_frames=4096"]
    if agent == "diffusion":
        overrides += ["agent.diffusion.steps=10", "agent.diffusion.train_steps=3", "agent.diffusion.sampler=ddim",
                      "agent.diffusion.sample_steps=3"]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name="train", overrides=overrides)
    cfg.env["items"] = [[[2, 2, 2]] * 8]
    return cfg


@pytest.mark.slow
@pytest.mark.parametrize("agent,loss", [("diffusion", "sac"), ("categorical", "sac"), ("categorical", "ppo")])
def test_training_beats_random_on_a_small_fixed_problem(agent, loss):
    from binpack.train import train as run_training

    cfg = small_problem(agent, loss)
    with tempfile.TemporaryDirectory() as folder:
        progress = run_training(cfg, Path(folder))
    random_env = PackingEnv(batch_size=256, items=[[[2, 2, 2]] * 8], container=(4, 4, 4), orientations=1,
                            support="full", seed=0)
    td = random_env.reset()
    while not td["done"].all():
        td = random_env.step(random_env.rand_action(td))["next"]
    random_utilization = td["utilization"].mean().item()
    assert progress["final_validation"] > random_utilization + 0.2, (progress, random_utilization)


@pytest.mark.slow
@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device (the device machine has one)"))])
@pytest.mark.parametrize("loss", ["sac", "ppo"])
def test_a_search_teacher_labels_states_and_trains_the_actor_towards_them(tmp_path, loss, device):
    """On a GPU too: the validation rollout and the teacher's search run on the run's device."""
    run = tmp_path / "run"
    result = train(run, "env=rs", "env.action_mode=candidates", "env.num_candidates=16", "agent=categorical",
                   "agent.planes=[]", f"loss={loss}", f"device={device}", "collector.total_frames=256",
                   "loss.teacher_weight=1.0", "loss.teacher.start_frames=64", "loss.teacher.fraction=0.5",
                   "loss.teacher.actor_weight=0.1")
    assert result.returncode == 0, result.stderr[-3000:]
    rows = (run / "logs" / "csv" / "scalars" / "loss_teacher.csv").read_text().split()
    assert rows and all(float(row.split(",")[1]) > 0 for row in rows)
    assert json.loads((run / "progress.json").read_text())["best_validation"] > 0


@pytest.mark.slow
def test_before_actor_start_frames_only_the_critic_learns(tmp_path):
    """optim.actor_start_frames: the updates before it leave the actor and the temperature as
    initialised (the same as a run of the same seed that made no update) and train the critic."""
    candidates = ["env=rs", "env.action_mode=candidates", "env.num_candidates=16", "agent=categorical",
                  "agent.planes=[]", "agent.prior_scale=20", "validation.every_frames=100000"]
    untrained = train(tmp_path / "untrained", *candidates, "collector.total_frames=64", "collector.init_frames=1000")
    critic_only = train(tmp_path / "critic_only", *candidates, "collector.total_frames=256",
                        "optim.actor_start_frames=100000")
    for result in (untrained, critic_only):
        assert result.returncode == 0, result.stderr[-3000:]
    before = load_checkpoint(tmp_path / "untrained" / "final.pt")
    after = load_checkpoint(tmp_path / "critic_only" / "final.pt")
    assert before["progress"]["updates"] == 0 < after["progress"]["updates"]
    for name, value in before["actor"].items():
        assert torch.equal(value, after["actor"][name]), name
    assert torch.equal(before["loss"]["log_alpha"], after["loss"]["log_alpha"])
    assert any(not torch.equal(value, after["critic"][name]) for name, value in before["critic"].items())


@pytest.mark.parametrize("preset", sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml")))
def test_every_experiment_preset_builds_its_agent_and_loss(preset):
    """Each ``+experiment=`` preset composes and its agent, critic and loss build on its env
    (the diffusion ones with the diffusion actor, as their headers say to run them)."""
    from hydra import compose, initialize_config_dir

    from torchrl.objectives import ClipPPOLoss

    from binpack.factory import make_agent, make_env, make_loss
    from binpack.objectives import PackingSACLoss

    agent = "diffusion" if "diffusion" in preset else "categorical"
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name="train", overrides=[f"+experiment={preset}", f"agent={agent}", "env=rs"])
    assert cfg.loss.name == ("ppo" if "ppo" in preset else "sac")
    if "diffusion" in preset:
        assert (cfg.agent.diffusion.sampler, cfg.agent.diffusion.sample_steps) == ("ddim", 5)
    env = make_env(cfg, batch_size=2)
    actor, critic = make_agent(cfg, env)
    loss, _ = make_loss(cfg, actor, critic)
    assert actor(env.reset())["action"].shape == (2,)
    assert isinstance(loss, ClipPPOLoss if "ppo" in preset else PackingSACLoss)


def test_every_run_of_the_experiments_report_composes_and_each_shipped_checkpoint_names_one():
    """experiments/train_all.py's overrides compose (a renamed config key fails here, not two
    hours into a run), and evaluate_agents.SHIPPED maps its runs onto the eight shipped
    checkpoints, each trained in the env of the checkpoint's name."""
    from hydra import compose, initialize_config_dir

    from binpack.factory import agent_config, make_agent, make_env
    from binpack.train import init_weights, run_config

    evaluate_agents, train_all = experiment_script("evaluate_agents"), experiment_script("train_all")
    runs = train_all.runs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        configs = {name: compose(config_name="train", overrides=overrides) for name, overrides in runs.items()}
    for name, cfg in configs.items():
        start = cfg.optim.anneal_from_frames
        assert start is None or 0 <= start < cfg.collector.total_frames, name
        for parent in train_all.source_runs(runs[name]):  # another run's best.pt: trained before it
            assert list(runs).index(parent) < list(runs).index(name), (name, parent)
            assert configs[parent].env == cfg.env, (name, parent)
        if cfg.init_from is not None and not train_all.source_runs([f"init_from={cfg.init_from}"]):
            probe = make_env(cfg, batch_size=1)  # a shipped checkpoint: it fits the run's networks
            init_weights(ROOT / cfg.init_from, *make_agent(cfg, probe), agent_config(cfg), run_config(cfg, probe))
    for name, (parent, _) in train_all.FORKS.items():  # a fork goes on in its parent's env, past its end
        assert configs[name].env == configs[parent].env, name
        assert configs[name].collector.total_frames > configs[parent].collector.total_frames, name
    assert sorted(evaluate_agents.SHIPPED.values()) == sorted(
        [f"{s}-{d}" for s in ("paper", "zhao", "zhao2") for d in ("rs", "cut1", "cut2")])
    for run, checkpoint in evaluate_agents.SHIPPED.items():
        setting, dataset = checkpoint.split("-")
        env = configs[run].env
        expected = train_all.ENV_SETTINGS[setting]
        assert (env.dataset, env.orientations, env.support) == (dataset, expected["orientations"],
                                                                 expected["support"]), run


@pytest.mark.slow
def test_annealed_learning_rates_reach_zero_at_the_last_frame_and_a_bad_start_is_refused(tmp_path):
    """optim.anneal_from_frames: each batch of 64 frames trains at the factor of the frames
    collected before it, (256 - frames) / (256 - 64) from frame 64 on; the last batch's rates are
    in the final optimiser state; a start at or past the budget is a one-line error."""
    import csv

    run = tmp_path / "run"
    result = train(run, "loss=ppo", "optim.batch_size=32", "collector.total_frames=256", "logger.log_every=1",
                   "optim.anneal_from_frames=64", "optim.actor_lr=1e-3", "optim.critic_lr=3e-3")
    assert result.returncode == 0, result.stderr[-3000:]
    optimizers = load_checkpoint(run / "final.pt")["optimizers"]
    assert [group["lr"] for group in optimizers["actor"]["param_groups"]] == pytest.approx([1e-3 / 3])
    assert [group["lr"] for group in optimizers["critic"]["param_groups"]] == pytest.approx([3e-3 / 3])
    rows = list(csv.reader(next((run / "logs").rglob("lr_factor.csv")).open()))
    factors = [float(row[1]) for row in rows if row[0].isdigit()]
    assert factors == pytest.approx([1.0, 1.0, 2 / 3, 1 / 3])  # batches after 0, 64, 128, 192 frames
    # resumed with a larger budget and no schedule: the configured rates again, not the checkpoint's
    more = train(run, "loss=ppo", "optim.batch_size=32", "collector.total_frames=320", "optim.actor_lr=1e-3",
                 "optim.critic_lr=3e-3")
    assert more.returncode == 0, more.stderr[-3000:]
    assert load_checkpoint(run / "final.pt")["optimizers"]["actor"]["param_groups"][0]["lr"] == pytest.approx(1e-3)
    refused = train(tmp_path / "bad", "collector.total_frames=256", "optim.anneal_from_frames=256")
    assert refused.returncode == 2 and "optim.anneal_from_frames=256" in refused.stderr


def test_async_collection_yields_one_workers_batches_and_follows_the_learners_weights():
    """collector.sync=false: TorchRL's MultiAsyncCollector, a worker process collecting the next
    batch of envs x steps feasible frames while the learner trains; weights the learner changed
    and pushed are acting within one batch."""
    import copy

    from hydra import compose, initialize_config_dir

    from binpack.factory import make_agent, make_collector, make_env
    from binpack.modules import logits_module_of

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name="train", overrides=["agent=categorical", "collector.sync=false", *TINY, "threads=2"])
    actor, _ = make_agent(cfg, make_env(cfg, batch_size=1))
    logits = logits_module_of(actor)

    threads = torch.get_num_threads()
    collector = make_collector(cfg, actor, env_seed=0, total_frames=-1)
    try:
        batches = iter(collector)
        first = next(batches)
        assert first.batch_size == (4, 16) and logits_made_by(logits, first)
        assert first["action_mask"].gather(-1, first["action"].unsqueeze(-1)).all()
        before = copy.deepcopy(logits)
        with torch.no_grad():
            for parameter in logits.parameters():
                parameter.add_(0.1 * torch.randn_like(parameter))
        next(batches)  # collected while the weights changed
        collector.update_policy_weights_()
        next(batches)
        fresh = next(batches)
        assert logits_made_by(logits, fresh) and not logits_made_by(before, fresh)
        assert torch.get_num_threads() == cfg.threads  # the learner's threads, not lowered per worker
    finally:
        collector.shutdown()
        torch.set_num_threads(threads)


@pytest.mark.parametrize("collection", [[], ["collector.workers=2"]])
def test_collected_diffusion_batches_carry_fresh_chain_noise_and_ppo_reproduces_their_log_probs(collection):
    """loss=ppo with the diffusion actor: every transition a TorchRL collector records holds the
    chain's noise, drawn afresh at each step, so ClipPPOLoss recomputes each stored action's
    log-probability exactly (a first minibatch at ratio 1). Before, the collector dropped the
    noise and the actor reused one draw, so a fine-tuned chain started PPO at a KL of about 2."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from binpack.factory import make_agent, make_collector, make_env, make_loss
    from binpack.modules import logits_module_of

    cfg = tiny_config("agent=diffusion", "loss=ppo", *DIFFUSION, *CANDIDATES, *collection)
    torch.manual_seed(0)
    actor, critic = make_agent(cfg, make_env(cfg, batch_size=1))
    torch.nn.init.normal_(logits_module_of(actor).denoiser.body[-1].weight)  # a chain that hears its noise
    loss, _ = make_loss(cfg, actor, critic)
    threads = torch.get_num_threads()
    collector = make_collector(cfg, actor, env_seed=0, total_frames=-1)
    try:
        batches = iter(collector)
        collected = [next(batches), next(batches)]
    finally:
        collector.shutdown()
        torch.set_num_threads(threads)
    for batch in collected:
        assert "chain_noise" in batch.keys(), "the collector dropped the chain's noise"
        noise = batch["chain_noise"]
        assert noise.shape[:2] == batch.batch_size and noise.abs().sum() > 0
        assert not torch.equal(noise[:, 0], noise[:, 1])  # not one draw carried from step to step
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            replayed = actor.get_dist(batch.exclude("logits")).log_prob(batch["action"])
            terms = loss(batch.reshape(-1))
        assert torch.allclose(replayed, batch["action_log_prob"], atol=1e-4)
        assert abs(terms["kl_approx"].item()) < 1e-5 and terms["clip_fraction"].item() == 0


@pytest.mark.slow
@pytest.mark.parametrize("collection", [["collector.workers=2"], ["collector.sync=false"]])
def test_collection_in_worker_processes_samples_reproducibly(collection):
    """Each worker seeds the torch RNG the policy samples with: the same seeds, the same actions."""
    from hydra import compose, initialize_config_dir

    from binpack.factory import make_agent, make_collector, make_env

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name="train", overrides=["agent=categorical", *TINY, *collection])
    torch.manual_seed(0)
    actor, _ = make_agent(cfg, make_env(cfg, batch_size=1))
    threads, batches = torch.get_num_threads(), []
    for _ in range(2):
        collector = make_collector(cfg, actor, env_seed=3, total_frames=-1)
        assert torch.initial_seed() == 0, "the seeding is the workers', not the learner's (EnvCreator builds one here)"
        try:
            batches.append(next(iter(collector)))
        finally:
            collector.shutdown()
            torch.set_num_threads(threads)
    assert torch.equal(batches[0]["height_map"], batches[1]["height_map"])
    assert torch.equal(batches[0]["action"], batches[1]["action"])


def test_the_collector_acts_as_collector_exploration_says():
    """deterministic: each collected action is the actor's likeliest one; random: sampled."""
    from hydra import compose, initialize_config_dir
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from binpack.factory import make_agent, make_collector, make_env

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        configs = {exploration: compose(config_name="train", overrides=[
            "agent=categorical", *TINY, f"collector.exploration={exploration}"])
            for exploration in ("random", "deterministic", "greedy")}
    torch.manual_seed(0)
    actor, _ = make_agent(configs["random"], make_env(configs["random"], batch_size=1))
    with pytest.raises(ValueError, match="collector.exploration='greedy'"):
        make_collector(configs["greedy"], actor, env_seed=3, total_frames=-1)
    for exploration in ("random", "deterministic"):
        collector = make_collector(configs[exploration], actor, env_seed=3, total_frames=-1)
        try:
            batch = next(iter(collector))
        finally:
            collector.shutdown()
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            likeliest = actor(batch.exclude("next").clone())["action"]
        assert torch.equal(likeliest, batch["action"]) == (exploration == "deterministic"), exploration


@pytest.mark.slow
def test_a_tiny_run_with_async_collection_trains_and_counts_its_frames(tmp_path):
    result = train(tmp_path / "run", "collector.sync=false", "collector.total_frames=256")
    assert result.returncode == 0, result.stderr[-3000:]
    progress = json.loads((tmp_path / "run" / "progress.json").read_text())
    assert progress["frames"] == 256 and progress["updates"] > 0


def test_a_runs_own_overrides_replace_train_alls_defaults():
    from hydra import compose, initialize_config_dir

    train_all = experiment_script("train_all")
    runs = train_all.runs()
    name = "zhao-cut2-ppo-diffusion-finetune-noise"
    args = train_all.command(name, runs[name])
    overrides = [arg for arg in args[args.index("binpack.train") + 1:] if not arg.startswith("hydra.")]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name="train", overrides=overrides)
    assert cfg.validation.num_sequences == 1000 and cfg.validation.every_frames == 200000 and cfg.threads == 1


def test_a_fork_starts_as_a_copy_of_its_parents_checkpoints_and_logs(tmp_path, monkeypatch):
    """train_all.fork: the parent's checkpoint.pt, best.pt and CSV logs, not its wandb run,
    final.pt, progress.json or hidden files; an existing fork folder is left alone."""
    train_all = experiment_script("train_all")
    monkeypatch.setattr(train_all, "ROOT", tmp_path)
    monkeypatch.setattr(train_all, "FORKS", {"child": ("parent", [])})
    parent = tmp_path / "outputs" / "runs" / "parent"
    for name in ("checkpoint.pt", "best.pt", "final.pt", "progress.json", "logs/csv/x.csv", "wandb/run", ".hydra/c"):
        (parent / name).parent.mkdir(parents=True, exist_ok=True)
        (parent / name).write_text(name)
    train_all.fork("child")
    child = tmp_path / "outputs" / "runs" / "child"
    assert sorted(str(p.relative_to(child)) for p in child.rglob("*") if p.is_file()) == [
        "best.pt", "checkpoint.pt", "logs/csv/x.csv"]
    (child / "checkpoint.pt").write_text("trained further")
    train_all.fork("child")
    assert (child / "checkpoint.pt").read_text() == "trained further"


def tiny_config(*overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        return compose(config_name="train", overrides=[*TINY, *overrides])


def saved_tiny_agent(path: Path, *overrides, seed: int = 1):
    """A tiny agent of ``overrides`` with random weights, saved as a checkpoint at ``path``."""
    from binpack.checkpoint import save_checkpoint
    from binpack.factory import agent_config, make_agent, make_env

    cfg = tiny_config(*overrides)
    torch.manual_seed(seed)
    actor, critic = make_agent(cfg, make_env(cfg, batch_size=1))
    save_checkpoint(path, env_config={}, agent=agent_config(cfg), config={}, actor=actor, critic=critic)
    return actor, critic


def test_init_from_loads_a_checkpoints_networks_before_the_sac_targets_copy_them(tmp_path):
    """init_weights: a 1-orientation agent's actor and critic start a 2-orientation run (the
    candidate networks see placements, not orientations), and SAC's target critics, copied when
    the loss is built, start as the loaded critic."""
    from tensordict import TensorDict

    from binpack.factory import make_env
    from binpack.modules import logits_module_of
    from binpack.train import make_networks

    source = tmp_path / "source.pt"
    trained_actor, trained_critic = saved_tiny_agent(source, "env=cut1", "env.orientations=1", "env.support=zhao",
                                                     *CANDIDATES)
    cfg = tiny_config(*ZHAO, *CANDIDATES, f"init_from={source}")
    torch.manual_seed(2)
    fresh = make_networks(cfg, make_env(cfg, batch_size=1), initialise=False)[1]
    assert not torch.equal(next(fresh.parameters()), next(trained_critic.parameters()))
    actor, critic, loss, _, started_from = make_networks(cfg, make_env(cfg, batch_size=1), initialise=True)
    assert started_from == {"checkpoint": str(source), "frames": None}  # saved_tiny_agent records no progress
    for loaded, trained in ((logits_module_of(actor), logits_module_of(trained_actor)), (critic, trained_critic)):
        want = trained.state_dict()
        assert all(torch.equal(value, want[name]) for name, value in loaded.state_dict().items())
    assert (loss.target_qvalue_network_params.data == TensorDict.from_module(trained_critic).data).all()


@pytest.mark.parametrize("other, problem", [
    (["agent=categorical"], "agent.name ('categorical' vs 'diffusion')"),
    ([*DIFFUSION, "loss=ppo"], "agent.critic ('value' vs 'twin_q')"),
    ([*DIFFUSION, "agent.hidden=64", "agent.diffusion.steps=20"],
     "agent.diffusion.steps (20 vs 10), agent.hidden (64 vs 32)"),
    ([*DIFFUSION, "env.orientations=1"],  # grid: one per orientation
     "it was trained in another env (checkpoint vs run): "),
])
def test_init_from_refuses_a_checkpoint_whose_networks_differ(tmp_path, other, problem):
    from binpack.checkpoint import CheckpointError
    from binpack.factory import agent_config, make_agent, make_env
    from binpack.train import init_weights, run_config

    source = tmp_path / "source.pt"
    saved_tiny_agent(source, *ZHAO, *other)
    cfg = tiny_config(*ZHAO, *DIFFUSION)
    probe = make_env(cfg, batch_size=1)
    actor, critic = make_agent(cfg, probe)
    with pytest.raises(CheckpointError, match=re.escape(problem)):
        init_weights(source, actor, critic, agent_config(cfg), run_config(cfg, probe))


def test_init_from_accepts_other_acting_options_and_warns_of_another_env(tmp_path, caplog):
    """The chain's acting options may differ (they do not change the networks); a checkpoint
    trained in another env loads, with the differences in a warning."""
    from binpack.checkpoint import save_checkpoint
    from binpack.factory import agent_config, make_agent, make_env
    from binpack.train import init_weights, run_config

    source_cfg = tiny_config("env=cut1", "env.orientations=1", "env.support=zhao", *CANDIDATES, *DIFFUSION,
                             "agent.diffusion.sampler=ddim", "agent.diffusion.sample_steps=2")
    probe = make_env(source_cfg, batch_size=1)
    actor, critic = make_agent(source_cfg, probe)
    source = tmp_path / "source.pt"
    save_checkpoint(source, env_config=run_config(source_cfg, probe), agent=agent_config(source_cfg), config={},
                    actor=actor, critic=critic, progress={"frames": 1234})
    cfg = tiny_config(*ZHAO, *CANDIDATES, *DIFFUSION)
    probe = make_env(cfg, batch_size=1)
    actor, critic = make_agent(cfg, probe)
    with caplog.at_level("WARNING", logger="binpack.train"):
        assert init_weights(source, actor, critic, agent_config(cfg), run_config(cfg, probe))["frames"] == 1234
    assert "trained in another env" in caplog.text and "env.orientations (1 vs 2)" in caplog.text


@pytest.mark.slow
def test_a_run_started_from_another_checkpoint_validates_it_first_and_a_bad_one_exits_2(tmp_path):
    """init_from on the command line: the initial weights are validated at frame 0 and saved as
    best.pt (fine-tuning can only lose against them), a resume ignores init_from, and a missing or
    unfitting checkpoint is a one-line error before anything is written."""
    source = tmp_path / "source.pt"
    saved_tiny_agent(source, "env=cut1", "env.orientations=1", "env.support=zhao", "agent=categorical", *CANDIDATES)
    run = tmp_path / "run"
    overrides = [*ZHAO, *CANDIDATES, "agent=categorical", f"init_from={source}"]
    result = train(run, *overrides, "collector.total_frames=128")
    assert result.returncode == 0, result.stderr[-3000:]
    log = (run / "train.log").read_text()
    assert f"initialised from {source}" in log
    first = float(re.search(r"frames 0: validation utilisation ([0-9.]+)", log).group(1))
    progress = json.loads((run / "progress.json").read_text())
    assert progress["init_from"] == {"checkpoint": str(source), "frames": None}
    best = load_checkpoint(run / "best.pt")
    if best["progress"]["frames"] == 0:  # training never validated higher: best.pt holds the source's weights
        assert progress["best_validation"] == pytest.approx(first, abs=1e-4)
        assert all(torch.equal(value, load_checkpoint(source)["actor"][name]) for name, value in best["actor"].items())
    else:
        assert progress["best_validation"] > first - 1e-4
    with open(run / "logs" / "csv" / "scalars" / "validation_utilization.csv") as rows:
        assert rows.readline().split(",")[0] == "0"  # the curve starts at the initial weights
    result = train(run, *overrides, "collector.total_frames=192")  # resumed: its own weights, not the source's
    assert result.returncode == 0, result.stderr[-3000:]
    assert (run / "train.log").read_text().count("initialised from") == 1
    missing = tmp_path / "missing.pt"
    for bad, problem in ((missing, f"init_from={missing}: checkpoint not found"),
                         (source, "agent.name ('categorical' vs 'diffusion')")):
        result = train(tmp_path / "bad", "env=cut1", *CANDIDATES, f"init_from={bad}", "collector.total_frames=128")
        assert result.returncode == 2 and problem in result.stderr, result.stderr[-3000:]
        assert not (tmp_path / "bad" / "checkpoint.pt").exists()


def test_cross_setting_validation_of_a_checkpoint_in_its_own_setting_is_the_harness_policys():
    """experiments/cross_setting.py loads a checkpoint as init_from does; in the setting it was
    trained in, its validation equals that of the evaluation harness' own loading of the policy."""
    from binpack.checkpoint import policy_from_checkpoint
    from binpack.factory import make_env
    from binpack.rollout import run_episodes

    cross_setting = experiment_script("cross_setting")
    checkpoint = ROOT / "checkpoints" / "zhao-cut1.pt"
    score = cross_setting.cross_validation(checkpoint, "cut1", "zhao", num_sequences=4)
    cfg = tiny_config("env=cut1", "env.orientations=1", "env.support=zhao", "+experiment=scale_ppo_diffusion",
                      "agent=diffusion")
    env = make_env(cfg, batch_size=4, seed=cfg.validation.seed)
    records, _ = run_episodes(policy_from_checkpoint(checkpoint, env), env, 4, progress=False)
    assert score == pytest.approx(sum(r.utilization for r in records) / 4)


def test_a_fixed_teacher_labels_with_its_checkpoints_search_whatever_the_runs_networks(tmp_path):
    """loss.teacher.policy: the labels are that checkpoint's search's choices and stay so while the
    run's own networks change; without it the search runs on the run's networks and follows them."""
    from binpack.checkpoint import policy_from_checkpoint, save_checkpoint
    from binpack.factory import agent_config, make_agent, make_env
    from binpack.train import SearchTeacher, run_config

    cfg = tiny_config(*CANDIDATES, "agent=categorical", "loss=ppo", "loss.teacher_weight=1", "loss.teacher.start_frames=0",
                      "loss.teacher.fraction=1.0", "loss.teacher.top_k=4", "loss.teacher.actor_weight=0.1")
    probe = make_env(cfg, batch_size=1)
    torch.manual_seed(1)
    teacher_actor, teacher_critic = make_agent(cfg, probe)
    path = tmp_path / "teacher.pt"
    save_checkpoint(path, env_config=run_config(cfg, probe), agent=agent_config(cfg), config={}, actor=teacher_actor,
                    critic=teacher_critic)
    torch.manual_seed(2)
    actor, critic = make_agent(cfg, probe)
    env = make_env(cfg, batch_size=64, seed=3)
    states = env.reset()
    with torch.no_grad():
        for _ in range(3):
            states = env.step(actor(states))["next"]
    own = SearchTeacher(cfg, actor, critic, probe)
    cfg.loss.teacher.policy = str(path)
    fixed = SearchTeacher(cfg, actor, critic, probe)
    search = policy_from_checkpoint(path, env, search={"top_k": 4, "samples": 4, "actor_weight": 0.1})

    def labels(teacher):
        return teacher.label(states.clone(), frames=0)["teacher_action"]

    expected = search(states.clone())["action"]
    own_before = labels(own)
    assert torch.equal(labels(fixed), expected)
    with torch.no_grad():
        for parameter in [*actor.parameters(), *critic.parameters()]:
            parameter.add_(torch.randn_like(parameter))
    assert torch.equal(labels(fixed), expected)
    assert not torch.equal(labels(own), own_before)
    cfg.loss.teacher.policy = str(tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="missing.pt"):
        SearchTeacher(cfg, actor, critic, probe)


@pytest.mark.parametrize("targets", ["critic", "upcoming", "rollout"])
def test_afterstate_fit_writes_a_checkpoint_whose_search_uses_it_and_reuses_its_targets(tmp_path, targets):
    """experiments/afterstate_fit.py on a tiny PPO agent: the written copy carries the fitted
    network and its metrics, acts with search option afterstate, and a refit reads the kept targets."""
    from omegaconf import OmegaConf

    from binpack.checkpoint import policy_from_checkpoint, save_checkpoint
    from binpack.factory import agent_config, make_agent, make_env
    from binpack.train import run_config

    cfg = tiny_config(*ZHAO, *CANDIDATES, "agent=categorical", "loss=ppo")
    probe = make_env(cfg, batch_size=1)
    torch.manual_seed(0)
    actor, critic = make_agent(cfg, probe)
    source = tmp_path / "agent.pt"
    save_checkpoint(source, env_config=run_config(cfg, probe), agent=agent_config(cfg),
                    config=OmegaConf.to_container(cfg, resolve=True), actor=actor, critic=critic)
    out = tmp_path / "fitted.pt"
    command = ["experiments/afterstate_fit.py", "--checkpoint", str(source), "--out", str(out),
               "--states", "60", "--batch", "20", "--top-k", "3", "--probes", "2", "--epochs", "1",
               "--targets", targets]
    first = run_python(command, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    fit = load_checkpoint(out)["afterstate"]["fit"]
    assert fit["states"] == 60 and 0 < fit["afterstates"] <= 180 and "held_out_within_state_r2" in fit
    assert fit["targets"] == targets
    env = make_env(cfg, batch_size=8, seed=5)
    search = policy_from_checkpoint(out, env, search={"top_k": 3, "afterstate": True, "actor_weight": 0.1})
    td = env.reset()
    chosen = search(td.clone())["action"]
    assert td["action_mask"].gather(1, chosen.unsqueeze(1)).all()
    targets = torch.load(out.with_suffix(".targets.pt"), weights_only=True)["targets"]
    second = run_python(command, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    assert json.loads(second.stdout)["collect_s"] < 1.0
    assert torch.equal(torch.load(out.with_suffix(".targets.pt"), weights_only=True)["targets"], targets)


def test_afterstate_fit_extends_a_kept_collection_and_joins_copies_into_an_ensemble(tmp_path):
    """--extend: 60 states from a kept collection of 30 are the 60 a fresh collection gets; a kept
    collection of other arguments is refused by name. afterstate_ensemble: the copy's search values
    an afterstate by the members' mean; a member fitted to another agent is refused by name."""
    from omegaconf import OmegaConf

    from binpack.checkpoint import CheckpointError, afterstate_from_payload, save_checkpoint
    from binpack.factory import agent_config, make_agent, make_env
    from binpack.train import run_config

    cfg = tiny_config(*ZHAO, *CANDIDATES, "agent=categorical", "loss=ppo")
    probe = make_env(cfg, batch_size=1)
    sources = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        actor, critic = make_agent(cfg, probe)
        sources.append(tmp_path / f"agent{seed}.pt")
        save_checkpoint(sources[-1], env_config=run_config(cfg, probe), agent=agent_config(cfg),
                        config=OmegaConf.to_container(cfg, resolve=True), actor=actor, critic=critic)

    def fit(name, states, *extra, source=sources[0]):
        command = ["experiments/afterstate_fit.py", "--checkpoint", str(source), "--out",
                   str(tmp_path / f"{name}.pt"), "--states", str(states), "--batch", "20", "--top-k", "3",
                   "--probes", "2", "--epochs", "1", *extra]
        return run_python(command, timeout=300)

    for name, states, extra in (("fresh", 60, ()), ("short", 30, ()), ("long", 60, ("--extend", "short.targets.pt")),
                                ("rollout", 60, ("--targets", "rollout", "--horizon", "0"))):
        done = fit(name, states, *[str(tmp_path / e) if e.endswith(".pt") else e for e in extra])
        assert done.returncode == 0, done.stderr[-3000:]
    fresh, long = (torch.load(tmp_path / f"{n}.targets.pt", weights_only=True) for n in ("fresh", "long"))
    assert fresh["collection"] == long["collection"]
    assert all(torch.equal(fresh[key], long[key]) for key in ("maps", "targets", "valid"))
    short = torch.load(tmp_path / "short.targets.pt", weights_only=True)
    short["targets"] += 1.0  # the kept targets are taken as they are, not valued again
    torch.save(short, tmp_path / "marked.targets.pt")
    assert fit("reused", 60, "--extend", str(tmp_path / "marked.targets.pt")).returncode == 0
    reused = torch.load(tmp_path / "reused.targets.pt", weights_only=True)["targets"]
    assert torch.equal(reused[:30], fresh["targets"][:30] + 1.0) and torch.equal(reused[30:], fresh["targets"][30:])
    refused = fit("other", 60, "--extend", str(tmp_path / "rollout.targets.pt"))
    assert refused.returncode != 0 and "--extend" in refused.stderr and "rollout.targets.pt" in refused.stderr
    assert fit("elsewhere", 30, source=sources[1]).returncode == 0

    ensemble = experiment_script("afterstate_ensemble")
    out = tmp_path / "joined.pt"
    command = ["experiments/afterstate_ensemble.py", "--members", str(tmp_path / "fresh.pt"),
               str(tmp_path / "rollout.pt"), "--out", str(out)]
    done = run_python(command, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    payload = load_checkpoint(out)
    assert [m["targets"] for m in payload["afterstate"]["fit"]["members"]] == ["critic", "rollout"]
    members = [afterstate_from_payload(load_checkpoint(tmp_path / f"{n}.pt")) for n in ("fresh", "rollout")]
    maps = torch.randint(0, 5, (4, *probe.container[:2]))
    with torch.no_grad():
        assert torch.allclose(afterstate_from_payload(payload)(maps), (members[0](maps) + members[1](maps)) / 2)
    assert all(torch.equal(payload["actor"][k], load_checkpoint(sources[0])["actor"][k]) for k in payload["actor"])
    with pytest.raises(CheckpointError, match="elsewhere.pt: fitted to agent"):
        ensemble.ensemble_of([tmp_path / "fresh.pt", tmp_path / "elsewhere.pt"])
    # an ensemble among the members adds its own members: the copy's mean weighs every network alike
    nested = tmp_path / "nested.pt"
    command[command.index(str(tmp_path / "fresh.pt")):] = [str(out), str(tmp_path / "fresh.pt"), "--out", str(nested)]
    done = run_python(command, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    payload = load_checkpoint(nested)
    assert [m["targets"] for m in payload["afterstate"]["fit"]["members"]] == ["critic", "rollout", "critic"]
    with torch.no_grad():
        assert torch.allclose(afterstate_from_payload(payload)(maps), (2 * members[0](maps) + members[1](maps)) / 3)


def test_a_shipped_checkpoints_fitted_copy_ships_beside_it_and_its_targets_stay_in_outputs():
    fit = experiment_script("afterstate_fit")
    shipped = fit.afterstate_path(ROOT / "checkpoints" / "zhao2-rs.pt")
    assert shipped == ROOT / "checkpoints" / "afterstate" / "zhao2-rs.pt"
    assert fit.targets_path(shipped) == ROOT / "outputs" / "afterstate" / "zhao2-rs.targets.pt"
    run = fit.afterstate_path(ROOT / "outputs" / "runs" / "zhao2-cut1-ppo-diffusion-transfer-epochs8" / "best.pt")
    assert run == ROOT / "outputs" / "afterstate" / "zhao2-cut1-ppo-diffusion-transfer-epochs8.pt"
    assert fit.targets_path(run) == run.with_suffix(".targets.pt")
    assert fit.targets_path(Path("/tmp/x/fitted.pt")) == Path("/tmp/x/fitted.targets.pt")


def test_rollout_values_are_the_actors_return_after_each_action():
    """afterstate_fit's rollout targets: undiscounted, the volume the actor places after the
    action (from the env's own counts); discounted, to the end or over a horizon and the critic's
    value, the sum an env of one slot collects playing each row alone."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from binpack.factory import make_agent, make_env

    fit = experiment_script("afterstate_fit")
    cfg = tiny_config(*ZHAO, *CANDIDATES, "agent=categorical", "loss=ppo")
    env = make_env(cfg, batch_size=3, seed=2)
    torch.manual_seed(0)
    actor, critic = make_agent(cfg, env)
    td = env.reset()
    for _ in range(11):  # far enough in that some candidates are infeasible
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.step(actor(td))["next"]
    rows, actions = torch.arange(3).repeat_interleave(4), torch.tensor([0, 1, 5, 15] * 3)
    state = env.get_state()[rows]
    copies = make_env(cfg, batch_size=12, seed=9)
    undiscounted = fit.rollout_values(copies, actor, state, actions, 1.0)
    box = td["candidates"][rows, actions]
    feasible = td["action_mask"][rows, actions] & ~td["done"][rows].view(-1)
    placed = copies.get_state()["placed_volume"] - state["placed_volume"] - feasible * box[:, 3:].prod(-1)
    assert feasible.any() and not feasible.all()
    assert torch.allclose(undiscounted, env.reward_scale * placed.float() / 1000.0, atol=1e-5)
    assert (undiscounted[~feasible] == 0).all() and (undiscounted[feasible] > 0).any()
    alone = make_env(cfg, batch_size=1, seed=9)
    for horizon in (None, 0, 2):
        values = fit.rollout_values(copies, actor, state, actions, 0.9, critic, horizon)
        for row in range(12):
            one = alone.set_state(state[row:row + 1])
            one["action"] = actions[row:row + 1]
            one, expected, discount, played = alone.step(one)["next"], 0.0, 1.0, 0
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                while not one["done"].all() and played != horizon:
                    one = alone.step(actor(one))["next"]
                    expected += discount * float(one["reward"])
                    discount, played = discount * 0.9, played + 1
                if horizon is not None and not one["done"].all():
                    expected += discount * float(critic.compute(one)["state_value"])
            assert values[row].item() == pytest.approx(expected, abs=1e-5), (horizon, row)


def test_upcoming_values_are_the_critics_mean_over_the_episodes_next_items():
    """afterstate_fit's upcoming targets: with one item, the critic's value of the state the env
    makes with the real next item (rollout, horizon 0); with two, the mean of that and of the state
    made with the item after it, as the env makes it when the two are swapped in the sequence."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from binpack.factory import make_agent, make_env
    from binpack.modules.search import CriticLookahead

    fit = experiment_script("afterstate_fit")
    cfg = tiny_config(*ZHAO, *CANDIDATES, "agent=categorical", "loss=ppo")
    env = make_env(cfg, batch_size=3, seed=4)
    torch.manual_seed(0)
    actor, critic = make_agent(cfg, env)
    search = CriticLookahead.from_env(env, actor, critic, top_k=4)
    td = env.reset()
    for _ in range(9):
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.step(actor(td))["next"]
    assert not td["done"].any()
    with torch.no_grad():
        logits = actor(td.clone())["logits"]
    chosen, feasible, _, after = search.top_afterstates(td, logits)
    state = env.get_state().repeat_interleave(4)
    items, exists = fit.upcoming_items(env.get_state(), 2)
    cursor = env.get_state()["cursor"]
    assert torch.equal(items[1, 1], env.get_state()["items"][1, cursor[1] + 2]) and exists.all()
    copies = make_env(cfg, batch_size=12, seed=9)
    real = fit.rollout_values(copies, actor, state, chosen.reshape(-1), 0.9, critic, 0)
    swapped = state.clone()
    rows = torch.arange(12)
    after_next = swapped["items"][rows, swapped["cursor"] + 2].clone()
    swapped["items"][rows, swapped["cursor"] + 2] = swapped["items"][rows, swapped["cursor"] + 1]
    swapped["items"][rows, swapped["cursor"] + 1] = after_next
    other = fit.rollout_values(copies, actor, swapped, chosen.reshape(-1), 0.9, critic, 0)
    one = fit.upcoming_values(search, after, items[:, :1].repeat_interleave(4, 0), exists[:, :1].repeat_interleave(4, 0))
    two = fit.upcoming_values(search, after, items.repeat_interleave(4, 0), exists.repeat_interleave(4, 0))
    ok = feasible.reshape(-1)
    assert ok.sum() > 6 and (real[ok] != 0).any()
    assert torch.allclose(one[ok], real[ok], atol=1e-5)
    assert torch.allclose(two[ok], (real[ok] + other[ok]) / 2, atol=1e-5)
    last = env.get_state()
    last["cursor"] = last["length"] - 1
    _, none = fit.upcoming_items(last, 2)
    assert not none.any()
    assert (fit.upcoming_values(search, after[:3], items[:3], none) == 0).all()


def test_centred_values_subtract_each_states_mean_over_its_valid_afterstates():
    centred = experiment_script("afterstate_fit").centred
    values = torch.tensor([[1.0, 2.0, 6.0], [4.0, 9.0, 9.0]])
    valid = torch.tensor([[True, True, True], [True, False, False]])
    assert torch.equal(centred(values, valid), torch.tensor([[-2.0, -1.0, 3.0], [0.0, 0.0, 0.0]]))


def test_the_reports_weights_label_names_each_weights_datasets():
    weights_label = experiment_script("report").weights_label
    assert weights_label({"rs": 0.03, "cut1": 0.1, "cut2": 0.03}) == "0.03 on RS and CUT-2, 0.1 on CUT-1"
    assert weights_label({"rs": 0.03, "cut1": 0.03, "cut2": 0.03}) == "0.03 on RS, CUT-1 and CUT-2"
    assert weights_label({"cut2": 0.1}) == "0.1 on CUT-2"


def test_search_sweep_paired_difference_is_the_mean_difference_and_its_standard_error():
    search_sweep = experiment_script("search_sweep")
    # differences 0.1, 0, 0.1: mean 1/15, sample standard deviation sqrt(1/300), error sqrt(1/900)
    mean, error = search_sweep.paired_difference([0.7, 0.8, 0.9], [0.6, 0.8, 0.8])
    assert mean == pytest.approx(1 / 15) and error == pytest.approx(1 / 30)
    assert search_sweep.paired_difference([0.5, 0.6], [0.5, 0.6]) == (0.0, 0.0)
    with pytest.raises(ValueError, match="same sequences"):
        search_sweep.paired_difference([0.7, 0.8], [0.7])


def test_search_sweep_drops_the_afterstate_results_of_a_refitted_network(tmp_path):
    search_sweep = experiment_script("search_sweep")
    out, agent = tmp_path / "sweep.json", "checkpoints/zhao-cut2.pt"
    search_sweep.record(out, agent, "plain", 0.66, "first")
    search_sweep.record(out, agent, "top 5, afterstate value, actor weight 0.03", 0.67, "first")
    search_sweep.record(out, agent, "top 5, 4 probes, actor weight 0.1", 0.675, "first")
    kept = json.loads(out.read_text())[agent]
    assert list(kept["validation"]) == ["plain", "top 5, 4 probes, actor weight 0.1",
                                        "top 5, afterstate value, actor weight 0.03"]
    search_sweep.record(out, agent, "top 8, afterstate value, actor weight 0.1", 0.668, "second")
    refitted = json.loads(out.read_text())[agent]
    assert refitted["afterstate_sha256"] == "second"
    assert refitted["validation"] == {"plain": 0.66, "top 5, 4 probes, actor weight 0.1": 0.675,
                                      "top 8, afterstate value, actor weight 0.1": 0.668}


def test_train_all_refuses_a_run_reading_an_unfinished_runs_checkpoint(tmp_path):
    child = [*TINY, *ZHAO, "init_from=outputs/runs/parent/best.pt", "collector.total_frames=64"]
    script = (f"import sys; sys.path.insert(0, {str(ROOT / 'experiments')!r}); import pathlib, train_all; "
              f"train_all.ROOT = pathlib.Path({str(tmp_path)!r}); "
              f"train_all.runs = lambda: {{'parent': ['collector.total_frames=64'], 'child': {child!r}}}; "
              "sys.argv = ['train_all', '--only', 'child']; train_all.main()")
    result = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1 and "child reads parent, which is not finished" in result.stderr, result.stderr[-2000:]
    assert not (tmp_path / "outputs" / "runs" / "child").exists()


def test_the_ray_backend_without_ray_is_refused_in_one_line_before_the_run(monkeypatch):
    import importlib.util

    from binpack.train import check_run_options

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(ValueError, match=re.escape("collector.backend=ray needs Ray: install the 'distributed' extra")):
        check_run_options(OmegaConf.create({"collector": {"backend": "ray"}}))
    check_run_options(OmegaConf.create({"collector": {"backend": "local"}}))
