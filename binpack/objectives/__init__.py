"""Loss modules (TorchRL ``LossModule``) and the targets' horizon."""

from binpack.objectives.returns import n_step_transitions
from binpack.objectives.sac import PackingSACLoss

__all__ = ["PackingSACLoss", "n_step_transitions"]
