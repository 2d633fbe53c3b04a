"""Start-up time of a fresh process: interpreter, imports, the single env and a 16-env vector env, one step.

    pneumatic-gym startup              # 5 warm-cache runs and one cold-cache run
    pneumatic-gym startup --runs 9

Each run is a new interpreter (``sys.executable -c ...``) timed from outside, from before it starts to
its exit. Warm: numba's cache as the package has it (run once first to fill it). Cold: ``NUMBA_CACHE_DIR``
pointed at an empty directory, so every kernel compiles: the first run after an install. The process
also reports whether the kernels came from the cache (numba's own counters).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

MAKE_AND_STEP = """
import json
import gymnasium as gym
import numpy as np
env = gym.make("pneumatic_gym:PneumaticPosition-v0")
env.reset(seed=0)
env.step(env.action_space.sample())
vec = gym.make_vec("pneumatic_gym:PneumaticPosition-v0", num_envs=16, vectorization_mode="vector_entry_point")
vec.reset(seed=0)
vec.step(vec.action_space.sample())
"""
"""What the timed process does (tests/test_kernels.py checks what it imports)."""

_SCRIPT = MAKE_AND_STEP + """
from pneumatic_gym.kernels import env_kernels
from pneumatic_gym.kernels.linear import LINEAR
k = env_kernels(LINEAR)
stats = [f.stats for f in (k.vector_step, k.single_step, k.reset_rows)]
print(json.dumps({"hits": sum(sum(s.cache_hits.values()) for s in stats),
                  "misses": sum(sum(s.cache_misses.values()) for s in stats),
                  "cache_path": stats[0].cache_path}))
"""


def run_once(env: dict[str, str] | None = None) -> tuple[float, dict]:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0, json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=5, help="warm-cache runs (default 5)")
    args = parser.parse_args(argv)
    run_once()  # fill the cache
    warm = [run_once() for _ in range(args.runs)]
    times = [t for t, _ in warm]
    print(f"warm cache: median {statistics.median(times):.2f} s, range {min(times):.2f}-{max(times):.2f} s "
          f"over {args.runs} runs (kernels from the cache: {warm[-1][1]['hits']}, compiled: "
          f"{warm[-1][1]['misses']}; {warm[-1][1]['cache_path']})")  # fmt: skip
    with tempfile.TemporaryDirectory() as cold_dir:
        t, info = run_once({**os.environ, "NUMBA_CACHE_DIR": cold_dir})
    print(f"cold cache: {t:.2f} s (kernels compiled: {info['misses']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
