"""Train every agent of the experiments report (two at a time on this 2-core machine).

Each run is ``python -m binpack.train`` with a committed config, in ``outputs/runs/<name>``;
rerunning resumes unfinished runs from their ``checkpoint.pt`` and skips finished ones.

    python experiments/train_all.py [--only paper-rs zhao-cut1 ...] [--parallel 2]

SIGTERM (or SIGINT) stops the runs after their current batch, each with a checkpoint, and exits
143 (rerun to resume).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
# the env settings (orientations, support) of paper, zhao and zhao2: the comparison app's own
# (conf/compare.yaml), and the same as training overrides
ENV_SETTINGS = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "compare.yaml").settings)
SETTINGS = {name: [f"env.{key}={value}" for key, value in setting.items()] for name, setting in ENV_SETTINGS.items()}
FRAMES = 1_000_000  # about 35 minutes per run with two runs sharing the 2 cores (500 frames/s each)
BUDGET = {"paper-rs": 2_400_000, "paper-cut1": 2_800_000, "paper-cut2": 3_000_000,
          "zhao-rs": 2_000_000, "zhao-cut1": 2_400_000, "zhao-cut2": 2_000_000,
          "categorical-paper-rs": 2_400_000, "paper-rs-seed1": 600_000, "paper-rs-seed2": 600_000,
          "paper-rs-teacher": 600_000, "paper-cut1-teacher": 600_000, "ppo-paper-rs": 500_000,
          "ppo-diffusion-paper-rs": 400_000, "zhao-cut1-ppo-diffusion": 2_000_000,
          "zhao-cut2-ppo-diffusion": 2_000_000, "zhao2-cut1-ppo-diffusion": 2_000_000,
          "zhao2-cut2-ppo-diffusion": 1_400_000, "zhao2-rs-ppo-diffusion": 1_400_000,
          "paper-rs-centre": 600_000, "paper-rs-centre-teacher": 600_000,
          "zhao-cut2-ppo-diffusion-anneal": 2_600_000, "zhao2-rs-ppo-diffusion-restart": 2_200_000,
          "paper-rs-seed1-bf16": 600_000, "paper-rs-seed1-small": 600_000,
          "paper-rs-seed2-small": 600_000, "paper-rs-small": 2_400_000, "paper-rs-seed1-small-ch8": 600_000,
          "paper-rs-seed1-tiny": 600_000, "paper-rs-seed1-small-fast": 600_000,
          "paper-rs-small-long": 4_400_000, "zhao2-cut1-ppo-diffusion-wide": 1_200_000,
          "zhao-cut2-ppo-diffusion-schedule": 2_800_000, "zhao-cut2-ppo-diffusion-anneal-seed1": 2_600_000,
          "zhao2-cut1-ppo-diffusion-transfer": 800_000, "zhao2-cut2-ppo-diffusion-transfer": 600_000,
          "zhao2-rs-ppo-diffusion-transfer": 500_000, "zhao-cut2-ppo-diffusion-finetune": 500_000,
          "zhao2-cut1-ppo-diffusion-transfer-noise": 600_000, "zhao-cut2-ppo-diffusion-finetune-noise": 500_000,
          "zhao2-cut2-ppo-diffusion-transfer-exact": 600_000, "zhao-cut2-ppo-diffusion-finetune-exact": 500_000,
          "zhao2-rs-ppo-diffusion-transfer-exact": 500_000, "zhao2-cut1-ppo-diffusion-transfer-exact": 800_000,
          "zhao-cut2-ppo-diffusion-finetune-full": 600_000, "zhao2-cut1-ppo-diffusion-transfer-epochs8": 800_000,
          "zhao-cut2-ppo-diffusion-finetune-epochs8": 600_000, "zhao2-rs-ppo-diffusion-teacher": 500_000,
          "zhao-cut2-ppo-diffusion-teacher": 500_000, "zhao2-rs-ppo-diffusion-distil": 400_000,
          "zhao-cut2-ppo-diffusion-distil": 400_000, "zhao2-rs-ppo-diffusion-distil10": 300_000,
          "zhao-cut2-ppo-diffusion-distil10": 300_000,
          "zhao2-cut1-ppo-diffusion-critic": 400_000, "zhao2-cut1-ppo-diffusion-critic-greedy": 400_000,
          "zhao2-cut1-ppo-diffusion-transfer-long": 1_200_000, "paper-rs-seed1-chain2": 600_000,
          "paper-rs-seed2-chain2": 600_000, "paper-rs-seed1-chain2-lr": 600_000, "paper-rs-seed1-chain2-anneal": 600_000,
          "paper-rs-seed1-chain2-act2": 600_000, "paper-rs-seed2-chain2-act2": 600_000,
          "paper-rs-chain2": 2_400_000, "paper-rs-chain2-act2": 2_400_000, "paper-rs-chain2-act2-long": 4_400_000}
# more seeds of a run: "<run>-seed<k>", the run's overrides and budget with seed=k (the PPO actors:
# diffusion ahead of categorical by 1.2 test points with seed 0)
SEEDED = {"ppo-paper-rs": (1, 2), "ppo-diffusion-paper-rs": (1, 2)}
BUDGET.update({f"{run}-seed{seed}": BUDGET[run] for run, seeds in SEEDED.items() for seed in seeds})


# runs that go on from another run's last checkpoint (their folder starts as a copy of the
# parent's), with the parent's overrides and a longer budget, plus their own
FORKS = {"zhao-cut2-ppo-diffusion-anneal": ("zhao-cut2-ppo-diffusion", ["optim.anneal_from_frames=2000000"]),
         # RS was still rising when its rates reached 0: a warm restart, annealed again over 800,000 frames
         "zhao2-rs-ppo-diffusion-restart": ("zhao2-rs-ppo-diffusion", ["optim.anneal_from_frames=1400000"]),
         # scale_small continued to the frames it sees in the wall time of the shipped run's 2.4M
         "paper-rs-small-long": ("paper-rs-small", []),
         # the 2-step chain acting with it, likewise to the frames of the shipped run's wall time
         # (1.84 times its frames per second in profiling, as scale_small's 1.87)
         "paper-rs-chain2-act2-long": ("paper-rs-chain2-act2", [])}
# the frame from which a run's learning rates decay linearly to 0 at its budget
ANNEAL_FROM = {"zhao2-rs-ppo-diffusion": 1_000_000, "zhao2-cut1-ppo-diffusion": 1_581_056,
               "zhao2-cut2-ppo-diffusion": 1_000_000}


def runs() -> dict[str, list[str]]:
    """Every run of the report, in the order they are trained (the shipped agents first)."""
    table = {}
    diffusion = ["+experiment=scale_diffusion", "agent=diffusion"]
    for setting in ("paper", "zhao"):
        for dataset in ("rs", "cut1", "cut2"):
            table[f"{setting}-{dataset}"] = [*diffusion, f"env={dataset}", *SETTINGS[setting]]
    table["categorical-paper-rs"] = ["+experiment=scale", "agent=categorical", "env=rs", *SETTINGS["paper"]]
    for seed in (1, 2):
        table[f"paper-rs-seed{seed}"] = [*diffusion, "env=rs", *SETTINGS["paper"], f"seed={seed}"]
    # the learner in bfloat16, against paper-rs-seed1 (same seed, float32)
    table["paper-rs-seed1-bf16"] = [*table["paper-rs-seed1"], "precision=bfloat16"]
    # less compute per frame (conf/experiment/scale_small.yaml), against paper-rs-seed1/-seed2 and
    # paper-rs from the same seeds
    small = ["+experiment=scale_small", "agent=diffusion", "env=rs", *SETTINGS["paper"]]
    table["paper-rs-small"] = small
    for seed in (1, 2):
        table[f"paper-rs-seed{seed}-small"] = [*small, f"seed={seed}"]
    # smaller still: encoder widths (8, 16) instead of (16, 32); also a 64-wide state embedding
    table["paper-rs-seed1-small-ch8"] = [*small, "seed=1", "agent.channels=[8,16]"]
    table["paper-rs-seed1-tiny"] = [*small, "seed=1", "agent.channels=[8,16]", "agent.embedding=64"]
    # the same networks, fewer and larger steps: 512 envs per batch, batch 1024 (the same replay ratio)
    table["paper-rs-seed1-small-fast"] = [*small, "seed=1", "collector.envs=512", "optim.batch_size=1024"]
    # what made scale_small fast (benchmarks/results/profile-small-k64.json): its 2-step training chain
    # and batch 512 alone, with the tuned 64 candidates and critic width
    for seed in (1, 2):
        table[f"paper-rs-seed{seed}-chain2"] = [*table[f"paper-rs-seed{seed}"], "agent.diffusion.train_steps=2",
                                                "optim.batch_size=512"]
    # keeping that chain's early learning: a third of the actor's learning rate, or every rate
    # decaying linearly from 200,000 frames, where the chain2 runs validated best
    table["paper-rs-seed1-chain2-lr"] = [*table["paper-rs-seed1-chain2"], "optim.actor_lr=1.0e-4"]
    table["paper-rs-seed1-chain2-anneal"] = [*table["paper-rs-seed1-chain2"], "optim.anneal_from_frames=200000"]
    # or acting with the chain it is trained through (2 DDIM steps, not 5)
    for seed in (1, 2):
        table[f"paper-rs-seed{seed}-chain2-act2"] = [*table[f"paper-rs-seed{seed}-chain2"],
                                                     "agent.diffusion.sample_steps=2"]
    # the 2-step chain over the shipped run's 2.4M frames, from its seed: whether it recovers from
    # its fall as the shipped configuration recovers from its early dip
    table["paper-rs-chain2"] = [*table["paper-rs"], "agent.diffusion.train_steps=2", "optim.batch_size=512"]
    table["paper-rs-chain2-act2"] = [*table["paper-rs-chain2"], "agent.diffusion.sample_steps=2"]
    table["ppo-paper-rs"] = ["+experiment=scale_ppo", "agent=categorical", "env=rs", *SETTINGS["paper"]]
    for dataset in ("rs", "cut1", "cut2"):
        table[f"zhao2-{dataset}"] = [*diffusion, f"env={dataset}", *SETTINGS["zhao2"]]
    # the ablation: the search teacher from 500,000 frames on
    for dataset in ("rs", "cut1"):
        table[f"paper-{dataset}-teacher"] = [*diffusion, f"env={dataset}", *SETTINGS["paper"], "loss.teacher_weight=1"]
    # the teacher again, unable to saturate the chain: the chain centred before its clip, and a
    # label stops pulling at probability 0.5; beside it the centred chain alone
    centred = [*diffusion, "env=rs", *SETTINGS["paper"], "agent.diffusion.centre=true"]
    table["paper-rs-centre"] = centred
    table["paper-rs-centre-teacher"] = [*centred, "loss.teacher_weight=1", "loss.teacher_confidence=0.5",
                                        "loss.teacher.start_frames=300000"]
    # PPO with the paper's actor: the diffusion chain (DDIM 5), its noise stored with each
    # transition so the log-probability of a stored action is exact
    table["ppo-diffusion-paper-rs"] = ["+experiment=scale_ppo_diffusion", "agent=diffusion", "env=rs", *SETTINGS["paper"]]
    for name, seeds in SEEDED.items():
        for seed in seeds:
            table[f"{name}-seed{seed}"] = [*table[name], f"seed={seed}"]
    # the Zhao CUT gap, each against zhao-cut1's first 1,000,000 frames: on-policy (PPO, the
    # categorical actor: Zhao et al. trained on-policy); the critic alone for the first 300,000
    # frames (the actor stays the soft best fit of its prior meanwhile)
    zhao_cut1 = ["env=cut1", *SETTINGS["zhao"]]
    table["zhao-cut1-ppo"] = ["+experiment=scale_ppo", "agent=categorical", *zhao_cut1]
    table["zhao-cut1-critic-first"] = [*diffusion, *zhao_cut1, "optim.actor_start_frames=300000"]
    # the same gap with the paper's actor under PPO (the diffusion chain, as ppo-diffusion-paper-rs),
    # with 1 and 2 orientations
    for setting, datasets in (("zhao", ("cut1", "cut2")), ("zhao2", ("rs", "cut1", "cut2"))):
        for dataset in datasets:
            table[f"{setting}-{dataset}-ppo-diffusion"] = ["+experiment=scale_ppo_diffusion", "agent=diffusion",
                                                           f"env={dataset}", *SETTINGS[setting]]
    # the 2-orientation CUT-1 gap against the actor's width: encoder, denoiser and critic twice as
    # wide as scale.yaml's (about 160 frames/s on one thread: 1.2M frames in about 2 hours), the rates
    # annealed over the last 400,000 frames
    table["zhao2-cut1-ppo-diffusion-wide"] = [*table["zhao2-cut1-ppo-diffusion"], "agent.channels=[32,64]",
                                              "agent.embedding=256", "agent.hidden=64", "agent.critic_hidden=128",
                                              "optim.anneal_from_frames=800000"]
    # the Zhao CUT-2 gap with a fresh run: the rates annealed from 400,000 frames on instead of after
    # a plateau at constant rates (zhao-cut2-ppo-diffusion-anneal), the learner in bfloat16 (459
    # frames/s on one thread: 2.8M frames in 102 minutes)
    table["zhao-cut2-ppo-diffusion-schedule"] = [*table["zhao-cut2-ppo-diffusion"], "optim.anneal_from_frames=400000",
                                                 "precision=bfloat16"]
    # the shipped CUT-2 recipe (constant rates to 2.0M frames, annealed to 0 at 2.6M) in one run with
    # another seed: is its 0.9-point gap noise?
    table["zhao-cut2-ppo-diffusion-anneal-seed1"] = [*table["zhao-cut2-ppo-diffusion"], "seed=1",
                                                     "optim.anneal_from_frames=2000000"]
    # 2 orientations fine-tuned from the shipped 1-orientation PPO agents (init_from: their actor
    # and critic, fresh optimisers), the rates annealed to 0 over the whole run: before any of it
    # they validate at 73.8 / 70.6 % with 2 orientations on CUT-1 / CUT-2, and the CUT-2 agent at
    # 59.0 % on RS (there is no 1-orientation PPO agent of RS)
    for dataset, source in (("cut1", "zhao-cut1"), ("cut2", "zhao-cut2"), ("rs", "zhao-cut2")):
        table[f"zhao2-{dataset}-ppo-diffusion-transfer"] = [
            "+experiment=scale_ppo_diffusion", "agent=diffusion", f"env={dataset}", *SETTINGS["zhao2"],
            f"init_from=checkpoints/{source}.pt", "optim.anneal_from_frames=0"]
    # the shipped 1-orientation CUT-2 agent trained on in its own setting at a third of the rates
    # (with 2 orientations the full rates first lost 1 point of validation), annealed to 0
    table["zhao-cut2-ppo-diffusion-finetune"] = [
        "+experiment=scale_ppo_diffusion", "agent=diffusion", "env=cut2", *SETTINGS["zhao"],
        "init_from=checkpoints/zhao-cut2.pt", "optim.anneal_from_frames=0", "optim.actor_lr=1.0e-4",
        "optim.critic_lr=1.7e-4"]
    # the PPO diffusion runs above acted with one noise draw per env in their first batch and the
    # noise-free chain after it (a TorchRL collector dropped chain_noise): a fine-tuned chain began
    # at a KL of about 2. Two fine-tunings again with exact ratios from the first batch, checkpoints
    # chosen on 1,000 validation sequences: "-noise" acting with the chain's noise (stopped at 246k
    # and 238k frames, after a 200k validation 2.5 and 1.6 points down), "-exact" noise-free as
    # scale_ppo_diffusion now
    for name in ("zhao2-cut1-ppo-diffusion-transfer", "zhao-cut2-ppo-diffusion-finetune"):
        table[f"{name}-noise"] = [*table[name], "validation.num_sequences=1000", "agent.diffusion.acting_noise=1.0"]
    for name in ("zhao2-cut2-ppo-diffusion-transfer", "zhao-cut2-ppo-diffusion-finetune", "zhao2-rs-ppo-diffusion-transfer",
                 "zhao2-cut1-ppo-diffusion-transfer"):
        table[f"{name}-exact"] = [*table[name], "validation.num_sequences=1000"]
    # the shipped CUT-2 agent fine-tuned at the configured rates: the third of them was chosen after
    # the 2-orientation transfer lost a point at its first batch, which was the chain-noise bug
    table["zhao-cut2-ppo-diffusion-finetune-full"] = [
        *(o for o in table["zhao-cut2-ppo-diffusion-finetune"] if not o.startswith(("optim.actor_lr", "optim.critic_lr"))),
        "validation.num_sequences=1000"]
    # twice the PPO epochs per collected batch (8 passes of 1,024-transition minibatches over 8,192 frames)
    table["zhao2-cut1-ppo-diffusion-transfer-epochs8"] = [*table["zhao2-cut1-ppo-diffusion-transfer-exact"], "loss.epochs=8"]
    table["zhao-cut2-ppo-diffusion-finetune-epochs8"] = [*table["zhao-cut2-ppo-diffusion-finetune-full"], "loss.epochs=8"]
    # the exact-ratio CUT-1 transfer over 1.5 times its frames, the rates annealed over all of them (its
    # validation still rose when the 800,000-frame run's rates ran out): 74.1 % at the end, no gain
    table["zhao2-cut1-ppo-diffusion-transfer-long"] = [*table["zhao2-cut1-ppo-diffusion-transfer-exact"]]
    # the shipped 2-orientation CUT-1 agent's critic trained on alone, its actor frozen (actor_lr 0),
    # for the search's values: the frozen actor validates alike at both ends and nowhere between (the
    # weighted probe search on either critic did not gain: experiments/README.md, "What was tried")
    critic_only = {"init_from": "checkpoints/zhao2-cut1.pt", "optim.actor_lr": "0.0",
                   "validation.every_frames": "1000000000"}
    table["zhao2-cut1-ppo-diffusion-critic"] = [
        *(o for o in table["zhao2-cut1-ppo-diffusion-transfer-epochs8"] if o.split("=")[0] not in critic_only),
        *(f"{key}={value}" for key, value in critic_only.items())]
    # the same critic trained for the greedy actor the search continues with: the collector acts with
    # the likeliest action, so GAE's targets are the deterministic policy's values
    table["zhao2-cut1-ppo-diffusion-critic-greedy"] = [*table["zhao2-cut1-ppo-diffusion-critic"],
                                                       "collector.exploration=deterministic"]
    # expert iteration on-policy: two PPO agents fine-tuned towards the weighted critic search on
    # their own networks (the setting and actor weight each chose on validation, "Search") labelling a
    # quarter of each batch, the cross-entropy hinged at probability 0.5, at a third of the rates
    # annealed to 0 (both stopped, their validation falling: at 311k and 213k frames)
    teacher = ["validation.every_frames=100000", "validation.num_sequences=1000", "loss.teacher_weight=1.0",
               "loss.teacher_confidence=0.5", "loss.teacher.start_frames=0"]
    table["zhao2-rs-ppo-diffusion-teacher"] = [
        "+experiment=scale_ppo_diffusion", "agent=diffusion", "env=rs", *SETTINGS["zhao2"],
        "init_from=outputs/runs/zhao2-rs-ppo-diffusion-transfer/best.pt", "optim.anneal_from_frames=0",
        "optim.actor_lr=1.0e-4", "optim.critic_lr=1.7e-4", *teacher, "loss.teacher.top_k=5", "loss.teacher.samples=4",
        "loss.teacher.actor_weight=0.03"]
    table["zhao-cut2-ppo-diffusion-teacher"] = [*table["zhao-cut2-ppo-diffusion-finetune"], *teacher,
                                                "loss.teacher.top_k=3", "loss.teacher.samples=2",
                                                "loss.teacher.actor_weight=0.1"]
    # distillation instead: the teacher is the starting agent's search, fixed (loss.teacher.policy),
    # half of each batch labelled, the cross-entropy hinged at probability 0.9 (both stopped, flat, at
    # 139k / 270k frames); "-distil10" at 10 times the weight (the search and the actor disagree on
    # about a tenth of the states, so the term pulls on a twentieth of each minibatch; stopped, lower, at
    # 123k / 115k frames)
    for name, source in (("zhao2-rs-ppo-diffusion", "outputs/runs/zhao2-rs-ppo-diffusion-transfer/best.pt"),
                         ("zhao-cut2-ppo-diffusion", "checkpoints/zhao-cut2.pt")):
        table[f"{name}-distil"] = [*(o for o in table[f"{name}-teacher"] if not o.startswith("loss.teacher_confidence")),
                                   f"loss.teacher.policy={source}", "loss.teacher.fraction=0.5",
                                   "loss.teacher_confidence=0.9"]
        table[f"{name}-distil10"] = [*table[f"{name}-distil"], "loss.teacher_weight=10.0"]
    # the 2-orientation PPO runs, continued with learning rates annealed to 0 over their last frames
    # (zhao2-cut1 from the checkpoint it was resumed from)
    for name, start in ANNEAL_FROM.items():
        table[name].append(f"optim.anneal_from_frames={start}")
    for name, (parent, extra) in FORKS.items():  # the fork's own values replace the parent's
        replaced = {override.split("=")[0] for override in extra}
        table[name] = [*(o for o in table[parent] if o.split("=")[0] not in replaced), *extra]
    return {name: [*overrides, f"collector.total_frames={BUDGET.get(name, FRAMES)}"] for name, overrides in table.items()}


def source_runs(overrides: list[str]) -> list[str]:
    """The runs of this table whose checkpoints a run's overrides read (``init_from`` or
    ``loss.teacher.policy`` under ``outputs/runs/<run>/``)."""
    reads = [o.split("=", 1)[1] for o in overrides if o.startswith(("init_from=", "loss.teacher.policy="))]
    return [Path(path).parts[2] for path in reads if Path(path).parts[:2] == ("outputs", "runs")]


def fork(name: str) -> None:
    """A fork's folder, before its first start: the finished parent's checkpoints and CSV logs
    (copied under a temporary name first, so an interrupted copy is redone)."""
    run_dir, parent = ROOT / "outputs" / "runs" / name, ROOT / "outputs" / "runs" / FORKS[name][0]
    if run_dir.exists():
        return
    partial = run_dir.with_name(f".{name}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    shutil.copytree(parent, partial, ignore=shutil.ignore_patterns("wandb", "final.pt", "progress.json", ".*"))
    partial.rename(run_dir)


def command(name: str, overrides: list[str]) -> list[str]:
    """The run's command line: the report's defaults first, so a run's own overrides replace them
    (Hydra keeps the last value of a key)."""
    return [sys.executable, "-m", "binpack.train", "threads=1", "progress_bar=false", "validation.every_frames=200000",
            "validation.num_sequences=200", *overrides, f"logger.group={name}", f"hydra.run.dir=outputs/runs/{name}"]


def finished(name: str, overrides: list[str]) -> bool:
    """A run is done once its progress.json reports its configured frames (a larger budget resumes it)."""
    path = ROOT / "outputs" / "runs" / name / "progress.json"
    frames = int(next(o for o in overrides if o.startswith("collector.total_frames=")).split("=")[1])
    return path.exists() and json.loads(path.read_text())["frames"] >= frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*")
    parser.add_argument("--parallel", type=int, default=2)
    args = parser.parse_args()
    table = runs()
    queue = [(name, overrides) for name, overrides in table.items() if not args.only or name in args.only]
    queue = [(n, o) for n, o in queue if not finished(n, o)]
    for name, overrides in queue:  # a fork, or a run reading another's best.pt, needs that run finished or queued
        for parent in ([FORKS[name][0]] if name in FORKS else []) + source_runs(overrides):
            if not finished(parent, table[parent]) and parent not in [n for n, _ in queue]:
                raise SystemExit(f"train_all: {name} reads {parent}, which is not finished; add --only {parent}")
    running: list[tuple[str, subprocess.Popen]] = []
    stop = threading.Event()  # set by SIGTERM (or SIGINT, unless ignored): no new runs, the running ones stopped
    for signum in (signal.SIGTERM, signal.SIGINT):
        if signal.getsignal(signum) is not signal.SIG_IGN:
            signal.signal(signum, lambda *_: stop.set())
    stopped: set[str] = set()
    while (queue and not stop.is_set()) or running:
        while len(running) < args.parallel and not stop.is_set():
            ready = [(n, o) for n, o in queue if n not in FORKS or finished(FORKS[n][0], table[FORKS[n][0]])]
            if not ready:
                break
            name, overrides = ready[0]
            queue.remove((name, overrides))
            if name in FORKS:
                fork(name)
            (ROOT / "outputs" / "runs").mkdir(parents=True, exist_ok=True)
            log = open(ROOT / "outputs" / "runs" / f"{name}.log", "a")
            env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
            # its own session: a signal to this process group reaches the runs only through here
            running.append((name, subprocess.Popen(command(name, overrides), cwd=ROOT, stdout=log, stderr=log,
                                                   env={**os.environ, **env}, start_new_session=True)))
            print(f"started {name}", flush=True)
        if queue and not running and not stop.is_set():
            raise SystemExit(f"train_all: {', '.join(n for n, _ in queue)} wait for parents that did not finish")
        if stop.is_set():  # each run checkpoints its batch and exits 143
            for name, process in running:
                if name not in stopped:
                    process.send_signal(signal.SIGTERM)
                    stopped.add(name)
            time.sleep(1)
        else:
            stop.wait(10)
        for name, process in list(running):
            if process.poll() is not None:
                running.remove((name, process))
                print(f"finished {name} (exit {process.returncode})", flush=True)
    if stop.is_set():
        print("train_all: stopped; rerun the same command to resume", flush=True)
        raise SystemExit(128 + signal.SIGTERM)


if __name__ == "__main__":
    main()
