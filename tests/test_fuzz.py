"""Fuzz test of the evaluation harness end to end, replayed through the slow reference.

Random small containers, random sets of sequences of unequal lengths (random items, CUT
sequences that fill the container exactly, sequences ending with an item that fits nowhere
once anything is placed), both action modes, 1/2/6 orientations and every support rule: a
heuristic plays them through :func:`binpack.evaluate.evaluate` (a ``.json`` sequence file,
batched slots that free up and restart, the latency pass), the results go through
:func:`binpack.evaluate.write_evaluation`, and every exported placement is replayed through
``tests/reference.py``: the reference must accept it, see the same height map, item and
action mask (or candidates) that the env showed the policy before it, reproduce the
utilisation and item count, and end the episode exactly when the env did.
"""

import json
import os
import sys
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import reference as ref  # noqa: E402

import binpack.evaluate as harness  # noqa: E402
from binpack.envs.cutting import cut_sequence  # noqa: E402

SUPPORTS = ("none", "full", "zhao", "com")
HEURISTICS = ("dbl", "hm", "first_fit", "best_fit", "online_bph", "random")


@st.composite
def scenarios(draw):
    container = tuple(draw(st.integers(2, 6)) for _ in range(3))
    L, W, H = container
    n_orient = draw(st.sampled_from((1, 2, 6)))
    support = draw(st.sampled_from(SUPPORTS))
    mode = draw(st.sampled_from(("grid", "candidates")))
    K = draw(st.integers(1, 8))
    sequences = []
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(("random", "cut", "cut+sentinel", "random+sentinel")))
        if kind.startswith("cut"):
            # a full container cut into pieces: a perfect packing exists
            min_side, max_side = draw(st.sampled_from(((1, 3), (2, 3), (2, 4))))
            if min(container) < min_side:
                min_side, max_side = 1, 3
            order = draw(st.sampled_from(("z", "stack")))
            rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
            sequence = cut_sequence(container, order, rng, min_side, max_side)[:, 3:].tolist()
        else:
            # items that fit the empty container as given (the env refuses others)
            item = st.tuples(st.integers(1, L), st.integers(1, W), st.integers(1, H)).map(list)
            sequence = draw(st.lists(item, min_size=1, max_size=12))
        if kind.endswith("sentinel"):
            sequence.append([L, W, H])  # fits the empty container only: never after a placement
        sequences.append(sequence)
    return {
        "container": container, "sequences": sequences, "orientations": n_orient, "support": support,
        "action_mode": mode, "num_candidates": K, "batch_size": draw(st.integers(1, len(sequences) + 1)),
        "policy": draw(st.sampled_from(HEURISTICS)), "latency_decisions": draw(st.sampled_from((0, 1))),
    }


class Recorder:
    """Wraps a policy: keeps what the env showed it for each (sequence, step) of live slots,
    and checks the mask rule of the batched env (ended rows all True, live rows never all False)."""

    def __init__(self, policy, mode):
        self.policy, self.mode, self.seen = policy, mode, {}

    def __call__(self, td):
        done = td["done"].reshape(-1)
        mask = td["action_mask"]
        assert mask[done].all(), "an ended episode's mask row must be all True"
        assert mask[~done].any(-1).all(), "a live episode's mask row must never be all False"
        for slot in (~done).nonzero().reshape(-1).tolist():
            key = (int(td["sequence_index"][slot]), int(td["num_items"][slot]))
            self.seen[key] = {
                "height_map": td["height_map"][slot].tolist(),
                "item": td["item"][slot].tolist(),
                "mask": mask[slot].tolist(),
                "candidates": td["candidates"][slot].tolist() if self.mode == "candidates" else None,
            }
        return self.policy(td)


def replay(scenario, record, seen):
    """Step the reference through one exported record, checking it against the env."""
    container, mode = scenario["container"], scenario["action_mode"]
    L, W, _ = container
    reference = ref.ReferencePackingEnv(container, record["items"], n_orient=scenario["orientations"],
                                        support=scenario["support"], action_mode=mode, K=scenario["num_candidates"])
    index = record["index"]
    for step, placement in enumerate(record["placements"]):
        assert not reference.done, f"sequence {index}: the reference ended before step {step}"
        shown = seen[(index, step)]
        assert shown["height_map"] == reference.hmap, f"sequence {index} step {step}: height maps differ"
        assert shown["item"] == list(reference.current_item), f"sequence {index} step {step}: items differ"
        assert shown["mask"] == reference.mask(), f"sequence {index} step {step}: masks differ"
        x, y, z, lx, ly, lz = placement
        if mode == "candidates":
            features = [list(f) for f in reference.candidate_features()]
            assert shown["candidates"] == features, f"sequence {index} step {step}: candidates differ"
            assert placement in features, f"sequence {index} step {step}: {placement} is no reference candidate"
            action = features.index(placement)
        else:
            oriented = ref.orientations(reference.current_item, scenario["orientations"])
            action = ref.encode_action(oriented.index((lx, ly, lz)), x, y, container)
        reward, _, made = reference.step(action)
        assert list(made) == placement, f"sequence {index} step {step}: the reference refused {placement}"
        assert reward == lx * ly * lz / (L * W * container[2])
    assert reference.done, f"sequence {index}: the env ended the episode, the reference did not"
    assert reference.end_reason in ("exhausted", "no_fit"), reference.end_reason
    assert (index, len(record["placements"])) not in seen, f"sequence {index}: the env played on after the end"
    assert record["num_items"] == reference.num_items == len(record["placements"])
    assert abs(record["utilization"] - reference.utilization) < 1e-6
    ref.check_invariants(container, reference.placed, reference.hmap, record["utilization"], scenario["support"])


@settings(max_examples=60, deadline=None, database=None, print_blob=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(scenarios())
def test_evaluation_harness_agrees_with_the_reference(scenario):
    recorders = []
    load_policy = harness.load_policy

    def recording_load_policy(spec, env, options=None):
        policy = load_policy(spec, env, options)
        if recorders:  # the latency pass: its own env, not recorded
            return policy
        recorders.append(Recorder(policy, env.action_mode))
        return recorders[0]

    env_config = {key: scenario[key] for key in ("container", "orientations", "support", "action_mode",
                                                  "num_candidates")}
    with tempfile.TemporaryDirectory() as folder:
        data = Path(folder) / "sequences.json"
        data.write_text(json.dumps({"container": list(scenario["container"]), "sequences": scenario["sequences"]}))
        with mock.patch.object(harness, "load_policy", recording_load_policy):
            summary, records = harness.evaluate(
                scenario["policy"], env_config, data, num_sequences=len(scenario["sequences"]),
                batch_size=scenario["batch_size"], latency_decisions=scenario["latency_decisions"], progress=False,
            )
        harness.write_evaluation(Path(folder) / "out", summary, records)
        exported = [json.loads(line) for line in (Path(folder) / "out" / "placements.jsonl").read_text().splitlines()]
    assert [r["index"] for r in exported] == list(range(len(scenario["sequences"])))
    assert summary["num_sequences"] == len(scenario["sequences"])
    for record in exported:
        assert record["items"] == scenario["sequences"][record["index"]]
        replay(scenario, record, recorders[0].seen)
