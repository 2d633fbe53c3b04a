"""The fuzzy core shared by ANFC, AFPDC and FuzzyPD (paper section II, eqs. 1-6, Fig. 3, Table I).

Two inputs, the normalised error ``e_n = k_e e`` (eq. 3) and error change ``de_n = k_de de`` (eq. 4),
each covered by seven triangular sets NB..PB with uniform peaks on ``[-1, 1]`` (our reading of Fig. 3);
the outer sets saturate (shoulders), so inputs outside the universe count as fully NB or PB. Rules
have singleton consequents; the premise is MIN (product as an option) and the output is the
weighted average of eq. 6, scaled by ``k_o`` (eq. 5).

Because neighbouring sets form a partition of unity, at most two sets per input and so at most four
rules fire at a time. The scalar path (`fire_scalar`) touches only those four with Python floats; the
batched path (`fire_batch`) does the same with arrays, one row per episode.

`FuzzyController` turns the core into a policy with the protocol of
``pneumatic_gym.evaluation.protocol`` (SB3's ``predict``); `FuzzyPD` is Table I with fixed singletons,
the non-adaptive ablation. ANFC and AFPDC subclass `FuzzyController`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from pneumatic_gym.evaluation.protocol import observation_batch

__all__ = [
    "INPUT_LABELS",
    "OUTPUT_LABELS",
    "DEFAULT_SINGLETONS",
    "RULES",
    "RULES_CORRECTED",
    "PEAKS",
    "memberships",
    "rule_indices",
    "active_sets",
    "fire_scalar",
    "fire_batch",
    "infer",
    "FuzzyController",
    "FuzzyPD",
]

#: The seven input sets of Fig. 3, from negative big to positive big.
INPUT_LABELS: tuple[str, ...] = ("NB", "NM", "NS", "Z", "PS", "PM", "PB")
#: The nine output labels of section II.
OUTPUT_LABELS: tuple[str, ...] = ("NB", "NM", "NS", "NVS", "Z", "PVS", "PS", "PM", "PB")
#: Peaks of the input sets on the normalised universe (uniform: the natural reading of Fig. 3).
PEAKS: tuple[float, ...] = tuple(-1.0 + i / 3.0 for i in range(7))
#: Output singleton positions (normalised output ``u_n``); NVS/PVS half-way between Z and NS/PS.
DEFAULT_SINGLETONS: dict[str, float] = {
    "NB": -1.0,
    "NM": -2.0 / 3.0,
    "NS": -1.0 / 3.0,
    "NVS": -1.0 / 6.0,
    "Z": 0.0,
    "PVS": 1.0 / 6.0,
    "PS": 1.0 / 3.0,
    "PM": 2.0 / 3.0,
    "PB": 1.0,
}

#: Table I exactly as printed: rows the error NB..PB, columns the error change NB..PB.
RULES: tuple[tuple[str, ...], ...] = (
    ("NB", "NB", "NB", "NB", "NM", "NS", "NVS"),
    ("NM", "NM", "NM", "NM", "NS", "NVS", "Z"),
    ("NS", "NS", "NVS", "NVS", "NVS", "Z", "PVS"),
    ("NS", "NVS", "Z", "Z", "Z", "PVS", "PS"),
    ("NVS", "Z", "PVS", "PVS", "PVS", "PS", "PS"),
    ("Z", "PS", "PVS", "PM", "PM", "PM", "PM"),  # suspected misprint: the mirror of NM is Z PVS PS
    ("PVS", "PS", "PM", "PB", "PB", "PB", "PB"),
)
#: Table I with row PM replaced by the mirror image of row NM (``Z PVS PS PM PM PM PM``).
RULES_CORRECTED: tuple[tuple[str, ...], ...] = (
    RULES[:5] + (("Z", "PVS", "PS", "PM", "PM", "PM", "PM"),) + RULES[6:]
)


# -- membership functions (Fig. 3) ---------------------------------------------------------------


def active_sets(x: float) -> tuple[int, float, float]:
    """The (at most two) active input sets at a normalised input, with Python floats.

    Returns ``(i, mu_i, mu_{i+1})`` with ``0 <= i <= 5``: sets ``i`` and ``i + 1`` are the only ones
    with non-zero membership. Outside ``[-1, 1]`` the shoulder set is fully active.
    """
    t = (x + 1.0) * 3.0
    if t <= 0.0:
        return 0, 1.0, 0.0
    if t >= 6.0:
        return 5, 0.0, 1.0
    if t != t:  # NaN
        raise ValueError("fuzzy input is NaN")
    i = int(t)
    f = t - i
    return i, 1.0 - f, f


def _active_batch(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.clip((x + 1.0) * 3.0, 0.0, 6.0)
    i = np.minimum(t.astype(np.intp), 5)
    return i, t - i


def memberships(x: np.ndarray | float) -> np.ndarray:
    """Membership grades of the seven input sets (Fig. 3), shape ``x.shape + (7,)``.

    Triangles with uniform peaks `PEAKS` and half-width 1/3; NB and PB saturate at 1 outside
    ``[-1, 1]``. The grades sum to one everywhere (a partition of unity).
    """
    x = np.asarray(x, dtype=float)
    mu = np.maximum(0.0, 1.0 - 3.0 * np.abs(x[..., None] - np.asarray(PEAKS)))
    mu[..., 0] = np.where(x <= -1.0, 1.0, mu[..., 0])
    mu[..., 6] = np.where(x >= 1.0, 1.0, mu[..., 6])
    return mu


# -- rule base and inference (Table I, eq. 6) ----------------------------------------------------


def rule_indices(table: Sequence[Sequence[str]], labels: Sequence[str] = OUTPUT_LABELS) -> np.ndarray:
    """Check a 7x7 rule table of labels and return it as integer label indices, shape (7, 7).

    Raises
    ------
    ValueError
        If the table is not 7x7 or holds a label outside ``labels``.
    """
    rows = list(table)
    if len(rows) != 7 or any(isinstance(r, str) or len(r) != 7 for r in rows):
        raise ValueError(f"rule table must be 7x7 (rows error NB..PB, columns error change), got {table!r}")
    index = {name: k for k, name in enumerate(labels)}
    out = np.empty((7, 7), dtype=np.intp)
    for i, row in enumerate(rows):
        for j, label in enumerate(row):
            if label not in index:
                raise ValueError(
                    f"rule table entry ({INPUT_LABELS[i]}, {INPUT_LABELS[j]}) = {label!r} is not one "
                    f"of the labels {tuple(labels)}"
                )
            out[i, j] = index[label]
    return out


def fire_scalar(
    e_n: float, de_n: float, product: bool = False
) -> tuple[int, int, int, int, float, float, float, float]:
    """The four possibly firing rules at one input and their normalised firing strengths.

    Returns ``(r00, r01, r10, r11, m00, m01, m10, m11)``: flat rule indices ``7 i + j`` (rows the
    error set, columns the error-change set) and firing strengths divided by their sum, so eq. 6's
    output is ``sum m w``. MIN premise by default, product if ``product``.
    """
    i, a0, a1 = active_sets(e_n)
    j, b0, b1 = active_sets(de_n)
    if product:
        m00, m01, m10, m11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1  # sums to one already
    else:
        m00 = a0 if a0 < b0 else b0
        m01 = a0 if a0 < b1 else b1
        m10 = a1 if a1 < b0 else b0
        m11 = a1 if a1 < b1 else b1
        s = m00 + m01 + m10 + m11  # >= 1/2: one set of each input has grade >= 1/2
        m00, m01, m10, m11 = m00 / s, m01 / s, m10 / s, m11 / s
    r = 7 * i + j
    return r, r + 1, r + 7, r + 8, m00, m01, m10, m11


def fire_batch(
    e_n: np.ndarray, de_n: np.ndarray, product: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Batched `fire_scalar`: rule indices and normalised strengths, each of shape ``(N, 4)``."""
    i, fa = _active_batch(np.asarray(e_n, dtype=float))
    j, fb = _active_batch(np.asarray(de_n, dtype=float))
    a = np.stack([1.0 - fa, fa], axis=-1)  # (N, 2)
    b = np.stack([1.0 - fb, fb], axis=-1)
    if product:
        mu = (a[:, :, None] * b[:, None, :]).reshape(-1, 4)
    else:
        mu = np.minimum(a[:, :, None], b[:, None, :]).reshape(-1, 4)
        mu /= mu.sum(axis=1, keepdims=True)
    r = (7 * i + j)[:, None] + np.array([0, 1, 7, 8])
    return r, mu


def infer(
    e_n: np.ndarray | float,
    de_n: np.ndarray | float,
    consequents: np.ndarray,
    product: bool = False,
) -> np.ndarray:
    """Eq. 6 on normalised inputs: ``u_n = sum mu_j w_j / sum mu_j``.

    Parameters
    ----------
    e_n, de_n : array_like
        Normalised error and error change, same shape ``(N,)`` (or scalars).
    consequents : numpy.ndarray
        Rule consequents (singleton positions or ANFC weights), shape ``(7, 7)``/``(49,)`` shared by
        all rows, or ``(N, 49)`` per row.
    product : bool
        Product premise instead of MIN.

    Returns
    -------
    numpy.ndarray
        The normalised output ``u_n``, shape ``(N,)``.
    """
    e = np.atleast_1d(np.asarray(e_n, dtype=float))
    de = np.atleast_1d(np.asarray(de_n, dtype=float))
    r, mu = fire_batch(e, de, product)
    w = np.asarray(consequents, dtype=float)
    if w.ndim == 2 and w.shape == (7, 7):
        w = w.reshape(49)
    w_fired = w[r] if w.ndim == 1 else np.take_along_axis(w.reshape(len(e), 49), r, axis=1)
    return np.sum(mu * w_fired, axis=1)


# -- the policy ----------------------------------------------------------------------------------


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _singletons(values: Mapping[str, float] | None) -> dict[str, float]:
    out = dict(DEFAULT_SINGLETONS)
    for label, pos in dict(values or {}).items():
        if label not in OUTPUT_LABELS:
            raise ValueError(f"unknown output label {label!r} in singletons; labels are {OUTPUT_LABELS}")
        p = float(pos)
        if not math.isfinite(p):
            raise ValueError(f"singleton {label!r} must be finite, got {pos!r}")
        out[label] = p
    return out


class FuzzyController:
    """Base policy: Table-I fuzzy PD on the observation, with batching and per-row state.

    Reads the error ``e`` (m) and error change ``de`` (m/s) from observation columns 2 and 3 (eqs. 1
    and 2, computed by the environment as ``(e_k - e_{k-1}) / dt``), normalises them with ``k_e`` and
    ``k_de`` (eqs. 3-4), infers ``u_n`` (eq. 6) and returns ``k_o u_n`` clipped to ``[-1, 1]`` as the
    action (the valve voltage over its maximum, eq. 5).

    Subclasses override `_consequent_scalar`/`_consequents_batch` (what the rules output) and
    `_after_scalar`/`_after_batch` (adaptation after the action is chosen). Per-row state lives in
    arrays with a leading row axis; `_resize` allocates it when the batch size changes, copying row 0.
    """

    #: Environment keyword arguments this controller needs (none: the default observation).
    env_requirements: dict[str, Any] = {}
    #: A row of a batch gets the numbers of the same episode run alone, bit for bit (every operation is
    #: elementwise per row): the harness runs several seeds as one batch (tests/test_scenarios_runner.py).
    batch_exact = True

    def __init__(
        self,
        k_e: float = 20.0,
        k_de: float = 0.5,
        k_o: float = 1.0,
        rules: Sequence[Sequence[str]] = RULES,
        singletons: Mapping[str, float] | None = None,
        premise: str = "min",
    ) -> None:
        self.k_e = _positive("k_e", k_e)
        self.k_de = _positive("k_de", k_de)
        self.k_o = _positive("k_o", k_o)
        if premise not in ("min", "product"):
            raise ValueError(f"premise must be 'min' or 'product', got {premise!r}")
        self.premise = premise
        self._product = premise == "product"
        self.rules = tuple(tuple(r) for r in rules)
        self._rule_label = rule_indices(self.rules).reshape(49)
        self.singletons = _singletons(singletons)
        self._positions = np.array([self.singletons[k] for k in OUTPUT_LABELS])
        # fixed consequents of Table I: singleton position per rule (49,)
        self._table = self._positions[self._rule_label]
        self._table_list = self._table.tolist()
        self._n = 1

    # -- configuration ---------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        """Constructor arguments that rebuild this controller (JSON-serialisable)."""
        return {
            "k_e": self.k_e,
            "k_de": self.k_de,
            "k_o": self.k_o,
            "rules": [list(r) for r in self.rules],
            "singletons": dict(self.singletons),
            "premise": self.premise,
        }

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.config().items() if k not in ("rules", "singletons"))
        return f"{type(self).__name__}({args})"

    # -- protocol --------------------------------------------------------------------------------
    @property
    def num_rows(self) -> int:
        """Number of independent controller rows held (1 until a batch of N is seen)."""
        return self._n

    def reset(self, num_envs: int | None = None) -> None:
        """Start a new episode on every row (episode memory cleared, learned parameters kept).

        ``num_envs`` (optional) allocates that many rows now, each a copy of row 0's learned state.
        """
        if num_envs is not None:
            self._resize(int(num_envs))
        self._clear_episode(np.ones(self._n, dtype=bool))

    def forget(self) -> None:
        """Forget what was learned (and the episode memory) on every row."""
        self.reset()

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action for one observation ``(d,)`` -> ``(1,)`` or a batch ``(N, d)`` -> ``(N, 1)``.

        Parameters
        ----------
        observation : numpy.ndarray
            Columns ``[position (m), setpoint (m), error (m), error change (m/s), ...]``.
        state : Any
            Ignored (SB3 compatibility); returned unchanged.
        episode_start : numpy.ndarray, optional
            Bool per row: clear the episode memory of those rows before acting.
        deterministic : bool
            Ignored: the controller is deterministic.

        Returns
        -------
        tuple
            ``(action, state)``, the action float32 in ``[-1, 1]`` (voltage / max voltage).
        """
        obs = observation
        if getattr(obs, "ndim", None) == 1 or (not hasattr(obs, "ndim") and np.ndim(obs) == 1):
            if self._n != 1:
                self._resize(1)
            if episode_start is not None and bool(np.asarray(episode_start).reshape(-1)[0]):
                self._clear_episode(np.ones(1, dtype=bool))
            u = self._step_scalar(float(obs[2]), float(obs[3]), obs)
            u = -1.0 if u < -1.0 else (1.0 if u > 1.0 else u)
            return np.array([u], dtype=np.float32), state
        obs, _ = observation_batch(obs)
        if not np.isfinite(obs[:, 2:4]).all():
            raise ValueError("observation error and error change (columns 2 and 3) must be finite")
        n = obs.shape[0]
        if n != self._n:
            self._resize(n)
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.any():
                self._clear_episode(starts)
        u = self._step_batch(obs[:, 2], obs[:, 3], obs)
        return np.clip(u, -1.0, 1.0).astype(np.float32)[:, None], state

    __call__ = predict

    # -- hooks -----------------------------------------------------------------------------------
    def _resize(self, n: int) -> None:
        if n < 1:
            raise ValueError(f"number of rows must be positive, got {n}")
        self._n = n

    def _clear_episode(self, rows: np.ndarray) -> None:
        """Clear episode memory of the rows marked True (none in the fixed fuzzy PD)."""

    def _step_scalar(self, e: float, de: float, obs: Any) -> float:
        r00, r01, r10, r11, m00, m01, m10, m11 = fire_scalar(self.k_e * e, self.k_de * de, self._product)
        w = self._table_list
        return self.k_o * (m00 * w[r00] + m01 * w[r01] + m10 * w[r10] + m11 * w[r11])  # eqs. 5-6

    def _step_batch(self, e: np.ndarray, de: np.ndarray, obs: np.ndarray) -> np.ndarray:
        r, mu = fire_batch(self.k_e * e, self.k_de * de, self._product)
        return self.k_o * np.sum(mu * self._table[r], axis=1)  # eqs. 5-6


class FuzzyPD(FuzzyController):
    """Table I with fixed output singletons and no adaptation: the ablation of ANFC and AFPDC.

    A fuzzy PD-like controller: the action depends only on the present error and error change.
    See `FuzzyController` for the parameters (``k_e`` in 1/m, ``k_de`` in s/m, ``k_o`` in units of
    full valve voltage, ``rules``, ``singletons``, ``premise``).

    Examples
    --------
    >>> import numpy as np
    >>> from controllers import FuzzyPD
    >>> FuzzyPD().predict(np.array([0.0, 0.05, 0.05, 0.0]))[0]
    array([1.], dtype=float32)
    """
