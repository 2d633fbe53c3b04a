"""Files written whole or not at all: write to a temporary file beside the target, then rename.

Below the physics and the harness (the parameter files use it); `pneumatic_gym.evaluation.io` re-exports it.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def write_atomic_path(path: str | os.PathLike, write: Callable[[str], Any]) -> Path:
    """Call ``write(tmp_path)`` on a temporary path in the target's folder, then ``os.replace`` it.

    For writers that take a path (SB3's ``model.save``, ``savefig``, ``shutil.copyfile``). A crash or an
    exception before the rename leaves any earlier file untouched and no partial file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def write_atomic(path: str | os.PathLike, write: Callable[[IO[Any]], None], mode: str = "w") -> Path:
    """Call ``write(f)`` on a temporary file opened with ``mode``, flush it to disk, then rename it."""

    def to_path(tmp: str) -> None:
        with open(tmp, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())

    return write_atomic_path(path, to_path)


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """JSON (strict: no NaN) written whole or not at all."""
    text = json.dumps(obj, indent=2, allow_nan=False)
    return write_atomic(path, lambda f: f.write(text + "\n"))
