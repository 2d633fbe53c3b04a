"""The environments: `PneumaticPositionEnv` (the linear plant), `PneumaticPositionNonlinearEnv`, and
their native vector twins."""

from pneumatic_gym.envs.nonlinear import PneumaticPositionNonlinearEnv, PneumaticPositionNonlinearVectorEnv
from pneumatic_gym.envs.pneumatic_position import PneumaticPositionEnv
from pneumatic_gym.envs.vector import PneumaticPositionVectorEnv

__all__ = [
    "PneumaticPositionEnv",
    "PneumaticPositionVectorEnv",
    "PneumaticPositionNonlinearEnv",
    "PneumaticPositionNonlinearVectorEnv",
]
