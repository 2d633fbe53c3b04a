"""Kernels of the setpoint generators: `RandomSteps`' hold times and levels from its one draw.

`RandomSteps.sample` draws ``2 n_max`` uniforms in one call (`RandomSteps.draw`); everything after that
draw is here, for one episode (`random_steps`, what ``sample`` uses) or for a batch of them
(`random_steps_tables`, what the vector env's autoreset uses), from one per-episode function.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _random_steps_row(draws, n_max, duration, min_hold, max_hold, low, high, min_step,  # type: ignore[no-untyped-def]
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
        if t < duration:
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
    n = _random_steps_row(draws, n_max, duration, min_hold, max_hold, low, high, min_step, times, levels)
    return times[:n].copy(), levels[:n].copy()


@njit(cache=True)
def random_steps_tables(draws, n_max, duration, min_hold, max_hold, low, high, min_step, dt,  # type: ignore[no-untyped-def]
                        steps, levels, seg_lo, seg_hi):  # fmt: skip
    """Episodes ``draws[j]`` as switch steps (`core.first_step_at`: ``ceil(t / dt - 1e-9)``) and levels.

    Row ``j`` goes to ``steps[seg_lo[j]:seg_hi[j]]`` and ``levels[...]`` (flat buffers of at least
    ``m (n_max + 1)`` entries), the form `kernels.env.reset_rows` reads.
    """
    times = np.empty(n_max + 1)
    pos = 0
    for j in range(draws.shape[0]):
        n = _random_steps_row(draws[j], n_max, duration, min_hold, max_hold, low, high, min_step,
                              times, levels[pos:])  # fmt: skip
        for w in range(n):
            steps[pos + w] = math.ceil(times[w] / dt - 1e-9)
        seg_lo[j] = pos
        pos += n
        seg_hi[j] = pos
