"""The constrained MPC against independent references: scipy's Riccati solution, scipy's bounded
minimisation of the cost typed out by simulation, an LP lower bound on the IAE, and the env itself."""

from __future__ import annotations

import sys
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("osqp")

from controllers import MPC, Oracle  # noqa: E402
from controllers.mpc import prediction_matrices  # noqa: E402
from controllers.oracle import motion_model  # noqa: E402
from pneumatic_gym import PlantParams, PneumaticPositionEnv  # noqa: E402
from pneumatic_gym.evaluation import runner, scenarios  # noqa: E402
from tests.test_pid_oracle import _square_iae  # noqa: E402  (one 16 s square-wave period)

DT = 0.005


def _model(spring: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH model of ``[x, xdot, acc]`` per unit of normalised action."""
    p = PlantParams(spring=spring)
    ad, bd = motion_model(p, DT)
    return ad, bd * p.max_voltage


def _lqr_gain(mpc: MPC, spring: float) -> np.ndarray:
    import scipy.linalg

    ad, bd = _model(spring)
    q = np.diag([mpc.position_weight, mpc.velocity_weight, mpc.acceleration_weight])
    b = bd[:, None]
    x = scipy.linalg.solve_discrete_are(ad, b, q, np.ones((1, 1)))
    return np.linalg.solve(1.0 + b.T @ x @ b, b.T @ x @ ad)[0]


@pytest.mark.parametrize("spring", [1000.0, 3000.0])
def test_unconstrained_mpc_is_the_lqr(spring):
    # with the LQR's cost-to-go as terminal weight the first move is the LQR's at any horizon; without
    # it, a long horizon converges to it and a short one does not
    k = _lqr_gain(MPC(), spring)
    first = MPC(blocks=(1,) * 5).design(spring)[5][0]
    np.testing.assert_allclose(first, k, rtol=1e-7)
    long = MPC(blocks=(1,) * 400, terminal_cost=False).design(spring)[5][0]
    np.testing.assert_allclose(long, k, rtol=1e-6)
    short = MPC(blocks=(1,) * 5, terminal_cost=False).design(spring)[5][0]
    assert not np.allclose(short, k, rtol=1e-3)


def test_prediction_matrices_match_a_simulation():
    ad, bd = _model(2000.0)
    blocks = (1, 2, 3)
    phi, gamma = prediction_matrices(ad[None], bd[None], blocks)
    rng = np.random.default_rng(0)
    e0, moves = rng.normal(size=3), rng.normal(size=3)
    e, states = e0, []
    for u in np.repeat(moves, blocks):
        e = ad @ e + bd * u
        states.append(e)
    np.testing.assert_allclose(phi[0] @ e0 + gamma[0] @ moves, states, rtol=1e-12, atol=1e-15)


def _step_observation(spring: float, setpoint: float) -> np.ndarray:
    """The first observation of an episode at rest at zero, setpoint ``setpoint``, spring reported."""
    return np.array([0.0, setpoint, setpoint, 0.0, spring])


@pytest.mark.parametrize("setpoint", [0.1, -0.0005])
def test_qp_solution_matches_scipy(setpoint):
    # the cost typed out by simulating the model, minimised by L-BFGS-B over the box: an independent
    # solve of the MPC's first QP after a setpoint step (the valve limit active on the 0.1 m step)
    import scipy.linalg
    import scipy.optimize

    spring, blocks = 1500.0, (1, 1, 2, 4, 8)
    mpc = MPC(blocks=blocks)
    mpc.reset(num_envs=1)
    u0 = float(mpc.predict(_step_observation(spring, setpoint))[0][0])
    plan = mpc._previous[0]
    ad, bd = _model(spring)
    q = np.diag([mpc.position_weight, mpc.velocity_weight, mpc.acceleration_weight])
    p_end = scipy.linalg.solve_discrete_are(ad, bd[:, None], q, np.ones((1, 1)))
    e0 = np.array([-setpoint, 0.0, -spring / PlantParams().mass * setpoint])

    def cost(moves: np.ndarray) -> float:
        e, total = e0, 0.0
        steps = np.repeat(moves, blocks)
        for i, u in enumerate(steps):
            e = ad @ e + bd * u
            total += u * u + e @ (p_end if i == len(steps) - 1 else q) @ e
        return total

    ref = scipy.optimize.minimize(cost, np.zeros(len(blocks)), method="L-BFGS-B", bounds=[(-1, 1)] * 5,
                                  options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000})  # fmt: skip
    active = np.abs(np.abs(ref.x) - 1.0) < 1e-9
    assert active.any() == (abs(setpoint) > 0.01)  # the big step saturates, the small one does not
    np.testing.assert_allclose(plan, ref.x, atol=2e-5)
    assert u0 == pytest.approx(ref.x[0], abs=2e-5)
    assert mpc.qp_solves == int(active.any())  # OSQP only where the unconstrained plan is infeasible


def test_plans_respect_the_valve_limit_without_the_final_clip():
    # large random steps over training and held-out loads: every plan (all moves of the horizon, not
    # only the applied one) lies inside the valve limit, so the final clip never changes an action
    s = scenarios.get_scenario("monte-carlo-heldout", quick=True).with_seeds(16)
    mpc = MPC()
    traj = runner.rollout(mpc, s, mode="batched")
    assert mpc.qp_solves > 100  # the limit was active
    assert mpc.largest_violation < 1e-5
    assert np.abs(traj.voltage).max() <= PlantParams().max_voltage
    assert not traj.terminated.any()


def _hold_error(mpc: MPC, valve_offset: float, setpoint: float = 0.05) -> float:
    """Position error (m) after 4 s at a constant setpoint, the plant's spring 2500 N/m (the model's
    1000: not observed) and its valve driven ``valve_offset`` (normalised) off what the MPC asks."""
    from pneumatic_gym.references import Constant

    env = PneumaticPositionEnv(reference=Constant(setpoint), episode_duration=5.0, observe_spring=False)
    obs, info = env.reset(seed=0, options={"spring_constant": 2500.0})
    mpc.reset()
    for _ in range(800):
        obs, *_, info = env.step(mpc.predict(obs)[0] + np.float32(valve_offset))
    return setpoint - info["position"]


@pytest.mark.parametrize("valve_offset", [0.05, -0.02])
def test_offset_free_under_a_valve_offset_and_a_wrong_spring(valve_offset):
    # a constant valve offset (0.5 V, -0.2 V) on top of a wrong spring: the input-disturbance observer
    # removes the offset it causes; with the disturbance estimate switched off an offset stays (the
    # wrong spring alone leaves none: the valve-to-pressure integrator absorbs it)
    assert abs(_hold_error(MPC(), valve_offset)) < 1e-6
    assert abs(_hold_error(MPC(disturbance_variance=0.0), valve_offset)) > 1e-5
    assert abs(_hold_error(MPC(disturbance_variance=0.0), 0.0)) < 1e-6


def test_batched_equals_single():
    s = replace(scenarios.get_scenario("random-steps"), duration=6.0).with_seeds(4)
    single = runner.rollout(MPC(), s, mode="single")
    batched = runner.rollout(MPC(), s, mode="batched")
    np.testing.assert_array_equal(batched.voltage, single.voltage)
    np.testing.assert_array_equal(batched.position, single.position)


def test_direct_osqp_calls_give_the_public_apis_solutions(monkeypatch):
    """The QPs solved through OSQP's extension object (`controllers.mpc._QP`) and through its public
    ``update``/``solve`` give the same trajectories bit for bit, on episodes where the valve limit binds
    (hundreds of QPs, Hessians changing with the held-out springs); the direct path is the one taken."""
    from controllers import mpc as mpc_module

    s = replace(scenarios.get_scenario("monte-carlo-heldout", quick=True), duration=3.0).with_seeds(8)
    direct = MPC()
    fast = runner.rollout(direct, s, mode="batched")
    assert direct.qp_solves > 100
    assert all(q is None or q._ext is not None for q in direct._solvers)
    monkeypatch.setattr(mpc_module._QP, "direct", False)
    public = MPC()
    slow = runner.rollout(public, s, mode="batched")
    assert all(q is None or q._ext is None for q in public._solvers)
    assert public.qp_solves == direct.qp_solves
    np.testing.assert_array_equal(fast.voltage, slow.voltage)
    np.testing.assert_array_equal(fast.position, slow.position)


@pytest.mark.parametrize("spring", [1000.0, 3000.0])
def test_mpc_beats_the_oracle_and_sits_on_the_lp_bound(spring):
    # one 16 s square-wave period: a 0.05 m move from the start, then a 0.1 m move back; the bound is
    # the least IAE of the two moves under the valve limit (an LP on the exact model)
    mpc, oracle = _square_iae(MPC(), spring), _square_iae(Oracle(), spring)
    from pneumatic_gym.studies.iae_bound import least_iae

    p = PlantParams()
    bound = least_iae(p, DT, 0.0, 0.05, spring) + least_iae(p, DT, 0.05, -0.05, spring)
    assert bound <= mpc < oracle
    assert mpc < 1.01 * bound


def test_missing_osqp_names_the_install_command(monkeypatch):
    from pneumatic_gym.studies.registry import available_controllers

    monkeypatch.setitem(sys.modules, "osqp", None)  # import osqp now raises ImportError
    with pytest.raises(ImportError, match=r"pip install .*pneumatic-gym\[mpc\]"):
        MPC()
    ok, skipped = available_controllers(["pid", "mpc"])
    assert ok == ["pid"] and "pneumatic-gym[mpc]" in skipped["mpc"]


def test_score_skips_the_mpc_without_osqp_unless_asked_for(monkeypatch, tmp_path, capsys):
    # a core install (no extras) scores every other controller; asked for by name, the MPC is an error
    import json

    from pneumatic_gym.studies import score

    monkeypatch.setitem(sys.modules, "osqp", None)
    tiny = ["--scenarios", "paper-static", "--horizon-scale", "0.01", "--no-plots", "--seeds", "1"]
    assert score.main(["--controllers", "pid,mpc", *tiny, "--out", str(tmp_path / "named")]) == 2
    assert "controller 'mpc' cannot be built" in capsys.readouterr().err
    args = score.parse_args([*tiny, "--out", str(tmp_path / "all")])
    args.controllers = ["pid", "mpc"]
    args.named_controllers = False
    score.run(args)
    assert "note: skipping mpc:" in capsys.readouterr().out
    doc = json.loads((tmp_path / "all" / "results.json").read_text())
    assert {r["controller"] for r in doc["records"]} == {"pid"}
    assert "pneumatic-gym[mpc]" in doc["provenance"]["skipped_controllers"]["mpc"]


def test_validation():
    with pytest.raises(ValueError, match="blocks"):
        MPC(blocks=(1, 0))
    with pytest.raises(ValueError, match="velocity_weight"):
        MPC(velocity_weight=-1.0)
    assert MPC().horizon == 30 and MPC(blocks=(2, 3)).horizon == 5


def test_tuning_stack_gives_the_mpc_its_spring():
    # benchmarks.tune scores candidates as one CandidateStack: it must pass on the MPC's
    # env_requirements, or the stacked MPCs would run on the default spring instead of the load's
    from pneumatic_gym.evaluation.scenarios import TUNING_SEEDS
    from pneumatic_gym.studies import tune

    s = replace(scenarios.get_scenario("random-steps"), duration=2.0).with_seeds(TUNING_SEEDS[:2])
    stack = tune.CandidateStack([MPC(), MPC(position_weight=1e5)], 2)
    assert stack.env_requirements == {"observe_spring": True}
    together = runner.rollout(stack, s, seeds=list(s.seeds) * 2, mode="batched")
    alone = runner.rollout(MPC(position_weight=1e5), s, mode="batched")
    np.testing.assert_array_equal(together.position[2:], alone.position)
