"""Argument checks shared by the plant, loads, references and both envs (one rule everywhere).

A *real number* is a Python ``int`` or ``float``, a NumPy integer or floating scalar, or a 0-d array of
one; bools (Python or NumPy), strings, complex numbers and other objects are not, even where ``float()``
would convert them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["real_number", "check_real_dtype"]


def real_number(name: str, value: Any) -> float:
    """``value`` as a float if it is a real number (see the module), else a `ValueError` naming ``name``.

    Finiteness and range are the caller's checks.

    Examples
    --------
    >>> real_number("dt", np.float32(0.5))
    0.5
    >>> real_number("dt", True)
    Traceback (most recent call last):
    ...
    ValueError: dt must be a real number, got True (bool)
    """
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    return float(value)


def check_real_dtype(name: str, array: np.ndarray) -> np.ndarray:
    """``array`` unchanged if its dtype is integer or floating, else a `ValueError` naming ``name``."""
    if array.dtype.kind not in "iuf":
        raise ValueError(f"{name} must hold real numbers, got dtype {array.dtype} ({array!r})")
    return array
