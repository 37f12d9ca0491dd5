"""What the experiment scripts share: the env of the held-out validation sequences.

:func:`validation_env` generates the sequences the training runs validate on (the training
generator at ``conf/train.yaml``'s ``validation.seed``; never the test files), so a script's
validation numbers are the runs' own.

Example (run from ``experiments/``):
    >>> from common import validation_env
    >>> validation_env("cut2", orientations=2, support="zhao", batch_size=4).reset()["candidates"].shape
    torch.Size([4, 64, 6])
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
VALIDATION_SEED = int(OmegaConf.load(ROOT / "conf" / "train.yaml").validation.seed)


def validation_env(dataset: str, orientations: int, support: str, batch_size: int, **options):
    """A :class:`~binpack.envs.PackingEnv` of ``batch_size`` validation sequences of ``dataset``;
    ``options``: further env arguments (default: candidates actions, K = 64)."""
    from binpack.envs import PackingEnv

    options = {"action_mode": "candidates", "num_candidates": 64, **options}
    return PackingEnv(batch_size=batch_size, items=dataset, orientations=orientations, support=support,
                      seed=VALIDATION_SEED, **options)
