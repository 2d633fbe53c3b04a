"""`PneumaticPositionNonlinear-v0` and its native vector twin: checkers, the plant as the kernel steps it,
native == sync, the small-signal match with the linear env, v0's surface."""

from __future__ import annotations

import json
import os
import pickle
import re
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import pneumatic_gym
from pneumatic_gym import (
    LoadContext,
    NonlinearParams,
    PlantParams,
    PneumaticPositionNonlinearEnv,
    PneumaticPositionNonlinearVectorEnv,
)
from pneumatic_gym.kernels.nonlinear import integrate, rest_states, substeps_for
from pneumatic_gym.references import Constant, Sine, SquareWave
from tests.test_vector_env import compare

ID = "PneumaticPositionNonlinear-v0"
DT = pneumatic_gym.DEFAULT_DT


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"observe_pressures": True}, {"load": LoadContext(observable=True)},
     {"reference": Sine(), "sensor_noise_std": 1e-4, "valve_deadband": 0.2,
      "params": NonlinearParams(spool_time_constant=0.004, leak_conductance=1e-11)}],
)  # fmt: skip
def test_gymnasium_check_env_warnings_as_errors(kwargs: dict) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(ID, **kwargs).unwrapped)


def test_sb3_check_env_warnings_as_errors() -> None:
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(PneumaticPositionNonlinearEnv(), warn=True)
        sb3_checker.check_env(PneumaticPositionNonlinearEnv(observe_pressures=True), warn=True)


def test_registration_and_v0_surface() -> None:
    spec = gym.spec(ID)
    assert spec.max_episode_steps == gym.spec("PneumaticPosition-v0").max_episode_steps
    env = gym.make("pneumatic_gym:" + ID)
    linear = gym.make("PneumaticPosition-v0")
    assert env.action_space == linear.action_space
    assert env.observation_space == linear.observation_space  # the default observation
    obs, info = env.reset(seed=0)
    obs_l, info_l = linear.reset(seed=0)
    assert set(info) == set(info_l)
    np.testing.assert_array_equal(obs, obs_l)  # same draws: same setpoint and load
    assert info["spring_constant"] == info_l["spring_constant"]
    obs, r, te, tr, info = env.step(np.array([0.3], dtype=np.float32))
    assert set(info) == set(info_l) and isinstance(r, float) and not (te or tr)


def test_reset_at_rest_at_the_balanced_null_pressure() -> None:
    for params in (NonlinearParams(), NonlinearParams.ideal(critical_ratio=0.528)):
        env = PneumaticPositionNonlinearEnv(params=params)
        env.reset(seed=1)
        lin = params.linear_equivalent()
        np.testing.assert_array_equal(env.state, [lin.p_p0, lin.p_n0, 0.0, 0.0])
        assert env.chamber_pressures == (lin.p_p0, lin.p_n0)
        assert isinstance(env.params, NonlinearParams)


def test_initial_state_option_is_the_absolute_state_it_reads() -> None:
    env = PneumaticPositionNonlinearEnv()
    start = [3.1e5, 5.2e5, 0.01, 0.05]
    env.reset(seed=0, options={"initial_state": start})
    np.testing.assert_array_equal(env.state, start)  # as given, bit for bit (no rest pressure added)
    assert env.chamber_pressures == (3.1e5, 5.2e5)
    with pytest.raises(ValueError, match="end stop"):
        env.reset(options={"initial_state": [4e5, 4e5, 0.1, 0.0]})
    with pytest.raises(ValueError, match="substeps"):
        env.reset(options={"spring_constant": 1e5})


@pytest.mark.parametrize("state, entry", [
    ([1.05e7, 4e5, 0.0, 0.0], "p_p = 10500000.0 Pa"),  # 105 bar: accepted before as a deviation
    ([4e5, 1.2e6 * (1 + 1e-12), 0.0, 0.0], "p_n = 1200000.0000012 Pa"),  # just past 2 p_supply
    ([0.0, 4e5, 0.0, 0.0], "p_p = 0.0 Pa"),
    ([2.0e4, -1.0e4, 0.01, 0.05], "p_n = -10000.0 Pa"),  # an old-style deviation: refused, not shifted
])  # fmt: skip
def test_start_pressures_outside_0_to_2_p_supply_are_refused(state, entry) -> None:
    env = PneumaticPositionNonlinearEnv()
    with pytest.raises(ValueError, match=re.escape(f"{entry} (absolute), outside (0, 2 p_supply]")) as err:
        env.reset(seed=0, options={"initial_state": state})
    assert "absolute state [p_p, p_n, x, v]" in str(err.value)
    vec = PneumaticPositionNonlinearVectorEnv(num_envs=2)
    with pytest.raises(ValueError, match=re.escape(entry)):
        vec.reset(seed=0, options={"initial_state": [state, [4e5, 4e5, 0.0, 0.0]]})
    top = 2.0 * env.params.p_supply  # the bounds themselves: 2 p_supply is in, as the observation box is
    env.reset(seed=0, options={"initial_state": [top, 1.0, 0.0, 0.0]})
    np.testing.assert_array_equal(env.state, [top, 1.0, 0.0, 0.0])


def test_wrong_shape_describes_the_absolute_convention() -> None:
    for bad in ([4e5, 4e5, 0.0], [4e5, 4e5, 0.0, 0.0, 0.0]):  # 5 entries only with a spool lag
        with pytest.raises(ValueError, match=r"the absolute state \[p_p, p_n, x, v\] \(Pa abs"):
            PneumaticPositionNonlinearEnv().reset(options={"initial_state": bad})
    spool = PneumaticPositionNonlinearEnv(params=NonlinearParams(spool_time_constant=0.002))
    with pytest.raises(ValueError, match="plus the spool's command"):
        spool.reset(options={"initial_state": [4e5, 4e5, 0.0]})
    with pytest.raises(ValueError, match=r"shape \(3, k\)"):
        PneumaticPositionNonlinearVectorEnv(num_envs=3).reset(options={"initial_state": np.full((2, 4), 4e5)})


def test_params_must_be_nonlinear() -> None:
    with pytest.raises(ValueError, match="NonlinearParams"):
        PneumaticPositionNonlinearEnv(params=PlantParams())
    with pytest.raises(ValueError, match="NonlinearParams"):
        gym.make_vec(ID, num_envs=2, params=PlantParams())


def _kernel_positions(params: NonlinearParams, springs: list[float], change: int, volts: np.ndarray):
    """The bare kernel with the spring switched at sample ``change`` (as the env's load change)."""
    n = substeps_for(params, DT, 2.0 * LoadContext().spring_bounds[1])
    st = rest_states(params)
    out = []
    for k, u in enumerate(volts):
        row = params.replace(spring=springs[0] if k < change else springs[1]).row
        integrate(np.array([row]), st, np.array([u]), DT, n)
        out.append(st[0].copy())
    return np.array(out)


def test_env_steps_the_kernel_physics() -> None:
    """The env's trajectory is the bare integrator's, bit for bit, through a load change."""
    params = NonlinearParams(spool_time_constant=0.002)
    env = PneumaticPositionNonlinearEnv(params=params, reference=Constant(0.0))
    env.reset(seed=0, options={"spring_constant": 800.0, "spring_after": 2500.0, "change_time": 0.5})
    rng = np.random.default_rng(0)
    actions = (0.4 * rng.uniform(-1, 1, 300)).astype(np.float32)
    got = []
    for a in actions:
        _, _, te, _, info = env.step(np.array([a]))
        assert not te
        got.append([*env.state, info["position"], info["spring_constant"]])
    got = np.array(got)
    ref = _kernel_positions(params, [800.0, 2500.0], 100, actions.astype(float) * params.max_voltage)
    np.testing.assert_array_equal(got[:, :5], ref)
    np.testing.assert_array_equal(got[:, 5], ref[:, 2])
    assert got[98, 6] == 800.0 and got[99, 6] == 2500.0


def test_end_stop_terminates_on_the_stop() -> None:
    env = PneumaticPositionNonlinearEnv(reference=Constant(0.0), observe_pressures=True)
    env.reset(seed=0)
    for _ in range(200):
        obs, _, te, _, info = env.step(np.array([1.0], dtype=np.float32))
        if te:
            break
    assert te and info["position"] == 0.5 * env.params.stroke and env.state[3] == 0.0
    assert obs[0] == np.float32(0.1)
    np.testing.assert_array_equal(obs[4:6], np.float32(env.chamber_pressures))
    held = env.state.copy()
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        obs2, r2, te2, _, info2 = env.step(np.array([-1.0], dtype=np.float32))  # past the end: held
    np.testing.assert_array_equal(env.state, held)
    assert te2 and r2 == 0.0 and obs2[0] == obs[0] and info2["position"] == info["position"]
    np.testing.assert_array_equal(obs2[4:6], obs[4:6])
    assert info2["pressure_valid"] == info["pressure_valid"]


def test_observed_pressures_are_the_true_pressures() -> None:
    env = PneumaticPositionNonlinearEnv(observe_pressures=True, reference=Constant(0.02))
    env.reset(seed=0)
    for _ in range(50):
        obs, _, _, _, info = env.step(np.array([0.8], dtype=np.float32))
        np.testing.assert_array_equal(obs[4:6], np.array(env.chamber_pressures, dtype=np.float32))
        p_p, p_n = env.chamber_pressures
        lo, hi = env.params.p_atm, env.params.p_supply
        assert info["pressure_valid"] == (lo <= p_p <= hi and lo <= p_n <= hi)
    assert env.observation_space.high[4] == 2 * env.params.p_supply and env.observation_space.low[4] == 0


def test_small_signal_matches_the_linear_env() -> None:
    """The issue's square wave (0.5 s period over 2 s), scaled so the linear response peaks at 0.5 mm:
    the nonlinear env with ideal() parameters and the linear env with linear_equivalent() parameters agree
    within 2 % of the peak."""
    ideal = NonlinearParams.ideal()
    wave = np.where((np.arange(400) * DT % 0.5) < 0.25, 1.0, -1.0)

    def positions(env: gym.Env, scale: float) -> np.ndarray:
        env.reset(seed=0, options={"spring_constant": 1000.0, "reference": 0.0})
        return np.array([env.step(np.array([scale * u], dtype=np.float32))[4]["position"] for u in wave])

    linear = gym.make("PneumaticPosition-v0", params=ideal.linear_equivalent())
    x_lin = positions(linear, 0.01)
    scale = 0.01 * 5e-4 / np.abs(x_lin).max()
    x_lin = positions(linear, scale)
    x_non = positions(gym.make(ID, params=ideal), scale)
    peak = np.abs(x_lin).max()
    assert peak == pytest.approx(5e-4, rel=1e-3)
    error = np.abs(x_non - x_lin).max() / peak
    assert 0.001 < error < 0.02


@pytest.mark.parametrize(
    "kwargs",
    [{"load": LoadContext(change_probability=1.0, change_time_range=(0.1, 0.4))},
     {"observe_pressures": True, "sensor_noise_std": 1e-4, "valve_deadband": 0.3,
      "params": NonlinearParams(spool_time_constant=0.003, leak_conductance=1e-11)},
     {"reference": SquareWave(low=-0.03, high=0.03, period=0.6),
      "load": LoadContext(split="test", observable=True)}],
)  # fmt: skip
def test_native_equals_sync(kwargs: dict) -> None:
    sync = gym.make_vec(ID, num_envs=3, vectorization_mode="sync", max_episode_steps=150, **kwargs)
    native = gym.make_vec(ID, num_envs=3, max_episode_steps=150, **kwargs)
    assert isinstance(native.unwrapped, PneumaticPositionNonlinearVectorEnv)
    assert compare(sync, native, steps=500, seed=4) >= 6


def test_same_step_autoreset_equals_sync_and_pickle() -> None:
    mode = AutoresetMode.SAME_STEP
    sync = gym.make_vec(ID, num_envs=3, vectorization_mode="sync", max_episode_steps=40,
                        vector_kwargs={"autoreset_mode": mode})  # fmt: skip
    native = gym.make_vec(ID, num_envs=3, max_episode_steps=40, autoreset_mode=mode)
    np.testing.assert_array_equal(sync.reset(seed=2)[0], native.reset(seed=2)[0])
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(200):
        a = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        s, v = sync.step(a), native.step(a)
        for j in range(4):
            np.testing.assert_array_equal(s[j], v[j], err_msg=f"item {j} at step {t}")
        if "final_obs" in s[4]:
            done = s[4]["_final_obs"]
            np.testing.assert_array_equal(done, v[4]["_final_obs"])
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(s[4]["final_obs"][i], v[4]["final_obs"][i])
            ends += int(done.sum())
    assert ends >= 10
    env = PneumaticPositionNonlinearVectorEnv(num_envs=2, max_episode_steps=40)
    env.reset(seed=3)
    clone = pickle.loads(pickle.dumps(env))
    a = np.full((2, 1), 0.2, dtype=np.float32)
    np.testing.assert_array_equal(env.step(a)[0], clone.step(a)[0])
    assert env.chamber_pressures.shape == (2, 2)


def test_env_kernels_as_plain_python_give_the_same_numbers() -> None:
    """The nonlinear plant through the env kernels, compiled and as plain Python (a subprocess)."""
    code = (
        "import json, numpy as np, gymnasium as gym, pneumatic_gym\n"
        "env = gym.make_vec('PneumaticPositionNonlinear-v0', num_envs=2, max_episode_steps=30,\n"
        "                   observe_pressures=True)\n"
        "obs, _ = env.reset(seed=2)\n"
        "rng = np.random.default_rng(2)\n"
        "out = [obs.tolist()]\n"
        "for _ in range(60):\n"
        "    o, r, te, tr, _ = env.step(rng.uniform(-1, 1, (2, 1)).astype(np.float32))\n"
        "    out.append(o.tolist() + [r.tolist()])\n"
        "print(json.dumps(out))\n"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    runs = []
    for flag in ("1", "0"):
        res = subprocess.run([sys.executable, "-c", code], env={**env, "NUMBA_DISABLE_JIT": flag}, cwd=root,
                             capture_output=True, text=True, check=True, timeout=300)  # fmt: skip
        runs.append(json.loads(res.stdout))
    assert runs[0] == runs[1]


def test_render_rgb_array_shows_the_true_pressures() -> None:
    env = PneumaticPositionNonlinearEnv(render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(40):
        env.step(np.array([0.6], dtype=np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape == first.shape
    assert np.any(frame != first)
