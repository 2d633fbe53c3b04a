"""The native vector env against Gymnasium's SyncVectorEnv of single envs (the independent reference)."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from pneumatic_gym import LoadContext, PlantParams, PneumaticPositionVectorEnv
from pneumatic_gym.references import Constant, Sine, SquareWave

KEYS = ("time", "position", "setpoint", "voltage", "spring_constant", "pressure_valid")


def make_pair(num_envs: int, max_steps: int, **kwargs):
    sync = gym.make_vec("PneumaticPosition-v0", num_envs=num_envs, vectorization_mode="sync",
                        max_episode_steps=max_steps, **kwargs)  # fmt: skip
    native = gym.make_vec("PneumaticPosition-v0", num_envs=num_envs, max_episode_steps=max_steps, **kwargs)
    assert isinstance(native.unwrapped, PneumaticPositionVectorEnv)
    return sync, native


def compare(sync, native, steps: int, seed: int, action_scale: float = 1.0) -> int:
    o1, i1 = sync.reset(seed=seed)
    o2, i2 = native.reset(seed=seed)
    np.testing.assert_array_equal(o1, o2, strict=True)
    for key in KEYS:
        np.testing.assert_array_equal(i1[key], i2[key], err_msg=key)
    rng = np.random.default_rng(seed)
    ends = 0
    n = sync.num_envs
    for t in range(steps):
        a = (action_scale * rng.uniform(-1, 1, (n, 1))).astype(np.float32)
        s, v = sync.step(a), native.step(a)
        np.testing.assert_array_equal(s[0], v[0], err_msg=f"obs at step {t}", strict=True)
        np.testing.assert_array_equal(s[1], v[1], err_msg=f"reward at step {t}")
        np.testing.assert_array_equal(s[2], v[2], err_msg=f"terminated at step {t}")
        np.testing.assert_array_equal(s[3], v[3], err_msg=f"truncated at step {t}")
        for key in KEYS:
            np.testing.assert_array_equal(s[4][key], v[4][key], err_msg=f"{key} at step {t}")
            np.testing.assert_array_equal(s[4][f"_{key}"], v[4][f"_{key}"])
        ends += int(np.sum(s[2] | s[3]))
    return ends


def test_native_equals_sync_over_many_episode_ends() -> None:
    sync, native = make_pair(4, max_steps=120, load=LoadContext(change_probability=1.0,
                                                                  change_time_range=(0.1, 0.5)))  # fmt: skip
    ends = compare(sync, native, steps=3000, seed=11)
    assert ends > 80  # time limits and end stops, each followed by a NEXT_STEP autoreset


def test_native_equals_sync_with_options_noise_and_pressures() -> None:
    kwargs = {"observe_pressures": True, "load": LoadContext(observable=True), "sensor_noise_std": 2e-4,
              "valve_deadband": 0.3, "terminate_on_invalid_pressure": True}
    sync, native = make_pair(3, max_steps=400, **kwargs)
    assert compare(sync, native, steps=1500, seed=3, action_scale=0.5) > 3


def test_native_equals_sync_for_an_asymmetric_cylinder() -> None:
    """Unequal chambers: dPn is not -dPp, so the vector env must evaluate both chambers' validity."""
    kwargs = {"params": PlantParams(p_n0=3.0e5, v_p0=4.5e-5), "observe_pressures": True,
              "terminate_on_invalid_pressure": True}  # fmt: skip
    sync, native = make_pair(3, max_steps=300, **kwargs)
    assert compare(sync, native, steps=1200, seed=8, action_scale=0.6) > 3


@pytest.mark.parametrize("reference", [Sine(), SquareWave(period=0.4), Constant(0.01)])
def test_native_equals_sync_for_other_references(reference) -> None:
    sync, native = make_pair(2, max_steps=300, reference=reference)
    compare(sync, native, steps=700, seed=5, action_scale=0.3)


def test_metadata_and_spaces() -> None:
    env = PneumaticPositionVectorEnv(num_envs=5, max_episode_steps=10)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.observation_space.shape == (5, 4) and env.action_space.shape == (5, 1)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert len(set(info["spring_constant"].tolist())) == 5  # each sub-env draws its own load
    assert len(set(obs[:, 1].tolist())) == 5  # and its own setpoints


def test_bit_identical_for_equal_seeds_and_copies() -> None:
    def run(env):
        obs, _ = env.reset(seed=21)
        rng = np.random.default_rng(0)
        out = [obs]
        for _ in range(400):
            obs, r, te, tr, _ = env.step(rng.uniform(-1, 1, (8, 1)).astype(np.float32))
            out += [obs, r[:, None], te[:, None], tr[:, None]]
        return np.concatenate([np.asarray(x, dtype=np.float64) for x in out], axis=1)

    a = run(PneumaticPositionVectorEnv(8, max_episode_steps=150))
    b = run(PneumaticPositionVectorEnv(8, max_episode_steps=150))
    np.testing.assert_array_equal(a, b)
    env = PneumaticPositionVectorEnv(8, max_episode_steps=150)
    env.reset(seed=1)
    act = np.full((8, 1), 0.2, dtype=np.float32)
    env.step(act)
    clones = (copy.deepcopy(env), pickle.loads(pickle.dumps(env)))
    ref = [env.step(act)[0] for _ in range(5)]
    for clone in clones:
        np.testing.assert_array_equal(ref, [clone.step(act)[0] for _ in range(5)])


def test_sub_env_trajectory_does_not_depend_on_batch() -> None:
    """Sub-env i of a batch seeded s equals a one-env batch seeded s + i (sub-envs are independent)."""
    big = PneumaticPositionVectorEnv(6, max_episode_steps=90)
    one = PneumaticPositionVectorEnv(1, max_episode_steps=90)
    ob, _ = big.reset(seed=40)
    oo, _ = one.reset(seed=43)
    np.testing.assert_array_equal(ob[3], oo[0])
    for _ in range(500):
        a = np.full((6, 1), 0.3, dtype=np.float32)
        ob = big.step(a)[0]
        oo = one.step(a[:1])[0]
        np.testing.assert_array_equal(ob[3], oo[0])


def test_bad_actions_raise() -> None:
    env = PneumaticPositionVectorEnv(3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 1)))
    bad = np.zeros((3, 1))
    bad[1] = np.nan
    with pytest.raises(ValueError, match=r"sub-env\(s\) \[1\]"):
        env.step(bad)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"k": 1})
    with pytest.raises(ValueError, match="num_envs"):
        PneumaticPositionVectorEnv(0)
    with pytest.raises(ValueError, match="max_episode_steps"):
        PneumaticPositionVectorEnv(2, max_episode_steps=0)


def test_vector_wrappers_work() -> None:
    env = gym.make_vec("PneumaticPosition-v0", num_envs=4, max_episode_steps=30)
    env = gym.wrappers.vector.RecordEpisodeStatistics(gym.wrappers.vector.NormalizeObservation(env))
    env.reset(seed=0)
    seen = False
    for _ in range(40):
        *_, info = env.step(np.zeros((4, 1), dtype=np.float32))
        seen |= "episode" in info
    assert seen


def test_same_step_autoreset_equals_sync() -> None:
    """SAME_STEP mode: the ending step returns the reset observation; final_obs/final_info as sync."""
    mode = AutoresetMode.SAME_STEP
    sync = gym.make_vec("PneumaticPosition-v0", num_envs=4, vectorization_mode="sync", max_episode_steps=60,
                        vector_kwargs={"autoreset_mode": mode})  # fmt: skip
    native = gym.make_vec("PneumaticPosition-v0", num_envs=4, max_episode_steps=60, autoreset_mode=mode)
    assert native.metadata["autoreset_mode"] is mode
    np.testing.assert_array_equal(sync.reset(seed=2)[0], native.reset(seed=2)[0])
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(1500):
        a = rng.uniform(-1, 1, (4, 1)).astype(np.float32)
        s, v = sync.step(a), native.step(a)
        for j in range(4):
            np.testing.assert_array_equal(s[j], v[j], err_msg=f"item {j} at step {t}")
        assert ("final_obs" in s[4]) == ("final_obs" in v[4])
        if "final_obs" in s[4]:
            done = s[4]["_final_obs"]
            np.testing.assert_array_equal(done, v[4]["_final_obs"])
            for i in np.flatnonzero(done):
                np.testing.assert_array_equal(s[4]["final_obs"][i], v[4]["final_obs"][i])
            for key in KEYS:
                np.testing.assert_array_equal(s[4]["final_info"][key][done], v[4]["final_info"][key][done])
            ends += int(done.sum())
        for key in KEYS:
            np.testing.assert_array_equal(s[4][key], v[4][key], err_msg=key)
    assert ends > 50
    with pytest.raises(ValueError, match="autoreset_mode"):
        PneumaticPositionVectorEnv(2, autoreset_mode=AutoresetMode.DISABLED)


def test_outputs_handed_out_never_change_and_dropped_ones_are_reused() -> None:
    """`_outputs`: an array a caller still holds (or a view of it, or the info dict) is never written by a
    later step; the ones dropped are written again (the same buffers, still in the cache)."""
    env = PneumaticPositionVectorEnv(num_envs=16, max_episode_steps=7)
    env.reset(seed=0)
    env.action_space.seed(0)
    held = []
    for k in range(40):
        obs, rewards, terminated, truncated, info = env.step(env.action_space.sample())
        if k % 3 == 0:  # keep some arrays (by themselves, as views, or through the dict), drop the rest
            kept = (obs, rewards[2:], terminated, truncated, info, info["position"][:4])
            held.append((kept, copy.deepcopy(kept)))
        if k % 5 == 0:
            view = np.asarray(obs)[1]
            held.append(((view,), copy.deepcopy((view,))))
    for kept, snapshot in held:
        for a, b in zip(kept, snapshot, strict=True):
            if isinstance(a, dict):
                assert a.keys() == b.keys()
                for key in a:
                    np.testing.assert_array_equal(a[key], b[key], strict=True)
            else:
                np.testing.assert_array_equal(a, b, strict=True)
    del obs, rewards, info, held, kept, view, a, b
    last = [id(a) for a in env._last_outputs]
    env.step(env.action_space.sample())
    reused = [id(a) == i for a, i in zip(env._last_outputs, last, strict=True)]
    assert reused == [True, True, False, False, True]  # terminated, truncated: still held here


def test_an_output_passed_back_as_the_actions_is_not_overwritten_while_the_kernel_reads_it() -> None:
    """The env kernels assume that no array they write overlaps another argument (``noalias``,
    `pneumatic_gym.kernels`): an earlier step's rewards or an ``info`` row handed back as the actions
    must give the same trajectory as a copy of them (`_outputs` never reuses an array the caller
    holds)."""
    kwargs = {"num_envs": 8, "max_episode_steps": 30}
    env, ref = PneumaticPositionVectorEnv(**kwargs), PneumaticPositionVectorEnv(**kwargs)
    env.reset(seed=3)
    ref.reset(seed=3)
    env.action_space.seed(3)
    actions = env.action_space.sample()
    got, want = env.step(actions), ref.step(actions.copy())
    for k in range(60):
        back = got[1] if k % 2 else got[4]["voltage"] / 10.0  # float64 (n,): read as it is, not copied
        if k % 2:
            assert env._action_array(back) is back
        got, want = env.step(back), ref.step(back.copy())
        for a, b in zip(got[:4], want[:4], strict=True):
            np.testing.assert_array_equal(a, b, strict=True)
        for key in KEYS:
            np.testing.assert_array_equal(got[4][key], want[4][key], err_msg=key)
