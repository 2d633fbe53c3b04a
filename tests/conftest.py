"""Shared fixtures: the small reference study of the job-list tests, computed once per session."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def local_rl_study(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The small ``rl_study --train`` (tests/studies.py) on the local backend, in this process."""
    from pneumatic_gym.studies import rl_study
    from tests import studies

    tmp = tmp_path_factory.mktemp("rl_local")
    hp = studies.hyperparams_dir(tmp / "hp")
    assert rl_study.main(studies.rl_study_args(tmp / "study", hp)) == 0
    return {"study": tmp / "study", "hp": hp}
