"""benchmarks.score fails loudly (bad parameters, ids, checkpoints, --out, --seeds) and scores a user's
policy; `controllers.make_controller` builds the leaderboard's controllers from the installed package."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers import make_controller  # noqa: E402
from controllers.registry import TUNED_PARAMS, load_overrides, tuned_params  # noqa: E402
from pneumatic_gym.evaluation.runner import rollout  # noqa: E402
from pneumatic_gym.evaluation.runner import score as score_rollout  # noqa: E402
from pneumatic_gym.evaluation.scenarios import get_scenario  # noqa: E402
from pneumatic_gym.studies import score  # noqa: E402

TINY = ["--scenarios", "paper-static", "--horizon-scale", "0.01", "--no-plots"]


def _no_rollout(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any scenario run fails the test: the error must come before the first one."""

    def fail(*args, **kwargs):
        raise AssertionError("a scenario ran before the error")

    monkeypatch.setattr(score, "rollout", fail)


# -- item 2: nothing dropped silently ---------------------------------------------------------------
def test_bad_params_value_is_an_error_naming_the_controller(tmp_path, capsys, monkeypatch):
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"anfc": {"eta": -1}}))
    _no_rollout(monkeypatch)
    code = score.main(["--params", str(params), "--out", str(tmp_path / "out"), *TINY])
    err = capsys.readouterr().err
    assert code == 2 and "'anfc'" in err and "eta" in err
    assert not (tmp_path / "out" / "results.json").exists()


def test_unknown_id_in_params_file_is_an_error_listing_the_valid_ones(tmp_path, capsys, monkeypatch):
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"fuzzypd": {"k_e": 20.0}}))
    _no_rollout(monkeypatch)
    code = score.main(["--params", str(params), "--controllers", "fuzzy-pd", "--out", str(tmp_path), *TINY])
    err = capsys.readouterr().err
    assert code == 2 and "'fuzzypd'" in err and "fuzzy-pd" in err
    with pytest.raises(ValueError, match="fuzzypd"):
        load_overrides(params)


def test_a_plant_keyed_file_without_the_plant_set_names_the_missing_plant(tmp_path, capsys, monkeypatch):
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"format": 2, "linear": {"pid": {"kp": 10.0}}, "provenance": {}}))
    with pytest.raises(ValueError, match="no 'nonlinear' set"):
        load_overrides(params, plant="nonlinear")
    assert load_overrides(params, plant="linear") == {"pid": {"kp": 10.0}}
    _no_rollout(monkeypatch)
    code = score.main(["--params", str(params), "--plant", "nonlinear", "--controllers", "pid", "--out",
                       str(tmp_path), *TINY])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "'nonlinear'" in err and "unknown controller" not in err


def test_tuned_on_with_a_flat_params_file_is_an_error(tmp_path, capsys):
    # a flat file has no per-plant sets: --tuned-on would be ignored and the records say tuned_on None
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"pid": {"kp": 10.0}}))
    with pytest.raises(SystemExit) as exc:
        score.parse_args(["--params", str(params), "--plant", "nonlinear", "--tuned-on", "linear"])
    assert exc.value.code == 2 and "--tuned-on linear" in capsys.readouterr().err
    assert score.parse_args(["--params", str(params), "--plant", "nonlinear"]).tuned_on == "nonlinear"


def test_a_flat_params_file_still_applies(tmp_path):
    """A user's flat {id: {kw: value}} file: the named keywords on the constructor defaults, as before."""
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"fuzzy-pd": {"k_o": 1.5}}))
    argv = ["--params", str(params), "--controllers", "fuzzy-pd", "--out", str(tmp_path), *TINY]
    records = score.run(score.parse_args(argv))["records"]
    s = get_scenario("paper-static", horizon_scale=0.01)
    policy = make_controller("fuzzy-pd", tuned=False, overrides={"fuzzy-pd": {"k_o": 1.5}})
    expected = score_rollout(rollout(policy, s), s)
    assert records[0]["iae"] == expected[0]["iae"]


def _fake_checkpoints(monkeypatch: pytest.MonkeyPatch, folder: Path, corrupt: bool) -> None:
    from controllers import rl

    if corrupt:
        (folder / "ppo").mkdir(parents=True)
        (folder / "ppo" / "model.zip").write_bytes(b"\x00not a zip\xff" * 40)
    monkeypatch.setattr(rl, "CHECKPOINT_DIR", folder)


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_corrupt_checkpoint_asked_for_by_name_is_an_error(tmp_path, capsys, monkeypatch, jobs):
    """Before any scenario runs, in this process (``--jobs 1``: the agent is loaded) and on the jobs path
    (the workers load the agents; here `check_checkpoint` reads the zip without torch)."""
    pytest.importorskip("stable_baselines3")
    _fake_checkpoints(monkeypatch, tmp_path / "ckpt", corrupt=True)
    _no_rollout(monkeypatch)
    code = score.main(["--controllers", "zero,ppo", "--out", str(tmp_path / "out"), "--jobs", jobs, *TINY])
    err = capsys.readouterr().err
    assert code == 2 and "'ppo'" in err and "model.zip" in err


def test_the_jobs_path_does_not_load_torch_in_the_driver(tmp_path):
    """With ``--jobs 2`` the workers load and run the learned agents; the driving process checks their
    checkpoints without importing torch (seconds of a quick run's start-up), and scores them all."""
    pytest.importorskip("stable_baselines3")
    import subprocess

    code = ("import sys; from pneumatic_gym.studies import score; "
            f"rc = score.main(['--controllers', 'pid,ppo', '--out', {str(tmp_path)!r}, '--jobs', '2', "
            "'--scenarios', 'random-steps', '--quick', '--horizon-scale', '0.1', '--no-plots']); "
            "print('torch' in sys.modules, rc)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == "False 0", out.stderr[-2000:]
    records = json.loads((tmp_path / "results.json").read_text())["records"]
    assert {r["controller"] for r in records} == {"pid", "ppo"}


def test_missing_checkpoint_asked_for_by_name_is_an_error(tmp_path, capsys, monkeypatch):
    _fake_checkpoints(monkeypatch, tmp_path / "empty", corrupt=False)
    _no_rollout(monkeypatch)
    assert score.main(["--controllers", "zero,sac", "--out", str(tmp_path / "out"), *TINY]) == 2
    assert "'sac'" in capsys.readouterr().err


def test_missing_learned_agent_not_asked_for_is_skipped_on_stdout_and_recorded(tmp_path, capsys, monkeypatch):
    _fake_checkpoints(monkeypatch, tmp_path / "empty", corrupt=False)
    out = tmp_path / "out"
    assert score.main(["--out", str(out), *TINY]) == 0
    printed = capsys.readouterr().out
    data = json.loads((out / "results.json").read_text())
    for cid in ("ppo", "sac", "td3"):
        assert f"note: skipping {cid}:" in printed
        assert cid in data["provenance"]["skipped_controllers"]
    assert data["complete"] is True
    assert {r["controller"] for r in data["records"]} >= {"zero", "anfc", "anfc-leaky", "fuzzy-pd"}


# -- item 6: a bad --out fails at start-up -----------------------------------------------------------
def test_out_under_a_regular_file_is_a_usage_error_before_any_scenario(tmp_path, capsys, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    _no_rollout(monkeypatch)
    for out in (blocker, blocker / "results"):
        assert score.main(["--controllers", "zero", "--out", str(out), *TINY]) == 2
        assert f"--out {out}" in capsys.readouterr().err


def test_reproduce_paper_bad_out_or_params_is_a_usage_error_before_any_run(tmp_path, capsys, monkeypatch):
    from pneumatic_gym.studies import reproduce_paper

    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")

    def fail(*args, **kwargs):
        raise AssertionError("a run started before the error")

    monkeypatch.setattr(reproduce_paper, "rollout", fail)
    for out in (blocker, blocker / "paper"):
        assert reproduce_paper.main(["--no-sensitivity", "--no-plots", "--out", str(out)]) == 2
        assert f"--out {out}" in capsys.readouterr().err
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"fuzzypd": {"k_o": 1.0}}))
    argv = ["--no-sensitivity", "--no-plots", "--out", str(tmp_path / "ok"), "--params", str(params)]
    assert reproduce_paper.main(argv) == 2
    assert "'fuzzypd'" in capsys.readouterr().err


# -- item 7: --seeds ------------------------------------------------------------------------------
@pytest.mark.parametrize(("text", "message"), [("-1", "non-negative"), ("2,2", "more than once"),
                                               ("0-3,3", "more than once"), ("3-1", "--seeds")])  # fmt: skip
def test_bad_seeds_are_usage_errors(text, message, capsys):
    with pytest.raises(SystemExit) as exc:
        score.parse_args([f"--seeds={text}"])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_good_seeds_parse():
    assert score.parse_args(["--seeds", "0-2,5"]).seeds == [0, 1, 2, 5]
    assert score.parse_args(["--seeds", "4"]).seeds == 4


# -- item 9: one PyTorch thread for inference -------------------------------------------------------
def test_learned_agents_run_on_one_torch_thread(tmp_path):
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        argv = ["--controllers", "zero,sac", "--out", str(tmp_path), *TINY]
        data = score.run(score.parse_args(argv))
        assert torch.get_num_threads() == 1 and data["provenance"]["torch_threads"] == 1
        score.run(score.parse_args([*argv, "--threads", "2"]))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


# -- scoring a user's own policy --------------------------------------------------------------------
POLICY_SOURCE = '''
import numpy as np


class PD:
    """u = kp e + kd de, clipped (batched)."""

    batched = True
    built = 0

    def __init__(self, kp=25.0, kd=0.3):
        PD.built += 1
        self.kp, self.kd = kp, kd

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        obs = np.asarray(observation, dtype=np.float64)
        u = self.kp * obs[..., 2:3] + self.kd * obs[..., 3:4]
        return np.clip(u, -1.0, 1.0).astype(np.float32), state


INSTANCE = PD()
'''


def test_policy_module_callable_is_scored_beside_the_controllers(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")  # the plots are checked; the other tests here run --no-plots
    (tmp_path / "user_pd.py").write_text(POLICY_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    names = ["paper-static", "random-steps"]
    argv = ["--policy", "user_pd:PD", "--policy-name", "mine", "--controllers", "zero,fuzzy-pd",
            "--scenarios", ",".join(names), "--horizon-scale", "0.02", "--seeds", "2", "--out",
            str(tmp_path / "out"), "--jobs", "1"]  # fmt: skip (in this process: the builds are counted here)
    assert score.main(argv) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    import user_pd

    assert user_pd.PD.built == 1 + len(names)  # INSTANCE at import, then a fresh object per scenario
    for name in names:
        s = get_scenario(name, horizon_scale=0.02).with_seeds(2)
        expected = score_rollout(rollout(user_pd.PD(), s), s)
        got = [r for r in data["records"] if r["controller"] == "mine" and r["scenario"] == name]
        assert [r["iae"] for r in got] == [e["iae"] for e in expected]
    assert data["provenance"]["policy"] == {"name": "mine", "spec": "user_pd:PD", "kind": "python"}
    plots = {p.name for p in (tmp_path / "out").glob("*.png")}
    assert plots >= {"metrics.png", "trajectories_random-steps.png"}
    # an object (not a factory) and a .py path; the default name is the attribute's, lowercase
    argv2 = ["--policy", f"{tmp_path / 'user_pd.py'}:INSTANCE", "--controllers", "zero",
             "--out", str(tmp_path / "out2"), *TINY]  # fmt: skip
    records = score.run(score.parse_args(argv2))["records"]
    assert {r["controller"] for r in records} == {"zero", "instance"}


def test_bad_policy_specs_are_errors(tmp_path, capsys, monkeypatch):
    (tmp_path / "user_pd_bad.py").write_text(POLICY_SOURCE + "\nNOT_A_POLICY = 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    _no_rollout(monkeypatch)
    for spec, message in [("user_pd_bad:Nope", "Nope"), ("user_pd_bad:NOT_A_POLICY", "predict"),
                          (str(tmp_path / "missing.zip"), "missing.zip"), ("no_such_module_x:f", "no_such")]:
        argv = ["--policy", spec, "--controllers", "zero", "--out", str(tmp_path / "o"), *TINY]
        assert score.main(argv) == 2
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        score.parse_args(["--policy", "user_pd:PD", "--policy-name", "anfc"])
    with pytest.raises(SystemExit):
        score.parse_args(["--policy-name", "mine"])


def test_policy_sb3_zip_scores_as_load_agent(tmp_path):
    """A freshly trained SB3 model (with VecNormalize statistics beside it), algorithm inferred."""
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import VecNormalize

    from controllers.rl import load_agent, make_sb3_vec_env

    venv = VecNormalize(make_sb3_vec_env(2, max_episode_steps=50, seed=0), norm_reward=False)
    model = sb3.A2C("MlpPolicy", venv, n_steps=8, policy_kwargs={"net_arch": [8]}, device="cpu", seed=0)
    model.learn(64)
    model.save(tmp_path / "tiny.zip")
    venv.save(str(tmp_path / "stats.pkl"))
    argv = ["--policy", str(tmp_path / "tiny.zip"), "--policy-vecnormalize", str(tmp_path / "stats.pkl"),
            "--controllers", "zero", "--out", str(tmp_path / "out"), *TINY]  # fmt: skip
    records = score.run(score.parse_args(argv))["records"]
    got = [r for r in records if r["controller"] == "tiny"]
    s = get_scenario("paper-static", horizon_scale=0.01)
    agent = load_agent(tmp_path / "tiny.zip", vecnormalize=tmp_path / "stats.pkl")
    assert agent.algo == "a2c" and agent.obs_stats is not None  # inferred from the zip
    assert [r["iae"] for r in got] == [e["iae"] for e in score_rollout(rollout(agent, s), s)]


# -- the tuned parameters from the installed package ---------------------------------------------
def test_make_controller_is_tuned_by_default_and_defaults_on_request():
    table = tuned_params("linear")
    assert set(table) >= {"anfc", "afpdc", "pid", "fuzzy-pd", "anfc-leaky"}
    for cid in ("anfc", "afpdc", "pid", "fuzzy-pd"):
        tuned, default = make_controller(cid).config(), make_controller(cid, tuned=False).config()
        for key, value in table[cid].items():
            assert tuned[key] == value != default[key], (cid, key)
    # overrides replace single keywords on top of either
    assert make_controller("pid", overrides={"pid": {"kp": 3.0}}).config()["ti"] == table["pid"]["ti"]
    assert make_controller("pid", overrides={"pid": {"kp": 3.0}}).config()["kp"] == 3.0
    with pytest.raises(ValueError, match="plant"):
        make_controller("anfc", plant="moon")
    # the layout: parameters per plant, the record of how they were chosen beside them
    doc = json.loads(TUNED_PARAMS.read_text())
    assert doc["provenance"]["linear"]["benchmarks.tune"]["protocol"]["budget"] == 49
    assert load_overrides("tuned") == table


def test_tuned_params_ship_as_package_data():
    """pyproject's package-data globs take controllers/tuned_params.json into a wheel."""
    import fnmatch

    tomllib = pytest.importorskip("tomllib") if sys.version_info >= (3, 11) else pytest.importorskip("tomli")
    root = Path(__file__).resolve().parents[1]
    globs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert any(fnmatch.fnmatch("tuned_params.json", g) for g in globs["controllers"])
    assert np.isfinite(list(tuned_params()["fuzzy-pd"].values())).all()
