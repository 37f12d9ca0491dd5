"""Decision-time critic search for the PPO agents: how many candidates, how many probe items?

The PPO agents' critic is a state value V (GAE's), so their search
(:class:`binpack.modules.search.CriticLookahead`) values each of the actor's ``top_k``
candidates by reward + gamma x the mean over ``samples`` probe items of V of the afterstate
with that item, plus ``actor_weight`` x the actor's log-probability of the candidate. Each
agent is validated on 1,000 generated sequences of its dataset (seed 7777, as
``validation.num_sequences=1000``; never the test files) acting plainly and with each search
setting of ``SETTINGS``. Results go to ``results/search_sweep.json``; a setting is chosen for
the test files (``experiments/evaluate_agents.py``) from these numbers alone.

    python experiments/search_sweep.py [--only checkpoints/zhao2-rs.pt ...] [--rerun] [--afterstate-only]
        [--settings plain "top 5, 4 probes, actor weight 0.1" ...] [--copy outputs/afterstate/tried.pt [--paired]]

An agent's settings already in the results file (validated on as many sequences) are kept, not
run again (a sweep stopped midway resumes), unless ``--rerun``. The settings whose ``samples`` is
``AFTERSTATE`` value the afterstates with the agent's fitted afterstate value network instead of
probe items (the copy ``experiments/afterstate_fit.py`` writes: ``checkpoints/afterstate/`` for a
shipped agent); they are skipped for an agent without one.

``--copy`` validates a tried copy of one agent's checkpoint instead (another afterstate network,
or a critic trained on), printed and not recorded: the afterstate settings by default, any with
``--settings``. With ``--paired`` each setting is also validated on the agent itself, and the
printout adds the mean per-sequence difference with its standard error: two searches on the same
1,000 sequences differ by less than their own standard errors suggest, and this says by how much.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
# run (outputs/runs/<run>/best.pt) or shipped checkpoint -> (dataset, orientations)
# (the first two runs' best.pt are gone with an earlier session's outputs/: their rows stay in the
# results file; the shipped zhao2-* agents are the exact-ratio fine-tunings of RS and CUT-2 and the
# 8-epoch CUT-1 one, trained again: the CUT-2 and CUT-1 ones are the second and third runs here, the
# RS one not the first, from before the noise fix)
AGENTS = {"zhao2-rs-ppo-diffusion-transfer": ("rs", 2), "zhao2-cut2-ppo-diffusion-transfer-exact": ("cut2", 2),
          "zhao2-cut1-ppo-diffusion-transfer-epochs8": ("cut1", 2), "checkpoints/zhao-cut2.pt": ("cut2", 1),
          "checkpoints/zhao-cut1.pt": ("cut1", 1), "checkpoints/zhao2-rs.pt": ("rs", 2),
          "checkpoints/zhao2-cut2.pt": ("cut2", 2), "checkpoints/zhao2-cut1.pt": ("cut1", 2)}
# (top_k, samples, actor_weight); None: the plain policy
# (top 3, 2 or 4 probes: the smaller searches, for the 10 ms decision budget on slower CPUs)
SETTINGS = [None, (3, 4, 0.0), (5, 4, 0.0), (8, 4, 0.0), (5, 4, 0.03), (5, 4, 0.1), (5, 4, 0.3),
            (3, 4, 0.03), (3, 4, 0.1), (3, 4, 0.3), (3, 2, 0.03), (3, 2, 0.1), (3, 2, 0.3),
            (5, 4, 0.05), (5, 4, 0.15), (5, 4, 0.2),  # finer weights, run for the 2-orientation CUT-1 agent only
            (5, 8, 0.05), (5, 8, 0.1),  # more probes, the same
            (8, 4, 0.05), (8, 4, 0.1)]  # more candidates, the same
AFTERSTATE = "afterstate"  # in place of a number of probes: the fitted afterstate value network
SETTINGS += [(top_k, AFTERSTATE, weight) for top_k in (5, 8) for weight in (0.03, 0.1, 0.3)]
SETTINGS += [(5, AFTERSTATE, 0.01), (5, AFTERSTATE, 0.0)]  # below the smallest weight, which validated best
SEQUENCES = 1000


def checkpoint_of(agent: str, afterstate: bool = False) -> Path:
    """The agent's checkpoint; with ``afterstate``, its copy with the fitted network."""
    from afterstate_fit import afterstate_path

    path = ROOT / agent if agent.endswith(".pt") else ROOT / "outputs" / "runs" / agent / "best.pt"
    return afterstate_path(path) if afterstate else path


def uses_afterstate(setting) -> bool:
    return setting is not None and setting[1] == AFTERSTATE


def label_of(setting) -> str:
    top_k, samples, actor_weight = setting
    valued = "afterstate value" if samples == AFTERSTATE else f"{samples} probes"
    return f"top {top_k}, {valued}" + (f", actor weight {actor_weight:g}" if actor_weight else "")


def search_options(setting) -> dict | None:
    """``policy_options.search`` of a setting (None: the plain policy)."""
    if setting is None:
        return None
    top_k, samples, actor_weight = setting
    if samples == AFTERSTATE:
        return {"top_k": top_k, "afterstate": True, "actor_weight": actor_weight}
    return {"top_k": top_k, "samples": samples, "actor_weight": actor_weight}


def validation(agent: str, setting, copy: Path | None = None) -> float:
    """The agent's validation with ``setting``, on ``copy`` (a tried copy of its checkpoint)
    when given."""
    utilizations = sequence_utilizations(agent, setting, copy)
    return sum(utilizations) / len(utilizations)


def sequence_utilizations(agent: str, setting, copy: Path | None = None) -> list[float]:
    """Each validation sequence's utilisation, in sequence order (:func:`validation`)."""
    from common import validation_env

    from binpack.checkpoint import policy_from_checkpoint
    from binpack.rollout import run_episodes

    dataset, orientations = AGENTS[agent]
    env = validation_env(dataset, orientations, "zhao", batch_size=250)
    path = copy if copy is not None else checkpoint_of(agent, uses_afterstate(setting))
    policy = policy_from_checkpoint(path, env, search=search_options(setting))
    records, _ = run_episodes(policy, env, SEQUENCES, progress=False)
    return [r.utilization for r in records]


def paired_difference(tried: list[float], base: list[float]) -> tuple[float, float]:
    """The mean of ``tried - base`` over the same sequences and its standard error.

    >>> [round(value, 4) for value in paired_difference([0.7, 0.8, 0.9], [0.6, 0.8, 0.8])]
    [0.0667, 0.0333]
    """
    if len(tried) != len(base) or len(tried) < 2:
        raise ValueError(f"a paired difference needs two runs of the same sequences (got {len(tried)} and {len(base)})")
    differences = torch.tensor(tried, dtype=torch.float64) - torch.tensor(base, dtype=torch.float64)
    return float(differences.mean()), float(differences.std() / len(differences) ** 0.5)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", choices=list(AGENTS))
    parser.add_argument("--rerun", action="store_true", help="validate every setting again")
    parser.add_argument("--afterstate-only", action="store_true", help="only the afterstate-value settings")
    parser.add_argument("--settings", nargs="*", choices=["plain", *(label_of(s) for s in SETTINGS if s)],
                        help="only these settings (default: all)")
    parser.add_argument("--copy", type=Path, help="validate the one --only agent's afterstate settings (any with "
                        "--settings) on this copy of its checkpoint (tried, not shipped); printed, not recorded")
    parser.add_argument("--paired", action="store_true", help="with --copy: also validate the agent itself and print "
                        "the per-sequence difference with its standard error")
    args = parser.parse_args()
    torch.set_num_threads(1)
    out = ROOT / "experiments" / "results" / "search_sweep.json"
    if args.paired and args.copy is None:
        raise SystemExit("--paired compares a --copy with its agent: name the copy")
    if args.copy is not None:
        if not args.only or len(args.only) != 1:
            raise SystemExit("--copy needs exactly one --only agent")
        validate_copy(args.only[0], args.copy, args.settings, args.paired)
        return
    for agent in args.only or AGENTS:
        if not checkpoint_of(agent).exists():
            message = f"{checkpoint_of(agent)} is missing: train the run first (experiments/train_all.py)"
            if args.only:
                raise SystemExit(message)
            print(f"skip {agent}: {message}", flush=True)
            continue
        earlier = json.loads(out.read_text()).get(agent, {}) if out.exists() else {}
        # resume only what was validated the same way
        same = not args.rerun and earlier.get("sequences") == SEQUENCES
        done = set(earlier.get("validation", {})) if same else set()
        fitted = afterstate_digest(agent)
        if fitted != earlier.get("afterstate_sha256"):  # refitted (or gone): its settings are validated again
            done = {label for label in done if AFTERSTATE not in label}
        for setting in SETTINGS:
            if args.afterstate_only and not uses_afterstate(setting):
                continue
            label = "plain" if setting is None else label_of(setting)
            if args.settings is not None and label not in args.settings:
                continue
            if label not in done and checkpoint_of(agent, uses_afterstate(setting)).exists():
                value = validation(agent, setting)
                print(f"{agent} {label}: {100 * value:.2f}%", flush=True)
                record(out, agent, label, value, fitted)


def validate_copy(agent: str, copy: Path, labels: list[str] | None, paired: bool) -> None:
    """Prints the validation of ``copy`` with each setting of ``labels`` (default: the afterstate
    ones), and with ``paired`` its per-sequence difference from the agent's own."""
    for setting in SETTINGS:
        label = "plain" if setting is None else label_of(setting)
        wanted = label in labels if labels is not None else uses_afterstate(setting)
        if not wanted:
            continue
        tried = sequence_utilizations(agent, setting, copy)
        line = f"{copy} {label}: {100 * sum(tried) / len(tried):.2f}%"
        if paired:
            base = sequence_utilizations(agent, setting)
            mean, error = paired_difference(tried, base)
            line += (f" (the agent's own {100 * sum(base) / len(base):.2f}%; paired difference "
                     f"{100 * mean:+.2f} +- {100 * error:.2f} over {len(tried)} sequences)")
        print(line, flush=True)


def afterstate_digest(agent: str) -> str | None:
    """SHA-256 of the agent's fitted afterstate copy (None without one)."""
    from binpack.evaluate import file_sha256

    path = checkpoint_of(agent, afterstate=True)
    return file_sha256(path) if path.exists() else None


def record(out: Path, agent: str, label: str, value: float, afterstate_sha256: str | None) -> None:
    """Adds one validation to the results file (several processes may sweep different agents:
    merged with what the file holds now, under a lock); the afterstate settings' results are
    those of the fitted network ``afterstate_sha256`` (a refit drops the others')."""
    from binpack.io import write_atomic

    with open(Path(tempfile.gettempdir()) / "binpack-search-sweep.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        merged = json.loads(out.read_text()) if out.exists() else {}
        entry = merged.setdefault(agent, {"validation": {}})
        if entry.get("sequences") != SEQUENCES:  # validated another way: those numbers go
            entry["validation"] = {}
        if entry.get("afterstate_sha256") != afterstate_sha256:
            entry["validation"] = {k: v for k, v in entry["validation"].items() if AFTERSTATE not in k}
        entry.update(dataset=AGENTS[agent][0], orientations=AGENTS[agent][1], sequences=SEQUENCES,
                     afterstate_sha256=afterstate_sha256)
        entry["validation"][label] = value
        # in SETTINGS order, whatever order they were run in
        order = ["plain" if setting is None else label_of(setting) for setting in SETTINGS]
        entry["validation"] = {key: entry["validation"][key] for key in order if key in entry["validation"]}
        write_atomic(out, json.dumps(merged, indent=2) + "\n")


if __name__ == "__main__":
    main()
