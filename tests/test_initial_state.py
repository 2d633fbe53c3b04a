"""The chaining idiom ``reset(options={"initial_state": env.unwrapped.state})`` on both plants, single and
vector env: the state after the chained reset is the state before, bit for bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pneumatic_gym  # noqa: F401  (registers the envs)
from pneumatic_gym import (
    LoadContext,
    NonlinearParams,
    PneumaticPositionNonlinearVectorEnv,
    PneumaticPositionVectorEnv,
)

FIXED = LoadContext(randomize=False)  # the linear plant's coordinates depend on the spring: kept here


def _run_to_a_state(env, seed: int, steps: int, shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(steps):  # held random valve commands, short of the end stops
        _, _, terminated, *_ = env.step((0.6 * rng.uniform(-1.0, 1.0, shape)).astype(np.float32))
        if np.any(terminated):
            break


@pytest.mark.parametrize("env_id, kwargs", [
    ("PneumaticPosition-v0", {"load": FIXED}),
    ("PneumaticPositionNonlinear-v0", {}),  # the spring redrawn at the reset: the absolute state holds
    ("PneumaticPositionNonlinear-v0", {"params": NonlinearParams(spool_time_constant=0.003)}),  # 5 states
])  # fmt: skip
def test_chained_reset_restores_the_single_env_state_bit_for_bit(env_id, kwargs) -> None:
    env = gym.make(env_id, **kwargs)
    moved = 0
    seeds = (*range(10), 62, 119, 179)  # the last three: states whose way back from the paper's variables
    for seed in seeds:  # (motion_from_paper_state) misses by an ulp on the linear plant
        _run_to_a_state(env, seed, 20 + 7 * seed % 300, (1,))
        before = env.unwrapped.state.copy()
        env.reset(options={"initial_state": env.unwrapped.state})
        after = env.unwrapped.state
        assert after.shape == before.shape
        np.testing.assert_array_equal(after, before)
        moved += int(before[2] != 0.0)  # (states away from rest: the test has something to restore)
    assert moved == len(seeds)


@pytest.mark.parametrize("cls, kwargs", [(PneumaticPositionVectorEnv, {"load": FIXED}),
                                         (PneumaticPositionNonlinearVectorEnv, {})])  # fmt: skip
def test_chained_reset_restores_every_sub_env_state_bit_for_bit(cls, kwargs) -> None:
    env = cls(num_envs=6, **kwargs)
    for seed in range(4):
        _run_to_a_state(env, seed, 40 + 17 * seed, (6, 1))
        before = env.state.copy()
        assert before.shape == (6, 4)
        env.reset(options={"initial_state": before})
        np.testing.assert_array_equal(env.state, before)
        assert len({tuple(row) for row in before}) == 6  # six different states, each restored to its row


@pytest.mark.parametrize("single_id, vector", [("PneumaticPosition-v0", PneumaticPositionVectorEnv),
                                               ("PneumaticPositionNonlinear-v0",
                                                PneumaticPositionNonlinearVectorEnv)])  # fmt: skip
def test_vector_state_rows_are_the_single_env_states(single_id, vector) -> None:
    # the vector env's convention is the single env's: row i of its state is sub-env i's state
    vec = vector(num_envs=3, load=FIXED)
    vec.reset(seed=5)
    singles = [gym.make(single_id, load=FIXED) for _ in range(3)]
    for i, env in enumerate(singles):
        env.reset(seed=5 + i)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = (0.5 * rng.uniform(-1, 1, (3, 1))).astype(np.float32)
        vec.step(a)
        for i, env in enumerate(singles):
            env.step(a[i])
    np.testing.assert_array_equal(vec.state, np.array([env.unwrapped.state for env in singles]))
    # one state for every sub-env (shape (4,)) still applies to each
    start = singles[0].unwrapped.state
    vec.reset(options={"initial_state": start})
    np.testing.assert_array_equal(vec.state, np.tile(start, (3, 1)))


def test_linear_chained_reset_with_a_new_spring_keeps_the_physical_state() -> None:
    # the spring redrawn at the reset: the linear model's coordinates change with it; the pressures,
    # position and velocity are kept (to an ulp where the floats allow no exact representation)
    env = gym.make("PneumaticPosition-v0")
    for seed in range(8):
        _run_to_a_state(env, seed, 50 + seed, (1,))
        before, spring = env.unwrapped.state.copy(), env.unwrapped.params.spring
        env.reset(options={"initial_state": before})
        assert env.unwrapped.params.spring != spring
        np.testing.assert_allclose(env.unwrapped.state, before, rtol=1e-15, atol=0)
        np.testing.assert_array_equal(env.unwrapped.state[2:], before[2:])
