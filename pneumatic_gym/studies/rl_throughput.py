"""Env-steps/s of SB3 PPO through `SB3VecEnvAdapter` (native vector env) against SB3's ``DummyVecEnv``.

    pneumatic-gym rl-throughput [--n-envs 16] [--timesteps 65536] [--repeats 2]

Both sides train the same PPO (``pneumatic_gym/studies/hyperparams/ppo.yml`` kwargs, ``n_steps`` 256, MLP
[64, 64]) on ``n_envs`` environments with the same seed, wrapped the same way (``VecMonitor``,
``VecNormalize``), one torch thread. It also times the bare vector step under random actions (no
learning), which isolates the env-side cost. Results are printed as a table and, with ``--json``, as
JSON. The adapter copies no ``info`` keys (``info_keys=()``, as ``pneumatic_gym.studies.train_rl``
trains); the
``DummyVecEnv`` side carries the single env's info dicts. A benchmark, not a test: numbers depend on
the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from pneumatic_gym.studies import prog_name


def _dummy(n_envs: int, max_episode_steps: int, seed: int) -> Any:
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import pneumatic_gym  # noqa: F401 - registers the env

    env = DummyVecEnv([lambda: gym.make("PneumaticPosition-v0", max_episode_steps=max_episode_steps)
                       for _ in range(n_envs)])  # fmt: skip
    env.seed(seed)
    return env


def _adapter(n_envs: int, max_episode_steps: int, seed: int) -> Any:
    from controllers.rl import make_sb3_vec_env

    return make_sb3_vec_env(n_envs, max_episode_steps=max_episode_steps, seed=seed, info_keys=())


def bare_steps_per_s(make: Any, n_envs: int, steps: int = 2000, seed: int = 0) -> float:
    """Env-steps/s of ``VecEnv.step`` with random actions (``steps`` vector steps)."""
    env = make(n_envs, 1000, seed)
    env.reset()
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, n_envs, 1)).astype(np.float32)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    dt = time.perf_counter() - t0
    env.close()
    return steps * n_envs / dt


def ppo_steps_per_s(make: Any, n_envs: int, timesteps: int, seed: int = 0) -> float:
    """Env-steps/s of ``PPO.learn`` (rollouts and updates) on the given VecEnv factory."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from pneumatic_gym.studies.train_rl import load_hyperparams, split_hyperparams

    hp = split_hyperparams(load_hyperparams("ppo"))
    env = VecNormalize(VecMonitor(make(n_envs, hp["max_episode_steps"], seed)), gamma=0.98)
    model = PPO(hp["policy"], env, seed=seed, device="cpu", verbose=0, **hp["algo_kwargs"])
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    dt = time.perf_counter() - t0
    env.close()
    return model.num_timesteps / dt


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the comparison and print it."""
    p = argparse.ArgumentParser(prog=prog_name(), description=__doc__.split("\n")[0])
    p.add_argument("--n-envs", type=int, default=16)
    p.add_argument("--timesteps", type=int, default=65536)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    results: dict[str, Any] = {"n_envs": args.n_envs, "timesteps": args.timesteps}
    for name, make in (("adapter", _adapter), ("dummy", _dummy)):
        results[f"bare_{name}"] = max(bare_steps_per_s(make, args.n_envs) for _ in range(args.repeats))
        results[f"ppo_{name}"] = max(ppo_steps_per_s(make, args.n_envs, args.timesteps)
                                     for _ in range(args.repeats))  # fmt: skip
    results["bare_ratio"] = results["bare_adapter"] / results["bare_dummy"]
    results["ppo_ratio"] = results["ppo_adapter"] / results["ppo_dummy"]
    print(f"n_envs={args.n_envs}, best of {args.repeats}, env-steps/s")
    print(f"{'':24s}{'adapter (native)':>18s}{'DummyVecEnv':>14s}{'ratio':>8s}")
    print(f"{'VecEnv.step, random a':24s}{results['bare_adapter']:18,.0f}{results['bare_dummy']:14,.0f}"
          f"{results['bare_ratio']:8.2f}")  # fmt: skip
    print(f"{'PPO.learn':24s}{results['ppo_adapter']:18,.0f}{results['ppo_dummy']:14,.0f}"
          f"{results['ppo_ratio']:8.2f}")  # fmt: skip
    if args.json:
        print(json.dumps(results))
    return results


if __name__ == "__main__":
    main()
