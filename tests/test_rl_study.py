"""benchmarks.rl_study's chatter measure on hand-made records with known answers."""

from __future__ import annotations

import numpy as np

from pneumatic_gym.evaluation.runner import Trajectories
from pneumatic_gym.studies.rl_study import chatter


def _record(setpoint: np.ndarray, voltage: np.ndarray, terminated=None) -> Trajectories:
    n, t = setpoint.shape
    ended = np.zeros(n, bool) if terminated is None else np.asarray(terminated)
    return Trajectories(time=np.arange(t) * 0.005, position=np.zeros((n, t)), setpoint=setpoint,
                        voltage=voltage, spring=np.full((n, t), 1000.0), seeds=tuple(range(n)),
                        terminated=ended)  # fmt: skip


def test_chatter_counts_only_settled_holds() -> None:
    t = 1200  # 6 s at 5 ms: setpoint steps at 2 s and 4 s
    sp = np.zeros((3, t))
    sp[:, 400:800], sp[:, 800:] = 0.05, -0.02
    k = np.arange(t)
    held = (k % 400) >= 200  # at least 1 s (200 samples) since the last switch, per 2 s hold
    u = np.zeros((3, t))
    u[0] = np.where(held, 0.3 * (-1.0) ** k, 5.0 * np.sin(k))  # +-0.3 V alternating once settled
    u[1] = np.where(held, 1.7, np.cos(k))  # constant once settled
    u[2] = 0.3 * (-1.0) ** k
    ch = chatter(_record(sp, u, terminated=[False, False, True]), settle=1.0)
    # row 0: |du| = 0.6 on every settled step, except the first step of each settled stretch, which
    # starts from the unsettled signal and is not counted (the step from k - 1 to k needs k settled)
    assert abs(ch[0] - 0.6) < 1e-12
    assert ch[1] == 0.0
    assert np.isnan(ch[2])  # ended at an end stop: excluded


def test_chatter_is_nan_without_a_settled_sample() -> None:
    sp = np.tile(np.repeat([0.0, 0.01, 0.02], 100), (1, 1))  # holds of 0.5 s only
    assert np.isnan(chatter(_record(sp, np.ones_like(sp)), settle=1.0)[0])
