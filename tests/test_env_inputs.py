"""Loud input errors of both envs: nothing ignored or converted silently,
NumPy scalars accepted wherever Python numbers are, and stepping past `terminated` held physical."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

from pneumatic_gym import LoadContext, PlantParams, PneumaticPositionEnv, PneumaticPositionVectorEnv
from pneumatic_gym.envs.core import MAX_EPISODE_DURATION


# -- item 5: reset options never ignored -----------------------------------------------------------
def test_spring_after_without_change_time_is_always_an_error():
    env = PneumaticPositionEnv(load=LoadContext(change_probability=0.5))
    for seed in range(12):  # about half of these episodes draw no change: each must fail the same way
        with pytest.raises(ValueError, match="change_time"):
            env.reset(seed=seed, options={"spring_after": 2000.0})
    venv = PneumaticPositionVectorEnv(3)
    with pytest.raises(ValueError, match="change_time"):
        venv.reset(seed=0, options={"spring_after": 2000.0})
    _, info = env.reset(seed=0, options={"spring_after": 2000.0, "change_time": 0.01})
    for _ in range(3):
        info = env.step(np.zeros(1, np.float32))[4]
    assert info["spring_constant"] == 2000.0  # with its time it applies, in every episode


@pytest.mark.parametrize("options", [[("spring_constant", 1000.0)], "spring_constant", 3])
def test_reset_options_must_be_a_dict(options):
    for env in (PneumaticPositionEnv(), PneumaticPositionVectorEnv(2)):
        with pytest.raises(ValueError, match="reset options must be a dict"):
            env.reset(seed=0, options=options)


# -- item 7: numbers are numbers -------------------------------------------------------------------
@pytest.mark.parametrize("action", ["0.5", True, np.array([True]), 0.5 + 0.1j, np.array([0.5 + 0j]),
                                    np.array(["0.5"]), [False]])  # fmt: skip
def test_non_real_actions_are_errors(action):
    env = PneumaticPositionEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)
    venv = PneumaticPositionVectorEnv(1)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        venv.step(np.asarray(action).reshape(1, 1) if np.ndim(action) else [[action]])


def test_real_actions_of_any_numeric_dtype_step_alike():
    ref = PneumaticPositionEnv()
    ref.reset(seed=0)
    want = ref.step(np.array([0.5], np.float32))[0]
    for action in (0.5, np.float64(0.5), np.float32(0.5), [0.5], np.array([0.5]), np.array(0.5)):
        env = PneumaticPositionEnv()
        env.reset(seed=0)
        np.testing.assert_array_equal(env.step(action)[0], want)
    env = PneumaticPositionEnv()
    env.reset(seed=0)
    env.step(np.array([1], np.int64))  # an integer array is a real action too


BAD_ARGUMENTS = [({"dt": True}, "dt"), ({"dt": "0.005"}, "dt"), ({"error_scale": False}, "error_scale"),
                 ({"episode_duration": "60"}, "episode_duration"),
                 ({"valve_deadband": 0.1j}, "valve_deadband"),
                 ({"observe_pressures": "yes"}, "observe_pressures")]  # fmt: skip


@pytest.mark.parametrize(("kwargs", "name"), BAD_ARGUMENTS)
def test_bools_strings_and_complex_arguments_are_errors(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PneumaticPositionEnv(**kwargs)
    with pytest.raises(ValueError, match=name):
        PneumaticPositionVectorEnv(2, **kwargs)


def test_numpy_scalars_are_accepted_like_python_numbers():
    ref = PneumaticPositionEnv(dt=0.005, episode_duration=30.0)
    env = PneumaticPositionEnv(dt=np.float32(0.005), episode_duration=np.int64(30))
    assert env.dt == float(np.float32(0.005)) and env.config.episode_duration == 30.0
    assert PneumaticPositionEnv(dt=np.float64(0.005)).dt == ref.dt
    assert PlantParams(mass=np.float32(2.0), spring=np.int32(500)).mass == 2.0
    _, info = env.reset(seed=0, options={"spring_constant": np.float32(1500.0)})
    assert info["spring_constant"] == 1500.0
    for setpoint in (np.float32(0.05), np.int64(0), np.array(0.05)):  # a constant setpoint, as 0.05 is
        _, info = env.reset(seed=0, options={"reference": setpoint})
        assert info["setpoint"] == float(setpoint)
        assert PneumaticPositionEnv(reference=setpoint).reset(seed=0)[1]["setpoint"] == float(setpoint)
    _, info = PneumaticPositionVectorEnv(2).reset(seed=0, options={"reference": np.float32(0.05)})
    np.testing.assert_array_equal(info["setpoint"], float(np.float32(0.05)))


BAD_OPTIONS = [({"spring_constant": "1000"}, "spring_constant"),
               ({"spring_constant": True}, "spring_constant"),
               ({"spring_after": "2000", "change_time": 1.0}, "spring_after"),
               ({"spring_after": 2000.0, "change_time": "1"}, "change_time"),
               ({"reference": "0.05"}, "reference"), ({"reference": True}, "reference"),
               ({"initial_state": ["0", "0", "0", "0"]}, "initial_state"),
               ({"initial_state": [True, False, False, False]}, "initial_state"),
               ({"initial_state": [0.0, 0.0, 0.0, 0.0j]}, "initial_state")]  # fmt: skip


@pytest.mark.parametrize(("options", "name"), BAD_OPTIONS)
def test_non_real_reset_options_are_errors(options, name):
    with pytest.raises(ValueError, match=name):
        PneumaticPositionEnv().reset(seed=0, options=options)
    with pytest.raises(ValueError, match=name):
        PneumaticPositionVectorEnv(2).reset(seed=0, options=options)
    with pytest.raises(ValueError, match="real number"):
        PlantParams(mass=True)


def test_stepping_after_terminated_warns_once_and_holds_the_piston():
    env = PneumaticPositionEnv(load=LoadContext(randomize=False))
    env.reset(seed=0, options={"reference": 0.0})
    full = np.ones(1, np.float32)
    for _ in range(2000):
        obs, reward, terminated, truncated, info = env.step(full)
        if terminated:
            break
    assert terminated
    end_position, end_state = info["position"], env.unwrapped.state.copy()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(200):  # a second of full voltage past the end stop
            obs, reward, terminated, truncated, info = env.step(full)
    assert sum("terminated = True" in str(w.message) for w in caught) == 1
    assert terminated and not truncated and reward == 0.0
    # at rest against the end stop it reached (within the stroke), the chamber pressures where they ended
    half = 0.5 * env.params.stroke
    assert abs(end_position) >= half and info["position"] == np.copysign(half, end_position)
    held = env.unwrapped.state
    np.testing.assert_allclose(held[:2], end_state[:2], rtol=1e-12, atol=1e-6)  # Pa
    assert held[2] == info["position"] and held[3] == 0.0
    assert abs(obs[0]) <= 0.5 * env.params.stroke
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan], np.float32))  # still validated
    env.reset(seed=1)
    assert not env.step(np.zeros(1, np.float32))[2]  # a reset starts afresh


# -- item 8: no reset draws unbounded work ---------------------------------------------------------
def test_huge_episode_duration_is_an_error_that_says_how_to_run_longer():
    for duration in (1e7, 1e8, MAX_EPISODE_DURATION * 1.01):
        with pytest.raises(ValueError, match="at most .* To run longer"):
            PneumaticPositionEnv(episode_duration=duration)
        with pytest.raises(ValueError, match="episode_duration"):
            PneumaticPositionVectorEnv(2, episode_duration=duration)
    env = PneumaticPositionEnv(episode_duration=MAX_EPISODE_DURATION)  # the cap itself is fine
    start = time.process_time()
    env.reset(seed=0)
    assert time.process_time() - start < 0.5  # a loose bound (CPU time): 1e7 s took 3.9 s and 882 MB
