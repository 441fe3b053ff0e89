"""TorchRL environments over the flows of :mod:`pirl.physics`."""

from pirl.envs.swarm import SwarmEnv
from pirl.envs.swimmer import SwimmerEnv

__all__ = ["SwarmEnv", "SwimmerEnv"]
