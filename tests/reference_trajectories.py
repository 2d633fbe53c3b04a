"""Reference trajectories of both envs, every option: the fixture the compiled kernels must reproduce.

    python tests/reference_trajectories.py     # rewrites tests/data/reference_trajectories.npz

The fixture was recorded from main at d67e415 (the NumPy envs, before the numba kernels)
and must not be re-recorded to make a test pass: `tests/test_reference_trajectories.py` compares
every observation, reward, flag and ``info`` value against it (bit for bit on the machine that recorded
it; elsewhere flags exactly and values within the tolerance of `tests.pins`). 14 option sets x 3 time
limits (1, 300, none) x 2 envs (the single env stepped in a Gymnasium loop that resets when an
episode ends, and the native vector env of 4 sub-envs with its NEXT_STEP autoreset) are the 84
configurations of docs/performance.md; 3 more run the vector env with SAME_STEP autoresets. No run
steps the single env past the end of an episode.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import pneumatic_gym  # noqa: F401  (registers the env)
from pneumatic_gym import LoadContext, PlantParams, PneumaticPositionEnv, PneumaticPositionVectorEnv
from pneumatic_gym.references import Constant, PointToPoint, Sine, SquareWave

FIXTURE = Path(__file__).resolve().parent / "data" / "reference_trajectories.npz"
INFO_KEYS = ("time", "position", "setpoint", "voltage", "spring_constant", "pressure_valid")
STEPS = 500
NUM_ENVS = 4
LIMITS = (1, 300, None)

# (name, constructor keywords, reset options, action scale)
OPTION_SETS: tuple[tuple[str, dict[str, Any], dict[str, Any] | None, float], ...] = (
    ("default", {}, None, 1.0),
    ("noise", {"sensor_noise_std": 2e-4}, None, 1.0),
    ("deadband", {"valve_deadband": 0.3}, None, 0.5),
    ("pressures", {"observe_pressures": True}, None, 1.0),
    ("invalid_pressure", {"terminate_on_invalid_pressure": True}, None, 1.0),
    ("asymmetric", {"params": PlantParams(p_n0=3.0e5, v_p0=4.5e-5), "observe_pressures": True,
                    "terminate_on_invalid_pressure": True}, None, 0.8),
    ("initial_state", {"reference": Constant(0.0)},
     {"initial_state": [2.0e4, -2.0e4, 0.03, 0.1], "spring_constant": 2000.0}, 0.3),
    ("fixed_load", {"load": LoadContext(observable=True)}, {"spring_constant": 2500.0}, 1.0),
    ("load_changes", {"load": LoadContext(change_probability=1.0, change_time_range=(0.1, 0.5),
                                          observable=True)}, None, 1.0),
    ("option_change", {}, {"spring_constant": 800.0, "spring_after": 3000.0, "change_time": 0.3}, 1.0),
    ("test_split", {"load": LoadContext(split="test", distribution="log-uniform", randomize=True),
                    "observe_spring": True}, None, 1.0),
    ("sine", {"reference": Sine(), "sensor_noise_std": 1e-4, "valve_deadband": 0.2}, None, 0.5),
    ("square_wave", {"reference": SquareWave(period=0.4)}, None, 0.5),
    ("point_to_point", {"reference": PointToPoint(), "load": LoadContext(randomize=False)}, None, 0.5),
)  # fmt: skip


def _actions(seed: int, shape: tuple[int, ...], scale: float) -> np.ndarray:
    """Held random levels (5 to 60 steps each, so pistons reach the end stops and the pressures leave
    their range) with jitter, 3 % of the actions pushed outside [-1, 1] (the clip path), as float32."""
    rng = np.random.default_rng(seed)
    a = np.empty((STEPS,) + shape)
    t = 0
    while t < STEPS:
        hold = int(rng.integers(5, 61))
        a[t : t + hold] = rng.uniform(-1.0, 1.0, shape)
        t += hold
    a = scale * (a + 0.2 * rng.uniform(-1.0, 1.0, a.shape))
    wild = rng.random(a.shape) < 0.03
    a[wild] *= 3.0
    return a.astype(np.float32)


def run_single(kwargs: dict[str, Any], options: dict[str, Any] | None, scale: float, limit: int | None,
               seed: int) -> dict[str, np.ndarray]:
    """The single env in a Gymnasium loop (reset with the options when an episode ends)."""
    if limit is None:
        env: gym.Env = PneumaticPositionEnv(**kwargs)
    else:
        env = gym.make("PneumaticPosition-v0", max_episode_steps=limit, **kwargs)
    out: dict[str, list] = {key: [] for key in ("obs", "reward", "terminated", "truncated", "reset")}
    out.update({key: [] for key in INFO_KEYS})

    def record(obs: Any, r: float, term: bool, trunc: bool, info: dict[str, Any], reset: bool) -> None:
        for key, value in zip(("obs", "reward", "terminated", "truncated", "reset"),
                              (obs, r, term, trunc, reset), strict=True):  # fmt: skip
            out[key].append(value)
        for key in INFO_KEYS:
            out[key].append(info[key])

    obs, info = env.reset(seed=seed, options=options)
    record(obs, 0.0, False, False, info, True)
    for a in _actions(seed, (1,), scale):
        obs, r, term, trunc, info = env.step(a)
        record(obs, r, term, trunc, info, False)
        if term or trunc:
            obs, info = env.reset(options=options)
            record(obs, 0.0, False, False, info, True)
    return {key: np.array(value) for key, value in out.items()}


def run_vector(kwargs: dict[str, Any], options: dict[str, Any] | None, scale: float, limit: int | None,
               seed: int, mode: str = "NextStep") -> dict[str, np.ndarray]:
    """The native vector env (NEXT_STEP or SAME_STEP autoreset); final_obs/final_info for SAME_STEP."""
    env = PneumaticPositionVectorEnv(NUM_ENVS, max_episode_steps=limit, autoreset_mode=mode, **kwargs)
    obs, info = env.reset(seed=seed, options=options)
    n = NUM_ENVS
    out: dict[str, list] = {"obs": [obs], "reward": [np.zeros(n)], "terminated": [np.zeros(n, bool)],
                            "truncated": [np.zeros(n, bool)]}  # fmt: skip
    for key in INFO_KEYS:
        out[key] = [info[key]]
        out[f"_{key}"] = [info[f"_{key}"]]
    if mode == "SameStep":
        out["final_obs"] = [np.full(obs.shape, np.nan)]
        for key in INFO_KEYS:
            out[f"final_{key}"] = [np.full(n, np.nan)]
    for a in _actions(seed, (n, 1), scale):
        obs, r, term, trunc, info = env.step(a)
        out["obs"].append(obs)
        out["reward"].append(r)
        out["terminated"].append(term)
        out["truncated"].append(trunc)
        for key in INFO_KEYS:
            out[key].append(info[key])
            out[f"_{key}"].append(info[f"_{key}"])
        if mode == "SameStep":
            final = np.full(obs.shape, np.nan)
            finals = {key: np.full(n, np.nan) for key in INFO_KEYS}
            if "final_obs" in info:
                for i in np.flatnonzero(info["_final_obs"]):
                    final[i] = info["final_obs"][i]
                    for key in INFO_KEYS:
                        finals[key][i] = info["final_info"][key][i]
            out["final_obs"].append(final)
            for key in INFO_KEYS:
                out[f"final_{key}"].append(finals[key])
    return {key: np.array(value) for key, value in out.items()}


def configurations() -> list[tuple[str, Any]]:
    """``(name, thunk)`` for every recorded run; the thunk returns the run's arrays."""
    runs: list[tuple[str, Any]] = []
    for j, (name, kwargs, options, scale) in enumerate(OPTION_SETS):
        for limit in LIMITS:
            seed = 100 + 3 * j + LIMITS.index(limit)
            tag = f"{name}-limit{limit}"
            runs.append((f"single-{tag}",
                         lambda k=kwargs, o=options, s=scale, m=limit, d=seed: run_single(k, o, s, m, d)))
            runs.append((f"vector-{tag}",
                         lambda k=kwargs, o=options, s=scale, m=limit, d=seed: run_vector(k, o, s, m, d)))
    for j, name in enumerate(("default", "load_changes", "asymmetric")):
        _, kwargs, options, scale = next(o for o in OPTION_SETS if o[0] == name)
        runs.append((f"vector_same_step-{name}-limit60",
                     lambda k=kwargs, o=options, s=scale, d=200 + j: run_vector(k, o, s, 60, d, "SameStep")))
    return runs


def record() -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    for name, thunk in configurations():
        for key, value in thunk().items():
            arrays[f"{name}/{key}"] = value
    return arrays


def main() -> int:
    FIXTURE.parent.mkdir(parents=True, exist_ok=True)
    arrays = record()
    np.savez_compressed(FIXTURE, **arrays)
    print(f"wrote {len(configurations())} runs, {len(arrays)} arrays to {FIXTURE} "
          f"({FIXTURE.stat().st_size / 1e6:.2f} MB)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
