"""Files written whole or not at all (re-exported from `pneumatic_gym.files`, where they live so that
the physics modules can write their parameter files without importing the harness)."""

from pneumatic_gym.files import write_atomic, write_atomic_path, write_json_atomic

__all__ = ["write_atomic", "write_atomic_path", "write_json_atomic"]
