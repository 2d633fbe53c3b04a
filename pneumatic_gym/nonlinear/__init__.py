"""The nonlinear plant by its first import path: ``pneumatic_gym.nonlinear`` is
`pneumatic_gym.plants.nonlinear`.

``from pneumatic_gym.nonlinear import NonlinearParams, derivative`` keeps working: importing this module
gives the module `pneumatic_gym.plants.nonlinear` itself (the same object, so every name, private ones
included, and any patch of it are the same).

Examples
--------
>>> import pneumatic_gym.nonlinear, pneumatic_gym.plants.nonlinear
>>> pneumatic_gym.nonlinear is pneumatic_gym.plants.nonlinear
True
"""

import sys

from pneumatic_gym.plants import nonlinear as _nonlinear

sys.modules[__name__] = _nonlinear
