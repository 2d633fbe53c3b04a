"""RL baselines: the SB3 VecEnv adapter, training smoke runs, checkpoints and loaded agents."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize  # noqa: E402

import pneumatic_gym  # noqa: E402, F401
from controllers.rl import (  # noqa: E402
    AGENT_IDS,
    ALGOS,
    CHECKPOINT_DIR,
    FrameStacker,
    LoadedAgent,
    algo_class,
    check_checkpoint,
    load_agent,
    make_sb3_vec_env,
    rollout_iae,
)
from pneumatic_gym.studies.train_rl import load_hyperparams, save_agent, split_hyperparams, train  # noqa: E402


class Zero:
    """The do-nothing policy."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros(np.shape(obs)[:-1] + (1,), np.float32), None


def assert_same_actions(a, b, n_calls: int = 12, n_rows: int = 3) -> None:
    """Two policies give the same actions, bit for bit, over calls with rows restarting (frame stacks
    and held actions are exercised)."""
    a.reset()
    b.reset()
    rng = np.random.default_rng(5)
    for k in range(n_calls):
        obs = rng.normal(0, 0.05, (n_rows, 4)).astype(np.float32)
        start = np.full(n_rows, k == 0) | ((k == 5) & (np.arange(n_rows) == 1))
        got, expected = a.predict(obs, episode_start=start)[0], b.predict(obs, episode_start=start)[0]
        np.testing.assert_array_equal(got, expected, err_msg=f"call {k}")


# -- adapter ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("n_envs", [1, 3])
def test_adapter_equals_dummy_vec_env(n_envs: int) -> None:
    """Same seeds, same actions: equal observations, rewards, dones and terminal observations, through
    time-limit ends and end-stop terminations."""
    horizon = 80
    adapter = make_sb3_vec_env(n_envs, max_episode_steps=horizon, seed=11)
    dummy = DummyVecEnv([lambda: gym.make("PneumaticPosition-v0", max_episode_steps=horizon)
                         for _ in range(n_envs)])  # fmt: skip
    dummy.seed(11)
    np.testing.assert_array_equal(adapter.reset(), dummy.reset())
    rng = np.random.default_rng(0)
    n_done = n_term = 0
    for t in range(3 * horizon + 5):
        # random actions through the first episode (a time-limit end), then full voltage (end stops)
        bias = 0.0 if t < horizon else 2.0
        actions = np.clip(rng.uniform(-1, 1, (n_envs, 1)) + bias, -1, 1).astype(np.float32)
        o1, r1, d1, i1 = adapter.step(actions)
        o2, r2, d2, i2 = dummy.step(actions)
        np.testing.assert_array_equal(o1, o2, err_msg=f"step {t}")
        np.testing.assert_allclose(r1, r2, rtol=1e-6, atol=1e-7, err_msg=f"step {t}")
        np.testing.assert_array_equal(d1, d2, err_msg=f"step {t}")
        for a, b in zip(i1, i2, strict=True):
            assert ("terminal_observation" in a) == ("terminal_observation" in b)
            if "terminal_observation" in b:
                n_done += 1
                n_term += not b["TimeLimit.truncated"]
                np.testing.assert_array_equal(a["terminal_observation"], b["terminal_observation"])
                assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
            assert a["position"] == pytest.approx(b["position"])
    assert n_done >= n_envs and n_term >= 1  # both kinds of episode end were exercised


def test_adapter_without_info_keys_gives_the_same_steps() -> None:
    full = make_sb3_vec_env(2, max_episode_steps=30, seed=5)
    lean = make_sb3_vec_env(2, max_episode_steps=30, seed=5, info_keys=())
    np.testing.assert_array_equal(full.reset(), lean.reset())
    for _ in range(70):
        a = np.full((2, 1), 0.3, np.float32)
        (o1, r1, _, i1), (o2, r2, _, i2) = full.step(a), lean.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        assert [sorted(i) for i in i2] == [sorted(k for k in i if k in ("terminal_observation",
                                           "TimeLimit.truncated")) for i in i1]  # fmt: skip
    with pytest.raises(ValueError, match="unknown info keys"):
        make_sb3_vec_env(1, info_keys=("nope",))


def test_adapter_is_an_sb3_vec_env() -> None:
    from stable_baselines3.common.vec_env import VecEnv

    env = make_sb3_vec_env(2, max_episode_steps=10)
    assert isinstance(env, VecEnv)
    assert env.num_envs == 2 and env.observation_space.shape == (4,)
    assert env.env_is_wrapped(gym.Wrapper) == [False, False]
    assert env.get_attr("dt") == [0.005, 0.005]


def test_frame_stacker_equals_vec_frame_stack() -> None:
    """The loaded agents' own stacking reproduces SB3's ``VecFrameStack`` across episode ends."""
    from stable_baselines3.common.vec_env import VecFrameStack

    stacked = VecFrameStack(make_sb3_vec_env(2, max_episode_steps=15, seed=2), 3)
    raw = make_sb3_vec_env(2, max_episode_steps=15, seed=2)
    stacker = FrameStacker(3)
    np.testing.assert_array_equal(stacker(raw.reset(), np.ones(2, bool)), stacked.reset())
    rng = np.random.default_rng(4)
    for _ in range(40):
        a = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        o, _, done, _ = raw.step(a)
        expected, _, _, _ = stacked.step(a)
        np.testing.assert_array_equal(stacker(o, done), expected)


def test_action_repeat_in_the_adapter() -> None:
    """k = 2 equals stepping each action twice at k = 1 and summing the rewards (episode ends aligned)."""
    two = make_sb3_vec_env(2, max_episode_steps=20, seed=8, action_repeat=2)
    one = make_sb3_vec_env(2, max_episode_steps=20, seed=8)
    np.testing.assert_array_equal(two.reset(), one.reset())
    rng = np.random.default_rng(2)
    for _ in range(25):
        a = rng.uniform(-1, 1, (2, 1)).astype(np.float32)
        o2, r2, d2, i2 = two.step(a)
        _, ra, da, _ = one.step(a)
        assert not da.any()  # 20 is even: episodes end on the second sub-step
        o1, rb, db, i1 = one.step(a)
        np.testing.assert_array_equal(o2, o1)
        np.testing.assert_allclose(r2, ra + rb, rtol=1e-6)
        np.testing.assert_array_equal(d2, db)
        for x, y in zip(i2, i1, strict=True):
            assert ("terminal_observation" in x) == ("terminal_observation" in y)
    with pytest.raises(ValueError, match="action_repeat"):
        make_sb3_vec_env(1, action_repeat=0)


def test_loaded_agent_holds_its_action(tmp_path: Path) -> None:
    import stable_baselines3 as sb3

    env = make_sb3_vec_env(2, max_episode_steps=10)
    model = sb3.TD3("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [8]})
    model.save(tmp_path / "model.zip")
    (tmp_path / "meta.json").write_text(json.dumps({"algo": "td3", "action_repeat": 3}))
    agent = load_agent(tmp_path)
    rng = np.random.default_rng(0)
    obs = rng.normal(0, 0.05, (7, 2, 4)).astype(np.float32)
    acts = [agent.predict(o, episode_start=np.array([k == 0, k == 4]))[0] for k, o in enumerate(obs)]
    acts = np.array(acts)[:, :, 0]
    assert np.all(acts[0:3, 0] == acts[0, 0]) and np.all(acts[3:6, 0] == acts[3, 0])
    assert acts[3, 0] != acts[0, 0]
    # row 1 restarts at call 4: it holds calls 0-2, decides at 3 (count 3), restarts at 4
    assert np.all(acts[4:7, 1] == acts[4, 1]) and acts[3, 1] != acts[2, 1]
    agent.reset()
    fresh, _ = agent.predict(obs[1])
    assert not np.array_equal(fresh, acts[1])
    # deployed deciding every sample (the override, or deploy_action_repeat in meta.json)
    every = load_agent(tmp_path, action_repeat=1)
    assert every.action_repeat == 1 and every.train_action_repeat == 3
    (tmp_path / "meta.json").write_text(json.dumps({"algo": "td3", "action_repeat": 3,
                                                    "deploy_action_repeat": 1}))  # fmt: skip
    assert load_agent(tmp_path).action_repeat == 1


# -- training smoke runs ------------------------------------------------------------------------
_TINY = {
    "ppo": "n_envs: 2\n  n_steps: 64\n  batch_size: 64\n  n_epochs: 2\n",
    "sac": "n_envs: 2\n  learning_starts: 100\n  batch_size: 64\n  buffer_size: 1000\n  gradient_steps: 1\n"
    "  frame_stack: 3\n",
    "td3": "n_envs: 2\n  learning_starts: 100\n  batch_size: 64\n  buffer_size: 1000\n"
    "  noise_type: 'normal'\n  noise_std: 0.1\n  action_repeat: 2\n",
    "recurrent-ppo": "n_envs: 2\n  n_steps: 64\n  batch_size: 64\n  n_epochs: 2\n  frame_stack: 2\n",
}
_POLICY = {"recurrent-ppo": "MlpLstmPolicy"}


@pytest.mark.parametrize("algo", ALGOS)
def test_smoke_training_saves_a_loadable_agent(algo: str, tmp_path: Path, monkeypatch) -> None:
    evaluated = []  # the policies train_rl's evaluations score

    def recording_rollout_iae(policy, *args, **kwargs):
        evaluated.append(policy)
        return rollout_iae(policy, *args, **kwargs)

    monkeypatch.setattr("pneumatic_gym.studies.train_rl.rollout_iae", recording_rollout_iae)
    hp = tmp_path / f"{algo}.yml"
    hp.write_text(
        f"PneumaticPosition-v0:\n  n_timesteps: 300\n  policy: '{_POLICY.get(algo, 'MlpPolicy')}'\n"
        "  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
        "  env_wrapper:\n    - gymnasium.wrappers.TimeLimit:\n        max_episode_steps: 100\n"
        f'  {_TINY[algo]}  policy_kwargs: "dict(net_arch=[16, 16])"\n'
    )
    out = tmp_path / "run"
    meta = train(["--algo", algo, "--seed", "0", "--timesteps", "300", "--out", str(out), "--hyperparams",
                  str(hp), "--eval-freq", "200", "--eval-episodes", "2", "--eval-steps", "200",
                  "--checkpoint-freq", "100", "--threads", "1",
                  "--no-progress", "--verbose", "0"])  # fmt: skip
    for name in ("model.zip", "vecnormalize.pkl", "meta.json", "learning_curve.csv",
                 "best_model.zip", "checkpoints/last.zip"):  # fmt: skip
        assert (out / name).is_file(), name
    assert meta["timesteps"] >= 300 and meta["final_eval_iae_median"] > 0
    assert json.loads((out / "meta.json").read_text())["seed"] == 0
    agent = load_agent(out)
    assert agent.algo == algo
    # the last evaluation scored the final model as load_agent gives it back (same normalisation,
    # frame stack and action repeat)
    assert len(evaluated) >= 2 and isinstance(evaluated[-1], LoadedAgent)
    stack_and_repeat = {"ppo": (1, 1), "sac": (3, 1), "td3": (1, 2), "recurrent-ppo": (2, 1)}[algo]  # _TINY
    assert (agent.frame_stack, agent.action_repeat) == stack_and_repeat
    assert_same_actions(evaluated[-1], agent)
    a, state = agent.predict(np.zeros(4, np.float32))
    assert a.shape == (1,) and state is None
    # resume from the periodic checkpoint
    meta2 = train(["--algo", algo, "--seed", "0", "--timesteps", "400", "--out", str(tmp_path / "resumed"),
                   "--hyperparams", str(hp), "--resume", str(out / "checkpoints" / "last.zip"),
                   "--eval-freq", "0", "--threads", "1", "--no-progress", "--verbose", "0"])  # fmt: skip
    assert meta2["timesteps"] >= 400


def test_training_env_kwargs_become_the_agents_env_requirements(tmp_path: Path) -> None:
    """An agent trained on the pressure observation gets it back from the harness (env_requirements)."""
    from pneumatic_gym.evaluation import rollout
    from pneumatic_gym.evaluation.scenarios import get_scenario

    hp = tmp_path / "ppo.yml"
    hp.write_text(
        "PneumaticPosition-v0:\n  n_timesteps: 128\n  policy: 'MlpPolicy'\n  n_envs: 2\n  n_steps: 64\n"
        "  batch_size: 64\n  n_epochs: 1\n"
        "  env_kwargs: \"{'observe_pressures': True, 'effort_weight': 0.05}\"\n"
        '  policy_kwargs: "dict(net_arch=[8])"\n'
    )
    out = tmp_path / "run"
    meta = train(["--algo", "ppo", "--seed", "0", "--out", str(out), "--hyperparams", str(hp),
                  "--eval-freq", "64", "--eval-episodes", "2", "--eval-steps", "50", "--threads", "1",
                  "--no-progress", "--verbose", "0"])  # fmt: skip
    assert meta["env_requirements"] == {"observe_pressures": True}  # the reward weight shapes training only
    agent = load_agent(out)
    assert agent.env_requirements == {"observe_pressures": True} and agent._dim == 6
    scenario = get_scenario("random-steps", quick=True, horizon_scale=0.02).with_seeds(2)
    traj = rollout(agent, scenario)  # would fail on the 4-column default observation
    assert traj.position.shape[0] == 2 and np.all(np.isfinite(traj.position))
    with pytest.raises(ValueError, match="env_kwargs"):
        split_hyperparams({"env_kwargs": "{'observe_presures': True}"})
    with pytest.raises(ValueError, match="env_kwargs"):
        split_hyperparams({"env_kwargs": "[1, 2]"})


# -- save/load --------------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ALGOS)
def test_reloaded_agent_gives_identical_actions(algo: str, tmp_path: Path) -> None:
    env = VecNormalize(make_sb3_vec_env(4, max_episode_steps=50, seed=3), norm_reward=False)
    env.reset()
    rng = np.random.default_rng(1)
    for _ in range(60):  # move the normalisation statistics away from (0, 1)
        env.step(rng.uniform(-1, 1, (4, 1)).astype(np.float32))
    model = algo_class(algo)(_POLICY.get(algo, "MlpPolicy"), env, seed=0, device="cpu",
                             policy_kwargs={"net_arch": [16, 16]})  # fmt: skip
    save_agent(model, env, tmp_path / "model.zip", tmp_path / "vecnormalize.pkl")
    (tmp_path / "meta.json").write_text(json.dumps({"algo": algo}))
    agent = load_agent(tmp_path)
    obs = np.asarray(env.get_original_obs(), dtype=np.float32)
    got, _ = agent.predict(obs)
    # the reloaded network is the saved one, bit for bit, on the same (normalised) input
    expected, _ = model.predict(agent.normalize(obs), deterministic=True)
    np.testing.assert_array_equal(got, np.clip(expected, -1, 1).reshape(4, 1))
    # and the saved normalisation is the one SB3's VecNormalize applies (up to float rounding)
    np.testing.assert_allclose(agent.normalize(obs), env.normalize_obs(obs), rtol=1e-6, atol=1e-6)
    sb3_way, _ = model.predict(env.normalize_obs(obs), deterministic=True)
    np.testing.assert_allclose(got, np.clip(sb3_way, -1, 1).reshape(4, 1), rtol=1e-5, atol=1e-6)
    single, _ = agent.predict(obs[0])  # batch of 1 vs 4: BLAS may round differently
    np.testing.assert_allclose(single, got[0], rtol=1e-5, atol=1e-6)
    # the model zip path works too, and a second load gives the same actions
    again, _ = load_agent(tmp_path / "model.zip").predict(obs)
    np.testing.assert_array_equal(again, got)
    # the live model with its VecNormalize (as train_rl evaluates) acts as the reloaded agent, and
    # normalises exactly as VecNormalize does
    live = LoadedAgent.from_model(model, env)
    assert live.algo == algo and live.obs_stats["mean"] is not env.obs_rms.mean  # a copy of the statistics
    np.testing.assert_array_equal(live.normalize(obs), env.normalize_obs(obs))
    np.testing.assert_array_equal(live.predict(obs)[0], got)
    held = LoadedAgent.from_model(model, env, action_repeat=3)
    assert_same_actions(held, load_agent(tmp_path, action_repeat=3))


def test_missing_checkpoint_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="model.zip"):
        load_agent(tmp_path)
    with pytest.raises(FileNotFoundError, match="nothing.zip"):
        load_agent(tmp_path / "nothing.zip")


def test_corrupt_checkpoint_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "ppo"
    bad.mkdir()
    (bad / "model.zip").write_bytes(b"\x00garbage\xff" * 50)
    with pytest.raises(ValueError, match="model.zip"):
        load_agent(bad)
    (bad / "meta.json").write_text(json.dumps({"algo": "ppo"}))
    with pytest.raises(ValueError, match="model.zip"):
        load_agent(bad)
    (bad / "meta.json").write_text("{not json")
    with pytest.raises(ValueError, match="meta.json"):
        load_agent(bad)


def _rezip(path: Path, drop: str | None = None, replace: dict[str, bytes] | None = None) -> None:
    """Rewrite the zip at ``path`` without member ``drop`` and with ``replace``'s members swapped in."""
    with zipfile.ZipFile(path) as zf:
        members = {name: zf.read(name) for name in zf.namelist() if name != drop}
    members.update(replace or {})
    with zipfile.ZipFile(path, "w") as zf:  # stored, so that a flipped byte stays where it was
        for name, data in members.items():
            zf.writestr(name, data)


def _flip_member_byte(path: Path, member: str) -> None:
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        data = zf.read(member)
    at = raw.index(data[:64]) + len(data) // 2
    raw[at] ^= 0xFF
    path.write_bytes(bytes(raw))


def _no_algo_in_meta(folder: Path) -> None:
    meta = json.loads((folder / "meta.json").read_text())
    meta.pop("algo", None)
    (folder / "meta.json").write_text(json.dumps(meta))


def _damage(folder: Path, damage: str) -> None:
    """Damage the checkpoint copy in ``folder`` as ``damage`` (a key of `CHECKPOINT_DAMAGE`) says."""
    model, norm = folder / "model.zip", folder / "vecnormalize.pkl"
    if damage == "no checkpoint at all":
        model.unlink()
    elif damage == "a file that is no zip":
        model.write_bytes(b"\x00garbage\xff" * 50)
    elif damage == "a member failing its CRC":
        _rezip(model)
        _flip_member_byte(model, "data")
    elif damage == "no data member, no algo in meta.json":
        _no_algo_in_meta(folder)
        _rezip(model, drop="data")
    elif damage == "data that names no algorithm":
        _no_algo_in_meta(folder)
        _rezip(model, replace={"data": b"{}"})
    elif damage == "a corrupt meta.json":
        (folder / "meta.json").write_text("{not json")
    elif damage == "norm_obs without its statistics":
        norm.unlink()
    elif damage == "truncated statistics":
        norm.write_bytes(norm.read_bytes()[:-40])
    else:
        raise KeyError(damage)


CHECKPOINT_DAMAGE = {  # damage: the file the error must name
    "no checkpoint at all": "model.zip", "a file that is no zip": "model.zip",
    "a member failing its CRC": "model.zip", "no data member, no algo in meta.json": "model.zip",
    "data that names no algorithm": "model.zip", "a corrupt meta.json": "meta.json",
    "norm_obs without its statistics": "vecnormalize.pkl", "truncated statistics": "vecnormalize.pkl",
}  # fmt: skip


@pytest.mark.parametrize("damage", list(CHECKPOINT_DAMAGE))
def test_check_checkpoint_refuses_what_load_agent_refuses(tmp_path: Path, damage: str) -> None:
    """`check_checkpoint` (the benchmark's start-up check on its jobs path, no torch) against
    `load_agent` itself, on a copy of a shipped checkpoint: the copy passes both; each damage makes
    both raise the same kind of error, and check_checkpoint's message names the damaged file."""
    import shutil

    if not (CHECKPOINT_DIR / "ppo" / "model.zip").is_file():
        pytest.skip("no shipped ppo checkpoint")
    folder = tmp_path / "agent"
    shutil.copytree(CHECKPOINT_DIR / "ppo", folder, ignore=shutil.ignore_patterns("seeds", "*.png", "*.csv"))
    assert check_checkpoint(folder) == (folder / "model.zip").resolve()
    _damage(folder, damage)
    with pytest.raises((FileNotFoundError, ValueError)) as loaded:
        load_agent(folder)
    with pytest.raises(type(loaded.value)) as checked:
        check_checkpoint(folder)
    assert CHECKPOINT_DAMAGE[damage] in str(checked.value), str(checked.value)


def test_corrupt_normalisation_names_the_file(tmp_path: Path) -> None:
    import stable_baselines3 as sb3

    env = make_sb3_vec_env(1, max_episode_steps=10)
    sb3.PPO("MlpPolicy", env, n_steps=16, batch_size=16, device="cpu").save(tmp_path / "model.zip")
    (tmp_path / "vecnormalize.pkl").write_bytes(b"garbage bytes")
    with pytest.raises(ValueError, match="vecnormalize.pkl"):
        load_agent(tmp_path)


def test_hyperparams_parse_in_rl_zoo_format() -> None:
    for algo in ALGOS:
        hp = split_hyperparams(load_hyperparams(algo))
        assert hp["policy"] == _POLICY.get(algo, "MlpPolicy")
        expected_arch = [64] if algo == "recurrent-ppo" else [64, 64]
        assert hp["algo_kwargs"]["policy_kwargs"]["net_arch"] == expected_arch
        assert 500 <= hp["max_episode_steps"] <= 2000
        assert 0.9 <= hp["algo_kwargs"]["gamma"] <= 0.995
        assert (hp["action_repeat"] > 1) == (algo in ("sac", "td3"))  # docs/rl.md: why SAC and TD3 repeat
    with pytest.raises(ValueError, match="policy_kwargs"):
        split_hyperparams({"policy_kwargs": "dict(x=__import__('os'))"})


# -- shipped agents -------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ALGOS)
def test_shipped_agent_is_within_2_5x_of_the_tuned_fuzzy_pd(algo: str) -> None:
    """A meaningful bar (the shipped SAC is at about 1.5x, PPO and TD3 closer): an agent that lost its
    observation normalisation scores 8-16x worse and fails it."""
    if not (CHECKPOINT_DIR / algo / "model.zip").is_file():
        pytest.skip(f"no shipped {algo} checkpoint")
    from controllers import make_controller

    agent = load_agent(algo)
    assert agent.env_requirements == {}
    seeds = range(500, 516)  # random steps, training loads (the agents' own evaluation task), unseen seeds
    ours = np.median(rollout_iae(agent, seeds))
    fuzzy_pd = np.median(rollout_iae(make_controller("fuzzy-pd"), seeds))
    assert ours < 2.5 * fuzzy_pd
    assert ours < np.median(rollout_iae(Zero(), seeds))


@pytest.mark.parametrize("algo", ALGOS)
def test_shipped_agent_normalises_as_sb3_does(algo: str) -> None:
    """The loaded agent's network input is SB3's ``VecNormalize.normalize_obs`` on the shipped statistics."""
    import pickle

    folder = CHECKPOINT_DIR / algo
    if not (folder / "vecnormalize.pkl").is_file():
        pytest.skip(f"no shipped {algo} checkpoint")
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["norm_obs"] is True  # the top-level flag load_agent checks
    with open(folder / "vecnormalize.pkl", "rb") as fh:
        vecnorm = pickle.load(fh)  # noqa: S301 - the shipped file
    agent = load_agent(algo)
    obs = np.random.default_rng(3).normal(0.0, [0.05, 0.05, 0.05, 2.0], (64, 4)).astype(np.float32)
    np.testing.assert_allclose(agent.normalize(obs), vecnorm.normalize_obs(obs), rtol=1e-6, atol=1e-6)
    assert not np.allclose(agent.normalize(obs), obs, atol=1e-3)  # it is not the identity


@pytest.mark.parametrize("old_meta", [False, True])
def test_checkpoint_without_its_normalisation_does_not_load(tmp_path: Path, old_meta: bool) -> None:
    """Deleting vecnormalize.pkl beside a model trained on normalised observations is an error naming it;
    older folders say so only in the string ``hyperparams.normalize`` (read with ast.literal_eval)."""
    import shutil

    src = CHECKPOINT_DIR / "sac"
    if not (src / "model.zip").is_file():
        pytest.skip("no shipped sac checkpoint")
    folder = tmp_path / "sac-copy"
    folder.mkdir()
    shutil.copy(src / "model.zip", folder / "model.zip")
    meta = json.loads((src / "meta.json").read_text())
    if old_meta:
        del meta["norm_obs"]
        assert "'norm_obs': True" in meta["hyperparams"]["normalize"]
    (folder / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(FileNotFoundError, match="vecnormalize.pkl"):
        load_agent(folder)
    with pytest.raises(FileNotFoundError, match="nowhere.pkl"):
        load_agent(folder, vecnormalize=tmp_path / "nowhere.pkl")
    agent = load_agent(folder, vecnormalize=src / "vecnormalize.pkl")  # given explicitly: loads
    assert agent.obs_stats is not None and agent.obs_stats["norm_obs"]
    # a model trained without normalisation loads without a file
    (folder / "meta.json").write_text(json.dumps({**meta, "norm_obs": False}))
    assert load_agent(folder).obs_stats is None


def test_meta_norm_obs_reads_old_and_new_folders() -> None:
    from controllers.rl import meta_norm_obs

    assert meta_norm_obs({"norm_obs": False, "hyperparams": {"normalize": "True"}}) is False
    assert meta_norm_obs({"hyperparams": {"normalize": "{'norm_obs': True, 'norm_reward': False}"}}) is True
    assert meta_norm_obs({"hyperparams": {"normalize": "{'norm_obs': False, 'norm_reward': True}"}}) is False
    assert meta_norm_obs({"hyperparams": {"normalize": "{'norm_reward': True}"}}) is True  # SB3's default
    assert meta_norm_obs({"hyperparams": {"normalize": "False"}}) is False
    assert meta_norm_obs({"hyperparams": {}}) is None and meta_norm_obs({}) is None


def test_train_rl_records_norm_obs(tmp_path: Path) -> None:
    hp = tmp_path / "ppo.yml"
    hp.write_text(
        "PneumaticPosition-v0:\n  n_timesteps: 64\n  policy: 'MlpPolicy'\n  n_envs: 2\n  n_steps: 32\n"
        "  batch_size: 32\n  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
        '  policy_kwargs: "dict(net_arch=[8])"\n'
    )
    meta = train(["--algo", "ppo", "--seed", "0", "--timesteps", "64", "--out", str(tmp_path / "run"),
                  "--hyperparams", str(hp), "--eval-freq", "0", "--threads", "1", "--no-progress",
                  "--verbose", "0"])  # fmt: skip
    assert meta["norm_obs"] is True
    assert json.loads((tmp_path / "run" / "meta.json").read_text())["norm_obs"] is True


@pytest.mark.parametrize("algo", ALGOS)
def test_loaded_agent_acts_exactly_as_sb3_predict(algo: str) -> None:
    """The direct network call of `LoadedAgent` gives SB3's ``model.predict`` bit for bit."""
    if not (CHECKPOINT_DIR / algo / "model.zip").is_file():
        pytest.skip(f"no shipped {algo} checkpoint")
    agent = load_agent(algo)
    assert agent._actor is not None  # the fast path is the one under test
    obs = np.random.default_rng(4).normal(0.0, [0.05, 0.05, 0.05, 2.0], (40, 4)).astype(np.float32)
    expected = np.clip(agent.model.predict(agent.normalize(obs), deterministic=True)[0], -1, 1).reshape(-1, 1)
    np.testing.assert_array_equal(agent.predict(obs)[0], expected)
    for row in range(0, 40, 7):
        one = np.clip(agent.model.predict(agent.normalize(obs[row:row + 1]), deterministic=True)[0], -1, 1)
        np.testing.assert_array_equal(agent.predict(obs[row])[0], one.reshape(1))


class _Recorder:
    """Runs an agent and records what it is given and what it returns (the harness's calls)."""

    batched = True

    def __init__(self, agent: LoadedAgent) -> None:
        self.agent, self.env_requirements = agent, agent.env_requirements
        self.obs: list[np.ndarray] = []
        self.starts: list[np.ndarray | None] = []
        self.actions: list[np.ndarray] = []

    def reset(self) -> None:
        self.agent.reset()

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action, state = self.agent.predict(observation, state, episode_start, deterministic)
        self.obs.append(np.array(observation))
        self.starts.append(None if episode_start is None else np.array(episode_start))
        self.actions.append(np.array(action))
        return action, state


@pytest.mark.parametrize("agent_id", AGENT_IDS)
def test_fast_path_acts_as_sb3_predict_on_10000_recorded_observations(agent_id: str) -> None:
    """Each shipped agent, run by the harness on its own plant through `_TorchActor`, records 10,000
    observations (three random-step episodes, the last cut short); the same observation stream through
    SB3's ``model.predict`` (the agent with its fast path off: the same frame stacking, normalisation and
    clipping) gives the same actions bit for bit, one call per observation as the harness makes them.
    The same 10,000 network inputs as batches of 1,000 (the Monte Carlo scenarios' kind of call) give
    ``predict``'s batch actions bit for bit too."""
    from pneumatic_gym.evaluation.runner import rollout
    from pneumatic_gym.evaluation.scenarios import get_scenario

    if not (CHECKPOINT_DIR / agent_id / "model.zip").is_file():
        pytest.skip(f"no shipped {agent_id} checkpoint")
    agent = load_agent(agent_id)
    assert agent._actor is not None, agent_id  # every shipped class (gSDE PPO, RecurrentPPO) has it
    plant = "nonlinear" if agent_id.endswith("-nl") else "linear"
    scenario = get_scenario("random-steps").with_seeds(3).with_plant(plant)
    recorder = _Recorder(agent)
    rollout(recorder, scenario, mode="single")
    n = 10_000
    assert len(recorder.obs) >= n and len({float(o[1]) for o in recorder.obs[:n]}) > 10  # many setpoints
    reference = load_agent(agent_id)
    reference._actor = None  # every action through model.predict
    reference.reset()
    for k in range(n):
        expected = reference.predict(recorder.obs[k], episode_start=recorder.starts[k])[0]
        assert np.array_equal(recorder.actions[k], expected), f"observation {k}: {recorder.obs[k]}"
    # batches: the stacked, normalised network inputs of the recorded stream
    stacker = FrameStacker(agent.frame_stack)
    stream = zip(recorder.obs[:n], recorder.starts[:n], strict=True)
    net_in = np.concatenate([agent.normalize(stacker(o.reshape(1, -1).astype(np.float32), s))
                             for o, s in stream])  # fmt: skip
    for lo in range(0, n, 1000):
        batch = net_in[lo:lo + 1000]
        if agent.recurrent:  # a batch of rows at their episodes' starts, then one more step of each
            starts = np.ones(len(batch), dtype=bool)
            fast, state = agent._actor(batch, None, starts)
            slow, np_state = agent.model.predict(batch, state=None, episode_start=starts, deterministic=True)
            assert np.array_equal(fast, slow)
            fast, _ = agent._actor(batch[::-1], state, ~starts)
            slow, _ = agent.model.predict(batch[::-1], state=np_state, episode_start=~starts,
                                          deterministic=True)  # fmt: skip
            assert np.array_equal(fast, slow)
        else:
            assert np.array_equal(agent._actor(batch), agent.model.predict(batch, deterministic=True)[0])


def test_unknown_policy_class_falls_back_to_predict() -> None:
    """A policy class `_TorchActor` does not know (here PPO with a squashed gSDE, and a subclass of
    SB3's ``ActorCriticPolicy``, which may run other modules) gets no fast path: `LoadedAgent` acts
    through ``model.predict``, with the same actions. PPO with gSDE unsquashed (the residual agents') has
    it, with ``predict``'s actions."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.policies import ActorCriticPolicy

    class MyPolicy(ActorCriticPolicy):
        pass

    env = make_sb3_vec_env(2, max_episode_steps=50, seed=0)
    obs = np.random.default_rng(2).normal(0.0, [0.05, 0.05, 0.05, 2.0], (5, 4)).astype(np.float32)
    small = {"net_arch": [8]}
    assert LoadedAgent.from_model(sb3.PPO("MlpPolicy", env, seed=0, device="cpu", policy_kwargs=small))._actor
    sde = sb3.PPO("MlpPolicy", env, seed=0, device="cpu", use_sde=True, policy_kwargs=small)
    fast = LoadedAgent.from_model(sde)
    assert fast._actor is not None
    np.testing.assert_array_equal(fast._actor(obs), sde.predict(obs, deterministic=True)[0])
    squashed = {**small, "squash_output": True}
    for model in (sb3.PPO("MlpPolicy", env, seed=0, device="cpu", use_sde=True, policy_kwargs=squashed),
                  sb3.PPO(MyPolicy, env, seed=0, device="cpu", policy_kwargs=small)):  # fmt: skip
        agent = LoadedAgent.from_model(model)
        assert agent._actor is None
        expected = np.clip(model.predict(obs, deterministic=True)[0], -1, 1).reshape(5, 1)
        model.predict = None  # type: ignore[method-assign, assignment]
        with pytest.raises(TypeError):  # the fallback calls model.predict
            agent.predict(obs)
        del model.predict
        np.testing.assert_array_equal(agent.predict(obs)[0], expected)


def test_fast_path_of_a_live_model_acts_with_its_current_weights() -> None:
    """`LoadedAgent.from_model` shares the model: after more training (the optimiser's in-place steps),
    ``load_state_dict`` and ``load_from_vector`` (which sets ``param.data``), the fast path acts as
    ``model.predict`` does now, not with the weights it was built from."""
    import stable_baselines3 as sb3

    env = make_sb3_vec_env(2, max_episode_steps=50, seed=0)
    model = sb3.PPO("MlpPolicy", env, seed=0, device="cpu", n_steps=64, batch_size=32,
                    policy_kwargs={"net_arch": [8]})  # fmt: skip
    agent = LoadedAgent.from_model(model)
    assert agent._actor is not None
    obs = np.random.default_rng(1).normal(0.0, 0.05, (5, 4)).astype(np.float32)
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    before = agent._actor(obs).copy()
    model.learn(256)
    after = agent._actor(obs)
    assert not np.array_equal(before, after)
    np.testing.assert_array_equal(after, model.predict(obs, deterministic=True)[0])
    model.policy.load_state_dict(start)
    np.testing.assert_array_equal(agent._actor(obs), before)
    model.policy.load_from_vector(model.policy.parameters_to_vector() * 0.5)  # ``param.data = ...``
    halved = agent._actor(obs)
    assert not np.array_equal(halved, before)
    np.testing.assert_array_equal(halved, model.predict(obs, deterministic=True)[0])
