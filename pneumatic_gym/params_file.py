"""Parameter files: a plant's parameters as JSON, written whole or not at all, read back bit for bit.

One format for both plants' dataclasses (`PlantParams`, `NonlinearParams`)::

    {"format": "pneumatic-gym.NonlinearParams", "version": 1, "params": {"mass": 1.0, ...}}

Floats are written by ``repr`` (JSON's shortest round-trip form), so a float read back is the float
written, bit for bit; ``None`` (``NonlinearParams.null_pressure``) is kept as ``null``. A file may
give only some fields (the others take their defaults); an unknown field is an error naming it. A
calibration result (`pneumatic_gym.calibration.CalibrationResult.save`) is read too: its ``"params"``
block holds the fitted parameters and ``"params_format"`` names their class.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any, TypeVar

from pneumatic_gym.files import write_json_atomic

FORMAT_PREFIX = "pneumatic-gym."
VERSION = 1
CALIBRATION_FORMAT = FORMAT_PREFIX + "CalibrationResult"

T = TypeVar("T")


def params_format(cls: type) -> str:
    """The ``"format"`` string of a parameter class's files, e.g. ``"pneumatic-gym.NonlinearParams"``."""
    return FORMAT_PREFIX + cls.__name__


def params_document(params: Any) -> dict[str, Any]:
    """The JSON document of a parameter dataclass (what `save_params` writes)."""
    return {
        "format": params_format(type(params)),
        "version": VERSION,
        "params": {f.name: getattr(params, f.name) for f in dataclasses.fields(params)},
    }


def params_sha256(params: Any) -> str:
    """The content hash of a parameter set: sha256 (hex) of its canonical JSON document.

    The document is `params_document` (every field, defaults filled in), dumped with sorted keys, no
    spaces and floats by ``repr``: the hash names the parameters, not the file's layout, so a partial
    file, the full file `save_params` writes and a calibration result of the same values hash alike.

    Examples
    --------
    >>> from pneumatic_gym import NonlinearParams
    >>> params_sha256(NonlinearParams()) == params_sha256(NonlinearParams(mass=1.0))
    True
    """
    text = json.dumps(params_document(params), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def save_params(params: Any, path: str | os.PathLike) -> Path:
    """Write ``params`` (a `PlantParams` or `NonlinearParams`) to ``path`` as JSON, atomically."""
    return write_json_atomic(path, params_document(params))


def _read_document(path: str | os.PathLike) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"parameter file {str(path)!r} does not exist")
    try:
        doc = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"parameter file {str(path)!r} is not JSON: {exc}") from exc
    if not isinstance(doc, dict) or "format" not in doc:
        raise ValueError(
            f"parameter file {str(path)!r} has no \"format\" key: not a pneumatic-gym parameter file"
        )
    if doc.get("version") != VERSION:
        raise ValueError(
            f"parameter file {str(path)!r} has \"version\": {doc.get('version')!r}; this pneumatic-gym reads "
            f"version {VERSION}"
        )
    return doc


def params_class_name(path: str | os.PathLike) -> str:
    """The name of the parameter class a file holds (``"PlantParams"`` or ``"NonlinearParams"``)."""
    doc = _read_document(path)
    fmt = doc["params_format"] if doc["format"] == CALIBRATION_FORMAT else doc["format"]
    if not isinstance(fmt, str) or not fmt.startswith(FORMAT_PREFIX):
        raise ValueError(f"parameter file {str(path)!r} has an unknown format {fmt!r}")
    return fmt[len(FORMAT_PREFIX):]


def load_params(cls: type[T], path: str | os.PathLike) -> T:
    """Read a file written by `save_params` (or a calibration result) as an instance of ``cls``.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        Naming the file: not JSON, no or another format (a `PlantParams` file read as
        `NonlinearParams`), another version, an unknown field; and the class's own validation
        errors, which name the field.
    """
    return params_from_document(cls, _read_document(path), f"parameter file {str(path)!r}")


def params_from_document(cls: type[T], doc: dict[str, Any], source: str = "parameter document") -> T:
    """The parameters of a parsed document (what `params_document` gives, or a calibration result).

    `load_params` reads a file through it; a job that carries a file's content (not its path) rebuilds
    the parameters with it. ``source`` names the document in the errors.

    Raises
    ------
    ValueError
        Naming ``source``: another format or version, no ``"params"`` object, an unknown field; and the
        class's own validation errors, which name the field.
    """
    if not isinstance(doc, dict) or doc.get("version") != VERSION:
        version = doc.get("version") if isinstance(doc, dict) else None
        raise ValueError(f"{source} has \"version\": {version!r}; this pneumatic-gym reads version {VERSION}")
    expected = params_format(cls)
    found = doc.get("params_format") if doc.get("format") == CALIBRATION_FORMAT else doc.get("format")
    if found != expected:
        raise ValueError(f"{source} holds {found!r}, not {expected!r}")
    values = doc.get("params")
    if not isinstance(values, dict):
        raise ValueError(f"{source} has no \"params\" object")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"{source}: unknown field(s) of {cls.__name__}: {', '.join(unknown)}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: {exc}") from exc
