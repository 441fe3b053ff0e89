"""TorchRL modules: the physicist value and the policies."""

from pirl.modules.physicist import PhysicistValue
from pirl.modules.policies import optimal_control, prescribed_control
from pirl.modules.residual import PhysicistResidualValue

__all__ = ["PhysicistResidualValue", "PhysicistValue", "optimal_control", "prescribed_control"]
