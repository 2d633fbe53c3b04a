"""Residual agents (a hand-written base plus a learned correction) and recurrent agents (an LSTM)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import pneumatic_gym  # noqa: E402, F401
from controllers import ANFC, make_controller  # noqa: E402
from controllers.rl import (  # noqa: E402
    EpisodeBase,
    load_agent,
    make_sb3_vec_env,
    residual_action,
    residual_spec,
)
from pneumatic_gym.evaluation.runner import rollout  # noqa: E402
from pneumatic_gym.evaluation.scenarios import get_scenario  # noqa: E402
from pneumatic_gym.studies.train_rl import _seed_options, build_parser, train  # noqa: E402


def _ppo_checkpoint(tmp_path: Path, meta: dict, bias: float = 0.6) -> Path:
    """An untrained PPO whose deterministic action is far from zero (its action head's bias set to
    ``bias``), saved with ``meta`` as a checkpoint folder."""
    import stable_baselines3 as sb3
    import torch

    env = make_sb3_vec_env(2, max_episode_steps=10)
    model = sb3.PPO("MlpPolicy", env, seed=0, device="cpu", n_steps=16, batch_size=16,
                    policy_kwargs={"net_arch": [8]})  # fmt: skip
    with torch.no_grad():
        model.policy.action_net.bias.fill_(bias)
    model.save(tmp_path / "model.zip")
    (tmp_path / "meta.json").write_text(json.dumps({"algo": "ppo", **meta}))
    return tmp_path


def _voltages(policy, scenario) -> np.ndarray:
    return rollout(policy, scenario, mode="batched").voltage


@pytest.mark.parametrize("base_id", ["fuzzy-pd", "pid", "anfc"])
def test_scale_zero_acts_as_its_base_bit_for_bit_in_the_harness(base_id: str, tmp_path: Path) -> None:
    """With scale 0 the residual agent's applied voltages are its base's, scored alone, bit for bit (the
    network's action is far from zero, so an agent that left the base out would differ)."""
    spec = residual_spec(base_id, 0.0, "linear")
    agent = load_agent(_ppo_checkpoint(tmp_path, {"residual": spec}))
    assert agent.residual == spec and type(agent.base).__name__ == type(make_controller(base_id)).__name__
    scenario = get_scenario("random-steps", quick=True).with_seeds([3, 4])  # learns from scratch
    got, expected = _voltages(agent, scenario), _voltages(make_controller(base_id), scenario)
    np.testing.assert_array_equal(got, expected, err_msg=base_id)
    assert np.abs(expected).max() > 0.1


def test_residual_action_adds_the_scaled_policy_to_the_base(tmp_path: Path) -> None:
    """``predict`` = clip(base + S * plain agent), against the base and the same network loaded plainly."""
    scale = 0.3
    agent = load_agent(_ppo_checkpoint(tmp_path / "res", {"residual": residual_spec("fuzzy-pd", scale)}))
    plain = load_agent(_ppo_checkpoint(tmp_path / "plain", {}))
    base = make_controller("fuzzy-pd")
    rng = np.random.default_rng(1)
    obs = rng.normal(0, 0.05, (5, 4)).astype(np.float32)
    got = agent.predict(obs)[0]
    correction = plain.predict(obs)[0]
    assert np.abs(correction).min() > 0.2
    expected = np.clip(base.predict(obs)[0].astype(np.float64) + scale * correction, -1, 1)
    np.testing.assert_allclose(got, expected, atol=1e-6)
    assert not np.allclose(got, base.predict(obs)[0], atol=1e-3)


def test_episode_base_restarts_a_row_from_the_fresh_controller() -> None:
    """A row marked at episode start forgets what the adaptive ANFC learned in it; the other rows keep
    learning as if nothing happened (both against separate controllers fed the same observations)."""
    spec = residual_spec("anfc", 0.5)
    base = EpisodeBase(spec, 3)
    assert "_w" in base._initial
    untouched = make_controller("anfc")  # the same rows, never restarted
    untouched.reset(num_envs=3)
    rng = np.random.default_rng(2)
    first = np.ones(3, dtype=bool)
    for k in range(60):
        obs = rng.normal(0, 0.05, (3, 4))
        marks = first if k == 0 else None
        np.testing.assert_array_equal(base(obs, marks), untouched.predict(obs, episode_start=marks)[0])
    assert np.abs(untouched._w[1] - ANFC(**spec["base_params"])._w[0]).max() > 1e-3  # it learned
    fresh = make_controller("anfc")  # row 1's new episode: a fresh controller
    fresh.reset(num_envs=3)
    start = np.array([False, True, False])
    for k in range(30):
        obs = rng.normal(0, 0.05, (3, 4))
        got = base(obs, start if k == 0 else None)
        kept = untouched.predict(obs)[0]
        new = fresh.predict(obs, episode_start=np.ones(3, dtype=bool) if k == 0 else None)[0]
        np.testing.assert_array_equal(got[[0, 2]], kept[[0, 2]])
        np.testing.assert_array_equal(got[1], new[1])


@pytest.mark.parametrize("action_repeat", [1, 3])
def test_training_env_applies_the_base_at_every_native_step(action_repeat: int) -> None:
    """The residual training env's trajectory equals a plain env driven sample by sample with
    clip(base(obs) + S * held correction), the base a fresh controller restarted at each episode."""
    scale, n, steps = 0.4, 3, 9
    spec = residual_spec("pid", scale)
    env = make_sb3_vec_env(n, max_episode_steps=7, seed=11, action_repeat=action_repeat, residual=spec)
    ref = make_sb3_vec_env(n, max_episode_steps=7, seed=11)
    obs, ref_obs = env.reset(), ref.reset()
    base = make_controller("pid")
    base.reset(num_envs=n)
    start = np.ones(n, dtype=bool)
    rng = np.random.default_rng(3)
    for _ in range(steps):
        correction = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        env.step_async(correction)
        obs, _, _, _ = env.step_wait()
        for _ in range(action_repeat):
            u = np.clip(base.predict(ref_obs, episode_start=start)[0] + np.float32(scale) * correction, -1, 1)
            ref.step_async(u)
            ref_obs, _, done, _ = ref.step_wait()
            start = done
        np.testing.assert_array_equal(obs, ref_obs)


def test_train_rl_residual_run_restores_base_and_agent(tmp_path: Path) -> None:
    """A residual run records its spec in meta.json; load_agent rebuilds base + agent; the seed jobs
    pass the flags on; bad flags are errors naming them."""
    hp = tmp_path / "ppo.yml"
    hp.write_text(
        "PneumaticPosition-v0:\n  n_timesteps: 256\n  policy: 'MlpPolicy'\n  n_envs: 2\n  n_steps: 64\n"
        "  batch_size: 64\n  n_epochs: 1\n  normalize: \"{'norm_obs': True, 'norm_reward': False}\"\n"
        '  policy_kwargs: "dict(net_arch=[8], log_std_init=-2.0)"\n'
    )
    out = tmp_path / "run"
    argv = ["--algo", "ppo", "--residual", "fuzzy-pd", "--residual-scale", "0.25", "--timesteps", "256",
            "--hyperparams", str(hp), "--eval-freq", "128", "--eval-episodes", "2", "--eval-steps", "100",
            "--threads", "1", "--no-progress", "--verbose", "0"]  # fmt: skip
    meta = train([*argv, "--out", str(out)])
    from controllers.registry import tuned_params

    expected = {"base": "fuzzy-pd", "base_params": tuned_params("linear")["fuzzy-pd"], "scale": 0.25}
    assert meta["residual"] == expected
    assert json.loads((out / "meta.json").read_text())["residual"] == expected
    assert set(expected["base_params"]) == {"k_e", "k_de", "k_o"}
    for folder in (out, out / "best_model.zip"):
        agent = load_agent(folder)
        assert agent.residual == expected and agent.base.k_o == expected["base_params"]["k_o"]
    options = _seed_options(build_parser().parse_args([*argv, "--out", "x", "--seeds", "0-1"]))
    assert options[options.index("--residual") + 1] == "fuzzy-pd"
    assert options[options.index("--residual-scale") + 1] == "0.25"
    with pytest.raises(SystemExit):
        train(["--algo", "ppo", "--residual-scale", "0.2", "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit):
        train(["--algo", "ppo", "--residual", "ppo", "--out", str(tmp_path / "y")])


def test_residual_action_with_scale_zero_is_the_base() -> None:
    base = np.array([[0.25], [-1.0], [0.0], [1.0]], dtype=np.float32)
    np.testing.assert_array_equal(residual_action(base, np.array([[1.0], [-1.0], [-0.5], [1.0]]), 0.0), base)


def test_recurrent_agent_keeps_an_lstm_state_per_row(tmp_path: Path) -> None:
    """Batched predict = sb3-contrib's predict on the batch with the state carried (bit for bit), and
    = predict on each row alone with its own state (to float rounding); a row's episode_start clears
    only that row's state."""
    from sb3_contrib import RecurrentPPO

    env = make_sb3_vec_env(2, max_episode_steps=10)
    model = RecurrentPPO("MlpLstmPolicy", env, seed=0, device="cpu", n_steps=16, batch_size=16,
                         policy_kwargs={"net_arch": [8], "lstm_hidden_size": 8})  # fmt: skip
    model.save(tmp_path / "model.zip")
    agent = load_agent(tmp_path)
    assert agent.algo == "recurrent-ppo" and agent.recurrent
    rng = np.random.default_rng(4)
    n = 3
    states = [None] * n
    batch_state = None
    for k in range(8):
        obs = rng.normal(0, 0.05, (n, 4)).astype(np.float32)
        start = np.full(n, k == 0) | ((k == 5) & (np.arange(n) == 1))
        got = agent.predict(obs, episode_start=start)[0]
        a, batch_state = model.predict(obs, state=batch_state, episode_start=start, deterministic=True)
        np.testing.assert_array_equal(got, np.clip(a, -1, 1), err_msg=f"call {k}")
        for i in range(n):
            a, states[i] = model.predict(obs[i : i + 1], state=states[i], episode_start=start[i : i + 1],
                                         deterministic=True)  # fmt: skip
            np.testing.assert_allclose(got[i], np.clip(a[0], -1, 1), atol=1e-6, err_msg=f"call {k} row {i}")
    restarted = agent.predict(obs, episode_start=np.array([False, True, False]))[0]
    a1, _ = model.predict(obs[1:2], state=None, episode_start=np.ones(1, dtype=bool), deterministic=True)
    np.testing.assert_allclose(restarted[1], np.clip(a1[0], -1, 1), atol=1e-6)
    agent.reset()
    assert agent._lstm_state is None


def test_ship_seeds_keeps_every_seed_and_picks_the_best_on_eval_seeds(tmp_path: Path, monkeypatch) -> None:
    """Every run lands in seeds/<seed>/ (a loadable residual agent); the top level is the run with the
    lowest best_eval_iae_median, and says so."""
    from pneumatic_gym.studies.train_rl import ship_seeds

    monkeypatch.setattr("controllers.rl.CHECKPOINT_DIR", tmp_path / "checkpoints")
    spec = residual_spec("fuzzy-pd", 0.2)
    runs = {}
    for seed, score in ((0, 0.05), (1, 0.04), (2, 0.06)):
        run = _ppo_checkpoint(tmp_path / f"run{seed}", {"residual": spec, "seed": seed, "timesteps": 1,
                                                         "best_eval_iae_median": score,
                                                         "eval": {"seeds": "1000000..1000015"}})  # fmt: skip
        (run / "model.zip").rename(run / "best_model.zip")
        runs[seed] = run
    dest = ship_seeds(runs, "ppo-res")
    assert dest == tmp_path / "checkpoints" / "ppo-res"
    meta = json.loads((dest / "meta.json").read_text())
    assert meta["selected_seed"] == 1 and meta["seed"] == 1 and "seed 2 0.0600" in meta["selection"]
    for seed in runs:
        agent = load_agent(dest / "seeds" / str(seed))
        assert agent.residual == spec and agent.meta["seed"] == seed


def test_registry_and_rl_know_the_same_learned_ids() -> None:
    from controllers.registry import LEARNED
    from controllers.rl import AGENT_IDS

    assert set(LEARNED) == set(AGENT_IDS)
