"""pirl: physics-informed reinforcement learning for swimming in turbulence (TorchRL)."""

from pirl.envs import SwimmerEnv
from pirl.physics.config import ABCConfig, BKColoredConfig, BKConfig, FlowConfig, flow_config
from pirl.physics.flows import make_flow

__all__ = [
    "ABCConfig",
    "BKColoredConfig",
    "BKConfig",
    "FlowConfig",
    "SwimmerEnv",
    "flow_config",
    "make_flow",
]
