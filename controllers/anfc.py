"""Adaptive Neuro-Fuzzy Controller, ANFC (paper section II-III.A, eqs. 1-8).

The fuzzy core of `controllers.fuzzy` (Fig. 3 input sets, MIN premise, eq. 6) with one real weight per
rule in place of Table I's singletons: 49 weights that start at zero (no knowledge of the plant) and are
updated every step by steepest descent (eqs. 7-8), each in proportion to its rule's normalised firing
strength. Table I is not used by ANFC at all: the weights *are* the output sets' positions.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from controllers.fuzzy import RULES, FuzzyController, _positive, fire_batch, fire_scalar
from pneumatic_gym.evaluation.io import write_atomic

__all__ = ["ANFC"]

_FORMAT = "pneumatic-gym controller"


class ANFC(FuzzyController):
    """Adaptive neuro-fuzzy controller: 49 rule weights learned online by eqs. 7-8.

    Each step: the error ``e`` (m) and error change ``de`` (m/s) from observation columns 2 and 3 are
    normalised (eqs. 3-4), the (at most four) firing rules give ``u_n = sum mu_j w_j / sum mu_j``
    (eq. 6) and the action ``k_o u_n`` (eq. 5, clipped to ``[-1, 1]``). Then, with learning on, the
    weights that fired move by steepest descent (eqs. 7-8)::

        w_j <- w_j - eta * (mu_j / sum mu) * s

    where the learning signal ``s`` stands for eq. 8's ``(y - y_r)``:

    * ``learning_signal="error"`` (default; eq. 8 as printed): ``s = y - y_r = -e_n``, the
      normalised error (saturated at the universe's edge).
    * ``learning_signal="feedback"`` (the abstract and Fig. 1, feedback-error learning):
      ``s = -(kp_fb e_n + kd_fb de_n)``, minus the output of a conventional PD controller on the
      normalised (saturated) inputs. On the default plant it learns about as fast as the error
      signal, and its derivative term destabilises the learning at high ``eta`` (reproduction notes).

    Anti-windup: weights stay in ``[-weight_bound, weight_bound]``, and while the valve is saturated an
    update that would push the action further into saturation is skipped.

    ``leakage`` (not in the paper; default 0, off) adds sigma-modification to the fired rules, the
    textbook remedy for parameter drift in adaptive control: ``w_j <- w_j - eta (mu_j / sum mu)
    (s + leakage (w_j - w0_j))``, pulling each updated weight back towards its initial value ``w0_j``
    (docs/results.md, "Long runs": eqs. 7-8 alone drift into a limit cycle at light loads).

    Parameters
    ----------
    k_e : float
        Error scaling factor (1/m), eq. 3. Default 10: a 0.1 m error is PB. Larger values make the
        learned surface (which saturates to +-1 outside the Z row) too steep for the pneumatic
        resonance, and the loop chatters.
    k_de : float
        Error-change scaling factor (s/m), eq. 4.
    k_o : float
        Output scaling factor (full valve voltage per unit ``u_n``), eq. 5.
    eta : float
        Learning rate (per step), eq. 7. ``eta / dt`` acts like an integral gain gated by the rules.
    learning_signal : {"feedback", "error"}
        What stands for ``(y - y_r)`` in eq. 8 (see above).
    feedback_gains : tuple of float
        ``(kp_fb, kd_fb)`` of the conventional PD whose output is the learning signal (normalised units).
    weight_bound : float
        Weights are clipped to ``[-weight_bound, weight_bound]`` (normalised output).
    learning : bool
        Update the weights (True) or freeze them (False). Settable at any time.
    premise : {"min", "product"}
        Rule-premise operator.
    weights : array_like, optional
        Initial weights, shape (7, 7) (rows error NB..PB, columns error change NB..PB); zeros if omitted.
    leakage : float
        Sigma-modification gain (>= 0; 0, the default, is eqs. 7-8 as printed).

    Examples
    --------
    >>> import numpy as np
    >>> from controllers import ANFC
    >>> c = ANFC()
    >>> c.predict(np.array([0.0, 0.05, 0.05, 0.0]))[0]  # zero weights: no action yet
    array([0.], dtype=float32)
    >>> bool(np.any(c.weights != 0))  # but it has learned from the error
    True
    """

    def __init__(
        self,
        k_e: float = 10.0,
        k_de: float = 0.3,
        k_o: float = 1.0,
        eta: float = 0.1,
        learning_signal: str = "error",
        feedback_gains: Sequence[float] = (1.0, 1.0),
        weight_bound: float = 1.0,
        learning: bool = True,
        premise: str = "min",
        weights: Any = None,
        leakage: float = 0.0,
    ) -> None:
        super().__init__(k_e=k_e, k_de=k_de, k_o=k_o, rules=RULES, premise=premise)
        self.eta = _positive("eta", eta)
        if learning_signal not in ("feedback", "error"):
            raise ValueError(f"learning_signal must be 'feedback' or 'error', got {learning_signal!r}")
        self.learning_signal = learning_signal
        gains = tuple(float(g) for g in feedback_gains)
        if len(gains) != 2 or not all(math.isfinite(g) and g >= 0.0 for g in gains) or gains[0] <= 0:
            raise ValueError(
                f"feedback_gains must be (kp_fb > 0, kd_fb >= 0), got {tuple(feedback_gains)!r}"
            )
        self.feedback_gains = gains
        self.weight_bound = _positive("weight_bound", weight_bound)
        self.learning = bool(learning)
        leakage = float(leakage)
        if not (math.isfinite(leakage) and leakage >= 0.0):
            raise ValueError(f"leakage must be a finite number >= 0, got {leakage!r}")
        self.leakage = leakage
        self._initial = np.zeros(49)
        if weights is not None:
            self._initial = self._check_weights(weights, "weights").reshape(49).copy()
        self._w = self._initial[None, :].copy()  # (rows, 49)
        self._w0 = self._w[0]  # view of row 0 used by the scalar path

    # -- learned state ---------------------------------------------------------------------------
    @staticmethod
    def _check_weights(weights: Any, name: str) -> np.ndarray:
        w = np.asarray(weights, dtype=float)
        if w.shape not in ((7, 7), (49,)) and not (w.ndim == 3 and w.shape[1:] == (7, 7)):
            raise ValueError(f"{name} must have shape (7, 7), (49,) or (N, 7, 7), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise ValueError(f"{name} must be finite")
        return w

    @property
    def weights(self) -> np.ndarray:
        """The rule weights (normalised output positions): shape (7, 7), or (N, 7, 7) when batched.

        Rows the error set NB..PB, columns the error-change set NB..PB. Assigning sets them (the
        current weights only: ``forget()`` and the leakage still refer to the initial weights given to
        the constructor).
        """
        w = self._w.reshape(self._n, 7, 7)
        return w[0].copy() if self._n == 1 else w.copy()

    @weights.setter
    def weights(self, value: Any) -> None:
        w = self._check_weights(value, "weights")
        if w.ndim == 3:
            self._n = w.shape[0]
            self._w = w.reshape(self._n, 49).copy()
        else:
            self._w = np.broadcast_to(w.reshape(49), (self._n, 49)).copy()
        self._w0 = self._w[0]

    def forget(self) -> None:
        """Return every row's weights to their initial values (zeros unless given)."""
        self._w = np.broadcast_to(self._initial, (self._n, 49)).copy()
        self._w0 = self._w[0]
        self.reset()

    def _resize(self, n: int) -> None:
        super()._resize(n)
        if self._w.shape[0] != n:
            self._w = np.broadcast_to(self._w[0], (n, 49)).copy()
            self._w0 = self._w[0]

    # -- control and learning (eqs. 5-8) ---------------------------------------------------------
    def _step_scalar(self, e: float, de: float, obs: Any) -> float:
        e_n = self.k_e * e
        de_n = self.k_de * de
        r00, r01, r10, r11, m00, m01, m10, m11 = fire_scalar(e_n, de_n, self._product)
        w = self._w0
        w00, w01, w10, w11 = w[r00], w[r01], w[r10], w[r11]
        u = self.k_o * (m00 * w00 + m01 * w01 + m10 * w10 + m11 * w11)  # eqs. 5-6
        if self.learning:
            # the learning signal sees the inputs as the rules do: saturated at the universe's edge
            e_s = -1.0 if e_n < -1.0 else (1.0 if e_n > 1.0 else e_n)
            if self.learning_signal == "feedback":
                de_s = -1.0 if de_n < -1.0 else (1.0 if de_n > 1.0 else de_n)
                target = self.feedback_gains[0] * e_s + self.feedback_gains[1] * de_s
            else:
                target = e_s
            # eqs. 7-8 with (y - y_r) -> -target: w_j += eta * mu_j / sum(mu) * target
            if not ((u >= 1.0 and target > 0.0) or (u <= -1.0 and target < 0.0)):  # anti-windup
                g = self.eta * target
                b = self.weight_bound
                if self.leakage:  # sigma-modification: w + m (g - eta leakage (w - w0)) per fired rule
                    lk, w0 = self.eta * self.leakage, self._initial
                    w[r00] = min(b, max(-b, w00 + m00 * (g - lk * (w00 - w0[r00]))))
                    w[r01] = min(b, max(-b, w01 + m01 * (g - lk * (w01 - w0[r01]))))
                    w[r10] = min(b, max(-b, w10 + m10 * (g - lk * (w10 - w0[r10]))))
                    w[r11] = min(b, max(-b, w11 + m11 * (g - lk * (w11 - w0[r11]))))
                else:
                    w[r00] = min(b, max(-b, w00 + g * m00))
                    w[r01] = min(b, max(-b, w01 + g * m01))
                    w[r10] = min(b, max(-b, w10 + g * m10))
                    w[r11] = min(b, max(-b, w11 + g * m11))
        return u

    def _step_batch(self, e: np.ndarray, de: np.ndarray, obs: np.ndarray) -> np.ndarray:
        e_n = self.k_e * e
        de_n = self.k_de * de
        r, mu = fire_batch(e_n, de_n, self._product)
        flat = r + (np.arange(self._n) * 49)[:, None]
        wf = self._w.reshape(-1)
        w = wf[flat]
        u = self.k_o * np.einsum("ij,ij->i", mu, w)  # eqs. 5-6
        if self.learning:
            e_s = np.clip(e_n, -1.0, 1.0)
            if self.learning_signal == "feedback":
                de_s = np.clip(de_n, -1.0, 1.0)
                target = self.feedback_gains[0] * e_s + self.feedback_gains[1] * de_s
            else:
                target = e_s
            push = ((u >= 1.0) & (target > 0.0)) | ((u <= -1.0) & (target < 0.0))
            g = np.where(push, 0.0, self.eta * target)
            if self.leakage:  # sigma-modification, the same operations as the scalar path
                lk = np.where(push, 0.0, self.eta * self.leakage)
                step = mu * (g[:, None] - lk[:, None] * (w - self._initial[r]))
            else:
                step = g[:, None] * mu
            # the four rules of a row are distinct, rows are disjoint: plain fancy assignment is exact
            wf[flat] = np.clip(w + step, -self.weight_bound, self.weight_bound)  # eqs. 7-8
        return u

    # -- persistence -----------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        """Constructor arguments (without the weights) that rebuild this controller."""
        return {
            "k_e": self.k_e,
            "k_de": self.k_de,
            "k_o": self.k_o,
            "eta": self.eta,
            "learning_signal": self.learning_signal,
            "feedback_gains": list(self.feedback_gains),
            "weight_bound": self.weight_bound,
            "learning": self.learning,
            "premise": self.premise,
            "leakage": self.leakage,
        }

    def save(self, path: str | os.PathLike[str]) -> None:
        """Save the weights (all rows) and the configuration to ``path`` (``.npz``).

        The file is written to a temporary name in the same folder and then renamed, so it appears
        whole or not at all.
        """
        save_arrays(path, type(self).__name__, self.config(), weights=self._w, initial=self._initial)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ANFC:
        """Rebuild a controller saved by `save` (weights and configuration).

        Raises
        ------
        ValueError
            If ``path`` is not a saved ANFC.
        """
        config, arrays = load_arrays(path, cls.__name__)
        try:
            c = cls(**config)
            c._initial = cls._check_weights(arrays["initial"], "initial").reshape(49).copy()
            w = np.asarray(arrays["weights"], dtype=float)
            c.weights = w.reshape(-1, 7, 7) if w.shape[0] > 1 else w.reshape(7, 7)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{os.fspath(path)!r} is not a valid saved {cls.__name__}: {exc}") from exc
        return c


def save_arrays(
    path: str | os.PathLike[str], kind: str, config: dict[str, Any], **arrays: np.ndarray
) -> None:
    """Write ``config`` and ``arrays`` as one ``.npz`` atomically (temporary file, then rename)."""
    header = json.dumps({"format": _FORMAT, "kind": kind, "config": config})
    write_atomic(path, lambda fh: np.savez(fh, header=np.array(header), **arrays), mode="wb")


def load_arrays(path: str | os.PathLike[str], kind: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read a file written by `save_arrays`; ValueError naming the file if it is not one of ``kind``."""
    name = os.fspath(path)
    try:
        with np.load(name, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            arrays = {k: np.array(data[k]) for k in data.files if k != "header"}
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 - any parse failure means "not a saved controller"
        raise ValueError(f"{name!r} is not a saved controller file ({exc})") from exc
    if not isinstance(header, dict) or header.get("format") != _FORMAT:
        raise ValueError(f"{name!r} is not a saved controller file")
    if header.get("kind") != kind:
        raise ValueError(f"{name!r} holds a saved {header.get('kind')!r}, not a {kind}")
    return dict(header.get("config", {})), arrays
