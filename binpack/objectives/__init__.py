"""Loss modules (TorchRL ``LossModule``) and the targets' horizon."""

from binpack.objectives.ppo import PackingPPOLoss
from binpack.objectives.returns import n_step_transitions
from binpack.objectives.sac import PackingSACLoss
from binpack.objectives.teacher import teacher_loss

__all__ = ["PackingPPOLoss", "PackingSACLoss", "n_step_transitions", "teacher_loss"]
