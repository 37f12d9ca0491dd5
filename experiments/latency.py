"""Decision latency of every policy of the report, re-measured in one pass on a quiet machine.

The 2,000-sequence evaluations ran while training runs shared the two cores, which inflates
their latency tails; utilisation does not depend on it. This script measures every entry of
``experiments/results/{paper,paper_search,zhao,zhao2}/summaries.json`` and ``results/agents/*.json`` again
through the harness' own :func:`binpack.evaluate.decision_latency` (batch 1, one CPU thread,
test-file states) and writes ``experiments/results/latency.json``, which
``experiments/report.py`` prefers. Run it with nothing else running.

    python experiments/latency.py [--decisions 300] [--only agents/paper-cut1 ...]

``--only``: re-measure the entries whose key starts with one of these prefixes (e.g. an agent
retrained since), keeping the others' measurements.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"


def entries() -> dict[str, tuple[str, dict, str, dict]]:
    """key -> (policy spec, env config, data file, policy options)."""
    sys.path.insert(0, str(ROOT / "experiments"))
    from evaluate_agents import VARIANTS

    table = {}
    for setting in ("paper", "paper_search", "zhao", "zhao2"):
        path = RESULTS / setting / "summaries.json"
        if path.exists():
            for name, per in json.loads(path.read_text()).items():
                for dataset, summary in per.items():
                    table[f"{setting}/{dataset}/{name}"] = (summary["policy"], summary["env"], summary["data"], {})
    for path in sorted((RESULTS / "agents").glob("*.json")):
        run = json.loads(path.read_text())
        data = f"data/test/{run['dataset']}.npz"
        for variant, result in run["variants"].items():
            # an afterstate search ran on the fitted copy of the checkpoint (its own "checkpoint")
            checkpoint = result.get("checkpoint", run["checkpoint"])
            table[f"agents/{run['run']}/{variant}"] = (checkpoint, run["env"], data, VARIANTS[variant])
    return table


def main() -> None:
    from binpack.envs import PackingEnv
    from binpack.evaluate import load_policy
    from binpack.io import write_atomic
    from binpack.rollout import cpu_model, decision_latency

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=300)
    parser.add_argument("--out", type=Path, default=RESULTS / "latency.json")
    parser.add_argument("--only", nargs="*", help="key prefixes to re-measure (default: every entry)")
    args = parser.parse_args()
    # entries whose policies are gone (the previous agents, results/agents_v1) keep their measurement
    measured = json.loads(args.out.read_text())["latency"] if args.out.exists() else {}
    for key, (spec, env_config, data, options) in entries().items():
        if args.only and not any(key.startswith(prefix) for prefix in args.only):
            continue
        spec_path = ROOT / spec
        if spec.endswith(".pt") and not spec_path.exists():
            print(f"skip {key}: {spec} is not here", flush=True)
            continue
        config = {k: v for k, v in env_config.items() if k != "container"}

        def single_env():
            return PackingEnv(batch_size=1, items=str(ROOT / data), container=env_config["container"], **config)

        policy = load_policy(str(spec_path) if spec.endswith(".pt") else spec, single_env(), options)
        # the host's CPU varies between sessions: each measurement names the one it ran on
        measured[key] = {**decision_latency(policy, single_env, args.decisions), "cpu": cpu_model()}
        print(f"{key:48s} p50 {measured[key]['decision_ms_p50']:6.2f} ms  p99 {measured[key]['decision_ms_p99']:6.2f} ms",
              flush=True)
    machine = {"platform": platform.platform(), "cpus": os.cpu_count(),
               "load_average_1min_before_end": os.getloadavg()[0]}
    if args.only and args.out.exists():  # a partial pass: the header stays the full pass's
        machine = json.loads(args.out.read_text())["machine"]
    result = {"machine": machine, "decisions": args.decisions, "latency": measured}
    write_atomic(args.out, json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
