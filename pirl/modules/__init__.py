"""TorchRL modules: the physicist value and the policies."""

from pirl.modules.physicist import PhysicistValue
from pirl.modules.policies import optimal_control, prescribed_control
from pirl.modules.residual import PhysicistResidualValue
from pirl.modules.swarm import SwarmOptimal, SwarmPhysicistValue, SwarmPrescribed

__all__ = [
    "PhysicistResidualValue",
    "PhysicistValue",
    "SwarmOptimal",
    "SwarmPhysicistValue",
    "SwarmPrescribed",
    "optimal_control",
    "prescribed_control",
]
