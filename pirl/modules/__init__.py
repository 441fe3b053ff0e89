"""TorchRL modules: the physicist value and the policies."""

from pirl.modules.policies import optimal_control, prescribed_control

__all__ = ["optimal_control", "prescribed_control"]
