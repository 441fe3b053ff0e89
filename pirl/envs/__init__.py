"""TorchRL environments over the flows of :mod:`pirl.physics`."""

from pirl.envs.swimmer import SwimmerEnv

__all__ = ["SwimmerEnv"]
