"""Kernels of the setpoint generators: `RandomSteps`' hold times and levels from its one draw.

`RandomSteps.sample` draws ``2 n_max`` uniforms in one call; everything after that draw is
`random_steps_row` (inlined into `random_steps`, what ``sample`` uses, and into the env's
`kernels.env.reset_rows`, what the vector env's autoreset uses). Also the time grid of both envs:
`first_step` (`core.first_step_at`) and the load change's `change_step`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def first_step(t, dt):  # type: ignore[no-untyped-def]
    """Index of the first sample ``k`` with ``k dt >= t`` (a float; inf stays inf): `core.first_step_at`."""
    if not math.isfinite(t):
        return math.inf
    return float(np.ceil(t / dt - 1e-9))  # (math.ceil would go through a 64-bit int here)


@njit(cache=True)
def first_steps(times, dt):  # type: ignore[no-untyped-def]
    """`first_step` of each time (a new array)."""
    out = np.empty(times.shape[0])
    for j in range(times.shape[0]):
        out[j] = first_step(times[j], dt)
    return out


@njit(cache=True)
def change_step(before, after, change_time, dt):  # type: ignore[no-untyped-def]
    """The first sample that uses the spring ``after`` (inf if the spring does not change)."""
    if math.isfinite(change_time) and after != before:
        return first_step(change_time, dt)
    return math.inf


@njit(inline="always")
def random_steps_row(draws, n_max, duration, min_hold, max_hold, low, high, min_step,  # type: ignore[no-untyped-def]
                     times, levels):  # fmt: skip
    """Switch times (s) and levels (m) of one episode into ``times``, ``levels``; returns their number.

    Holds ``min_hold + (max_hold - min_hold) d`` from the first ``n_max`` draws, summed in order (as
    ``np.cumsum``); the segments that start before ``duration``; each level uniform over
    ``[low, high]`` minus a band of ``+-min_step`` around its predecessor (the band clipped to the range).
    """
    width = max_hold - min_hold
    t = 0.0
    n = 1  # times[0] = 0 < duration
    times[0] = 0.0
    for j in range(n_max):
        t = t + (min_hold + width * draws[j])
        if t < duration and n < n_max:  # (n_max levels are drawn: never more segments)
            times[n] = t
            n += 1
        else:
            break
    span = high - low
    prev = low + span * draws[n_max]
    levels[0] = prev
    for j in range(1, n):
        d = draws[n_max + j]
        lo_gap = prev - min_step
        lo_gap = lo_gap if lo_gap > low else low
        hi_gap = prev + min_step
        hi_gap = hi_gap if hi_gap < high else high
        gap = hi_gap - lo_gap
        prev = low + d * (span - gap)
        if prev >= lo_gap:
            prev += gap
        levels[j] = prev
    return n


@njit(cache=True)
def random_steps(draws, n_max, duration, min_hold, max_hold, low, high, min_step):  # type: ignore[no-untyped-def]
    """``(times, levels)`` of one `RandomSteps` episode from its draws (``2 n_max`` uniforms)."""
    times = np.empty(n_max + 1)
    levels = np.empty(n_max + 1)
    n = random_steps_row(draws, n_max, duration, min_hold, max_hold, low, high, min_step, times, levels)
    return times[:n].copy(), levels[:n].copy()
