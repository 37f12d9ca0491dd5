"""Decision latency of the PPO agents' critic search (``CriticLookahead``, V backup) per setting.

Batch 1, one CPU thread, states of the agents' own test-file episodes, through the harness'
:func:`binpack.rollout.decision_latency`: the agent acting alone and with the search at each
(top_k, probes) of ``SETTINGS`` (the actor weight does not change the work). ``--baseline``
names a checkout of earlier code (``git worktree add /tmp/base <rev>``): each measurement runs
in a fresh process on one code tree, the trees alternating round by round, so the two are
compared on the same machine in the same minutes (this one's speed varies by tens of percent
between hours). Run it with nothing else running.

    python benchmarks/bench_search.py [--baseline /tmp/base] [--rounds 3] --out benchmarks/results/search.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the shipped PPO agents (1 orientation), and the 2-orientation fine-tunings when their run folders are here
AGENTS = ["checkpoints/zhao-cut2.pt", "checkpoints/zhao-cut1.pt",
          "outputs/runs/zhao2-cut2-ppo-diffusion-transfer-exact/best.pt"]
SETTINGS = [None, (3, 2), (3, 4), (5, 4)]  # (top_k, probes); None: the agent alone

MEASURE = """
import json, sys
import binpack
from binpack.compare import env_preset
from binpack.config import env_kwargs
from binpack.envs import PackingEnv
from binpack.evaluate import load_policy, trained_env
from binpack.checkpoint import load_checkpoint
from binpack.rollout import decision_latency

checkpoint, setting, decisions = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
preset = env_preset(load_checkpoint(checkpoint)["config"]["env"]["dataset"])
config = trained_env(env_kwargs(preset), checkpoint)
make_env = lambda: PackingEnv(batch_size=1, items=preset["test_file"], **config)
options = {"search": {"top_k": setting[0], "samples": setting[1], "actor_weight": 0.1}} if setting else {}
result = decision_latency(load_policy(checkpoint, make_env(), options), make_env, decisions)
print(json.dumps({**result, "package": binpack.__file__}))
"""


def measure(tree: Path, checkpoint: Path, setting, decisions: int) -> dict:
    # run in the tree (``python -c`` puts the working directory first on the path): its package
    # is the one imported, its data files the ones read
    environment = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", MEASURE, str(checkpoint), json.dumps(setting), str(decisions)],
                          cwd=tree, env=environment, capture_output=True, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"measuring {checkpoint} {setting} on {tree} failed:\n{done.stderr[-2000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not Path(result.pop("package")).resolve().is_relative_to(tree):
        raise SystemExit(f"{tree}: the measurement imported another binpack")
    return result


def main() -> None:
    from binpack.io import write_atomic
    from binpack.rollout import cpu_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="a checkout of earlier code to compare against")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--decisions", type=int, default=300)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "search.json")
    args = parser.parse_args()
    trees = {"current": ROOT} | ({"baseline": args.baseline.resolve()} if args.baseline else {})
    agents = [ROOT / agent for agent in AGENTS if (ROOT / agent).exists()]
    samples: dict[tuple, list[dict]] = {}
    for round_ in range(args.rounds):
        for agent in agents:
            for setting in SETTINGS:
                for name, tree in (trees.items() if round_ % 2 == 0 else reversed(trees.items())):
                    result = measure(tree, agent, setting, args.decisions)
                    samples.setdefault((name, str(agent.relative_to(ROOT)), setting), []).append(result)
                    print(f"round {round_} {name:8s} {agent.relative_to(ROOT)} {setting}: p50 "
                          f"{result['decision_ms_p50']:.2f} p99 {result['decision_ms_p99']:.2f} ms", flush=True)
    rows = [{"tree": name, "agent": agent, "setting": "alone" if setting is None else
             {"top_k": setting[0], "probes": setting[1]},
             "decision_ms_p50": statistics.median(r["decision_ms_p50"] for r in results),
             "decision_ms_p99": statistics.median(r["decision_ms_p99"] for r in results),
             "decision_ms_p99_max": max(r["decision_ms_p99"] for r in results), "rounds": len(results)}
            for (name, agent, setting), results in samples.items()]
    payload = {"machine": {"cpu": cpu_model(), "python": platform.python_version()}, "decisions": args.decisions,
               "baseline": str(args.baseline) if args.baseline else None, "rows": rows}
    write_atomic(args.out, json.dumps(payload, indent=2) + "\n")


if __name__ == "__main__":
    main()
