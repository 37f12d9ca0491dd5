"""Tables of the experiments report, from the committed result files only.

Reads the heuristic comparisons (``experiments/results/{paper,zhao,zhao2}/summaries.json``),
the agent evaluations (``experiments/results/agents/*.json``), the decision latencies measured
in one quiet pass (``experiments/results/latency.json``, preferred over the evaluations' own
when present; see ``experiments/latency.py``) and the published figures
(:mod:`binpack.published`), and rewrites the blocks between ``<!-- table:NAME -->`` and
``<!-- /table:NAME -->`` in ``experiments/README.md`` (``NAME`` = ``paper``, ``zhao``,
``equal_frames``, ``zhao_pilots`` (validation curves, ``results/curves/*.json``), ``policy_q``
(``results/policy_q_search.json``), ``search_sweep`` (``results/search_sweep.json``) or
``physics``, the latter copied from ``results/physics/table.md``).

    python experiments/report.py
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from binpack.io import write_atomic
from binpack.published import DATASETS, TABLE_III, ZHAO_2021
from evaluate_agents import SHIPPED, VARIANTS

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
README = ROOT / "experiments" / "README.md"
HEADER = "| method | RS | CUT-1 | CUT-2 |\n|---|---|---|---|\n"


LATENCY_FILE = RESULTS / "latency.json"
LATENCY = json.loads(LATENCY_FILE.read_text())["latency"] if LATENCY_FILE.exists() else {}


def cell(summary: dict | None, key: str) -> str:
    if summary is None:
        return "–"
    p99 = LATENCY.get(key, summary)["decision_ms_p99"]
    return f"{summary['items_mean']:.1f} / {100 * summary['utilization_mean']:.1f}% / {p99:.1f} ms"


def published_cell(pair: tuple[float | None, float]) -> str:
    items, utilization = pair
    return f"{items:.1f} / {utilization:.1f}%" if items is not None else f"– / {utilization:.1f}%"


def heuristic_rows(setting: str, label: str = "") -> list[str]:
    path = RESULTS / setting / "summaries.json"
    if not path.exists():
        return []
    table = json.loads(path.read_text())
    return [f"| {name}{label} | " + " | ".join(cell(per.get(d), f"{setting}/{d}/{name}") for d in DATASETS) + " |"
            for name, per in table.items()]


def agent(run: str, variant: str, folder: str = "agents") -> dict | None:
    path = RESULTS / folder / f"{run}.json"
    if not path.exists():
        return None
    return json.loads(path.read_text())["variants"].get(variant)


def agent_row(label: str, runs: dict[str, str], variant: str | dict[str, str], folder: str = "agents") -> str | None:
    """One table row; ``variant`` is one evaluation variant, or one per dataset."""
    variants = variant if isinstance(variant, dict) else {d: variant for d in DATASETS}
    cells = [agent(runs[d], variants[d], folder) if d in runs else None for d in DATASETS]
    if all(c is None for c in cells):
        return None
    keys = [f"{folder}/{runs.get(d)}/{variants.get(d)}" for d in DATASETS]
    return f"| {label} | " + " | ".join(cell(c, k) for c, k in zip(cells, keys)) + " |"


def paper_table() -> str:
    rows = heuristic_rows("paper") + heuristic_rows("paper_search", " (search heuristic)")
    diffusion = {d: f"paper-{d}" for d in DATASETS}
    for label, runs, variant, folder in (
        ("**diffusion actor**, SAC at scale, DDIM 5 steps", diffusion, "trained chain", "agents"),
        ("**diffusion actor**, SAC at scale, DDPM T = 100", diffusion, "DDPM T=100", "agents"),
        ("**diffusion actor**, SAC at scale, critic best of 8", diffusion, "best of 8", "agents"),
        ("**diffusion actor**, SAC at scale, decision-time critic search", diffusion, "critic search", "agents"),
        ("**categorical actor**, SAC at scale", {"rs": "categorical-paper-rs"}, "trained chain", "agents"),
        ("categorical actor, PPO at scale", {"rs": "ppo-paper-rs"}, "trained chain", "agents"),
        ("**diffusion actor**, PPO at scale, DDIM 5 steps", {"rs": "ppo-diffusion-paper-rs"}, "trained chain", "agents"),
        ("previous diffusion agents (40k frames, DDIM 5)", diffusion, "trained chain", "agents_v1"),
        ("previous categorical agents (40k frames)", {d: f"categorical-paper-{d}" for d in DATASETS}, "trained chain",
         "agents_v1"),
        ("previous Table II defaults (grid, DDPM T = 100, 40k frames)", {"rs": "tableII-paper-rs"}, "trained chain",
         "agents_v1"),
    ):
        row = agent_row(label, runs, variant, folder)
        if row:
            rows.append(row)
    rows += [f"| {name} *(published)* | " + " | ".join(published_cell(per[d]) for d in DATASETS) + " |"
             for name, per in TABLE_III.items()]
    return HEADER + "\n".join(rows) + "\n"


# the PPO agents the weighted search ran on (the shipped ones: with 1 orientation CUT-1 and CUT-2, with
# 2 orientations RS and CUT-2, the exact-ratio fine-tunings; and the CUT-1 one with 8 epochs), and
# each one's actor weight: the best validation, the same at every top_k and probe count
# (experiments/search_sweep.py)
SEARCH_RUNS = {"zhao": {"cut1": "zhao-cut1-ppo-diffusion", "cut2": "zhao-cut2-ppo-diffusion-anneal"},
               "zhao2": {"rs": "zhao2-rs-ppo-diffusion-transfer-exact", "cut1": "zhao2-cut1-ppo-diffusion-transfer-epochs8",
                         "cut2": "zhao2-cut2-ppo-diffusion-transfer-exact"}}
SEARCH_WEIGHTS = {"zhao": {"cut1": 0.3, "cut2": 0.1}, "zhao2": {"rs": 0.03, "cut1": 0.1, "cut2": 0.03}}
# the same search with a fitted afterstate value network in place of the probes
# (experiments/afterstate_fit.py), on the agents it was fitted for; top 5, each agent's actor weight
# chosen on validation the same way
AFTERSTATE_WEIGHTS = {"zhao": {"cut2": 0.03}, "zhao2": {"rs": 0.03, "cut1": 0.03, "cut2": 0.03}}


def search_variant(top_k: int, samples: int, actor_weight: float) -> str:
    """The name of that weighted search among ``evaluate_agents.VARIANTS``."""
    wanted = {"search": {"top_k": top_k, "samples": samples, "actor_weight": actor_weight}}
    return next(name for name, options in VARIANTS.items() if options == wanted)


def listed(names: list[str]) -> str:
    """["RS", "CUT-1", "CUT-2"] -> "RS, CUT-1 and CUT-2"; one name reads as itself."""
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def weights_label(weights: dict) -> str:
    """{"rs": 0.03, "cut1": 0.1, "cut2": 0.03} -> "0.03 on RS and CUT-2, 0.1 on CUT-1"."""
    datasets = {}
    for dataset, weight in weights.items():
        datasets.setdefault(weight, []).append(dataset.upper().replace("CUT", "CUT-"))
    return ", ".join(f"{weight:g} on {listed(names)}" for weight, names in datasets.items())


def zhao_table() -> str:
    rows = []
    for orientations, setting in ((1, "zhao"), (2, "zhao2")):
        suffix = f" ({orientations} or.)"
        rows += heuristic_rows(setting, suffix)
        sac = {d: f"{setting}-{d}" for d in DATASETS}
        ppo = {d: f"{setting}-{d}-ppo-diffusion" for d in DATASETS}
        for label, runs, variant, folder in (
                ("**diffusion actor**, SAC at scale", sac, "trained chain", "agents"),
                ("**diffusion actor**, SAC at scale, decision-time critic search", sac, "critic search", "agents"),
                ("**diffusion actor**, PPO at scale, DDIM 5 steps", ppo, "trained chain", "agents"),
                ("**diffusion actor**, PPO (the shipped runs), decision-time critic search (V backup)",
                 {c.split("-")[1]: run for run, c in SHIPPED.items() if c.startswith(f"{setting}-") and "ppo" in run},
                 "critic search", "agents"),
                ("**diffusion actor**, PPO continued 0.6M frames, learning rates annealed to 0",
                 {d: f"{setting}-{d}-ppo-diffusion-anneal" for d in DATASETS}, "trained chain", "agents"),
                ("**diffusion actor**, PPO continued, learning rates restarted and annealed to 0",
                 {d: f"{setting}-{d}-ppo-diffusion-restart" for d in DATASETS}, "trained chain", "agents"),
                ("**diffusion actor**, PPO fine-tuned from a shipped 1-orientation PPO agent (CUT-1 from "
                 "CUT-1's, CUT-2 and RS from CUT-2's), learning rates annealed to 0",
                 {d: f"{setting}-{d}-ppo-diffusion-transfer" for d in DATASETS}, "trained chain", "agents"),
                ("**diffusion actor**, the same fine-tuning with exact ratios from its first batch (chosen on 1,000 "
                 "validation sequences)", {d: f"{setting}-{d}-ppo-diffusion-transfer-exact" for d in DATASETS},
                 "trained chain", "agents"),
                *[("**diffusion actor**, PPO, decision-time critic search weighted by the actor (V backup, "
                   f"top {top_k}, {samples} probes; actor weight {weights_label(SEARCH_WEIGHTS[setting])}, chosen "
                   "on validation)", SEARCH_RUNS[setting],
                   {d: search_variant(top_k, samples, w) for d, w in SEARCH_WEIGHTS[setting].items()}, "agents")
                  for top_k, samples in ((5, 4), (3, 4), (3, 2))],
                ("**diffusion actor**, PPO, the same weighted search with a fitted afterstate value network in place "
                 f"of the probe items (top 5; actor weight {weights_label(AFTERSTATE_WEIGHTS[setting])}, chosen on "
                 "validation)", {d: SEARCH_RUNS[setting][d] for d in AFTERSTATE_WEIGHTS[setting]},
                 {d: f"afterstate search top 5 {w:g}" for d, w in AFTERSTATE_WEIGHTS[setting].items()}, "agents"),
                ("**diffusion actor**, PPO, the shipped CUT-2 agent trained on at a third of the rates, exact ratios",
                 {"cut2": f"{setting}-cut2-ppo-diffusion-finetune-exact"}, "trained chain", "agents"),
                ("**diffusion actor**, PPO with the starting agent's weighted critic search distilled into it (a "
                 "fixed teacher labelling half of each batch, weight 10)",
                 {d: f"{setting}-{d}-ppo-diffusion-distil10" for d in DATASETS}, "trained chain", "agents"),
                ("**diffusion actor**, the exact-ratio fine-tuning with 8 PPO epochs per batch instead of 4 (stopped "
                 "at 0.63M frames)", {"cut1": f"{setting}-cut1-ppo-diffusion-transfer-epochs8"}, "trained chain",
                 "agents"),
                ("previous diffusion agents (DDIM 5)", sac, "trained chain", "agents_v1")):
            row = agent_row(f"{label}{suffix}", runs, variant, folder)
            if row:
                rows.append(row)
        rows.append(f"| Zhao et al. 2021{suffix} *(published)* | "
                    + " | ".join(published_cell(ZHAO_2021[orientations][d]) for d in DATASETS) + " |")
    return HEADER + "\n".join(rows) + "\n"


EQUAL_FRAMES = {  # run -> what it varies against the shipped paper-setting agent of its dataset
    "paper-rs": "shipped configuration, seed 0",
    "paper-rs-seed1": "seed 1",
    "paper-rs-seed2": "seed 2",
    "paper-rs-seed1-bf16": "seed 1, the learner in bfloat16 (`precision=bfloat16`)",
    "categorical-paper-rs": "categorical actor",
    "ppo-paper-rs": "categorical actor, PPO",
    "ppo-diffusion-paper-rs": "diffusion actor, PPO",
    "ppo-paper-rs-seed1": "categorical actor, PPO, seed 1",
    "ppo-paper-rs-seed2": "categorical actor, PPO, seed 2",
    "ppo-diffusion-paper-rs-seed1": "diffusion actor, PPO, seed 1",
    "ppo-diffusion-paper-rs-seed2": "diffusion actor, PPO, seed 2",
    "paper-rs-teacher": "search teacher from 500k frames",
    "paper-cut1": "shipped configuration (CUT-1)",
    "paper-cut1-teacher": "search teacher from 500k frames (CUT-1)",
    "paper-rs-centre": "chain centred before its clip",
    "paper-rs-centre-teacher": "centred chain + search teacher (confidence 0.5) from 300k frames",
}
ZHAO_PILOTS = {  # run -> what it varies against SAC in the same env (Zhao setting)
    "zhao-cut1": "CUT-1, SAC (the shipped paper-setting configuration)",
    "zhao-cut1-ppo": "CUT-1, PPO with the categorical actor (on-policy, as Zhao et al.)",
    "zhao-cut1-ppo-diffusion": "CUT-1, PPO with the diffusion actor (DDIM 5; shipped)",
    "zhao-cut1-critic-first": "CUT-1, the critic alone for the first 300k frames",
    "zhao-cut2": "CUT-2, SAC",
    "zhao-cut2-ppo-diffusion": "CUT-2, PPO with the diffusion actor (DDIM 5)",
    "zhao-cut2-ppo-diffusion-anneal": "CUT-2, the same continued from 2.0M frames, learning rates annealed to 0 at 2.6M (shipped)",
    "zhao-cut2-ppo-diffusion-finetune": "CUT-2, the shipped agent trained on (`init_from`; frames of the fine-tuning) at a "
                                        "third of the rates, annealed to 0 at 0.5M",
    "zhao-cut2-ppo-diffusion-schedule": "CUT-2, a fresh PPO diffusion run, learning rates annealed from 400k frames to 0 "
                                        "at 2.8M, the learner in bfloat16",
    "zhao2-rs": "2 orientations, RS, SAC",
    "zhao2-rs-ppo-diffusion": "2 orientations, RS, PPO with the diffusion actor (learning rates annealed from 1.0M)",
    "zhao2-rs-ppo-diffusion-restart": "2 orientations, RS, the same continued from 1.4M frames, the rates restarted "
                                      "and annealed to 0 at 2.2M",
    "zhao2-cut1": "2 orientations, CUT-1, SAC",
    "zhao2-cut1-ppo-diffusion": "2 orientations, CUT-1, PPO with the diffusion actor (learning rates annealed from 1.58M)",
    "zhao2-cut1-ppo-diffusion-wide": "2 orientations, CUT-1, the same with networks twice as wide (learning rates "
                                     "annealed from 0.8M to 0 at 1.2M)",
    "zhao2-cut2": "2 orientations, CUT-2, SAC",
    "zhao2-cut2-ppo-diffusion": "2 orientations, CUT-2, PPO with the diffusion actor (learning rates annealed from 1.0M)",
    "zhao2-rs-ppo-diffusion-transfer": "2 orientations, RS, fine-tuned from the shipped 1-orientation CUT-2 agent "
                                       "(`init_from`; frames of the fine-tuning), learning rates annealed to 0 at 0.5M",
    "zhao2-cut1-ppo-diffusion-transfer": "2 orientations, CUT-1, fine-tuned from the shipped 1-orientation CUT-1 agent "
                                         "(frames of the fine-tuning), learning rates annealed to 0 at 0.8M",
    "zhao2-cut2-ppo-diffusion-transfer": "2 orientations, CUT-2, fine-tuned from the shipped 1-orientation CUT-2 agent "
                                         "(frames of the fine-tuning), learning rates annealed to 0 at 0.6M",
    "zhao-cut2-ppo-diffusion-finetune-noise": "CUT-2, the fine-tuning of `zhao-cut2-ppo-diffusion-finetune` acting with "
                                              "the chain's noise (`acting_noise=1`, stored), exact ratios; 1,000 "
                                              "validation sequences; stopped at 238k",
    "zhao-cut2-ppo-diffusion-finetune-exact": "CUT-2, the same acting noise-free (as every other PPO diffusion run), exact "
                                              "ratios from its first batch; 1,000 validation sequences",
    "zhao2-cut1-ppo-diffusion-transfer-noise": "2 orientations, CUT-1, the fine-tuning of `zhao2-cut1-ppo-diffusion-transfer` "
                                               "acting with the chain's noise, exact ratios; 1,000 validation sequences; "
                                               "stopped at 246k",
    "zhao2-cut2-ppo-diffusion-transfer-exact": "2 orientations, CUT-2, the fine-tuning of `zhao2-cut2-ppo-diffusion-transfer` "
                                               "with exact ratios from its first batch; 1,000 validation sequences",
    "zhao2-rs-ppo-diffusion-transfer-exact": "2 orientations, RS, the fine-tuning of `zhao2-rs-ppo-diffusion-transfer` "
                                             "with exact ratios from its first batch; 1,000 validation sequences",
    "zhao2-cut1-ppo-diffusion-transfer-exact": "2 orientations, CUT-1, the fine-tuning of `zhao2-cut1-ppo-diffusion-transfer` "
                                               "with exact ratios from its first batch; 1,000 validation sequences",
    "zhao-cut2-ppo-diffusion-finetune-full": "CUT-2, the shipped agent fine-tuned at the configured rates (not a third), "
                                             "annealed to 0 at 0.6M, exact ratios; 1,000 validation sequences; stopped "
                                             "at 426k",
    "zhao2-cut1-ppo-diffusion-transfer-epochs8": "2 orientations, CUT-1, `zhao2-cut1-ppo-diffusion-transfer-exact` with 8 "
                                                 "PPO epochs per batch instead of 4; stopped at 631k",
    "zhao2-cut1-ppo-diffusion-transfer-long": "2 orientations, CUT-1, `zhao2-cut1-ppo-diffusion-transfer-exact` over 1.2M "
                                              "frames instead of 0.8M (the rates annealed to 0 over all of them); 1,000 validation "
                                              "sequences; 1.2M: 74.1%",
    "zhao-cut2-ppo-diffusion-finetune-epochs8": "CUT-2, `zhao-cut2-ppo-diffusion-finetune-full` with 8 PPO epochs per "
                                                "batch instead of 4; stopped at 410k",
    "zhao-cut2-ppo-diffusion-teacher": "CUT-2, expert iteration: the shipped agent fine-tuned towards the weighted critic "
                                       "search on its own networks (top 3, 2 probes, actor weight 0.1) labelling a quarter "
                                       "of each batch, hinge 0.5, PPO beside it, at a third of the rates; 1,000 validation "
                                       "sequences; stopped at 311k",
    "zhao2-rs-ppo-diffusion-teacher": "2 orientations, RS, `zhao2-rs-ppo-diffusion-transfer` fine-tuned the same way "
                                      "towards its weighted search (top 5, 4 probes, actor weight 0.03); stopped at 213k (100k: 60.8%)",
    "zhao-cut2-ppo-diffusion-distil": "CUT-2, distillation: the same with the starting agent's search as a fixed teacher "
                                      "(`loss.teacher.policy`), half of each batch labelled, hinge 0.9; stopped at 270k",
    "zhao2-rs-ppo-diffusion-distil": "2 orientations, RS, the same distillation of its starting agent's search; stopped at "
                                     "139k (100k: 61.7%)",
    "zhao-cut2-ppo-diffusion-distil10": "CUT-2, the distillation at 10 times the teacher's weight; stopped at 123k "
                                        "(100k: 65.6%)",
    "zhao2-rs-ppo-diffusion-distil10": "2 orientations, RS, the distillation at 10 times the teacher's weight; stopped "
                                       "at 115k (100k: 61.3%)",
}
# label -> (runs, the frames their validation is compared at)
SEEDS = {"RS seeds 0-2": (("paper-rs", "paper-rs-seed1", "paper-rs-seed2"), 600_000),
         "PPO, categorical actor, seeds 0-2": (("ppo-paper-rs", "ppo-paper-rs-seed1", "ppo-paper-rs-seed2"), 400_000),
         "PPO, diffusion actor, seeds 0-2": (("ppo-diffusion-paper-rs", "ppo-diffusion-paper-rs-seed1",
                                              "ppo-diffusion-paper-rs-seed2"), 400_000)}
LEARNER_SIZE = {  # run -> its learner against the shipped scale_diffusion one (RS, paper setting)
    "paper-rs": "`scale_diffusion` (shipped), seed 0",
    "paper-rs-seed1": "`scale_diffusion`, seed 1",
    "paper-rs-seed2": "`scale_diffusion`, seed 2",
    "paper-rs-small": "`scale_small`, seed 0",
    "paper-rs-small-long": "`scale_small`, seed 0, continued to 4.4M frames (best at 3.6M)",
    "paper-rs-seed1-small": "`scale_small`, seed 1",
    "paper-rs-seed2-small": "`scale_small`, seed 2",
    "paper-rs-seed1-small-ch8": "`scale_small`, encoder widths (8, 16), seed 1",
    "paper-rs-seed1-tiny": "`scale_small`, encoder widths (8, 16) and a 64-wide embedding, seed 1",
    "paper-rs-seed1-small-fast": "`scale_small`, 512 envs per batch and batch 1024, seed 1",
    "paper-rs-seed1-chain2": "`scale_diffusion`, a 2-step training chain and batch 512, seed 1",
    "paper-rs-seed2-chain2": "`scale_diffusion`, a 2-step training chain and batch 512, seed 2",
    "paper-rs-seed1-chain2-lr": "the 2-step chain, actor learning rate 1e-4 instead of 3e-4, seed 1",
    "paper-rs-seed1-chain2-anneal": "the 2-step chain, every rate decaying linearly to 0 from 200k frames, seed 1",
    "paper-rs-seed1-chain2-act2": "the 2-step chain, acting with it too (DDIM 2 instead of 5), seed 1",
    "paper-rs-seed2-chain2-act2": "the 2-step chain, acting with it too (DDIM 2 instead of 5), seed 2",
    "paper-rs-chain2": "the 2-step chain and batch 512, seed 0 (the shipped run's), 2.4M frames",
    "paper-rs-chain2-act2": "the same, acting with the 2-step chain too, seed 0, 2.4M frames",
    "paper-rs-chain2-act2-long": "`paper-rs-chain2-act2` continued to 4.4M frames (best at 3.8M)",
}
SMALL_SEEDS = {"RS seeds 0-2": SEEDS["RS seeds 0-2"],
               "`scale_small` seeds 0-2": (("paper-rs-small", "paper-rs-seed1-small", "paper-rs-seed2-small"), 600_000),
               "2-step chain, batch 512, seeds 1-2": (("paper-rs-seed1-chain2", "paper-rs-seed2-chain2"), 600_000),
               "2-step chain acting with it, seeds 1-2": (("paper-rs-seed1-chain2-act2", "paper-rs-seed2-chain2-act2"),
                                                          600_000)}
CHECKPOINTS = (200_000, 400_000, 600_000, 1_200_000, 2_400_000)
ZHAO_CHECKPOINTS = (0, 200_000, 400_000, 600_000, 1_000_000, 1_400_000, 2_000_000, 2_200_000, 2_400_000)


def validation_at(run: str, frames: int) -> float | None:
    path = RESULTS / "curves" / f"{run}.json"
    if not path.exists():
        return None
    curve = json.loads(path.read_text()).get("validation_utilization", {"frames": [], "values": []})
    # validation runs at the first 2,048-frame batch past each multiple of 200,000 frames
    points = [v for f, v in zip(curve["frames"], curve["values"]) if frames <= f < frames + 10_000]
    return points[0] if points else None


def frames_label(frames: int) -> str:
    return f"{frames // 1000}k" if frames < 1_000_000 else f"{frames / 1e6:.1f}M"


def equal_frames_table(runs: dict[str, str], checkpoints: tuple[int, ...],
                       seeds: dict[str, tuple[tuple[str, ...], int]] | None = None) -> str:
    """Validation utilisation (200 generated sequences, seed 7777) of ``runs`` at the same frame
    counts, each run's test result, and for each group of ``seeds`` ({label: (runs, frames)}) the
    spread of its runs' validation at those frames, and of their test results where each run's
    best.pt was saved at about as many frames."""
    head = " | ".join(frames_label(f) for f in checkpoints)
    lines = [f"| run | varies | validation at {head} | test (best.pt, frames when saved) |",
             "|---|---|" + "---|" * len(checkpoints) + "---|"]
    for run, varies in runs.items():
        values = [validation_at(run, f) for f in checkpoints]
        if all(v is None for v in values):
            continue
        test, frames = result_on_test(run)
        shown = f"{100 * test:.1f}% ({frames / 1e6:.1f}M)" if test is not None else "–"
        lines.append(f"| `{run}` | {varies} | " + " | ".join("–" if v is None else f"{100 * v:.1f}%" for v in values)
                     + f" | {shown} |")
    for label, (group, seed_frames) in (seeds or {}).items():
        at_seed_frames = [100 * v for v in (validation_at(run, seed_frames) for run in group) if v is not None]
        if len(at_seed_frames) < len(group):  # a group's row once each of its runs has been validated there
            continue
        cells = [""] * len(checkpoints)
        cells[checkpoints.index(seed_frames)] = mean_and_spread(at_seed_frames)
        tests = [result_on_test(run) for run in group]
        # only where every run's best.pt was saved near those frames (a best.pt from 200k or 2.4M
        # beside a validation spread at 600k would describe other agents)
        near = all(t is not None and f is not None and 0.9 * seed_frames <= f <= 1.3 * seed_frames for t, f in tests)
        test_cell = mean_and_spread([100 * t for t, _ in tests]) if near else ""
        lines.append(f"| {label} | mean ± std at {frames_label(seed_frames)} | " + " | ".join(cells)
                     + f" | {test_cell} |")
    return "\n".join(lines) + "\n"


def result_on_test(run: str) -> tuple[float | None, int | None]:
    """The test utilisation of a run's best.pt (its trained chain) and the frames it was saved at."""
    test = agent(run, "trained chain")
    path = RESULTS / "agents" / f"{run}.json"
    frames = json.loads(path.read_text())["progress"]["frames"] if path.exists() else None
    return (test["utilization_mean"] if test else None), frames


def mean_and_spread(values: list[float]) -> str:
    """``mean% ± sample standard deviation`` of percentages.

    >>> mean_and_spread([75.6, 75.9])
    '75.8% ± 0.2'
    """
    mean = sum(values) / len(values)
    spread = (sum((v - mean) ** 2 for v in values) / (len(values) - 1)) ** 0.5
    return f"{mean:.1f}% ± {spread:.1f}"


def policy_q_table() -> str:
    """Validation of the PPO agents' decision rules with a Q critic fitted to their policy
    (``results/policy_q_search.json``, ``experiments/policy_q_search.py``)."""
    results = json.loads((RESULTS / "policy_q_search.json").read_text())
    rules = list(next(iter(results.values()))["validation"])
    lines = ["| run | Q target | Q fit (frames, minutes, error / target variance) | " + " | ".join(rules) + " |",
             "|---|---|---|" + "---|" * len(rules)]
    for entry in results.values():
        target = "r + gamma V(s')" if entry["lambda"] == 0 else f"GAE lambda-return ({entry['lambda']:g})"
        fit = (f"{entry['frames'] / 1e6:.1f}M, {entry['wall_s'] / 60:.0f}, "
               f"{entry['final_q_mse']:.2f} / {entry['target_variance']:.2f}")
        lines.append(f"| `{entry['run']}` | {target} | {fit} | "
                     + " | ".join(f"{100 * entry['validation'][rule]:.1f}%" for rule in rules) + " |")
    return "\n".join(lines) + "\n"


def search_sweep_table() -> str:
    """Validation of the PPO agents with decision-time critic search (V backup) at each setting
    (``results/search_sweep.json``, ``experiments/search_sweep.py``): one row per setting, one
    column per agent, the change from the plain agent in brackets."""
    results = json.loads((RESULTS / "search_sweep.json").read_text())
    settings = list(dict.fromkeys(label for entry in results.values() for label in entry["validation"]))

    def header(agent: str, entry: dict) -> str:
        name = f"`{agent}`" if agent.endswith(".pt") else f"`{agent}` (best.pt)"
        return f"{entry['dataset'].upper().replace('CUT', 'CUT-')}, {entry['orientations']} or.: {name}"

    def cell(entry: dict, setting: str) -> str:
        validation = entry["validation"]
        if setting not in validation:
            return "–"
        value = validation[setting]
        if setting == "plain":
            return f"{100 * value:.1f}%"
        return f"{100 * value:.1f}% ({100 * (value - validation['plain']):+.1f})"

    lines = ["| setting | " + " | ".join(header(a, e) for a, e in results.items()) + " |",
             "|---|" + "---|" * len(results)]
    for setting in settings:
        lines.append(f"| {setting} | " + " | ".join(cell(e, setting) for e in results.values()) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    text = README.read_text()
    physics = RESULTS / "physics" / "table.md"
    tables = [("paper", paper_table()), ("zhao", zhao_table()),
              ("equal_frames", equal_frames_table(EQUAL_FRAMES, CHECKPOINTS, SEEDS)),
              ("learner_size", equal_frames_table(LEARNER_SIZE, CHECKPOINTS, SMALL_SEEDS)),
              ("zhao_pilots", equal_frames_table(ZHAO_PILOTS, ZHAO_CHECKPOINTS))]
    if physics.exists():
        tables.append(("physics", physics.read_text()))
    if (RESULTS / "policy_q_search.json").exists():
        tables.append(("policy_q", policy_q_table()))
    if (RESULTS / "search_sweep.json").exists():
        tables.append(("search_sweep", search_sweep_table()))
    for name, table in tables:
        pattern = re.compile(rf"(<!-- table:{name} -->\n).*?(<!-- /table:{name} -->)", re.S)
        if not pattern.search(text):
            raise SystemExit(f"{README} has no <!-- table:{name} --> ... <!-- /table:{name} --> block")
        text = pattern.sub(lambda m: m.group(1) + table + m.group(2), text)
    write_atomic(README, text)
    print(f"updated {README.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
