"""Neural modules: state encoder, diffusion and categorical actors, twin critic, mask predictor.

Each is importable alone and speaks TensorDict (reads the env's ``state``, ``action_mask``,
``candidates``), without Hydra.
"""

from binpack.modules.categorical import CategoricalActor
from binpack.modules.critic import QNetwork, TwinQCritic
from binpack.modules.diffusion import DiffusionActor, NoiseSchedule
from binpack.modules.encoder import StateEncoder, candidate_features, encoder_input
from binpack.modules.exploration import RandomWarmup
from binpack.modules.policy import MASKED_LOGIT, DiscretePolicy, MaskPredictor, masked_logits

__all__ = [
    "MASKED_LOGIT",
    "CategoricalActor",
    "DiffusionActor",
    "DiscretePolicy",
    "MaskPredictor",
    "NoiseSchedule",
    "QNetwork",
    "RandomWarmup",
    "StateEncoder",
    "TwinQCritic",
    "candidate_features",
    "encoder_input",
    "masked_logits",
]
