"""The native vector env against Gymnasium's SyncVectorEnv of single envs (the independent reference)."""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from pneumatic_gym import LoadContext, PlantParams, PneumaticPositionVectorEnv
from pneumatic_gym.kernels import env as ke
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


# -- the lazy info (envs.vector.LazyInfo) --------------------------------------------------------------


def assert_info_equal(native: dict, expected: dict, context: str, rows: np.ndarray | None = None) -> None:
    """``native``'s keys and values (``rows`` of them) are those of ``expected`` (a sync env's info)."""
    for key in KEYS:
        a, b = native[key], expected[key]
        if rows is not None:
            a, b = a[rows], b[rows]
        np.testing.assert_array_equal(a, b, err_msg=f"{key} {context}", strict=True)
        np.testing.assert_array_equal(native[f"_{key}"], expected[f"_{key}"], err_msg=f"_{key} {context}")


def lazy_pair(env_id: str, mode: AutoresetMode, **kwargs):
    sync = gym.make_vec(env_id, num_envs=4, vectorization_mode="sync", max_episode_steps=25,
                        vector_kwargs={"autoreset_mode": mode}, **kwargs)  # fmt: skip
    native = gym.make_vec(env_id, num_envs=4, max_episode_steps=25, autoreset_mode=mode, **kwargs)
    return sync, native


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("PneumaticPosition-v0", {"load": LoadContext(change_probability=1.0,
                                                      change_time_range=(0.02, 0.1))}),  # fmt: skip
        ("PneumaticPosition-v0", {"reference": Sine(period=0.3)}),  # set before each step
        ("PneumaticPositionNonlinear-v0", {}),
    ],
)
def test_info_held_across_steps_keeps_its_own_steps_values(mode, env_id, kwargs) -> None:
    """An info mapping held while the env steps on (read at once, or first read steps later, or never
    read until the end) has the values of its own step: those of the sync env at that step; the ones
    not held are dropped. Episode ends (autoresets), load changes, setpoint switches and a profile
    evaluated before each step all change the tables the values are read from."""
    sync, native = lazy_pair(env_id, mode, **kwargs)
    s_info = sync.reset(seed=5)[1]
    v_info = native.reset(seed=5)[1]
    held = [(v_info, copy.deepcopy(s_info), "of the first reset")]
    s_info = sync.reset(seed=6)[1]
    v_info = native.reset(seed=6)[1]  # the first reset's mapping, held unread, is read out here
    held.append((v_info, copy.deepcopy(s_info), "of the second reset"))
    rng = np.random.default_rng(1)
    ends = 0
    for t in range(150):
        a = rng.uniform(-1, 1, (4, 1)).astype(np.float32)
        s, v = sync.step(a), native.step(a)
        expected = copy.deepcopy(s[4])
        info = v[4]
        done = None
        if mode is AutoresetMode.SAME_STEP:
            assert ("final_info" in info) == ("final_info" in expected)
            if "final_info" in info:
                done = expected["_final_info"]
                np.testing.assert_array_equal(info["_final_info"], done)
                assert_info_equal(info["final_info"], expected["final_info"], f"final at step {t}", done)
                ends += int(done.sum())
        else:
            ends += int(np.sum(s[2] | s[3]))
        if t % 3 == 0:  # read now, and again at the end
            assert_info_equal(info, expected, f"at step {t}, read at once")
        if t % 3 != 2:  # held (t % 3 == 1: unread until the end)
            held.append((info, expected, f"of step {t}"))
        del info, v
    assert ends > 10
    for info, expected, context in held:
        assert_info_equal(info, expected, f"{context}, read at the end")
        if "final_info" in expected:
            done = expected["_final_info"]
            assert_info_equal(info["final_info"], expected["final_info"], f"final {context}", done)


class CountReadOuts:
    """Counts the calls of `kernels.env.info_rows` (each read-out of an info mapping's values) for
    ``num_envs`` sub-envs (None: any; a single env reads its reset's info through it too)."""

    def __init__(self, monkeypatch, num_envs: int | None = None) -> None:
        from pneumatic_gym.kernels import env as ke

        self.calls = 0
        real = ke.info_rows

        def counted(*args):
            self.calls += num_envs is None or args[-1] == num_envs
            return real(*args)

        monkeypatch.setattr(ke, "info_rows", counted)


class CountStores:
    """Counts the steps whose kernel call stores ``info`` values (`vector_step` given a block of at least
    ``num_envs`` columns) in mode ``store``: by default the last ``info``'s (`STORE_PREV`), or this
    step's (`STORE_EAGER`), by wrapping the env's kernels."""

    def __init__(self, env, store: int | None = None) -> None:
        from pneumatic_gym.kernels import env as ke

        self.calls = 0
        env = env.unwrapped
        real, n = env._kernels, env.num_envs
        store = ke.STORE_PREV if store is None else store

        class Kernels:
            def __getattr__(_, name):
                return getattr(real, name)

            def vector_step(_, *args):
                stored = args[-2] if args[-1].shape[1] >= n else ke.STORE_NONE
                self.calls += int(stored == store)
                return real.vector_step(*args)

        env._kernels = Kernels()


def test_info_nobody_holds_or_reads_is_never_read_out(monkeypatch) -> None:
    """Steps whose info nobody keeps never read the info values out nor have the kernel store them (not
    even through Gymnasium's wrappers, one of which adds keys to it). A mapping held unread into the
    next step is filled by that step's kernel call, with no read-out in Python; one read first is read
    out once, then, and not stored again; one held unread into a reset, or into a step whose setpoint
    profile is evaluated in Python, is read out there."""
    count = CountReadOuts(monkeypatch)
    env = gym.make_vec("PneumaticPosition-v0", num_envs=8, max_episode_steps=10)
    env = gym.wrappers.vector.RecordEpisodeStatistics(gym.wrappers.vector.NormalizeObservation(env))
    stores = CountStores(env)
    env.reset(seed=0)
    a = np.zeros((8, 1), dtype=np.float32)
    seen = False
    for _ in range(40):
        info = env.step(a)[4]
        assert len(info) >= 12 and "time" in info and "_spring_constant" in info
        assert set(KEYS) <= set(info.keys()) and set(KEYS) <= set(iter(info))
        seen |= "episode" in info
        del info
    assert seen  # (episodes ended: the wrapper added its keys)
    assert count.calls == 0 and stores.calls == 0
    kept = env.step(a)[4]
    assert count.calls == 0 and stores.calls == 0
    env.step(a)
    assert count.calls == 0 and stores.calls == 1  # stored by the kernel before it changed the tables
    assert not kept.materialised
    kept["time"], kept["position"]
    assert count.calls == 0 and stores.calls == 1
    read = env.step(a)[4]
    read["voltage"]
    assert count.calls == 1  # read out on first use
    env.step(a)
    assert stores.calls == 1  # (read already: not stored again)
    env.reset(seed=1)
    assert count.calls == 1  # (already read out)
    kept = env.reset(seed=2)[1]
    env.reset(seed=3)
    assert count.calls == 2 and stores.calls == 1  # a reset: read out in Python
    kept = env.step(a)[4]
    env.reset(seed=4)
    assert count.calls == 3 and stores.calls == 1
    del kept, read
    sine = gym.make_vec("PneumaticPosition-v0", num_envs=8, reference=Sine(period=0.3))
    sine_stores = CountStores(sine)
    sine.reset(seed=0)
    kept = sine.step(a)[4]
    sine.step(a)
    assert count.calls == 4 and sine_stores.calls == 0  # the profile changes the setpoint first
    del kept


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_info_held_unread_is_filled_by_the_step_kernel(monkeypatch, mode) -> None:
    """A mapping held unread into the next step gets its values from that step's kernel call (no
    read-out in Python but SAME_STEP's ``final_info``), as the tables held them on entry: those of the
    sync env at its own step, through autoresets (NEXT_STEP's pending rows: their reset values),
    load changes and setpoint switches (the kernel's rare pass comes after the stores). One read
    before the next step keeps its values and is not stored again: that step stores its own values
    instead (eager), so the one after it has nothing to store for its held mapping."""
    count = CountReadOuts(monkeypatch, num_envs=4)
    load = LoadContext(change_probability=1.0, change_time_range=(0.02, 0.1))
    sync, native = lazy_pair("PneumaticPosition-v0", mode, load=load)
    stores = CountStores(native)
    eager = CountStores(native, ke.STORE_EAGER)
    expected = copy.deepcopy(sync.reset(seed=7)[1])
    info = native.reset(seed=7)[1]
    rng = np.random.default_rng(7)
    ends = finals = prev = 0
    for t in range(120):
        a = rng.uniform(-1, 1, (4, 1)).astype(np.float32)
        read = t % 4 == 3
        if read:
            assert_info_equal(info, expected, f"of step {t - 1}, read before the next step")
        s, v = sync.step(a), native.step(a)
        prev += t == 0 or t % 4 in (1, 2)  # (not after a read, nor after the eager step that follows it)
        assert stores.calls == prev and eager.calls == (t + 1) // 4
        if not read:
            assert not info.materialised
            assert_info_equal(info, expected, f"of step {t - 1}, filled by the kernel of step {t}")
        else:
            assert_info_equal(info, expected, f"of step {t - 1}, read before step {t}")
        ends += int(np.sum(s[2] | s[3]))
        finals += "final_info" in v[4] and not read  # (after a read, copied from the kernel's block)
        expected, info = copy.deepcopy(s[4]), v[4]
        del v
    assert ends > 10 and count.calls == finals + 120 // 4


def _events_seen(expected: list) -> tuple[int, int]:
    """Load changes and setpoint switches within an episode in a list of sync infos (step to step)."""
    changes = switches = 0
    for a, b in zip(expected, expected[1:], strict=False):
        same = b["time"] > a["time"]  # (the same episode)
        changes += int(np.sum(same & (b["spring_constant"] != a["spring_constant"])))
        switches += int(np.sum(same & (b["setpoint"] != a["setpoint"])))
    return changes, switches


@pytest.mark.parametrize("reference", [None, SquareWave(period=0.03)], ids=["random-steps", "square-wave"])
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_info_read_every_step_is_stored_by_the_kernel_after_the_step(monkeypatch, mode, reference) -> None:
    """A loop that reads every step's info: after the first read (out of the tables, in Python), each
    step's kernel stores its own values after the step (eager) and nothing is read out in Python again,
    not even SAME_STEP's ``final_info``; every mapping holds the sync env's values, through load
    changes, setpoint switches, time limits and autoresets (the reset rows' columns set after the
    kernel; ``final_info`` the values before the reset), and keeps them once the env has stepped on."""
    count = CountReadOuts(monkeypatch, num_envs=4)
    load = LoadContext(change_probability=1.0, change_time_range=(0.02, 0.1))
    kwargs = {} if reference is None else {"reference": reference}
    sync, native = lazy_pair("PneumaticPosition-v0", mode, load=load, **kwargs)
    eager = CountStores(native, ke.STORE_EAGER)
    prev = CountStores(native)
    sync.reset(seed=11)
    native.reset(seed=11)
    rng = np.random.default_rng(11)
    kept, expected_all = [], []
    ends = finals = 0
    for t in range(150):
        a = rng.uniform(-1, 1, (4, 1)).astype(np.float32)
        s, (_, _, te, tr, info) = sync.step(a), native.step(a)
        expected = copy.deepcopy(s[4])
        assert_info_equal(info, expected, f"of step {t}, read at once")
        assert count.calls == 1 and eager.calls == t and prev.calls == 0, t  # read out once: the first
        if "final_info" in expected:
            done = expected["_final_info"]
            assert_info_equal(info["final_info"], expected["final_info"], f"final of step {t}", done)
            finals += 1
        ends += int(np.sum(te | tr))
        kept.append((info, expected))
        expected_all.append(expected)
    changes, switches = _events_seen(expected_all)
    assert ends > 10 and changes > 2 and (reference is None or switches > 10)
    assert finals > 3 if mode is AutoresetMode.SAME_STEP else finals == 0
    for t, (info, expected) in enumerate(kept):
        assert_info_equal(info, expected, f"of step {t}, read again at the end")
        if "final_info" in expected:
            done = expected["_final_info"]
            assert_info_equal(info["final_info"], expected["final_info"], f"final of step {t}", done)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_info_read_held_or_dropped_from_step_to_step(monkeypatch, mode) -> None:
    """Reading, holding unread and dropping switched at random from step to step (each step's store
    mode follows the last mapping: read, held, dropped): every mapping not dropped holds its own step's
    values (the sync env's), read at once, after the next step or at the end; and every mode is seen."""
    load = LoadContext(change_probability=1.0, change_time_range=(0.02, 0.1))
    sync, native = lazy_pair("PneumaticPosition-v0", mode, load=load, reference=SquareWave(period=0.03))
    stores = {store: CountStores(native, store) for store in (ke.STORE_NONE, ke.STORE_PREV, ke.STORE_EAGER)}
    sync.reset(seed=5)
    native.reset(seed=5)
    rng = np.random.default_rng(5)
    ways = ("read", "read and drop", "hold", "keep", "drop")
    kept, last = [], None
    for t in range(200):
        a = rng.uniform(-1, 1, (4, 1)).astype(np.float32)
        way = ways[rng.integers(len(ways))]
        s = sync.step(a)
        info = native.step(a)[4]
        if last is not None:  # the last step's, held into this one
            assert_info_equal(last[0], last[1], f"of step {t - 1}, held into step {t}")
            last = None
        expected = copy.deepcopy(s[4])
        if way.startswith("read"):
            assert_info_equal(info, expected, f"of step {t}, read at once")
        if way in ("read", "hold"):
            last = (info, expected)
        elif way == "keep":
            kept.append((info, expected, t))
        del info
    for info, expected, t in kept:
        assert_info_equal(info, expected, f"of step {t}, read at the end")
        if "final_info" in expected:
            done = expected["_final_info"]
            assert_info_equal(info["final_info"], expected["final_info"], f"final of step {t}", done)
    calls = {store: counter.calls for store, counter in stores.items()}
    assert min(calls.values()) > 20, calls


def test_info_held_unread_survives_a_step_refused_for_bad_actions() -> None:
    """A step refused for NaN actions changes nothing: the held mapping, still unread, is stored by the
    next step that runs, with its own step's values."""
    sync, native = lazy_pair("PneumaticPosition-v0", AutoresetMode.NEXT_STEP)
    sync.reset(seed=2)
    native.reset(seed=2)
    a = np.full((4, 1), 0.5, dtype=np.float32)
    expected, info = copy.deepcopy(sync.step(a)[4]), native.step(a)[4]
    with pytest.raises(ValueError, match="finite"):
        native.step(np.full((4, 1), np.nan, dtype=np.float32))
    sync.step(a)
    native.step(a)
    assert not info.materialised
    assert_info_equal(info, expected, "held across a refused step")


@pytest.mark.parametrize(
    "path",
    [
        lambda info: info["time"] is not None and {key: info[key] for key in info},
        lambda info: {key: info.get(key) for key in info.keys()},
        lambda info: dict(info.items()),
        lambda info: dict(zip(list(info.keys()), list(info.values()), strict=True)),
        lambda info: dict(info),
        lambda info: {**info},
        lambda info: (lambda d: d.update(info) or d)({}),
        lambda info: (lambda **kw: kw)(**info),
        lambda info: info | {},
        lambda info: {} | info,
        lambda info: (lambda d: d.__ior__(info))({}),
        lambda info: info.copy(),
        lambda info: copy.copy(info),
        lambda info: copy.deepcopy(info),
        lambda info: pickle.loads(pickle.dumps(info)),
        lambda info: {key: info.pop(key) for key in list(info)},
        lambda info: {key: info.setdefault(key, None) for key in list(info)},
        lambda info: dict(reversed([info.popitem() for _ in range(len(info))])),
    ],
    ids=["getitem", "get", "items", "values", "dict()", "{**}", "update", "**kwargs", "or", "ror", "ior",
         "copy", "copy.copy", "deepcopy", "pickle", "pop", "setdefault", "popitem"],  # fmt: skip
)
def test_info_behaves_as_a_dict_on_every_path(path) -> None:
    """Every way of reading values out of the info mapping gives the values of its step (the sync env's)
    and never the placeholder, with the env stepped on in between; keys, length and membership need
    no read-out; the copies are plain dicts of their own."""
    sync, native = lazy_pair("PneumaticPosition-v0", AutoresetMode.NEXT_STEP)
    sync.reset(seed=3)
    native.reset(seed=3)
    a = np.full((4, 1), 0.7, dtype=np.float32)
    for _ in range(3):
        expected = copy.deepcopy(sync.step(a)[4])
        info = native.step(a)[4]
    assert len(info) == len(expected) and list(info) == list(info.keys()) == list(expected)
    assert "setpoint" in info and "final_info" not in info
    info["added"] = "a key of a wrapper"
    assert not info.materialised
    values = path(info)
    sync.step(a)
    native.step(a)  # (the tables change: what was read must not)
    assert info.materialised or values is info
    assert values.pop("added") == "a key of a wrapper"
    assert_info_equal(values, expected, "read through this path")
    assert list(values) == list(expected)  # every key, in the order of today's dict


def test_info_equality_repr_and_changes() -> None:
    """``==``, ``!=`` (either side) and ``repr`` read the values out (one sub-env: arrays of one element
    compare as bools), the reset's info too; a lazy key set, deleted or updated before any read, or a
    cleared mapping, stays so after the env has stepped on."""
    sync = gym.make_vec("PneumaticPosition-v0", num_envs=1, vectorization_mode="sync")
    native = gym.make_vec("PneumaticPosition-v0", num_envs=1)
    a = np.ones((1, 1))

    def fresh(reset: bool = False) -> tuple[dict, dict]:
        s, v = (sync.reset(seed=4), native.reset(seed=4)) if reset else (sync.step(a), native.step(a))
        info = v[-1]
        assert not info.materialised
        return info, copy.deepcopy(s[-1])

    info, expected = fresh(reset=True)
    assert info == expected
    info, expected = fresh(reset=True)
    assert expected == info
    info, expected = fresh()
    assert not (info != expected)
    info, expected = fresh()
    assert not (expected != info)
    info, expected = fresh()
    text = repr(info)
    assert "not yet read out" not in text and text == repr({key: expected[key] for key in info})
    changes = [lambda d: d.__setitem__("time", "replaced"), lambda d: d.__delitem__("time"),
               lambda d: d.update(time="replaced"), lambda d: d.__ior__({"time": "replaced"}),
               lambda d: d.clear()]  # fmt: skip
    for change in changes:
        info, expected = fresh()
        change(info)
        native.step(a)  # (a later read-out must not undo the change)
        sync.step(a)
        if info:
            assert info.get("time", "deleted") in ("replaced", "deleted")
            np.testing.assert_array_equal(info["setpoint"], expected["setpoint"], strict=True)
        assert len(info) in (0, 11, 12)
