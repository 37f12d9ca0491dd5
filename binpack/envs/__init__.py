"""Online 3D bin packing environments: the batched TorchRL env, its kernel and item sources.

Example:
    >>> from binpack.envs import PackingEnv
    >>> env = PackingEnv(batch_size=2, items="cut2", orientations=2, support="zhao")
    >>> env.reset()["action_mask"].shape
    torch.Size([2, 200])
"""

from binpack.envs.geometry import ORIENTATIONS, SUPPORT_RULES, FeasibilityKernel, SupportParams, oriented_sizes
from binpack.envs.items import CutItems, ItemBatch, ItemSource, RandomItems, SequenceSet, make_item_source
from binpack.envs.packing import ACTION_MODES, PackingEnv

__all__ = [
    "ACTION_MODES",
    "ORIENTATIONS",
    "SUPPORT_RULES",
    "CutItems",
    "FeasibilityKernel",
    "ItemBatch",
    "ItemSource",
    "PackingEnv",
    "RandomItems",
    "SequenceSet",
    "SupportParams",
    "make_item_source",
    "oriented_sizes",
]

from binpack.envs.gym_wrapper import ENV_ID, PackingGymEnv, register_envs  # noqa: E402

register_envs()
__all__ += ["ENV_ID", "PackingGymEnv", "register_envs"]
