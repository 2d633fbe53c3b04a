"""``--plant-params FILE``: a user's cylinder in gym.make, score, tune, train_rl and reproduce_paper; the
file's content (not its path) in every job; its name and content hash in records and provenance."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from controllers.registry import TUNED_PARAMS
from pneumatic_gym import NonlinearParams, PlantParams
from pneumatic_gym.evaluation.runner import rollout
from pneumatic_gym.evaluation.runner import score as score_rollout
from pneumatic_gym.evaluation.scenarios import get_scenario
from pneumatic_gym.params_file import params_sha256
from pneumatic_gym.studies import plant_file, reproduce_paper, score, tune
from pneumatic_gym.studies.plant_file import read_plant_file
from pneumatic_gym.studies.registry import make_controller, plant_params
from tests.ray_cluster import ray_step
from tests.test_jobs import ray_env  # noqa: F401  (the fixture: Ray's folders in the test's)

HIDDEN = NonlinearParams(static_friction=9.0, coulomb_friction=6.3, sonic_conductance=3.9e-9,
                         dead_volume_p=8.0e-6, mass=1.5)  # fmt: skip
TINY = ["--scenarios", "paper-static", "--horizon-scale", "0.02", "--no-plots", "--quick"]


@pytest.fixture()
def cylinder(tmp_path: Path) -> Path:
    return HIDDEN.save(tmp_path / "my_cylinder.json")


def _sha(params) -> str:
    """The content hash, computed here from the definition: sha256 of the sorted, compact JSON."""
    doc = {"format": f"pneumatic-gym.{type(params).__name__}", "version": 1,
           "params": {k: getattr(params, k) for k in params.__dataclass_fields__}}  # fmt: skip
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def test_gym_make_and_make_vec_take_a_loaded_file(cylinder: Path) -> None:
    loaded = NonlinearParams.load(cylinder)
    env = gym.make("PneumaticPositionNonlinear-v0", params=loaded)
    assert env.unwrapped.params.replace(spring=HIDDEN.spring) == HIDDEN
    vec = gym.make_vec("PneumaticPositionNonlinear-v0", num_envs=2, params=loaded)
    assert vec.unwrapped.config.params == HIDDEN
    sync = gym.make_vec("PneumaticPositionNonlinear-v0", num_envs=2, vectorization_mode="sync", params=loaded)
    default = gym.make("PneumaticPositionNonlinear-v0")
    xs = {}
    one, two = np.array([0.4], np.float32), np.full((2, 1), 0.4, np.float32)
    for name, e, a in (("make", env, one), ("default", default, one), ("vec", vec, two), ("sync", sync, two)):
        e.reset(seed=3)
        for _ in range(60):
            info = e.step(a)[4]
        xs[name] = np.ravel(info["position"])[0]
    assert xs["make"] == xs["vec"] == xs["sync"]  # the same cylinder in all three
    assert xs["make"] != xs["default"]  # and not the package's (1.5 kg, more friction)


def test_content_hash_is_the_sha256_of_the_canonical_json(tmp_path: Path) -> None:
    assert params_sha256(HIDDEN) == _sha(HIDDEN)
    assert params_sha256(PlantParams(mass=1.2)) == _sha(PlantParams(mass=1.2))
    partial = tmp_path / "partial.json"  # a file of some fields hashes as the full set of its values
    partial.write_text(json.dumps({"format": "pneumatic-gym.NonlinearParams", "version": 1,
                                   "params": {"mass": 1.5, "static_friction": 9.0}}, indent=4))  # fmt: skip
    full = NonlinearParams(mass=1.5, static_friction=9.0).save(tmp_path / "full.json")
    assert read_plant_file(partial).sha256 == read_plant_file(full).sha256
    assert params_sha256(HIDDEN) != params_sha256(HIDDEN.replace(mass=1.5000000000000002))  # one ulp
    result = tmp_path / "calibration.json"  # a calibration result names the same cylinder
    result.write_text(json.dumps({"format": "pneumatic-gym.CalibrationResult", "version": 1,
                                  "params_format": "pneumatic-gym.NonlinearParams",
                                  "params": {"mass": 1.5, "static_friction": 9.0}, "fit_percent": [{}]}))
    assert read_plant_file(result).sha256 == read_plant_file(full).sha256
    assert read_plant_file(result).plant == "nonlinear"


def test_the_file_decides_the_plant_and_a_mismatch_is_an_error(cylinder: Path, tmp_path: Path, capsys):
    linear = PlantParams(mass=1.2).save(tmp_path / "linear.json")
    assert score.parse_args(["--plant-params", str(cylinder)]).plant == "nonlinear"  # implied
    assert score.parse_args(["--plant-params", str(linear)]).plant == "linear"
    assert tune._parse(["--plant-params", str(cylinder), "--quick"]).plant == "nonlinear"
    assert reproduce_paper.parse_args(["--plant-params", str(cylinder)]).plant == "nonlinear"
    from pneumatic_gym.studies import train_rl

    assert train_rl._parse(train_rl.build_parser(), ["--algo", "ppo", "--out", "x", "--plant-params",
                                                     str(cylinder)]).plant == "nonlinear"  # fmt: skip
    parsers = [score.parse_args, lambda a: tune._parse([*a, "--quick"]), reproduce_paper.parse_args,
               lambda a: train_rl._parse(train_rl.build_parser(), ["--algo", "ppo", "--out", "x", *a])]
    for parse in parsers:
        for plant, file in (("linear", cylinder), ("nonlinear", linear)):
            with pytest.raises(SystemExit):
                parse(["--plant", plant, "--plant-params", str(file)])
            err = capsys.readouterr().err
            assert f"but --plant is {plant}" in err and file.name in err
        with pytest.raises(SystemExit):
            parse(["--plant-params", str(tmp_path / "missing.json")])
        assert "does not exist" in capsys.readouterr().err


def test_score_runs_on_the_cylinder_with_its_linear_model(cylinder: Path, tmp_path: Path, monkeypatch):
    given = []
    real = score.make_controller

    def spy(cid, **kw):
        given.append((cid, kw["params"]))
        return real(cid, **kw)

    monkeypatch.setattr(score, "make_controller", spy)
    argv = ["--plant-params", str(cylinder), "--controllers", "pid,oracle", "--out", str(tmp_path / "o"),
            *TINY]
    result = score.run(score.parse_args(argv))
    # the oracle's model is the cylinder's linear equivalent (not the package plant's)
    assert dict(given)["oracle"] == HIDDEN.linear_equivalent() != NonlinearParams().linear_equivalent()
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    sha = _sha(HIDDEN)
    assert doc["provenance"]["plant"] == "nonlinear"
    assert doc["provenance"]["plant_params_file"]["sha256"] == sha
    assert doc["provenance"]["plant_params_file"]["name"] == "my_cylinder.json"
    assert doc["provenance"]["plant_params_file"]["params"]["static_friction"] == 9.0
    assert doc["provenance"]["plant_params"]["mass"] == 1.5
    for rec in doc["records"]:
        assert rec["plant_params_file"] == "my_cylinder.json" and rec["plant_params_sha256"] == sha
    # the records are those of the cylinder: the same rollout made here by hand
    s = get_scenario("paper-static", quick=True, horizon_scale=0.02).with_plant("nonlinear", HIDDEN)
    pid = make_controller("pid", params=HIDDEN.linear_equivalent(), dt=s.dt, plant="nonlinear")
    expected = score_rollout(rollout(pid, s), s)[0]["iae"]
    got = [r["iae"] for r in result["records"] if r["controller"] == "pid"][0]
    assert got == expected
    default = get_scenario("paper-static", quick=True, horizon_scale=0.02).with_plant("nonlinear")
    pid = make_controller("pid", plant="nonlinear")
    assert score_rollout(rollout(pid, default), default)[0]["iae"] != got


def test_score_jobs_carry_the_content_not_the_path(cylinder: Path, tmp_path: Path) -> None:
    argv = ["--plant-params", str(cylinder), "--controllers", "pid,fuzzy-pd", *TINY]
    local = score.run(score.parse_args([*argv, "--out", str(tmp_path / "local")]))["records"]
    args = score.parse_args([*argv, "--out", str(tmp_path / "pool"), "--jobs", "2"])
    cylinder.unlink()  # read once by the command: a worker that read the path would fail
    pooled = score.run(args)["records"]
    assert pooled == local
    for job in (tmp_path / "pool" / "jobs").glob("*.json"):
        arguments = json.loads(job.read_text())["description"]["arguments"]
        assert arguments["plant_params"]["sha256"] == _sha(HIDDEN)
        assert str(cylinder) not in json.dumps(arguments)


@ray_step  # starts a local Ray instance (tens of seconds): .ci/run's Ray step, not the default run
@pytest.mark.usefixtures("ray_env")
def test_score_ray_jobs_carry_the_content(cylinder: Path, tmp_path: Path) -> None:
    argv = ["--plant-params", str(cylinder), "--controllers", "pid", *TINY]
    local = score.run(score.parse_args([*argv, "--out", str(tmp_path / "local")]))["records"]
    args = score.parse_args([*argv, "--out", str(tmp_path / "ray"), "--backend", "ray", "--jobs", "1"])
    cylinder.unlink()  # a Ray worker that read the path would fail
    assert score.run(args)["records"] == local


def test_a_job_whose_content_was_altered_is_refused(cylinder: Path) -> None:
    doc = read_plant_file(cylinder).document()
    doc["params"]["params"]["mass"] = 2.0
    with pytest.raises(ValueError, match="content hash"):
        plant_file.plant_file_from_document(doc)


def test_tune_writes_a_set_for_the_cylinder_that_score_takes(cylinder: Path, tmp_path: Path, capsys) -> None:
    package = TUNED_PARAMS.read_bytes()
    out = tmp_path / "tuned.json"
    tune.main(["--plant-params", str(cylinder), "--quick", "--budget", "1", "--controllers", "pid", "--out",
               str(out), "--quiet"])  # fmt: skip
    assert TUNED_PARAMS.read_bytes() == package  # the package's set untouched
    doc = json.loads(out.read_text())
    assert doc["plant_params_file"]["sha256"] == _sha(HIDDEN) and set(doc["nonlinear"]) == {"pid"}
    job = json.loads(next((tmp_path / "tuned.json.jobs" / "nonlinear").glob("pid.json")).read_text())
    assert job["description"]["arguments"]["plant_params"]["sha256"] == _sha(HIDDEN)
    # never into the package's file, nor into a file of another cylinder
    for bad in (str(TUNED_PARAMS), str(out)):
        other = NonlinearParams(mass=1.4).save(tmp_path / "other.json") if bad == str(out) else cylinder
        with pytest.raises(SystemExit):
            tune._parse(["--plant-params", str(other), "--out", bad])
        assert "--out" in capsys.readouterr().err
    assert tune._parse(["--plant-params", str(cylinder)]).out == "results/tuned_params.my_cylinder.json"
    # score takes it with that cylinder only
    argv = ["--controllers", "pid", "--params", str(out), "--out", str(tmp_path / "s"), *TINY]
    records = score.run(score.parse_args(["--plant-params", str(cylinder), *argv]))["records"]
    assert {r["tuned_on"] for r in records} == {"nonlinear"}
    prov = json.loads((tmp_path / "s" / "results.json").read_text())["provenance"]
    assert prov["controller_overrides"] == {"pid": doc["nonlinear"]["pid"]}
    for plant_args in ([], ["--plant-params", str(tmp_path / "other.json")]):
        with pytest.raises(SystemExit):
            score.parse_args([*plant_args, *argv])
        assert "was tuned on the cylinder 'my_cylinder.json'" in capsys.readouterr().err


def test_reproduce_paper_runs_on_the_cylinder(cylinder: Path, tmp_path: Path) -> None:
    out = tmp_path / "paper"
    assert reproduce_paper.main(["--plant-params", str(cylinder), "--quick", "--horizon-scale", "0.05",
                                 "--no-plots", "--out", str(out)]) == 0  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    sha = _sha(HIDDEN)
    assert summary["plant"] == "nonlinear" and summary["plant_params_file"]["sha256"] == sha
    assert summary["provenance"]["plant_params_file"]["sha256"] == sha
    assert all(m["plant_params_sha256"] == sha for m in summary["controllers"].values())
    jobs = list((out / "jobs").glob("*.json"))
    assert jobs and all(json.loads(j.read_text())["description"]["arguments"]["plant_params"]["sha256"] == sha
                        for j in jobs)  # fmt: skip


def test_plant_params_rejects_the_other_class() -> None:
    assert plant_params("nonlinear", HIDDEN) == (HIDDEN, HIDDEN.linear_equivalent())
    assert plant_params("linear", PlantParams(mass=1.2)) == (PlantParams(mass=1.2), PlantParams(mass=1.2))
    with pytest.raises(ValueError, match="takes NonlinearParams"):
        plant_params("nonlinear", PlantParams())
    with pytest.raises(ValueError, match="takes PlantParams"):
        get_scenario("paper-static").with_plant("linear", HIDDEN)


def test_train_rl_records_the_cylinder_and_seed_jobs_carry_its_content(cylinder: Path, tmp_path: Path,
                                                                       monkeypatch) -> None:  # fmt: skip
    pytest.importorskip("stable_baselines3")
    from controllers.rl import load_agent
    from pneumatic_gym.studies import train_rl

    made, evaluated = [], []
    real_env, real_eval = train_rl.make_sb3_vec_env, train_rl.rollout_iae
    monkeypatch.setattr(train_rl, "make_sb3_vec_env", lambda *a, **kw: made.append(kw) or real_env(*a, **kw))
    monkeypatch.setattr(train_rl, "rollout_iae", lambda *a, **kw: evaluated.append(kw) or real_eval(*a, **kw))
    text = ("PneumaticPositionNonlinear-v0:\n  n_timesteps: 64\n  policy: 'MlpPolicy'\n  n_envs: 2\n"
            "  n_steps: 32\n  batch_size: 32\n  policy_kwargs: \"dict(net_arch=[8])\"\n")  # fmt: skip
    options = ["--timesteps", "64", "--eval-freq", "64", "--eval-episodes", "1", "--eval-steps", "20",
               "--threads", "1", "--verbose", "0"]  # fmt: skip
    args = train_rl._parse(train_rl.build_parser(), ["--algo", "ppo", "--out", "x", "--plant-params",
                                                     str(cylinder)])  # fmt: skip
    hp = tmp_path / "ppo.yml"
    hp.write_text(text)
    [job] = train_rl.seed_jobs("ppo", [0], [*train_rl._seed_options(args), *options], hp,
                               args.plant_file.document())  # fmt: skip
    cylinder.unlink()  # the job has the content: nothing of this machine's files
    result = job.function(**job.description)
    meta = result.result
    sha = _sha(HIDDEN)
    assert meta["plant"] == "nonlinear" and meta["plant_params_file"]["sha256"] == sha
    assert meta["plant_params_file"]["name"] == "my_cylinder.json"
    assert all(kw["params"] == HIDDEN for kw in made) and made  # trained on the cylinder
    assert all(kw["params"] == HIDDEN for kw in evaluated) and evaluated  # and evaluated on it
    run = tmp_path / "run"
    for rel, data in result.files.items():
        (run / rel).parent.mkdir(parents=True, exist_ok=True)
        (run / rel).write_bytes(data)
    agent = load_agent(run)
    assert agent.trained_on == {"plant": "nonlinear", "plant_params_file": "my_cylinder.json",
                                "plant_params_sha256": sha}  # fmt: skip
