"""Small real studies for the job-list tests: tiny trainings and tunings, and how to compare them."""

from __future__ import annotations

import json
import pickle
import zipfile
from pathlib import Path

import numpy as np

from pneumatic_gym.studies.jobs import strip_timings

HYPERPARAMS = {
    "ppo": "PneumaticPosition-v0:\n  n_timesteps: 256\n  policy: 'MlpPolicy'\n  n_envs: 2\n  n_steps: 64\n"
    "  batch_size: 64\n  n_epochs: 2\n  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
    '  policy_kwargs: "dict(net_arch=[16, 16])"\n',
    "sac": "PneumaticPosition-v0:\n  n_timesteps: 300\n  policy: 'MlpPolicy'\n  n_envs: 2\n"
    "  learning_starts: 100\n  batch_size: 64\n  buffer_size: 1000\n"
    "  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
    '  policy_kwargs: "dict(net_arch=[16, 16])"\n',
}
"""Trainings of a few seconds each (a tiny net, a few hundred steps)."""


def hyperparams_dir(folder: Path) -> Path:
    """A folder of ``<algo>.yml`` with `HYPERPARAMS`."""
    folder.mkdir(parents=True, exist_ok=True)
    for algo, text in HYPERPARAMS.items():
        (folder / f"{algo}.yml").write_text(text)
    return folder


def rl_study_args(out: Path, hp: Path, seeds: str = "0-1", algos: str = "ppo,sac") -> list[str]:
    """A small ``rl_study --train``: two algorithms x two seeds, scored on the quick random steps."""
    return ["--train", "--algos", algos, "--seeds", seeds, "--hyperparams", str(hp), "--eval-freq", "128",
            "--eval-episodes", "2", "--scenarios", "random-steps", "--quick", "--out", str(out)]  # fmt: skip


TUNE_ARGS = ["--quick", "--budget", "3", "--controllers", "pid,fuzzy-pd", "--quiet"]


def _zip_members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        # "data" holds SB3's wall-clock start_time and pickled classes: compared apart, without those
        return {m: z.read(m) for m in z.namelist() if m != "data"}


def _zip_data(path: Path) -> dict:
    with zipfile.ZipFile(path) as z:
        data = json.loads(z.read("data"))
    return {k: v for k, v in data.items() if not isinstance(v, dict) or ":serialized:" not in v
            if k != "start_time"}  # fmt: skip


def _vecnorm_arrays(path: Path) -> list[np.ndarray]:
    norm = pickle.loads(path.read_bytes())
    return [norm.obs_rms.mean, norm.obs_rms.var, np.array(norm.obs_rms.count), norm.ret_rms.mean,
            norm.ret_rms.var]  # fmt: skip


def assert_same_run(a: Path, b: Path) -> None:
    """Two train_rl run folders hold the same agent, bit for bit, and the same records."""
    names = sorted(p.relative_to(a).as_posix() for p in a.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(b).as_posix() for p in b.rglob("*") if p.is_file())
    for name in names:
        pa, pb = a / name, b / name
        if name.endswith(".zip"):
            assert _zip_members(pa) == _zip_members(pb), name  # weights, optimiser state: bytes equal
            assert _zip_data(pa) == _zip_data(pb), name
        elif name.endswith(".pkl"):
            for x, y in zip(_vecnorm_arrays(pa), _vecnorm_arrays(pb), strict=True):
                np.testing.assert_array_equal(x, y)
        elif name.endswith(".json"):
            assert strip_timings(json.loads(pa.read_text())) == strip_timings(json.loads(pb.read_text()))
        elif name.endswith(".png"):
            continue  # a rendering of the curve compared below
        else:
            assert pa.read_bytes() == pb.read_bytes(), name


def job_results(folder: Path) -> dict[str, object]:
    """Every job result file of a folder, without its timings."""
    return {p.name: strip_timings(json.loads(p.read_text())) for p in sorted(folder.glob("*.json"))}


def assert_same_rl_study(a: Path, b: Path) -> None:
    """Two ``rl_study --train --out`` prefixes: the same comparison, the same runs, the same job results."""
    assert strip_timings(json.loads(a.with_suffix(".json").read_text())) == strip_timings(
        json.loads(b.with_suffix(".json").read_text())
    )
    ja, jb = a.with_name(a.name + ".jobs"), b.with_name(b.name + ".jobs")
    assert job_results(ja) == job_results(jb)
    runs = sorted(p.name for p in ja.iterdir() if p.is_dir() and p.name != "logs")
    assert runs and runs == sorted(p.name for p in jb.iterdir() if p.is_dir() and p.name != "logs")
    for run in runs:
        assert_same_run(ja / run, jb / run)


def tune_record(path: Path) -> dict:
    """``benchmarks.tune``'s record in a tuned-parameters file (its provenance for the linear plant)."""
    return json.loads(path.read_text())["provenance"]["linear"]["benchmarks.tune"]


def assert_same_tune(a: Path, b: Path) -> None:
    """Two tune outputs: identical apart from their timings (the tuning record's included)."""
    assert strip_timings(json.loads(a.read_text())) == strip_timings(json.loads(b.read_text()))
    assert strip_timings(tune_record(a)) == strip_timings(tune_record(b))
    assert tune_record(a)["controllers"]  # the comparison above compared something
    assert job_results(a.with_name(a.name + ".jobs")) == job_results(b.with_name(b.name + ".jobs"))
