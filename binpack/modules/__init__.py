"""Neural modules: state encoder, diffusion and categorical actors, critics, mask predictor.

Each is importable alone, speaks TensorDict (reads the env's ``height_map``, ``items``,
``action_mask``, ``candidates``) with any leading batch shape, and needs no Hydra. Actors are
logits modules under TorchRL's ``ProbabilisticActor`` (:func:`make_actor`).
"""

from binpack.modules.categorical import CategoricalLogits
from binpack.modules.critic import CandidateScorer, QValueNetwork, TwinQCritic, ValueNetwork
from binpack.modules.diffusion import DiffusionLogits, NoiseSchedule
from binpack.batched import EnvShape, PackingModule
from binpack.modules.encoder import Observation, StateEncoder, state_planes
from binpack.modules.features import (
    CANDIDATE_FEATURES,
    PLANES,
    CandidateFeatures,
    PlacementPlanes,
    candidate_placement_features,
)
from binpack.modules.policy import MASKED_LOGIT, LogitsModule, MaskPredictor, logits_module_of, make_actor, masked_logits

__all__ = [
    "CANDIDATE_FEATURES",
    "MASKED_LOGIT",
    "PLANES",
    "CandidateScorer",
    "CategoricalLogits",
    "DiffusionLogits",
    "EnvShape",
    "LogitsModule",
    "MaskPredictor",
    "NoiseSchedule",
    "Observation",
    "PackingModule",
    "PlacementPlanes",
    "QValueNetwork",
    "StateEncoder",
    "TwinQCritic",
    "ValueNetwork",
    "candidate_placement_features",
    "CandidateFeatures",
    "logits_module_of",
    "make_actor",
    "masked_logits",
    "state_planes",
]
