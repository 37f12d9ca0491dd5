"""Loss modules (TorchRL ``LossModule``)."""

from binpack.objectives.sac import PackingSACLoss

__all__ = ["PackingSACLoss"]
