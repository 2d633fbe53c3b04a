"""Both envs reproduce the reference trajectories recorded from main before the compiled kernels.

The fixture (tests/data/reference_trajectories.npz) was made by ``python tests/reference_trajectories.py``
at main d67e415 (the NumPy envs). On the machine that recorded it, every observation, reward, flag and
``info`` value comes out bit for bit; on any machine, every flag exactly and every value within the
tolerance of `tests.pins` (dtypes and shapes exactly). Never re-record it to pass this test.
"""

from __future__ import annotations

import numpy as np
import pytest
from reference_trajectories import FIXTURE, configurations

from tests import pins

pytestmark = pytest.mark.pinned

RUNS = dict(configurations())


@pytest.fixture(scope="module")
def fixture() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {key: data[key] for key in data.files}


def test_fixture_holds_every_configuration(fixture) -> None:
    assert len(RUNS) == 87
    assert {key.split("/")[0] for key in fixture} == set(RUNS)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_trajectory_reproduces_the_fixture(name: str, fixture) -> None:
    got = RUNS[name]()
    want = {key.split("/", 1)[1]: value for key, value in fixture.items() if key.startswith(name + "/")}
    assert set(got) == set(want)
    pins.assert_pinned(got, want, where=name)
