"""Determinism across processes: the same seeded runs in two fresh interpreters give the same bytes.

A run compared with itself in one process cannot see state that differs between processes (hash
seeds, import order, caches, a generator seeded from the clock); two subprocesses with different
``PYTHONHASHSEED`` can.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json, sys
import numpy as np
import controllers
from pneumatic_gym import PneumaticPositionEnv, PneumaticPositionVectorEnv
from pneumatic_gym.evaluation.runner import rollout, score
from pneumatic_gym.evaluation.scenarios import get_scenario

seed = int(sys.argv[1])
parts = []
venv = PneumaticPositionVectorEnv(6, max_episode_steps=150)
obs, _ = venv.reset(seed=seed)
rng = np.random.default_rng(seed)
parts.append(obs)
for _ in range(400):
    obs, r, te, tr, info = venv.step(rng.uniform(-1, 1, (6, 1)).astype(np.float32))
    parts += [obs, r, te, tr, info["spring_constant"], info["setpoint"]]
env = PneumaticPositionEnv(sensor_noise_std=1e-4)
obs, _ = env.reset(seed=seed)
for _ in range(300):
    obs, r, te, tr, info = env.step(np.array([0.3], np.float32))
    parts += [obs, np.float64(r), np.float64(info["spring_constant"])]
for name in ("random-steps", "paper-load-change"):
    s = get_scenario(name, quick=True, horizon_scale=0.25).with_seeds([seed, seed + 1, seed + 2])
    traj = rollout(controllers.ANFC(), s)
    parts += [traj.position, traj.voltage, traj.spring]
    parts.append(np.frombuffer(json.dumps(score(traj, s), sort_keys=True).encode(), dtype=np.uint8))
sys.stdout.buffer.write(b"".join(np.ascontiguousarray(p).tobytes() for p in parts))
"""


def _run(seed: int, hash_seed: str) -> bytes:
    env = {**os.environ, "PYTHONHASHSEED": hash_seed, "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(seed)], cwd=ROOT, env=env,
                          capture_output=True, timeout=300, check=True)  # fmt: skip
    return done.stdout


def test_seeded_runs_are_byte_identical_across_processes():
    first, second = _run(7, "1"), _run(7, "2")
    assert len(first) > 100_000
    assert first == second
    assert _run(8, "1") != first  # the bytes do depend on the seed: the comparison can fail
