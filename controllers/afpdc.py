"""Adaptive Fuzzy-PD Controller, AFPDC (Xiang et al. as described in the paper's section III.B).

Table I with fixed output singletons (Fig. 4), except NVS and PVS, which sit at ``-Ma`` and ``+Ma``.
The adaptive parameter ``Ma`` comes from a meta-level fuzzy system on the same normalised error and
error change (the Fig. 3 sets, MIN premise), whose rules are Table II (`META_RULES`) and whose output
sets MaS, MaM, MaB (Fig. 5) are singletons on ``[0, ma_max]``.

Two readings of the paper (see docs/reproduction-controllers.md):

* ``ma_mode="afresh"`` (default): ``Ma_k`` is the meta system's output at the present ``(e_k, de_k)``,
  the fuzzy gain scheduling of Zhao, Tomizuka and Isaka that Xiang's meta rules follow;
* ``ma_mode="state"``: ``Ma`` is a state that starts at zero ("the NVS/PVS index ... set to zero") and
  moves towards the meta output, ``Ma_k = Ma_{k-1} + ma_rate (Ma*_k - Ma_{k-1})``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from controllers.fuzzy import (
    OUTPUT_LABELS,
    RULES,
    FuzzyController,
    _positive,
    fire_batch,
    fire_scalar,
    rule_indices,
)

__all__ = ["AFPDC", "META_RULES", "MA_LABELS", "DEFAULT_MA_SINGLETONS"]

#: Labels of the meta-level output sets (Fig. 5).
MA_LABELS: tuple[str, ...] = ("MaS", "MaM", "MaB")

#: Table II exactly as printed: rows the error NB..PB, columns the error change NB..PB.
META_RULES: tuple[tuple[str, ...], ...] = (
    ("MaB", "MaB", "MaB", "MaB", "MaB", "MaB", "MaB"),
    ("MaB", "MaB", "MaB", "MaB", "MaB", "MaB", "MaB"),
    ("MaB", "MaM", "MaM", "MaM", "MaM", "MaM", "MaB"),
    ("MaS", "MaS", "MaS", "MaS", "MaS", "MaS", "MaS"),
    ("MaB", "MaM", "MaM", "MaM", "MaM", "MaM", "MaB"),
    ("MaB", "MaB", "MaB", "MaB", "MaB", "MaB", "MaB"),
    ("MaB", "MaB", "MaB", "MaB", "MaB", "MaB", "MaB"),
)

#: Peaks of MaS, MaM, MaB as fractions of ``ma_max`` (Fig. 5): MaS at half of ``ma_max`` puts NVS/PVS
#: where the fixed controller has them (1/6), MaB moves them out to NS/PS (1/3).
DEFAULT_MA_SINGLETONS: dict[str, float] = {"MaS": 0.5, "MaM": 0.75, "MaB": 1.0}


class AFPDC(FuzzyController):
    """Adaptive fuzzy-PD controller: Table I whose NVS/PVS singletons move with ``Ma`` (Table II).

    Parameters
    ----------
    k_e : float
        Error scaling factor (1/m), eq. 3.
    k_de : float
        Error-change scaling factor (s/m), eq. 4.
    k_o : float
        Output scaling factor (full valve voltage per unit ``u_n``), eq. 5.
    rules : sequence
        The 7x7 rule table (Table I by default; `controllers.fuzzy.RULES_CORRECTED` for the sensitivity run).
    singletons : mapping, optional
        Positions of the fixed output singletons (normalised); NVS/PVS entries are ignored
        (they are ``-Ma``/``+Ma``).
    meta_rules : sequence
        The 7x7 meta rule table of 'MaS'/'MaM'/'MaB' (Table II by default).
    ma_max : float
        Top of the ``Ma`` universe (normalised output). Default 1/3, the position of PS, so that
        PVS ranges from Z to PS and the output sets keep their order.
    ma_singletons : mapping, optional
        Peaks of MaS, MaM, MaB as fractions of ``ma_max`` (default 1/2, 3/4, 1).
    ma_mode : {"afresh", "state"}
        Reading of the adaptation (module docstring).
    ma_rate : float
        In ``(0, 1]``: fraction of the gap to the meta output that ``Ma`` closes per step (``state`` mode).
    premise : {"min", "product"}
        Rule-premise operator (both rule bases).
    """

    def __init__(
        self,
        k_e: float = 20.0,
        k_de: float = 0.5,
        k_o: float = 1.0,
        rules: Sequence[Sequence[str]] = RULES,
        singletons: Mapping[str, float] | None = None,
        meta_rules: Sequence[Sequence[str]] = META_RULES,
        ma_max: float = 1.0 / 3.0,
        ma_singletons: Mapping[str, float] | None = None,
        ma_mode: str = "afresh",
        ma_rate: float = 0.05,
        premise: str = "min",
    ) -> None:
        super().__init__(k_e=k_e, k_de=k_de, k_o=k_o, rules=rules, singletons=singletons, premise=premise)
        self.meta_rules = tuple(tuple(r) for r in meta_rules)
        meta_index = rule_indices(self.meta_rules, MA_LABELS).reshape(49)
        self.ma_max = _positive("ma_max", ma_max)
        ma = dict(DEFAULT_MA_SINGLETONS)
        for label, value in dict(ma_singletons or {}).items():
            if label not in MA_LABELS:
                raise ValueError(f"unknown Ma label {label!r}; labels are {MA_LABELS}")
            if not (math.isfinite(float(value)) and float(value) >= 0.0):
                raise ValueError(f"ma_singletons[{label!r}] must be a non-negative number, got {value!r}")
            ma[label] = float(value)
        self.ma_singletons = ma
        if ma_mode not in ("afresh", "state"):
            raise ValueError(f"ma_mode must be 'afresh' or 'state', got {ma_mode!r}")
        self.ma_mode = ma_mode
        rate = float(ma_rate)
        if not (math.isfinite(rate) and 0.0 < rate <= 1.0):
            raise ValueError(f"ma_rate must lie in (0, 1], got {ma_rate!r}")
        self.ma_rate = rate
        # Ma* of each rule (Table II, Fig. 5), and the sign of Ma in each Table-I consequent
        self._meta = np.array([ma[MA_LABELS[k]] * self.ma_max for k in meta_index])
        self._meta_list = self._meta.tolist()
        nvs, pvs = OUTPUT_LABELS.index("NVS"), OUTPUT_LABELS.index("PVS")
        self._ma_sign = np.where(self._rule_label == pvs, 1.0, np.where(self._rule_label == nvs, -1.0, 0.0))
        self._fixed = np.where(self._ma_sign != 0.0, 0.0, self._table)
        self._fixed_list = self._fixed.tolist()
        self._sign_list = self._ma_sign.tolist()
        self._ma = np.zeros(1)  # the NVS/PVS index, per row; starts at zero

    @property
    def ma(self) -> np.ndarray | float:
        """The present adaptive parameter ``Ma`` (normalised output): a float, or ``(N,)`` when batched."""
        return float(self._ma[0]) if self._n == 1 else self._ma.copy()

    def config(self) -> dict[str, Any]:
        """Constructor arguments that rebuild this controller."""
        cfg = super().config()
        cfg.update(
            meta_rules=[list(r) for r in self.meta_rules],
            ma_max=self.ma_max,
            ma_singletons=dict(self.ma_singletons),
            ma_mode=self.ma_mode,
            ma_rate=self.ma_rate,
        )
        return cfg

    def _resize(self, n: int) -> None:
        super()._resize(n)
        if self._ma.shape[0] != n:
            self._ma = np.full(n, self._ma[0])

    def _clear_episode(self, rows: np.ndarray) -> None:
        self._ma[rows] = 0.0  # "the NVS and PVS index ... set to zero" at the start

    def forget(self) -> None:
        """Reset ``Ma`` to zero on every row (AFPDC learns nothing else)."""
        self._ma[:] = 0.0

    def _step_scalar(self, e: float, de: float, obs: Any) -> float:
        r00, r01, r10, r11, m00, m01, m10, m11 = fire_scalar(self.k_e * e, self.k_de * de, self._product)
        t = self._meta_list
        ma_star = m00 * t[r00] + m01 * t[r01] + m10 * t[r10] + m11 * t[r11]  # meta rules, eq. 6
        if self.ma_mode == "afresh":
            ma = ma_star
        else:
            ma = self._ma[0]
            ma = ma + self.ma_rate * (ma_star - ma)
        self._ma[0] = ma
        f, s = self._fixed_list, self._sign_list
        return self.k_o * (
            m00 * (f[r00] + s[r00] * ma)
            + m01 * (f[r01] + s[r01] * ma)
            + m10 * (f[r10] + s[r10] * ma)
            + m11 * (f[r11] + s[r11] * ma)
        )  # eqs. 5-6 with NVS = -Ma, PVS = +Ma

    def _step_batch(self, e: np.ndarray, de: np.ndarray, obs: np.ndarray) -> np.ndarray:
        r, mu = fire_batch(self.k_e * e, self.k_de * de, self._product)
        ma_star = np.einsum("ij,ij->i", mu, self._meta[r])
        if self.ma_mode == "afresh":
            self._ma = ma_star
        else:
            self._ma = self._ma + self.ma_rate * (ma_star - self._ma)
        cons = self._fixed[r] + self._ma_sign[r] * self._ma[:, None]
        return self.k_o * np.einsum("ij,ij->i", mu, cons)
