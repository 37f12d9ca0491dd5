"""What an actor that sees every candidate's afterstate would cost, against the actor as it is.

The afterstate search (``policy_options.search={top_k: 5, afterstate: true}``) values the actor's
top 5 afterstates with a fitted :class:`~binpack.modules.afterstate.AfterstateValue`. The next
design the report names for acting alone is an actor that sees the afterstate of *every*
candidate, trained end to end. Its cost per state is that network over all K afterstate maps.
Measured here on one thread, on 64 states of validation sequences (seed 7777) that the shipped
1-orientation CUT-2 agent reaches after 8 of its own decisions: the agent's own decision pass,
and the afterstate network's pass over the top 5 and over all 64 candidates (forward alone, and
forward with backward, as training would run it). Each time is the median of 7 repeats.

    python experiments/afterstate_actor_cost.py
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AGENT = ROOT / "checkpoints" / "afterstate" / "zhao-cut2.pt"
STATES, DECISIONS, REPEATS = 64, 8, 7


def median_seconds(run, repeats: int = REPEATS) -> float:
    run()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    import torch
    from common import validation_env

    from binpack.checkpoint import afterstate_from_payload, load_checkpoint, policy_from_checkpoint
    from binpack.envs.geometry import place_boxes

    torch.set_num_threads(1)
    env = validation_env("cut2", 1, "zhao", batch_size=STATES, action_mode="candidates", num_candidates=64,
                         reward_scale=load_checkpoint(AGENT)["env"]["reward_scale"])
    actor = policy_from_checkpoint(AGENT, env)
    value = afterstate_from_payload(load_checkpoint(AGENT), AGENT)
    with torch.no_grad():
        td = env.reset()
        for _ in range(DECISIONS):
            td = env.step(actor(td))["next"]
    live = int((~td["done"].squeeze(-1)).sum())
    box = td["candidates"].long().reshape(-1, 6)
    x, y, z, lx, ly, lz = box.unbind(-1)
    K = td["candidates"].shape[1]
    every = place_boxes(td["height_map"].long().repeat_interleave(K, 0), x, y, lx, ly, z + lz)
    top5 = every.view(STATES, K, *every.shape[1:])[:, :5].reshape(-1, *every.shape[1:])

    def train_pass() -> None:
        value.zero_grad()
        value(every).sum().backward()

    with torch.no_grad():
        seconds = {"actor decision": median_seconds(lambda: actor(td.clone())),
                   "afterstate network, top 5": median_seconds(lambda: value(top5)),
                   f"afterstate network, all {K} candidates": median_seconds(lambda: value(every))}
    seconds[f"afterstate network, all {K} candidates, forward and backward"] = median_seconds(train_pass)
    per_state = {name: 1e3 * s / STATES for name, s in seconds.items()}
    result = {"agent": str(AGENT.relative_to(ROOT)), "states": STATES, "live_states": live, "threads": 1,
              "ms_per_state": per_state,
              "times_the_actor": {name: ms / per_state["actor decision"] for name, ms in per_state.items()}}
    out = ROOT / "experiments" / "results" / "afterstate_actor_cost.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    for name, ms in per_state.items():
        print(f"{name}: {ms:.3f} ms per state ({result['times_the_actor'][name]:.1f} x the actor)")


if __name__ == "__main__":
    main()
