"""Loss modules for a physicist critic, for any TorchRL project to import."""

from pirl.objectives.physicist import ActorPhysicistLoss, PhysicistPPOLoss

__all__ = ["ActorPhysicistLoss", "PhysicistPPOLoss"]
