"""ANFC: eqs. 6-8 update, learning on the square wave, save/load, batching."""

from __future__ import annotations

import os

import numpy as np
import pytest

from controllers import ANFC
from controllers.fuzzy import memberships

SQUARE_PERIOD = 16.0


def _square_wave_errors(controller, periods: int, spring: float = 1000.0) -> list[float]:
    """IAE (m s) of each half period (one hold) of the paper's square wave, in the environment."""
    from pneumatic_gym import PneumaticPositionEnv
    from pneumatic_gym.references import SquareWave

    duration = periods * SQUARE_PERIOD
    env = PneumaticPositionEnv(reference=SquareWave(), episode_duration=duration)
    obs, info = env.reset(seed=0, options={"spring_constant": spring})
    n = int(round(SQUARE_PERIOD / env.dt / 2))
    err = np.zeros(2 * periods * n)
    for k in range(2 * periods * n):
        err[k] = abs(info["setpoint"] - info["position"])
        obs, _, term, _, info = env.step(controller.predict(obs)[0])
        assert not term
    return list(err.reshape(2 * periods, n).sum(axis=1) * env.dt)


def test_zero_weights_give_zero_action():
    c = ANFC()
    rng = np.random.default_rng(0)
    obs = np.zeros((20, 4))
    obs[:, 2:] = rng.normal(0, 0.05, (20, 2))
    np.testing.assert_array_equal(c.predict(obs)[0], 0.0)
    c = ANFC()
    assert c.predict(np.array([0.0, 0.03, 0.03, 0.1]))[0][0] == 0.0
    assert c.weights.shape == (7, 7)


def _normalised_strengths(e_n: float, de_n: float) -> np.ndarray:
    """Independent eq. 8 factor: MIN premise over the 49 rules, divided by the sum."""
    mu = np.minimum.outer(memberships(np.clip(e_n, -1, 1)), memberships(np.clip(de_n, -1, 1)))
    return mu / mu.sum()


@pytest.mark.parametrize("signal", ["error", "feedback"])
def test_one_update_is_eq8(signal):
    c = ANFC(eta=0.1, learning_signal=signal, feedback_gains=(1.0, 0.5))
    c.weights = np.full((7, 7), 0.1)
    before = c.weights
    e, de = 0.013, -0.4  # m, m/s
    e_n, de_n = c.k_e * e, c.k_de * de
    c.predict(np.array([0.0, e, e, de]))
    delta = c.weights - before
    strengths = _normalised_strengths(e_n, de_n)
    y_minus_yr = -e_n if signal == "error" else -(1.0 * e_n + 0.5 * de_n)
    np.testing.assert_allclose(delta, -0.1 * strengths * y_minus_yr, atol=1e-12)  # eq. 7-8
    changed = set(zip(*np.nonzero(delta), strict=True))
    assert changed == set(zip(*np.nonzero(strengths), strict=True))  # exactly the firing rules
    assert np.all(delta[strengths > 0] > 0)  # positive error -> larger action next time


def test_action_uses_weights_before_update_and_freezing():
    w = np.random.default_rng(1).uniform(-0.5, 0.5, (7, 7))
    c = ANFC(weights=w, learning=False, k_o=0.8)
    e, de = -0.021, 0.05
    u = c.predict(np.array([0.0, 0.0, e, de]))[0][0]
    s = _normalised_strengths(c.k_e * e, c.k_de * de)
    assert u == pytest.approx(0.8 * np.sum(s * w), abs=1e-6)  # eqs. 5-6
    np.testing.assert_array_equal(c.weights, w)  # frozen


def test_weight_bound_and_saturation_anti_windup():
    c = ANFC(eta=5.0, weight_bound=0.4)
    for _ in range(50):
        c.predict(np.array([0.0, 0.1, 0.1, 0.0]))
    assert np.max(np.abs(c.weights)) == pytest.approx(0.4)
    c = ANFC(k_o=10.0, eta=0.5)
    u_prev = None
    for _ in range(200):
        u = c.predict(np.array([0.0, 0.1, 0.1, 0.0]))[0][0]
        u_prev = u
    w = c.weights
    assert u_prev == 1.0
    c.predict(np.array([0.0, 0.1, 0.1, 0.0]))
    np.testing.assert_array_equal(c.weights, w)  # saturated: no further push
    assert np.max(w) < 1.0


def test_learns_on_the_square_wave():
    c = ANFC()
    iae = _square_wave_errors(c, periods=4)  # holds: +0.05, then alternately -0.05, +0.05 (0.1 m moves)
    nothing = 0.05 * SQUARE_PERIOD / 2  # one hold with the piston left at zero
    assert iae[0] < 0.1 * nothing  # controls from zero weights in the first hold
    assert iae[1] < 0.1 * 2 * nothing  # the first 0.1 m move
    assert iae[-1] < 0.7 * iae[1]  # late 0.1 m moves are well below the first one
    assert iae[-1] < iae[3] < iae[1]
    # reset keeps the learning: a new episode starts better than the first one did
    c.reset()
    assert _square_wave_errors(c, periods=1)[0] < 0.8 * iae[0]
    c.forget()
    np.testing.assert_array_equal(c.weights, 0.0)


def test_save_load_gives_identical_actions(tmp_path):
    c = ANFC(eta=0.07, learning_signal="error")
    _square_wave_errors(c, periods=1)
    path = tmp_path / "anfc.npz"
    c.save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["anfc.npz"]  # no temporary left behind
    d = ANFC.load(path)
    assert d.config() == c.config()
    np.testing.assert_array_equal(d.weights, c.weights)
    rng = np.random.default_rng(2)
    for _ in range(200):
        obs = np.array([0.0, 0.0, *rng.normal(0, [0.03, 0.2])])
        np.testing.assert_array_equal(c.predict(obs)[0], d.predict(obs)[0])
    np.testing.assert_array_equal(d.weights, c.weights)  # both kept learning the same way


def test_load_rejects_files_that_are_not_controllers(tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("not a controller")
    with pytest.raises(ValueError, match="notes.txt"):
        ANFC.load(bad)
    other = tmp_path / "arrays.npz"
    np.savez(other, weights=np.zeros((7, 7)))
    with pytest.raises(ValueError, match="arrays.npz"):
        ANFC.load(other)


def test_save_is_whole_or_nothing(tmp_path, monkeypatch):
    c = ANFC(weights=np.ones((7, 7)) * 0.3)
    path = tmp_path / "anfc.npz"
    c.save(path)

    def broken_savez(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError):
        ANFC(weights=np.zeros((7, 7))).save(path)
    monkeypatch.undo()
    np.testing.assert_array_equal(ANFC.load(path).weights, 0.3)  # old file intact
    assert [p.name for p in tmp_path.iterdir()] == ["anfc.npz"]


def test_batched_over_vector_env_equals_single_envs():
    from pneumatic_gym import PneumaticPositionEnv, PneumaticPositionVectorEnv

    n, steps = 4, 400
    venv = PneumaticPositionVectorEnv(num_envs=n)
    obs, _ = venv.reset(seed=7)
    batch = ANFC()
    actions = []
    for _ in range(steps):
        a, _ = batch.predict(obs)
        actions.append(a)
        obs, *_ = venv.step(a)
    actions = np.stack(actions)  # (steps, n, 1)
    assert batch.weights.shape == (n, 7, 7)
    for i in range(n):
        env = PneumaticPositionEnv()
        o, _ = env.reset(seed=7 + i)
        single = ANFC()
        for k in range(steps):
            a, _ = single.predict(o)
            np.testing.assert_allclose(a, actions[k, i], atol=1e-5)
            o, *_ = env.step(a)
        np.testing.assert_allclose(single.weights, batch.weights[i], atol=1e-5)


def test_episode_start_and_resize_keep_learning_per_row():
    c = ANFC()
    c.predict(np.array([0.0, 0.05, 0.05, 0.0]))
    learned = c.weights
    obs = np.zeros((3, 4))
    obs[1, 2] = -0.04
    c.predict(obs, episode_start=np.array([True, False, True]))
    w = c.weights
    np.testing.assert_allclose(w[0], learned)  # rows start from row 0's learning
    assert not np.allclose(w[1], learned)  # and adapt independently


@pytest.mark.parametrize(
    "kwargs, culprit",
    [
        ({"eta": 0.0}, "eta"),
        ({"eta": -1.0}, "eta"),
        ({"k_e": 0.0}, "k_e"),
        ({"learning_signal": "reward"}, "learning_signal"),
        ({"feedback_gains": (0.0, 1.0)}, "feedback_gains"),
        ({"weight_bound": 0.0}, "weight_bound"),
        ({"weights": np.zeros((6, 7))}, "weights"),
    ],
)
def test_bad_config_raises(kwargs, culprit):
    with pytest.raises(ValueError, match=culprit):
        ANFC(**kwargs)


def test_save_writes_file_atomically_via_replace(tmp_path, monkeypatch):
    calls = []
    real = os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (calls.append((a, b)), real(a, b)))
    ANFC().save(tmp_path / "x.npz")
    assert len(calls) == 1 and str(calls[0][1]).endswith("x.npz")


def test_leakage_pulls_fired_weights_back_geometrically():
    """With zero error (target 0) only the leak acts: the fired rule's weight approaches its initial
    value as (1 - eta leakage)^n, the analytic solution of the sigma-modified update; others stay."""
    eta, leak = 0.2, 0.5
    w0 = np.zeros((7, 7))
    w0[3, 3] = 0.1
    c = ANFC(eta=eta, leakage=leak, weights=w0)
    start = w0.copy()
    start[3, 3], start[0, 0] = 0.6, -0.4
    c.weights = start
    obs = np.array([0.0, 0.0, 0.0, 0.0])  # e = de = 0: only rule (ZE, ZE) fires, fully
    for _ in range(25):
        c.predict(obs)
    expected = 0.1 + (0.6 - 0.1) * (1.0 - eta * leak) ** 25
    assert c.weights[3, 3] == pytest.approx(expected, rel=1e-12)
    assert c.weights[0, 0] == -0.4  # not fired: untouched


def test_leakage_batched_equals_single_and_zero_leakage_is_eq8():
    from pneumatic_gym import PneumaticPositionVectorEnv

    n, steps = 3, 300
    venv = PneumaticPositionVectorEnv(num_envs=n)
    obs, _ = venv.reset(seed=4)
    batch, plain = ANFC(eta=0.3, leakage=0.2), ANFC(eta=0.3, leakage=0.0)
    log = []
    for _ in range(steps):
        a, _ = batch.predict(obs)
        plain.predict(obs)
        log.append((obs.copy(), a))
        obs, *_ = venv.step(a)
    assert not np.array_equal(batch.weights, plain.weights)  # the leak changes the learning
    for i in range(n):
        single = ANFC(eta=0.3, leakage=0.2)
        for o, a in log:
            b, _ = single.predict(o[i])
            assert np.array_equal(b, a[i])  # the same operations: bit for bit
        np.testing.assert_array_equal(single.weights, batch.weights[i])
    with pytest.raises(ValueError, match="leakage"):
        ANFC(leakage=-0.1)
    with pytest.raises(ValueError, match="leakage"):
        ANFC(leakage=float("nan"))


def test_leaky_anfc_is_the_anfc_with_its_tuned_leakage_and_passes_the_guard():
    import json

    from pneumatic_gym.studies.registry import LEAKY_DEFAULT, TUNED_PARAMS, make_controller
    from pneumatic_gym.studies.tune import guard_scenario, run_guard

    doc = json.loads(TUNED_PARAMS.read_text())
    for plant in ("linear", "nonlinear"):
        entry = doc[plant]["anfc-leaky"]
        c = make_controller("anfc-leaky", plant=plant)
        assert c.leakage == entry["leakage"] > 0.0
        assert all(getattr(c, key) == value for key, value in entry.items())
    assert make_controller("anfc-leaky", tuned=False).leakage == LEAKY_DEFAULT  # its default: 0.2
    # the guard sees what it is for: the ANFC at a high learning rate drifts at the light load, and the
    # same ANFC with the tuned leakage does not
    fast = {"k_e": 11.97, "k_de": 0.16, "eta": 0.344}
    scenario = guard_scenario(periods=20)
    assert not run_guard(lambda: make_controller("anfc", overrides={"anfc": fast}, tuned=False),
                         scenario)["passed"]  # fmt: skip
    assert run_guard(lambda: make_controller("anfc", overrides={"anfc": {**fast, "leakage": LEAKY_DEFAULT}},
                                             tuned=False), scenario)["passed"]  # fmt: skip
    assert run_guard(lambda: make_controller("anfc-leaky"), scenario)["passed"]  # the shipped entry
