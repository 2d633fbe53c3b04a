"""The two-plant figure's traces are the harness's: the same positions as `runner.rollout`, the same IAE."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controllers.registry import make_controller
from pneumatic_gym.evaluation.runner import rollout, score
from pneumatic_gym.evaluation.scenarios import get_scenario
from pneumatic_gym.studies import plant_comparison as pc
from pneumatic_gym.studies.registry import plant_params


@pytest.mark.parametrize("plant", ["linear", "nonlinear"])
def test_traces_match_the_runner(plant: str) -> None:
    duration = 2.0
    trace = pc.run("fuzzy-pd", plant, duration=duration)
    scenario = replace(get_scenario("paper-static"), duration=duration, windows=()).with_plant(plant)
    policy = make_controller("fuzzy-pd", params=plant_params(plant)[1], dt=scenario.dt, plant=plant)
    traj = rollout(policy, scenario)
    np.testing.assert_array_equal(trace["position"], traj.position[0])
    np.testing.assert_array_equal(trace["setpoint"], traj.setpoint[0])
    np.testing.assert_array_equal(trace["voltage"], traj.voltage[0])
    record = score(traj, scenario)[0]
    assert pc.summary(trace)["iae"] == pytest.approx(record["iae"], rel=1e-12)


def test_pressures_are_physical() -> None:
    """The nonlinear chambers sit between atmosphere and supply in this gentle run; the linear model's
    small-signal pressures move about its null point."""
    from pneumatic_gym.nonlinear import NonlinearParams

    p = NonlinearParams()
    trace = pc.run("fuzzy-pd", "nonlinear", duration=1.0)
    for key in ("p_p", "p_n"):
        assert np.all(trace[key] > p.p_atm) and np.all(trace[key] < p.p_supply)
    lin = pc.run("fuzzy-pd", "linear", duration=1.0)
    assert np.ptp(lin["p_p"]) > 0.0 and np.ptp(lin["p_n"]) > 0.0
