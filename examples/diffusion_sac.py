"""binpack's diffusion actor and ``PackingSACLoss`` in a plain loop of your own.

The paper's agent, without binpack's trainer: the diffusion actor (``DiffusionActor`` in the
paper; in the code ``make_actor(DiffusionLogits(...))``, a TorchRL ``ProbabilisticActor`` whose
logits come from a short reverse diffusion chain), a ``TwinQCritic``, ``PackingSACLoss`` (a
TorchRL ``LossModule``) with TorchRL's ``SoftUpdate`` for the target critics. The loop steps the
env itself with ``env.step_and_maybe_reset``, stores transitions in a TorchRL replay buffer
and updates; evaluation acts under ``set_exploration_type(ExplorationType.DETERMINISTIC)``.

Run from the repository root (the defaults take about a minute on one CPU core):

    python examples/diffusion_sac.py
    python examples/diffusion_sac.py --frames 40000 --envs 32 --seed 1
"""

import argparse

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate

from binpack.envs import PackingEnv
from binpack.modules import DiffusionLogits, TwinQCritic, make_actor
from binpack.objectives import PackingSACLoss

ENV = dict(items="cut2", orientations=2, support="com")
NET = dict(container=(10, 10, 10), orientations=2, channels=(16, 16), embedding=64, hidden=32)
OBS = ["height_map", "items", "action_mask"]  # what the actor and the critic read
KEYS = OBS + ["action"] + [("next", key) for key in OBS + ["reward", "terminated", "done"]]


def evaluate(policy, seed, envs=64):
    """Mean final utilisation of ``envs`` sequences (an ended episode stays put until reset)."""
    env = PackingEnv(batch_size=envs, seed=seed, **ENV)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(1000, policy, break_when_any_done=False, break_when_all_done=True)
    return rollout["next", "utilization"][:, -1].mean().item()


def main():
    parser = argparse.ArgumentParser(description="Diffusion actor + PackingSACLoss on PackingEnv")
    parser.add_argument("--frames", type=int, default=10_000, help="environment steps to collect")
    parser.add_argument("--envs", type=int, default=16, help="bins stepped together")
    parser.add_argument("--warmup", type=int, default=512, help="transitions stored before updates start")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    print(f"random utilisation {evaluate(None, args.seed + 1):.3f}")  # the env samples feasible actions

    env = PackingEnv(batch_size=args.envs, seed=args.seed, **ENV)
    # the "DiffusionActor": DiffusionLogits (T = 10; acts by 3 DDIM steps, trains through 2) under make_actor
    actor = make_actor(DiffusionLogits(**NET, steps=10, sampler="ddim", sample_steps=3, train_steps=2))
    loss = PackingSACLoss(actor, TwinQCritic(**NET), gamma=0.99)
    target = SoftUpdate(loss, tau=0.01)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)  # actor, critics and temperature
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.frames), batch_size=128)

    td = env.reset()
    for i in range(args.frames // args.envs):
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = actor(td)
        transition, td = env.step_and_maybe_reset(td)
        buffer.extend(transition.select(*KEYS))
        if len(buffer) >= args.warmup:
            terms = loss(buffer.sample())
            total = terms["loss_qvalue"] + terms["loss_actor"] + terms["loss_alpha"]
            optimizer.zero_grad()
            total.backward()
            optimizer.step()
            target.step()
        if i % 100 == 0 and len(buffer) >= args.warmup:
            print(f"frames {(i + 1) * args.envs:6d}  loss_qvalue {terms['loss_qvalue'].item():.4f}  "
                  f"alpha {terms['alpha'].item():.3f}  entropy {terms['entropy'].item():.2f}")
    print(f"diffusion sac utilisation {evaluate(actor, args.seed + 1):.3f}")


if __name__ == "__main__":
    main()
