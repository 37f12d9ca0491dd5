"""Sweeps that log right: every job of a Hydra multirun is its own (offline) wandb run, finished
when the job ends, in one wandb group per sweep, with the job's resolved config as its
hyper-parameters, beside its own checkpoint and CSV logs; through Hydra's basic launcher (all jobs
in one process) and through the submitit launcher in local mode (the SLURM launcher's code path).

wandb writes an offline run's config only into its transaction log,
``<job>/wandb/offline-run-*/run-<id>.wandb``: :func:`wandb_runs` reads those records.
"""

import json
import os
from pathlib import Path

import pytest

from helpers import run_python

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "agent.channels=[8]", "agent.embedding=32", "agent.hidden=32", "agent.critic_hidden=32",
    "agent.diffusion.train_steps=2", "collector.envs=4", "collector.steps=16", "collector.init_frames=64",
    "collector.total_frames=128", "optim.replay_ratio=2.0", "validation.every_frames=128",
    "validation.num_sequences=4", "checkpoint.every_updates=4", "threads=1", "progress_bar=false",
]


def train(cwd: Path, *overrides, timeout=240):
    """``python -m binpack.train`` in ``cwd`` (outputs land there), the source tree importable."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    flags = [o for o in overrides if o.startswith("-")]  # Hydra's -m comes before the overrides
    overrides = [o for o in overrides if not o.startswith("-")]
    return run_python(["-m", "binpack.train", *flags, *TINY, *overrides], cwd=cwd, env=env, timeout=timeout)


def wandb_records(path: Path):
    """The protobuf records of a ``.wandb`` file: a 7-byte header (``:W&B``, magic, version), then a
    LevelDB-style log of 32 KiB blocks whose chunks carry a 7-byte header (crc32, length, type: 1 full,
    2 first, 3 middle, 4 last)."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path} is not a wandb transaction log"
    block, position, pending = 32768, 7, b""
    while position + 7 <= len(data):
        if block - position % block < 7:  # too little room left in a block for a header: padding
            position += block - position % block
            continue
        length, kind = int.from_bytes(data[position + 4:position + 6], "little"), data[position + 6]
        chunk, position = data[position + 7:position + 7 + length], position + 7 + length
        if kind == 0:
            continue
        pending = chunk if kind in (1, 2) else pending + chunk
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            yield record


def wandb_runs(job: Path) -> list[dict]:
    """Each offline wandb run of a job folder: id, group, name, config, logged keys, exit code."""
    runs = []
    for log in sorted(job.glob("wandb/offline-run-*/run-*.wandb")):
        run = {"config": {}, "keys": set(), "exit_code": None}
        for record in wandb_records(log):
            kind = record.WhichOneof("record_type")
            if kind == "run":
                run.update(id=record.run.run_id, group=record.run.run_group, name=record.run.display_name)
                updates = record.run.config.update
            elif kind == "config":
                updates = record.config.update
            else:
                updates = ()
                if kind == "history":
                    run["keys"] |= {item.key or "/".join(item.nested_key) for item in record.history.item}
                elif kind == "exit":
                    run["exit_code"] = record.exit.exit_code
            run["config"].update({item.key: json.loads(item.value_json) for item in updates})
        runs.append(run)
    return runs


def check_sweep(cwd: Path, steps: list[int]) -> list[dict]:
    """The sweep under ``cwd/multirun`` ran one job per value of agent.diffusion.steps, each with its
    own checkpoint, CSV logs and finished wandb run holding its config; all runs in one group."""
    (sweep,) = (cwd / "multirun").iterdir()  # multirun/<timestamp>, the default sweep folder
    runs = []
    for number, value in enumerate(steps):
        job = sweep / str(number)
        for name in ("checkpoint.pt", "final.pt", "progress.json"):
            assert (job / name).exists(), f"{job / name}"
        assert list((job / "logs").rglob("*.csv")), f"no CSV logs in {job}"
        (run,) = wandb_runs(job)  # exactly one wandb run per job
        assert run["config"]["agent"]["diffusion"]["steps"] == value
        assert run["config"]["collector"]["total_frames"] == 128 and "hydra" not in run["config"]
        assert {"loss_actor", "train_utilization", "validation_utilization"} <= run["keys"]
        assert run["exit_code"] == 0 and run["name"] == str(number)
        runs.append(run)
    assert len({run["id"] for run in runs}) == len(steps)
    assert {run["group"] for run in runs} == {sweep.name}
    return runs


@pytest.mark.slow
def test_a_multirun_gives_each_job_its_own_wandb_run_in_one_group(tmp_path):
    result = train(tmp_path, "-m", "agent.diffusion.steps=1,2")
    assert result.returncode == 0, result.stderr[-3000:]
    check_sweep(tmp_path, [1, 2])


@pytest.mark.slow
def test_a_submitit_local_sweep_logs_each_job_in_its_folder(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="the `cluster` extra")
    result = train(tmp_path, "-m", "hydra/launcher=submitit_local", "agent.diffusion.steps=1,2")
    assert result.returncode == 0, result.stderr[-3000:]
    check_sweep(tmp_path, [1, 2])
    (sweep,) = (tmp_path / "multirun").iterdir()
    assert (sweep / ".submitit").is_dir()  # the jobs really went through submitit


@pytest.mark.slow
def test_a_failed_job_is_finished_as_failed_and_the_next_job_logs_to_its_own_run(tmp_path):
    # logger.log_every=0 fails on the first log line (after the wandb run started) with an error
    # Hydra's basic launcher records and goes on from, in the same process
    result = train(tmp_path, "-m", "logger.log_every=0,1", "agent.diffusion.steps=2")
    assert result.returncode != 0 and "ZeroDivisionError" in result.stderr
    (sweep,) = (tmp_path / "multirun").iterdir()
    (failed,), (succeeded,) = wandb_runs(sweep / "0"), wandb_runs(sweep / "1")
    assert (failed["exit_code"], succeeded["exit_code"]) == (1, 0)
    assert failed["id"] != succeeded["id"] and failed["group"] == succeeded["group"] == sweep.name
    assert (failed["config"]["logger"]["log_every"], succeeded["config"]["logger"]["log_every"]) == (0, 1)
    assert "validation_utilization" in succeeded["keys"] and (sweep / "1" / "final.pt").exists()


@pytest.mark.slow
def test_a_single_run_keeps_the_dataset_agent_group(tmp_path):
    run = tmp_path / "run"
    result = train(tmp_path, f"hydra.run.dir={run}", "env=cut1", "agent.diffusion.steps=2")
    assert result.returncode == 0, result.stderr[-3000:]
    (logged,) = wandb_runs(run)
    assert (logged["group"], logged["name"], logged["exit_code"]) == ("cut1-diffusion", "run", 0)
    assert logged["config"]["env"]["dataset"] == "cut1" and (run / "final.pt").exists()
