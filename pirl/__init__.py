"""pirl: physics-informed reinforcement learning for swimming in turbulence (TorchRL)."""

from pirl.envs import SwimmerEnv
from pirl.envs.gym import register_gym_envs
from pirl.modules import PhysicistValue
from pirl.physics.config import ABCConfig, BKColoredConfig, BKConfig, FlowConfig, flow_config
from pirl.physics.flows import make_flow

register_gym_envs()

__all__ = [
    "ABCConfig",
    "BKColoredConfig",
    "BKConfig",
    "FlowConfig",
    "PhysicistValue",
    "SwimmerEnv",
    "flow_config",
    "make_flow",
]
