"""Where one SAC update of the tuned loop spends its time, part by part and op by op.

Builds ``+experiment=scale_diffusion`` on RS (one process, ``--threads`` threads), fills the
replay with one collected batch (256 envs x 8 steps, 3-step transitions in the replay's compact
dtypes) and times, in milliseconds per update of batch 256, the median of ``--repeats``:

* ``sample``: one replay sample;
* ``target``: the soft target's two no-grad passes (the actor's training chain on the next
  states, the target critic on them);
* ``critic``: the twin critic's forward and backward on the states;
* ``actor``: the actor's training chain (DDIM, 5 steps, with gradients) and its backward;
* ``update``: the whole update as the training loop runs it (sample, loss, backward, clipping,
  Adam, target update).

``ops`` lists the aten ops of a few whole updates by own CPU time, with their input shapes
(``torch.profiler``). ``--compile`` also times through ``torch.compile`` (inductor) against
eager, after compilation: the critic's forward and backward, and the actor's training chain
with its backward and without gradients (the soft target's actor pass).

    python benchmarks/profile_update.py --out benchmarks/results/profile-update.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def milliseconds(step, repeats: int) -> float:
    step()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(1000 * (time.perf_counter() - start))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "profile-update.json")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--compile", action="store_true")
    args = parser.parse_args()
    from hydra import compose, initialize_config_dir
    from torch.profiler import ProfilerActivity, profile

    from binpack.factory import make_collector, make_env, make_optimizers, stored_transitions
    from binpack.io import write_atomic
    from binpack.objectives import n_step_transitions
    from binpack.train import SACLearner, make_networks, optimize

    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["+experiment=scale_diffusion", "env=rs", "logger.wandb=false"])
    probe = make_env(cfg, batch_size=1)
    actor, critic, loss, target_updater, _ = make_networks(cfg, probe, initialise=False)
    optimizers = make_optimizers(cfg, loss)
    learner = SACLearner(cfg, loss, target_updater, optimizers, probe)
    collector = make_collector(cfg, actor, env_seed=0, total_frames=cfg.collector.envs * cfg.collector.steps)
    batch = next(iter(collector))
    collector.shutdown()
    learner.buffer.extend(stored_transitions(n_step_transitions(batch, cfg.loss.n_steps, cfg.loss.gamma),
                                             probe.container))
    sample = learner.buffer.sample()
    states = sample.select(*loss.actor.in_keys, strict=False)
    following = sample["next"].select(*loss.actor.in_keys, strict=False)
    twin = loss.qvalue_network

    def target() -> None:
        with torch.no_grad():
            loss.actor.compute(following, train=True)
            with loss.target_qvalue_network_params.to_module(twin):
                twin.q_values(following)

    def update() -> None:
        terms = loss(learner.buffer.sample())
        optimize(terms, optimizers, learner.parameters, cfg.optim.grad_clip)
        target_updater.step()

    parts = {
        "sample": lambda: learner.buffer.sample(),
        "target": target,
        "critic": lambda: twin.q_values(states).sum().backward(),
        "actor": lambda: loss.actor.compute(states, train=True)["logits"].sum().backward(),
        "update": update,
    }
    results = {"machine": platform.platform(), "processor": platform.processor(), "threads": args.threads,
               "batch_size": cfg.optim.batch_size, "ms_per_update": {}}
    for name, step in parts.items():
        results["ms_per_update"][name] = milliseconds(step, args.repeats)
        print(f"{name:8s} {results['ms_per_update'][name]:7.1f} ms", flush=True)

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as profiler:
        for _ in range(5):
            update()
    table = profiler.key_averages(group_by_input_shape=True)
    total = sum(event.self_cpu_time_total for event in table)
    top = sorted(table, key=lambda event: event.self_cpu_time_total, reverse=True)[:15]
    results["ops"] = [{"op": event.key, "shapes": str(event.input_shapes), "calls_per_update": event.count / 5,
                       "self_share": event.self_cpu_time_total / total} for event in top]
    for kind, prefix in (("dense", ("aten::mm", "aten::addmm", "aten::bmm")),
                         ("convolution", ("aten::mkldnn_convolution", "aten::convolution_backward"))):
        share = sum(event.self_cpu_time_total for event in table if event.key.startswith(prefix)) / total
        results[f"{kind}_share"] = share
        print(f"{kind} ops: {100 * share:.0f} % of own CPU time")

    if args.compile:
        from binpack.modules.encoder import Observation

        encoder, heads, chained = twin.encoder, twin.heads, loss.actor
        observation = twin.observe(states)
        inputs = (observation.planes, observation.candidates, observation.candidate_features)
        mask = states["action_mask"]

        def twin_q(planes, candidates, features):
            observation = Observation(planes, candidates, features)
            fmap, flat = encoder(planes)
            return torch.stack([head(fmap, flat, observation) for head in heads], 1)

        def actor_chain(planes, candidates, features, mask):
            condition = chained.condition(Observation(planes, candidates, features))
            return chained.chain(condition, chained.train_sampler, chained.train_steps, mask=mask)

        def no_grad(function):
            def run():
                with torch.no_grad():
                    function(*inputs, mask)
            return run

        results["compile"] = {}
        for name, function, arguments in (("critic", twin_q, inputs), ("actor", actor_chain, (*inputs, mask))):
            compiled = torch.compile(function)
            start = time.perf_counter()
            compiled(*arguments).sum().backward()
            if name == "actor":
                no_grad(compiled)()
            timings = {
                "compile_s": time.perf_counter() - start,
                "eager_ms": milliseconds(lambda: function(*arguments).sum().backward(), args.repeats),
                "compiled_ms": milliseconds(lambda: compiled(*arguments).sum().backward(), args.repeats),
            }
            if name == "actor":
                timings["no_grad_eager_ms"] = milliseconds(no_grad(function), args.repeats)
                timings["no_grad_compiled_ms"] = milliseconds(no_grad(compiled), args.repeats)
            results["compile"][name] = timings
            print(name, timings, flush=True)
    write_atomic(args.out, json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
