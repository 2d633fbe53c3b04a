"""Both envs reproduce the reference trajectories recorded from main before the compiled kernels.

The fixture (tests/data/reference_trajectories.npz) was made by ``python tests/reference_trajectories.py``
at main d67e415 (the NumPy envs); every observation, reward, flag and ``info`` value must come out
bit for bit (`numpy.testing.assert_array_equal`, dtypes included). Never re-record it to pass this test.
"""

from __future__ import annotations

import numpy as np
import pytest
from reference_trajectories import FIXTURE, configurations

RUNS = dict(configurations())


@pytest.fixture(scope="module")
def fixture() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {key: data[key] for key in data.files}


def test_fixture_holds_every_configuration(fixture) -> None:
    assert len(RUNS) == 87
    assert {key.split("/")[0] for key in fixture} == set(RUNS)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_trajectory_is_bit_identical_to_the_fixture(name: str, fixture) -> None:
    got = RUNS[name]()
    want = {key.split("/", 1)[1]: value for key, value in fixture.items() if key.startswith(name + "/")}
    assert set(got) == set(want)
    for key, value in want.items():
        assert got[key].dtype == value.dtype, key
        np.testing.assert_array_equal(got[key], value, err_msg=f"{name}: {key}", strict=True)
