"""PID and oracle against independent references; closed loop of every controller vs do-nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import AFPDC, ANFC, PID, FuzzyPD, Oracle
from controllers.oracle import motion_model


def _episode_iae(controller, seed: int, spring: float | None = None, **env_kwargs) -> float:
    """IAE (m s) of one default episode (random steps, random load) of ``PneumaticPosition-v0``."""
    import gymnasium as gym

    import pneumatic_gym  # noqa: F401  (registers the env)
    from pneumatic_gym.evaluation.protocol import env_requirements, reset_policy

    kwargs = env_requirements(controller) if controller is not None else {}
    kwargs.update(env_kwargs)
    env = gym.make("PneumaticPosition-v0", **kwargs)
    options = None if spring is None else {"spring_constant": spring}
    obs, info = env.reset(seed=seed, options=options)
    if controller is not None:
        reset_policy(controller)
    total, done = 0.0, False
    while not done:
        total += abs(info["setpoint"] - info["position"]) * env.unwrapped.dt
        action = controller.predict(obs)[0] if controller is not None else np.zeros(1, np.float32)
        obs, _, term, trunc, info = env.step(action)
        done = term or trunc
        assert not term, "hit an end stop"
    return total


@pytest.mark.parametrize("make", [ANFC, AFPDC, FuzzyPD, PID, Oracle])
def test_closed_loop_far_below_do_nothing(make):
    controller = make()
    for seed in (0, 1, 2):  # 10 s of random steps under a random load; ANFC starts from zero weights
        nothing = _episode_iae(None, seed)
        assert _episode_iae(controller, seed) < 0.3 * nothing


def _square_iae(controller, spring: float) -> float:
    from pneumatic_gym import PneumaticPositionEnv
    from pneumatic_gym.evaluation.protocol import env_requirements
    from pneumatic_gym.references import SquareWave

    env = PneumaticPositionEnv(reference=SquareWave(), episode_duration=16.0,
                               **env_requirements(controller))  # fmt: skip
    obs, info = env.reset(seed=0, options={"spring_constant": spring})
    total = 0.0
    for _ in range(3200):
        total += abs(info["setpoint"] - info["position"]) * env.dt
        obs, *_, info = env.step(controller.predict(obs)[0])
    return total


@pytest.mark.parametrize("spring", [1000.0, 3000.0])
def test_oracle_is_the_bound(spring):
    oracle = _square_iae(Oracle(), spring)
    for other in (PID(), FuzzyPD(), AFPDC(), ANFC()):
        assert oracle < 0.9 * _square_iae(other, spring)
    # time-optimal lower bound: the 0.05 m then 0.1 m moves at full-valve speed k1/k2 * 10 V
    from pneumatic_gym import PlantParams

    speed = PlantParams(spring=spring).velocity_gain * 10.0
    bound = (0.05**2 + 0.1**2) / (2 * speed)
    assert bound < oracle < 1.5 * bound


def test_oracle_position_only_still_controls():
    # no pressures, no spring: a Kalman filter from the position and the default-spring model
    iae = _episode_iae(Oracle(), 0, spring=2500.0, observe_pressures=False, observe_spring=False)
    assert iae < 0.2 * _episode_iae(None, 0)


def test_oracle_design_is_stable():
    c = Oracle()
    ad, bd, k, gain, cm = c.design(1000.0, True)
    a4 = np.zeros((4, 4))
    a4[:3, :3], a4[3, 0], a4[3, 3] = ad, c.dt, 1.0
    b4 = np.r_[bd, 0.0][:, None]
    assert np.max(np.abs(np.linalg.eigvals(a4 - b4 @ k[None, :]))) < 1.0
    assert np.max(np.abs(np.linalg.eigvals(ad - gain @ cm @ ad))) < 1.0


def test_oracle_model_matches_transfer_function():
    signal = pytest.importorskip("scipy.signal")
    from pneumatic_gym import PlantParams
    from pneumatic_gym.plant import transfer_function

    p = PlantParams(spring=2000.0)
    ad, bd = motion_model(p, 0.005)
    num, den = transfer_function(p)
    numd, dend, _ = signal.cont2discrete((num, den), 0.005, method="zoh")
    u = np.sin(np.arange(200) * 0.3)
    _, y_ref = signal.dlsim((numd[0], dend, 0.005), u)
    z, y = np.zeros(3), []
    for uk in u:
        y.append(z[0])
        z = ad @ z + bd * uk
    np.testing.assert_allclose(y, y_ref[:, 0], atol=1e-9)


def test_oracle_heldout_loads_never_hit_an_end_stop():
    # springs 3000-6000 N/m, changing mid-episode with p = 0.5, random steps to +-0.08 m: far from
    # mid-stroke a stiff spring needs more pressure difference than the env's clipped pressure readings
    # show, and an oracle that trusted them drove the piston into a stop (25 of these 32 episodes).
    # (Seeds 125 and 749 of the full 1000-episode scenario are lost from rest at the setpoint: the
    # spring drops while the piston holds near -0.08 m, and even full valve at once overshoots.)
    from pneumatic_gym.evaluation import runner, scenarios

    s = scenarios.get_scenario("monte-carlo-heldout", quick=True).with_seeds(32)
    iae = {}
    for name, controller in (("oracle", Oracle()), ("pid", PID())):
        traj = runner.rollout(controller, s, mode="batched")
        if name == "oracle":
            assert not traj.terminated.any()
        iae[name] = np.mean(np.abs(traj.setpoint - traj.position).sum(axis=1) * s.dt)
    assert iae["oracle"] < 0.8 * iae["pid"]


@pytest.mark.parametrize("spring", [0.0, 6000.0, 12000.0])
def test_oracle_stiff_and_soft_springs(spring):
    # the full range and beyond: the longest random steps, the stiffest and softest loads
    from dataclasses import replace

    from pneumatic_gym.evaluation import runner, scenarios

    s = replace(scenarios.get_scenario("monte-carlo-heldout", quick=True).with_seeds(16),
                reset_options={"spring_constant": spring})  # fmt: skip
    traj = runner.rollout(Oracle(), s, mode="batched")
    assert not traj.terminated.any()
    # settled at the end wherever the last setpoint step is at least 1 s old
    last_switch = np.array([np.flatnonzero(np.diff(r)).max(initial=0) for r in traj.setpoint])
    settled = last_switch * s.dt < s.duration - 1.0
    assert settled.sum() >= 8
    assert np.all(np.abs(traj.setpoint[settled, -1] - traj.position[settled, -1]) < 1e-3)


def _oracle_model_by_scipy_expm(p, dt):
    """ZOH of the oracle's model ``[x, xdot, acc]`` typed from eqs. 17-19 and exponentiated by scipy."""
    import scipy.linalg

    k1, k2 = p.k1, p.spring / p.mass + p.gamma * p.area**2 / p.mass * (p.p_p0 / p.v_p0 + p.p_n0 / p.v_n0)
    aug = np.zeros((4, 4))
    aug[:3, :3] = [[0.0, 1.0, 0.0],
                   [-p.spring / p.mass, -p.damping / p.mass, 1.0],
                   [0.0, -(k2 - p.spring / p.mass), 0.0]]  # fmt: skip
    aug[2, 3] = k1
    e = scipy.linalg.expm(aug * dt)
    return e[:3, :3], e[:3, 3]


def test_oracle_batched_design_matches_scipy():
    from scipy.linalg import solve_discrete_are

    from controllers.oracle import solve_dare_batch

    c = Oracle()
    springs = [0.0, 750.0, 3000.0, 6000.0]
    for with_p in (False, True):
        for spring in springs:
            ad, bd, k, gain, cm = c.design(spring, with_p)
            ad_ref, bd_ref = _oracle_model_by_scipy_expm(c.params.replace(spring=spring), c.dt)
            np.testing.assert_allclose(ad, ad_ref, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(bd, bd_ref * c.params.max_voltage, rtol=1e-10, atol=1e-14)
            a4 = np.zeros((4, 4))
            a4[:3, :3], a4[3, 0], a4[3, 3] = ad, c.dt, 1.0
            b4 = np.r_[bd, 0.0][:, None]
            q = np.diag([c.position_weight, c.velocity_weight, 0.0, c.integral_weight])
            p = solve_discrete_are(a4, b4, q, np.eye(1))
            k_ref = np.linalg.solve(1.0 + b4.T @ p @ b4, b4.T @ p @ a4)[0]
            np.testing.assert_allclose(k, k_ref, rtol=1e-8)
            w = 1e-2 * np.outer(bd, bd) + np.diag([1e-12, 1e-8, 1e-2])
            v = np.diag([1e-10, 1e-4][: cm.shape[0]])
            pk = solve_discrete_are(ad.T, cm.T, w, v)
            gain_ref = pk @ cm.T @ np.linalg.inv(cm @ pk @ cm.T + v)
            np.testing.assert_allclose(gain, gain_ref, rtol=1e-7, atol=1e-12)
    # the batched Riccati solver on its own, against scipy member by member
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 3, 3))
    b = rng.normal(size=(5, 3, 2))
    x = solve_dare_batch(a, b, np.eye(3), np.eye(2))
    for i in range(5):
        np.testing.assert_allclose(x[i], solve_discrete_are(a[i], b[i], np.eye(3), np.eye(2)),
                                   rtol=1e-8)  # fmt: skip


def test_oracle_batched_equals_single_and_ignores_clipped_pressures():
    from pneumatic_gym import PlantParams

    p = PlantParams()
    rng = np.random.default_rng(1)
    n = 6
    springs = np.array([1000.0, 6000.0, 1000.0, 3000.0, 6000.0, 0.0])
    batch, singles = Oracle(), [Oracle() for _ in range(n)]
    for step in range(40):
        obs = np.zeros((n, 7))
        obs[:, 0] = rng.normal(0.0, 0.01, n)
        obs[:, 1] = 0.05
        obs[:, 4] = p.p_p0 + rng.normal(0.0, 2e4, n)
        obs[:, 5] = p.p_n0 + rng.normal(0.0, 2e4, n)
        obs[1::2, 4] = p.p_supply  # clipped readings on some rows
        obs[:, 6] = springs if step < 20 else springs[::-1]  # the loads change mid-way
        a = batch.predict(obs)[0]
        for i in range(n):
            assert singles[i].predict(obs[i])[0][0] == pytest.approx(a[i, 0], abs=1e-6)
    # a clipped reading carries no information: the rows ignore the pressure columns
    c1, c2 = Oracle(), Oracle()
    for step in range(30):
        o = np.array([0.001 * step, 0.05, 0.0, 0.0, p.p_supply, p.p_atm, 6000.0])
        o2 = o.copy()
        o2[4], o2[5] = p.p_supply + 1e5, p.p_atm - 1e5  # further out: the same reading to the oracle
        assert c1.predict(o)[0][0] == c2.predict(o2)[0][0]
    ref = Oracle()
    for step in range(30):
        o = np.array([0.001 * step, 0.05, 0.0, 0.0, 6.0e5, p.p_atm, 6000.0])
        ref.predict(o[[0, 1, 2, 3, 6]])  # the same without pressure columns
    np.testing.assert_allclose(ref._z, c1._z, rtol=1e-12)


def test_pid_discrete_law():
    kp, ti, td, tf, dt = 10.0, 0.5, 0.02, 0.01, 0.005
    c = PID(kp=kp, ti=ti, td=td, tf=tf, dt=dt)
    ys = [0.0, 0.001, 0.003, 0.004]
    r = 0.02
    integ, deriv, prev = 0.0, 0.0, None
    for y in ys:
        e = r - y
        dy = 0.0 if prev is None else y - prev
        deriv = tf / (tf + dt) * deriv - td / (tf + dt) * dy
        want = kp * (e + integ + deriv)
        got = c.predict(np.array([y, r, e, 0.0]))[0][0]
        assert got == pytest.approx(want, rel=1e-5)
        integ += dt / ti * e
        prev = y


def test_pid_anti_windup_and_reset():
    c = PID(ti=0.1)
    for _ in range(500):
        assert c.predict(np.array([0.0, 0.1, 0.1, 0.0]))[0][0] == 1.0
    # saturated with the error pushing further: the integral has not wound up
    assert c._integral[0] < 0.1 * 0.005 / 0.1 * 2
    c.reset()
    assert c._integral[0] == 0.0


def test_pid_default_margins_from_eq22():
    ct = pytest.importorskip("control")
    from pneumatic_gym import PlantParams
    from pneumatic_gym.plant import transfer_function

    c = PID()
    for spring in (1000.0, 3000.0):
        p = PlantParams(spring=spring)
        plant = ct.sample_system(ct.tf(*transfer_function(p)), c.dt, "zoh")
        loop = plant * c.kp * p.max_voltage
        gm, pm, _, _ = ct.margin(loop)
        assert gm > 2.0 and pm > 60.0
        ku = p.damping / p.mass * p.k2 / p.k1  # ultimate gain at the pneumatic resonance
        assert c.kp * p.max_voltage < ku / 2.0


def test_pid_batched_equals_single():
    rng = np.random.default_rng(0)
    obs = np.zeros((30, 3, 4))
    obs[..., 0] = rng.normal(0, 0.02, (30, 3))
    obs[..., 1] = 0.03
    obs[..., 2] = obs[..., 1] - obs[..., 0]
    batch, singles = PID(td=0.01), [PID(td=0.01) for _ in range(3)]
    for k in range(30):
        a = batch.predict(obs[k])[0]
        for i in range(3):
            assert singles[i].predict(obs[k, i])[0][0] == pytest.approx(a[i, 0], abs=1e-6)


@pytest.mark.parametrize(
    "make, kwargs, culprit",
    [
        (PID, {"kp": 0.0}, "kp"),
        (PID, {"ti": -1.0}, "ti"),
        (PID, {"td": -0.1}, "td"),
        (PID, {"dt": 0.0}, "dt"),
        (Oracle, {"position_weight": 0.0}, "position_weight"),
        (Oracle, {"dt": -1.0}, "dt"),
    ],
)
def test_bad_config_raises(make, kwargs, culprit):
    with pytest.raises(ValueError, match=culprit):
        make(**kwargs)


def test_pid_infinite_ti_is_pd():
    c = PID(ti=math.inf)
    for _ in range(10):
        c.predict(np.array([0.0, 0.01, 0.01, 0.0]))
    assert c._integral[0] == 0.0
