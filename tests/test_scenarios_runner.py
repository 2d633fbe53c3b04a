"""Scenarios and the runner: determinism, batched vs single paths, recording conventions, flags."""

from __future__ import annotations

import numpy as np
import pytest

from pneumatic_gym import PneumaticPositionEnv
from pneumatic_gym.evaluation import (
    METRIC_KEYS,
    SCENARIO_NAMES,
    TUNING_SEEDS,
    compute_metrics,
    get_scenario,
    rollout,
    score,
)
from pneumatic_gym.evaluation.runner import is_batched, make_env_kwargs

controllers = pytest.importorskip("controllers")


class Proportional:
    """A stateless batched P controller (independent of the controllers package)."""

    batched = True

    def __init__(self, gain: float = 20.0) -> None:
        self.gain = gain
        self.resets = 0

    def reset(self, num_envs: int | None = None) -> None:
        self.resets += 1

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.clip(self.gain * np.asarray(obs)[..., 2:3], -1.0, 1.0).astype(np.float32), state


class Learner:
    """Records the harness's calls: forget, learning flag, episode_start."""

    def __init__(self) -> None:
        self.learning = False
        self.forgotten = 0
        self.seen_learning: list[bool] = []
        self.starts = 0

    def forget(self) -> None:
        self.forgotten += 1

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.seen_learning.append(self.learning)
        if episode_start is not None and np.asarray(episode_start).any():
            self.starts += 1
        return np.zeros(np.shape(obs)[:-1] + (1,), dtype=np.float32), state


def test_scenario_names_and_unknown_name():
    assert set(SCENARIO_NAMES) >= {"paper-static", "paper-load-change", "random-steps", "sine-tracking",
                                   "monte-carlo", "monte-carlo-heldout"}  # fmt: skip
    with pytest.raises(KeyError, match="valid scenarios are"):
        get_scenario("no-such-scenario")


def test_scoring_and_tuning_seeds_are_disjoint():
    for name in SCENARIO_NAMES:
        for quick in (False, True):
            assert not set(get_scenario(name, quick=quick).seeds) & set(TUNING_SEEDS)


def test_paper_load_change_definition():
    s = get_scenario("paper-load-change")
    assert s.load_change_time == 196.0 and s.reset_options["change_time"] == 196.0
    assert s.num_steps == 51_200
    around = [w for w in s.windows if w.name == "around_change"][0]
    assert around.start < 196.0 < around.stop and around.load_change_time == 196.0


def test_monte_carlo_heldout_draws_from_the_test_range():
    s = get_scenario("monte-carlo-heldout", quick=True)
    traj = rollout(Proportional(), s.with_seeds(8))
    lo, hi = s.env_kwargs["load"].test_range
    assert ((traj.spring >= lo) & (traj.spring <= hi)).all()


@pytest.mark.parametrize("name", ["random-steps", "paper-load-change"])
def test_scenarios_are_deterministic(name):
    s = get_scenario(name, quick=True, horizon_scale=0.25)
    runs = [score(rollout(controllers.ANFC(), s), s) for _ in range(2)]
    assert runs[0] == runs[1]


def test_batched_path_equals_single_path():
    s = get_scenario("random-steps", quick=True, horizon_scale=0.5).with_seeds(3)
    for make in (controllers.ANFC, controllers.AFPDC, controllers.PID, lambda: controllers.Oracle()):
        single = rollout(make(), s, mode="single")
        batched = rollout(make(), s, mode="batched")
        assert single.seeds == batched.seeds
        for field in ("position", "setpoint", "voltage", "spring"):
            np.testing.assert_allclose(getattr(batched, field), getattr(single, field), rtol=1e-9,
                                       atol=1e-9, err_msg=field)  # fmt: skip


def test_auto_mode_and_is_batched():
    assert is_batched(controllers.ANFC()) and is_batched(controllers.Oracle())
    assert not is_batched(Learner())
    with pytest.raises(ValueError, match="mode"):
        rollout(Proportional(), get_scenario("random-steps", quick=True), mode="parallel")


def test_recording_convention_matches_a_hand_loop():
    """voltage[i] is the action of sample i; position/setpoint/spring the values at sample i."""
    s = get_scenario("paper-load-change", quick=True, horizon_scale=0.1)
    traj = rollout(Proportional(), s, mode="single")
    env = PneumaticPositionEnv(**make_env_kwargs(s))
    obs, info = env.reset(seed=s.seeds[0], options=s.reset_options)
    pol = Proportional()
    for i in range(s.num_steps):
        assert traj.position[0, i] == info["position"] and traj.setpoint[0, i] == info["setpoint"]
        assert traj.spring[0, i] == info["spring_constant"]
        action, _ = pol.predict(obs)
        obs, _, _, _, info = env.step(action)
        assert traj.voltage[0, i] == pytest.approx(10.0 * float(np.clip(action[0], -1, 1)))
    assert traj.time.shape == (s.num_steps + 1,)
    assert traj.voltage[0, -1] == traj.voltage[0, -2]
    # the spring steps at the scripted change
    change_index = int(np.ceil(s.load_change_time / s.dt - 1e-9))
    assert traj.spring[0, change_index - 1] == 1000.0 and traj.spring[0, change_index] == 3000.0


def test_score_records_and_windows():
    s = get_scenario("paper-load-change", quick=True)  # 24 s at a quarter of the paper's time scale
    traj = rollout(Proportional(), s)
    (rec,) = score(traj, s)
    assert set(METRIC_KEYS) <= set(rec) and rec["seed"] == 0
    assert rec["recovery_time"] is not None  # a load change is scripted
    assert set(rec["windows"]) == {w.name for w in s.windows}
    assert rec["windows"]["around_change"]["recovery_time"] is not None
    assert rec["windows"]["after_change"]["recovery_time"] is None
    full = compute_metrics(traj.time, traj.position[0], traj.setpoint[0], traj.voltage[0],
                           load_change_time=s.load_change_time)  # fmt: skip
    assert rec["iae"] == full["iae"]


def test_learning_flags_forget_and_episode_start():
    s = get_scenario("random-steps", quick=True, horizon_scale=0.05)
    pol = Learner()
    rollout(pol, s, mode="single")
    assert pol.forgotten == len(s.seeds)  # from scratch before every episode
    assert all(pol.seen_learning) and pol.learning is False  # on during the run, restored after
    assert pol.starts == len(s.seeds)


def test_terminated_rows_hold_the_end_stop():
    class Push:
        batched = True

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.ones(np.shape(obs)[:-1] + (1,), dtype=np.float32), state

    s = get_scenario("random-steps", quick=True, horizon_scale=0.1)
    single, batched = rollout(Push(), s, mode="single"), rollout(Push(), s, mode="batched")
    assert single.terminated.all() and batched.terminated.all()
    np.testing.assert_array_equal(single.position, batched.position)
    np.testing.assert_array_equal(single.voltage, batched.voltage)
    assert single.position[0, -1] >= 0.1 and single.voltage[0, -1] == 0.0


def test_scaled_scenario_keeps_structure():
    s = get_scenario("paper-load-change").scaled(0.5)
    assert s.duration == 128.0 and s.load_change_time == 98.0
    assert s.env_kwargs["reference"].period == 8.0
    with pytest.raises(ValueError):
        get_scenario("paper-static").scaled(0.0)


def test_on_step_sees_every_sample_of_the_single_env() -> None:
    """``on_step`` is called after the reset and after every step, with the env in that sample's state."""
    from controllers.registry import make_controller
    from pneumatic_gym.evaluation.runner import rollout
    from pneumatic_gym.evaluation.scenarios import get_scenario

    scenario = get_scenario("random-steps", quick=True)
    seen: list[float] = []
    traj = rollout(make_controller("pid"), scenario, seeds=[0], on_step=lambda env: seen.append(env.state[2]))
    # the paper state's dx is the position's deviation from mid-stroke: the recorded position itself
    np.testing.assert_allclose(seen, traj.position[0], rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="on_step"):
        rollout(make_controller("pid"), scenario, seeds=[0], mode="batched", on_step=lambda env: None)


@pytest.mark.parametrize("plant", ["linear", "nonlinear"])
def test_several_seeds_run_as_one_batch_with_the_records_of_one_seed_at_a_time(plant):
    """Every hand-written controller (tuned, as the benchmark scores them) declares exact batches, and
    ``mode="auto"`` runs the seeds of random-steps and sine-tracking as one batch through the vector env
    with the records of the seeds run one at a time through the single env, bit for bit."""
    from controllers.registry import HAND_WRITTEN, make_controller
    from pneumatic_gym.evaluation.runner import is_batch_exact

    for name in ("random-steps", "sine-tracking"):
        s = get_scenario(name, horizon_scale=0.1).with_seeds(2).with_plant(plant)
        for cid in HAND_WRITTEN:
            assert is_batch_exact(make_controller(cid, plant=plant)), cid
            auto = rollout(make_controller(cid, plant=plant), s)
            single = rollout(make_controller(cid, plant=plant), s, mode="single")
            assert score(auto, s) == score(single, s), (name, cid)


class _Shapes(Proportional):
    """Proportional, recording the batch size of every call."""

    def __init__(self, exact: bool) -> None:
        super().__init__()
        self.batch_exact, self.rows = exact, set()

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.rows.add(np.asarray(obs).reshape(-1, np.shape(obs)[-1]).shape[0])
        return super().predict(obs, state, episode_start, deterministic)


def test_auto_mode_batches_few_seeds_only_for_exact_batches():
    s = get_scenario("random-steps", quick=True, horizon_scale=0.1).with_seeds(3)
    exact, inexact = _Shapes(True), _Shapes(False)
    rollout(exact, s)
    rollout(inexact, s)
    assert exact.rows == {3} and inexact.rows == {1}
    many = _Shapes(False)
    rollout(many, s.with_seeds(16))  # BATCH_THRESHOLD seeds: batched whatever the flag
    assert many.rows == {16}
    pytest.importorskip("stable_baselines3")
    from controllers.rl import load_agent
    from pneumatic_gym.evaluation.runner import is_batch_exact

    assert is_batched(load_agent("ppo")) and not is_batch_exact(load_agent("ppo"))


def test_quick_suite_is_the_documented_short_variant():
    """``quick=True``: the paper runs at a quarter of the time scale with their structure (periods, the
    change mid-hold, the windows), one random-step and one sine episode, and the full Monte Carlo runs'
    first 64 episodes: the same episodes, record for record."""
    from dataclasses import replace as _replace

    from pneumatic_gym.evaluation.scenarios import QUICK_PAPER_SCALE, describe_scenario

    static, change = (get_scenario(n, quick=True) for n in ("paper-static", "paper-load-change"))
    assert QUICK_PAPER_SCALE == 0.25 and static.env_kwargs["reference"].period == 4.0
    assert (static.duration, change.duration, change.load_change_time) == (16.0, 24.0, 13.0)
    assert [(w.name, w.start, w.stop) for w in change.windows] == [
        ("before_change", 8.0, 12.0), ("around_change", 12.0, 16.0), ("after_change", 20.0, 24.0)]
    assert change.reset_options["change_time"] == change.load_change_time  # the env changes it there
    for name, duration in (("random-steps", 10.0), ("sine-tracking", 8.0)):
        s = get_scenario(name, quick=True)
        assert (s.seeds, s.duration) == ((0,), duration)
        assert s.env_kwargs["load"].change_time_range == (2.0, duration - 2.0)
    assert [(w.start, w.stop) for w in get_scenario("sine-tracking", quick=True).windows] == [(4.0, 8.0)]
    for name in ("monte-carlo", "monte-carlo-heldout"):
        quick, full = get_scenario(name, quick=True), get_scenario(name)
        assert quick.seeds == tuple(range(64))
        assert describe_scenario(_replace(full.with_seeds(64), description="")) == describe_scenario(
            _replace(quick, description=""))
        proportional = Proportional()
        a = score(rollout(proportional, quick.with_seeds(3)), quick)
        b = score(rollout(proportional, full.with_seeds(3)), full)
        assert a == b


def test_quick_suite_scores_the_agents_of_its_plant_unless_named():
    """``score --quick`` without ``--controllers`` leaves out the learned agents of the other plant (a
    transfer, scored by the full run) and says why; named, they are scored."""
    from pneumatic_gym.studies import score as score_study
    from pneumatic_gym.studies.registry import CONTROLLER_IDS, LEARNED

    linear = score_study.parse_args(["--quick"])
    assert [c for c in linear.controllers if c in LEARNED] == [
        c for c in LEARNED if not c.endswith("-nl")]
    assert set(linear.left_out) == {c for c in LEARNED if c.endswith("-nl")}
    assert "trained on the nonlinear plant" in linear.left_out["ppo-nl"]
    nonlinear = score_study.parse_args(["--quick", "--plant", "nonlinear"])
    assert [c for c in nonlinear.controllers if c in LEARNED] == [c for c in LEARNED if c.endswith("-nl")]
    named = score_study.parse_args(["--quick", "--controllers", "pid,ppo-nl"])
    assert named.controllers == ["pid", "ppo-nl"] and named.left_out == {}
    assert score_study.parse_args([]).controllers == list(CONTROLLER_IDS)  # the full run: every agent


def test_paper_static_is_the_first_samples_of_paper_load_change_for_every_controller():
    """`is_prefix_of` holds for the paper runs (192 s end before the change at 196 s), at any horizon scale,
    and not where the change comes first (the quick runs: 16 s against 13 s) or the load is drawn; every
    controller's ``paper-static`` run is `prefix` of its ``paper-load-change`` run bit for bit, on both
    plants (the benchmark's jobs score ``paper-static`` that way)."""
    from pneumatic_gym.evaluation.runner import prefix
    from pneumatic_gym.evaluation.scenarios import is_prefix_of
    from pneumatic_gym.studies.registry import (
        CONTROLLER_IDS,
        available_controllers,
        make_controller,
        trained_plant,
    )

    static, change = get_scenario("paper-static"), get_scenario("paper-load-change")
    assert is_prefix_of(static, change) and not is_prefix_of(change, static)
    assert is_prefix_of(static.scaled(0.02), change.scaled(0.02))
    quick = [get_scenario(n, quick=True) for n in ("paper-static", "paper-load-change")]
    assert not is_prefix_of(*quick)
    assert not is_prefix_of(get_scenario("random-steps"), get_scenario("monte-carlo"))
    assert not is_prefix_of(static, change.with_seeds(2))
    assert not is_prefix_of(static.with_plant("nonlinear"), change)
    fields = ("time", "position", "setpoint", "voltage", "spring", "terminated")
    for plant in ("linear", "nonlinear"):
        short, long = static.scaled(0.02).with_plant(plant), change.scaled(0.02).with_plant(plant)
        for cid in available_controllers(CONTROLLER_IDS)[0]:
            if plant == "nonlinear" and trained_plant(cid) == "linear":
                continue  # (the same code path as the agents of that plant)
            alone = rollout(make_controller(cid, plant=plant), short)
            cut = prefix(rollout(make_controller(cid, plant=plant), long), short)
            assert cut is not None, cid
            for f in fields:
                np.testing.assert_array_equal(getattr(cut, f), getattr(alone, f), f"{plant} {cid} {f}")
            assert score(cut, short) == score(alone, short), (plant, cid)


def test_prefix_of_an_episode_that_hit_an_end_stop_is_none():
    """Where an episode ended is not recorded: `prefix` gives None (the caller runs the short scenario)."""
    from pneumatic_gym.evaluation.runner import prefix

    class FullOpen(Proportional):
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.ones(np.shape(obs)[:-1] + (1,), dtype=np.float32), state

    static, change = get_scenario("paper-static").scaled(0.02), get_scenario("paper-load-change").scaled(0.02)
    run = rollout(FullOpen(), change)
    assert run.terminated.all() and prefix(run, static) is None
    with pytest.raises(ValueError, match="do not cover"):
        prefix(rollout(Proportional(), static), change)
    short_run = rollout(FullOpen(), static)  # too short, and terminated: the coverage error, not None
    assert short_run.terminated.all()
    with pytest.raises(ValueError, match="do not cover"):
        prefix(short_run, change)
