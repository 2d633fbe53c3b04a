"""The single environment: Gymnasium/SB3 checkers, the public surface, bad input, determinism."""

from __future__ import annotations

import copy
import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pneumatic_gym
from pneumatic_gym import LoadContext, PlantParams, PneumaticPositionEnv
from pneumatic_gym.plant import motion_coefficients, motion_step
from pneumatic_gym.references import Constant, PointToPoint, Ramp, RandomSteps, Sine, SquareWave

INFO_KEYS = ("time", "position", "setpoint", "voltage", "spring_constant")


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"observe_pressures": True}, {"load": LoadContext(observable=True)},
     {"reference": Sine(), "sensor_noise_std": 1e-4, "valve_deadband": 0.2}],
)  # fmt: skip
def test_gymnasium_check_env_warnings_as_errors(kwargs: dict) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # through gym.make, so that check_env also builds the env in every declared render mode
        check_env(gym.make("PneumaticPosition-v0", **kwargs).unwrapped)


def test_sb3_check_env_warnings_as_errors() -> None:
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(PneumaticPositionEnv(), warn=True)
        sb3_checker.check_env(PneumaticPositionEnv(observe_pressures=True), warn=True)


def test_make_without_import_and_registration() -> None:
    env = gym.make("pneumatic_gym:PneumaticPosition-v0")
    spec = gym.spec("PneumaticPosition-v0")
    assert spec.max_episode_steps == pneumatic_gym.DEFAULT_MAX_EPISODE_STEPS
    assert spec.vector_entry_point is not None
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.action_space == gym.spaces.Box(-1, 1, (1,), np.float32)


def test_reset_at_rest_and_info_keys() -> None:
    env = PneumaticPositionEnv()
    obs, info = env.reset(seed=5)
    for key in INFO_KEYS + ("pressure_valid",):
        assert key in info
    assert info["time"] == 0.0 and info["position"] == 0.0 and info["voltage"] == 0.0
    np.testing.assert_array_equal(env.unwrapped.state, np.zeros(4))
    assert obs[0] == 0.0 and obs[3] == 0.0  # no error change at reset
    assert obs[2] == pytest.approx(info["setpoint"])
    _, _, _, _, info = env.step(np.array([2.0], dtype=np.float32))
    assert info["voltage"] == env.unwrapped.params.max_voltage  # clipped to the valve limit
    assert info["time"] == pytest.approx(env.unwrapped.dt)


def test_trajectory_matches_independent_simulation_and_reward_formula() -> None:
    """Positions, errors, rewards against a loop written here from the plant's exact ZOH model."""
    env = PneumaticPositionEnv(load=LoadContext(randomize=False), reference=Constant(0.03))
    obs, info = env.reset(seed=0)
    p, dt = env.params, env.dt
    coef = tuple(motion_coefficients(p, dt).tolist())
    rng = np.random.default_rng(1)
    x = v = q = 0.0
    prev_e = 0.03
    for _ in range(500):
        a = float(rng.uniform(-0.3, 0.3))
        obs, r, term, trunc, info = env.step(np.array([a], dtype=np.float32))
        x, v, q = motion_step(coef, x, v, q, float(np.float32(a)) * p.max_voltage)
        e = 0.03 - x
        assert info["position"] == pytest.approx(x, abs=1e-15)
        assert obs[2] == pytest.approx(e, abs=1e-7)
        assert obs[3] == pytest.approx((e - prev_e) / dt, rel=1e-5, abs=1e-6)
        assert r == pytest.approx(-abs(e) / 0.1 - 0.01 * float(np.float32(a)) ** 2, rel=1e-12)
        prev_e = e


def test_observation_stays_in_box_through_setpoint_jumps() -> None:
    """The finite-difference error change spikes at a jump; the box must hold it."""
    env = PneumaticPositionEnv(reference=SquareWave(-0.1, 0.1, period=0.02), observe_pressures=True,
                               load=LoadContext(observable=True), sensor_noise_std=0.01)  # fmt: skip
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    rng = np.random.default_rng(0)
    for _ in range(400):
        obs, _, term, _, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        assert env.observation_space.contains(obs), obs
        if term:
            obs, _ = env.reset()
    assert np.abs(obs[3]) <= env.observation_space.high[3]


def test_end_stop_terminates() -> None:
    env = PneumaticPositionEnv(reference=Constant(0.0))
    env.reset(seed=0)
    steps = 0
    for steps in range(1, 2001):  # noqa: B007 - the count is the result
        _, _, term, trunc, info = env.step(np.ones(1, dtype=np.float32))
        if term:
            break
    assert term and not trunc and info["position"] >= 0.5 * env.params.stroke
    # full voltage for the time the ramp k1/k2 * v needs to reach the stop (plus the transient)
    assert steps * env.dt == pytest.approx(0.1 / (env.params.velocity_gain * 10), rel=0.3)


def test_invalid_pressure_flag_and_optional_termination() -> None:
    # a stiff spring held far out needs more pressure difference than the supply gives
    opts = {"spring_constant": 6000.0, "reference": Constant(0.0)}
    for terminate in (False, True):
        env = PneumaticPositionEnv(terminate_on_invalid_pressure=terminate)
        env.reset(seed=0, options=opts)
        flagged = False
        for _ in range(600):
            _, _, term, _, info = env.step(np.ones(1, dtype=np.float32))
            if not info["pressure_valid"]:
                flagged = True
                pp, pn = env.unwrapped.chamber_pressures
                assert pp > env.params.p_supply or pn < env.params.p_atm
                break
        assert flagged
        assert term == terminate


def test_load_change_at_given_time() -> None:
    env = PneumaticPositionEnv()
    opts = {"spring_constant": 1000.0, "spring_after": 3000.0, "change_time": 0.5}
    _, info = env.reset(seed=0, options=opts)
    assert info["spring_constant"] == 1000.0 and env.unwrapped.params.spring == 1000.0
    for _ in range(99):
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["spring_constant"] == 1000.0  # t = 0.495 s
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["time"] == pytest.approx(0.5)
    assert info["spring_constant"] == 3000.0 and env.unwrapped.params.spring == 3000.0


def test_load_change_keeps_pressures_continuous() -> None:
    """Changing the spring changes the force balance, not the gas: pressures are continuous."""
    env = PneumaticPositionEnv(reference=Constant(0.05))
    env.reset(seed=0, options={"spring_constant": 1000.0, "spring_after": 5000.0, "change_time": 0.2})
    a = np.full(1, 0.4, dtype=np.float32)
    for _ in range(39):
        env.step(a)
    before = env.unwrapped.state
    env.step(np.zeros(1, dtype=np.float32))  # first step with the new spring (t = 0.2)
    d_old = pneumatic_gym.plant.discretize(env.params.replace(spring=1000.0), env.dt)
    expected = d_old.ad @ before  # the step from t = 0.195 still used k = 1000
    np.testing.assert_allclose(env.unwrapped.state, expected, rtol=1e-9, atol=1e-6)


def test_per_episode_randomisation_and_split() -> None:
    env = PneumaticPositionEnv(load=LoadContext(change_probability=0.0))
    springs = []
    for s in range(30):
        _, info = env.reset(seed=s)
        springs.append(info["spring_constant"])
    assert len(set(springs)) == 30 and 500 <= min(springs) and max(springs) <= 3000
    test_env = PneumaticPositionEnv(load=LoadContext(split="test"))
    held_out = [test_env.reset(seed=s)[1]["spring_constant"] for s in range(30)]
    assert min(held_out) >= 3000 and max(held_out) <= 6000


def test_in_episode_change_is_drawn() -> None:
    env = PneumaticPositionEnv(load=LoadContext(change_probability=1.0, change_time_range=(0.1, 0.2)))
    _, info = env.reset(seed=0)
    k0 = info["spring_constant"]
    for _ in range(60):
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["spring_constant"] != k0 and 500 <= info["spring_constant"] <= 3000


@pytest.mark.parametrize("ref", [Constant(0.02), SquareWave(), Ramp(), Sine(), PointToPoint(), RandomSteps()])
def test_setpoint_follows_profile(ref) -> None:
    env = PneumaticPositionEnv(reference=ref)
    _, info = env.reset(seed=2)
    profile = env.unwrapped._episode.profile
    for _ in range(700):
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        assert info["setpoint"] == pytest.approx(float(profile(round(info["time"] / env.dt) * env.dt)))


def test_same_seed_bit_identical_and_copies() -> None:
    def run(env, seed):
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(9)
        for _ in range(300):
            obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
            out.append(np.append(obs, r))
            if term:
                out.append(env.reset()[0])
        return np.concatenate(out)

    kw = {"sensor_noise_std": 1e-4}
    a = run(PneumaticPositionEnv(**kw), 7)
    b = run(PneumaticPositionEnv(**kw), 7)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, run(PneumaticPositionEnv(**kw), 8))
    env = PneumaticPositionEnv(**kw)
    env.reset(seed=3)
    env.step(np.full(1, 0.2, dtype=np.float32))
    clones = (copy.deepcopy(env), pickle.loads(pickle.dumps(env)))
    x = [env.step(np.full(1, 0.1, dtype=np.float32))[0] for _ in range(3)]
    for clone in clones:
        y = [clone.step(np.full(1, 0.1, dtype=np.float32))[0] for _ in range(3)]
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("bad", [np.array([np.nan], dtype=np.float32), np.array([np.inf]), [math.nan]])
def test_nan_or_infinite_action_raises(bad) -> None:
    env = PneumaticPositionEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


@pytest.mark.parametrize("bad", [np.zeros(2), np.zeros((1, 1, 2)), np.zeros((2, 1))])
def test_wrong_action_shape_raises(bad) -> None:
    env = PneumaticPositionEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(bad)


def test_out_of_range_actions_are_clipped() -> None:
    env = PneumaticPositionEnv(reference=Constant(0.0))
    env.reset(seed=0)
    _, r1, _, _, i1 = env.step(np.array([5.0]))
    assert i1["voltage"] == 10.0
    env.reset(seed=0)
    _, r2, _, _, i2 = env.step(np.array([1.0]))
    assert i1["position"] == i2["position"] and r1 == r2


@pytest.mark.parametrize(
    "options,match",
    [({"spring": 10}, "unknown reset option"), ({"spring_constant": -1.0}, "spring_constant"),
     ({"spring_constant": math.nan}, "spring_constant"), ({"initial_state": [0, 0, 0]}, "initial_state"),
     ({"initial_state": [0, 0, 0.2, 0]}, "end stop"), ({"reference": Constant(0.3)}, "stroke"),
     ({"reference": "steps"}, "reference"), ({"change_time": -1.0}, "change_time")],
)  # fmt: skip
def test_bad_reset_options_raise(options, match) -> None:
    env = PneumaticPositionEnv()
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


@pytest.mark.parametrize(
    "kwargs,match",
    [({"dt": 0.0}, "dt"), ({"dt": math.nan}, "dt"), ({"error_scale": -1}, "error_scale"),
     ({"effort_weight": -0.1}, "effort_weight"), ({"params": {"mass": 1}}, "params"),
     ({"reference": Constant(0.5)}, "stroke"), ({"render_mode": "ansi"}, "render_mode"),
     ({"load": "train"}, "load"),
     ({"valve_deadband": 20.0}, "valve_deadband")],
)  # fmt: skip
def test_bad_constructor_arguments_raise(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        PneumaticPositionEnv(**kwargs)


@pytest.mark.parametrize(
    "kwargs,match",
    [({"train_range": (3000, 1000)}, "train_range"), ({"test_range": (-1, 10)}, "test_range"),
     ({"split": "val"}, "split"), ({"change_probability": 2.0}, "change_probability"),
     ({"distribution": "normal"}, "distribution"), ({"change_time_range": (5, 1)}, "change_time_range")],
)  # fmt: skip
def test_bad_load_context_raises(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        LoadContext(**kwargs)


def test_initial_state_option() -> None:
    env = PneumaticPositionEnv(reference=Constant(0.0))
    start = np.array([2.0e4, -2.0e4, 0.03, 0.1])
    obs, info = env.reset(seed=0, options={"initial_state": start, "spring_constant": 2000.0})
    np.testing.assert_allclose(env.unwrapped.state, start, rtol=1e-12, atol=1e-9)
    assert obs[0] == pytest.approx(0.03) and info["position"] == pytest.approx(0.03)


def test_valve_deadband_and_sensor_noise() -> None:
    env = PneumaticPositionEnv(valve_deadband=1.0, reference=Constant(0.0))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.05], dtype=np.float32))  # 0.5 V inside the band
    assert info["voltage"] == 0.0 and info["position"] == 0.0
    noisy = PneumaticPositionEnv(sensor_noise_std=1e-3, reference=Constant(0.0))
    noisy.reset(seed=0)
    measured = [noisy.step(np.zeros(1, dtype=np.float32))[0][0] for _ in range(2000)]
    assert np.std(measured) == pytest.approx(1e-3, rel=0.1)


def test_standard_wrappers_work() -> None:
    env = gym.make("PneumaticPosition-v0", max_episode_steps=50)
    env = gym.wrappers.RecordEpisodeStatistics(gym.wrappers.NormalizeObservation(env))
    volts = np.full(1, 10.0, np.float32)
    env = gym.wrappers.FrameStackObservation(gym.wrappers.RescaleAction(env, -volts, volts), 4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 4)
    for _ in range(50):
        obs, r, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
        if term or trunc:
            break
    assert trunc or term
    assert "episode" in info


def test_render_rgb_array() -> None:
    env = PneumaticPositionEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame0 = env.render()
    for _ in range(100):
        if env.step(np.ones(1, dtype=np.float32))[2]:
            break  # at the end stop
    frame1 = env.render()
    assert frame0.dtype == np.uint8 and frame0.ndim == 3 and frame0.shape[2] == 3
    assert not np.array_equal(frame0, frame1)  # the piston moved


def test_params_are_plant_params() -> None:
    env = gym.make("PneumaticPosition-v0", params=PlantParams(mass=2.0))
    env.reset(seed=0)
    assert isinstance(env.unwrapped.params, PlantParams) and env.unwrapped.params.mass == 2.0


def test_observed_spring_outside_the_box_is_refused() -> None:
    env = PneumaticPositionEnv(load=LoadContext(observable=True))
    with pytest.raises(ValueError, match="observation bound"):
        env.reset(seed=0, options={"spring_constant": 1e6})
    obs, _ = env.reset(seed=0, options={"spring_constant": 5000.0})
    assert env.observation_space.contains(obs) and obs[-1] == 5000.0
