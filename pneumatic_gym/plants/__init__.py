"""The two plants as peers, each its parameters and its pure physics, below the kernels that compile them.

- `pneumatic_gym.plants.linear`: the paper's linearised cylinder (`PlantParams`, state space, transfer
  function, exact ZOH in motion coordinates);
- `pneumatic_gym.plants.nonlinear`: the nonlinear cylinder (`NonlinearParams`, valve flows, chamber
  thermodynamics, friction, end stops, the state derivative).

Neither imports the kernels or the envs; `pneumatic_gym.kernels` compiles their step for the envs.
The first import paths, ``pneumatic_gym.plant`` and ``pneumatic_gym.nonlinear``, are these modules.
"""

from pneumatic_gym.plants.linear import PlantParams
from pneumatic_gym.plants.nonlinear import NonlinearParams

__all__ = ["NonlinearParams", "PlantParams"]
