"""The native vector env's step at N sub-envs between resets, its ``info`` dropped, held unread or read.

    pneumatic-gym info-read-out 8192 15     # N, rounds

Prints, per mode, the median over the rounds of each round's median ``env.step`` and ``vector_step``
call (ns). Each round, for each mode in turn: a reset (not timed), then 60 steps of pre-sampled
``action_space.sample()`` actions (before any setpoint switch, load change or time limit); round 0 is
a warm-up. The modes are the three ways a loop treats the ``info``:

* ``drop``: ``env.step(a)`` as a statement (nothing holds the outputs);
* ``hold``: ``obs, r, te, tr, info = env.step(a)``, never read: the variables hold the last outputs
  and ``info`` during the next step (the ordinary loop);
* ``read``: the same, and ``info["position"]`` read inside the timed step.

To compare versions, run it by its path from a directory outside both checkouts, in alternation, with
``PYTHONPATH`` at each checkout (``cd OUTSIDE && PYTHONPATH=MAIN python
CHECKOUT/pneumatic_gym/studies/info_read_out.py 8192 15``, with ``OUTSIDE``, ``MAIN`` and ``CHECKOUT``
your folders): docs/performance.md, the lazy ``info``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import pneumatic_gym

MODES = ("drop", "hold", "read")


class _TimedKernels:
    """The env's kernels with each ``vector_step`` call timed into ``times``."""

    def __init__(self, kernels: Any, times: list[int]) -> None:
        self._kernels = kernels
        self._times = times

    def __getattr__(self, name: str) -> Any:
        return getattr(self._kernels, name)

    def vector_step(self, *args: Any) -> Any:
        t0 = time.perf_counter_ns()
        result = self._kernels.vector_step(*args)
        self._times.append(time.perf_counter_ns() - t0)
        return result


def _round(env: Any, actions: list, mode: str) -> list[int]:
    env.reset(seed=0)
    times = []
    clock = time.perf_counter_ns
    if mode == "drop":
        for a in actions:
            t0 = clock()
            env.step(a)
            times.append(clock() - t0)
    elif mode == "hold":
        for a in actions:
            t0 = clock()
            obs, r, te, tr, info = env.step(a)
            times.append(clock() - t0)
        del obs, r, te, tr, info
    else:
        for a in actions:
            t0 = clock()
            obs, r, te, tr, info = env.step(a)
            info["position"]
            times.append(clock() - t0)
        del obs, r, te, tr, info
    return times


def measure(n: int, rounds: int) -> dict[str, dict[str, float]]:
    """Per mode, the median over ``rounds`` rounds of the median step and kernel call (ns), at ``n``
    sub-envs."""
    env = pneumatic_gym.PneumaticPositionVectorEnv(num_envs=n, max_episode_steps=2000)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(60)]
    kernel_times: list[int] = []
    env._kernels = _TimedKernels(env._kernels, kernel_times)
    steps: dict[str, list[float]] = {m: [] for m in MODES}
    kernels: dict[str, list[float]] = {m: [] for m in MODES}
    for r in range(rounds + 1):
        for mode in MODES:
            times = _round(env, actions, mode)
            if r:  # round 0: a warm-up
                steps[mode].append(statistics.median(times))
                kernels[mode].append(statistics.median(kernel_times))
            kernel_times.clear()
    return {m: {"step": statistics.median(steps[m]), "kernel": statistics.median(kernels[m])} for m in MODES}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    """Print `measure`'s figures as JSON (arguments: N, rounds)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("n", type=int, help="sub-envs")
    parser.add_argument("rounds", type=int, help="timed rounds (after one warm-up round)")
    args = parser.parse_args(argv)
    result = measure(args.n, args.rounds)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
