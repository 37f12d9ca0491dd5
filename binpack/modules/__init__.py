"""Neural modules: state encoder, diffusion and categorical actors, twin critic, mask predictor.

Each is importable alone and speaks TensorDict (reads the env's ``state``, ``action_mask``,
``candidates``), without Hydra.
"""

from binpack.modules.categorical import CategoricalActor
from binpack.modules.critic import QNetwork, TwinQCritic
from binpack.modules.diffusion import DiffusionActor, NoiseSchedule
from binpack.modules.encoder import Observation, StateEncoder, candidate_features, prepare_observation
from binpack.modules.features import PLANES, PlacementPlanes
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
    "Observation",
    "PLANES",
    "PlacementPlanes",
    "candidate_features",
    "prepare_observation",
    "masked_logits",
]
