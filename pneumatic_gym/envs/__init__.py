"""The environments: `PneumaticPositionEnv` and its native vector twin."""

from pneumatic_gym.envs.pneumatic_position import PneumaticPositionEnv
from pneumatic_gym.envs.vector import PneumaticPositionVectorEnv

__all__ = ["PneumaticPositionEnv", "PneumaticPositionVectorEnv"]
