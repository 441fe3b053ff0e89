"""pirl: physics-informed reinforcement learning for swimming in turbulence (TorchRL)."""

from pirl.envs import SwarmEnv, SwimmerEnv
from pirl.envs.gym import register_gym_envs
from pirl.modules import PhysicistResidualValue, PhysicistValue, SwarmPhysicistValue
from pirl.physics.config import FlowConfig
from pirl.physics.flows import flow_config, make_flow
from pirl.physics.flows.abc import ABCConfig
from pirl.physics.flows.bk import BKConfig
from pirl.physics.flows.bk_colored import BKColoredConfig

register_gym_envs()

__all__ = [
    "ABCConfig",
    "BKColoredConfig",
    "BKConfig",
    "FlowConfig",
    "PhysicistResidualValue",
    "PhysicistValue",
    "SwarmEnv",
    "SwarmPhysicistValue",
    "SwimmerEnv",
    "flow_config",
    "make_flow",
]
