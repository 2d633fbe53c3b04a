"""pneumatic-gym: learning-based and adaptive position control of a pneumatic cylinder.

Importing the package registers ``PneumaticPosition-v0`` (the paper's linearised plant) and
``PneumaticPositionNonlinear-v0`` (the nonlinear plant, docs/nonlinear.md);
``gym.make("pneumatic_gym:PneumaticPosition-v0")`` also works without an explicit import.
"""

from gymnasium.envs.registration import register, registry

from pneumatic_gym import nonlinear, plant  # noqa: F401 - the plants by their first import paths
from pneumatic_gym.envs import (
    PneumaticPositionEnv,
    PneumaticPositionNonlinearEnv,
    PneumaticPositionNonlinearVectorEnv,
    PneumaticPositionVectorEnv,
)
from pneumatic_gym.envs.core import DEFAULT_DT, DEFAULT_MAX_EPISODE_STEPS
from pneumatic_gym.loads import LoadContext, SpringSchedule
from pneumatic_gym.plants.linear import PlantParams
from pneumatic_gym.plants.nonlinear import NonlinearParams

__version__ = "0.1.0"
__all__ = [
    "PlantParams",
    "NonlinearParams",
    "LoadContext",
    "SpringSchedule",
    "PneumaticPositionEnv",
    "PneumaticPositionVectorEnv",
    "PneumaticPositionNonlinearEnv",
    "PneumaticPositionNonlinearVectorEnv",
    "DEFAULT_DT",
    "DEFAULT_MAX_EPISODE_STEPS",
]

if "PneumaticPosition-v0" not in registry:
    register(
        id="PneumaticPosition-v0",
        entry_point="pneumatic_gym.envs:PneumaticPositionEnv",
        vector_entry_point="pneumatic_gym.envs:PneumaticPositionVectorEnv",
        max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
    )

if "PneumaticPositionNonlinear-v0" not in registry:
    register(
        id="PneumaticPositionNonlinear-v0",
        entry_point="pneumatic_gym.envs:PneumaticPositionNonlinearEnv",
        vector_entry_point="pneumatic_gym.envs:PneumaticPositionNonlinearVectorEnv",
        max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
    )
