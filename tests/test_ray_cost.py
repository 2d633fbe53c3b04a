"""``pneumatic-gym ray-cost`` (`pneumatic_gym.studies.ray_cost`): every row printed with a positive figure,
the instance's processes ended (a run starts a local Ray instance: marked for .ci/run's Ray step); a
clear error without Ray (in the default run)."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

from pneumatic_gym.studies import ray_cost
from tests.ray_cluster import ray_step

ROWS = ("import ray", "ray.init of a local instance", "the first task (a worker starts)",
        "a task, 20 submitted at once", "a task, one round trip at a time (5 in a row)",
        "memory of the local instance", "  the same, Pss summed", "the driver after import ray and ray.init",
        "ray.shutdown (the instance's processes ended)")  # fmt: skip


@ray_step  # 10-35 s here, most of it the instance's start: in .ci/run's Ray step, not the default run
def test_one_run_prints_every_row_with_a_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_file = tmp_path / "ray_cost.json"
    assert ray_cost.main(["--runs", "1", "--tasks", "20", "--round-trips", "5", "--out", str(out_file)]) == 0
    out = capsys.readouterr().out
    for row in ROWS:
        line = next((x for x in out.splitlines() if x.startswith(f"  {row}")), None)
        assert line is not None, (row, out)
        figure = re.search(r"  (\d+\.\d+) (s|ms|GiB)", line[len(row) + 2:])
        assert figure and float(figure.group(1)) > 0, line
    assert "2 CPUs (127.0.0.1, include_dashboard=False)" in out and "load average" in out
    (run,) = json.loads(out_file.read_text())["runs"]
    names = [p[0] for p in run["instance"]]
    assert {"gcs_server", "raylet"} <= set(names) and "ray::IDLE" in names, names
    assert run["killed"] == 0 and all(rss > 0 for _, rss, _ in run["instance"])


def test_without_ray_it_says_so_and_exits_2(monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "ray" else real(name, *a))  # fmt: skip
    assert ray_cost.main(["--runs", "1"]) == 2
    err = capsys.readouterr().err
    assert "Ray is not installed" in err and 'pip install -e ".[ray]"' in err
