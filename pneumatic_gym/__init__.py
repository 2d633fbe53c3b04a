"""pneumatic-gym: learning-based and adaptive position control of a pneumatic cylinder.

Importing the package registers ``PneumaticPosition-v0`` (``gym.make("pneumatic_gym:PneumaticPosition-v0")``
also works without an explicit import).
"""

from gymnasium.envs.registration import register, registry

from pneumatic_gym.envs import PneumaticPositionEnv, PneumaticPositionVectorEnv
from pneumatic_gym.envs.core import DEFAULT_DT, DEFAULT_MAX_EPISODE_STEPS
from pneumatic_gym.loads import LoadContext, SpringSchedule
from pneumatic_gym.plant import PlantParams

__version__ = "0.1.0"
__all__ = [
    "PlantParams",
    "LoadContext",
    "SpringSchedule",
    "PneumaticPositionEnv",
    "PneumaticPositionVectorEnv",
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
