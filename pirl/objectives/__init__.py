"""Loss modules for a physicist critic, for any TorchRL project to import."""

from pirl.objectives.physicist import ActorPhysicistLoss, PhysicistPPOLoss
from pirl.objectives.residual import ResidualA2CLoss, ResidualPPOLoss

__all__ = ["ActorPhysicistLoss", "PhysicistPPOLoss", "ResidualA2CLoss", "ResidualPPOLoss"]
