"""The linear plant by its first import path: ``pneumatic_gym.plant`` is `pneumatic_gym.plants.linear`.

``from pneumatic_gym.plant import PlantParams, discretize`` keeps working: importing this module gives
the module `pneumatic_gym.plants.linear` itself (the same object, so every name, private ones included,
and any patch of it are the same).

Examples
--------
>>> import pneumatic_gym.plant, pneumatic_gym.plants.linear
>>> pneumatic_gym.plant is pneumatic_gym.plants.linear
True
"""

import sys

from pneumatic_gym.plants import linear as _linear

sys.modules[__name__] = _linear
