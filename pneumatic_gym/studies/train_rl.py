"""Train an SB3 agent (PPO, SAC, TD3, RecurrentPPO) on ``PneumaticPosition-v0`` through the native vector env.

    pneumatic-gym train --algo ppo --seed 0 --timesteps 300000 --out runs/ppo-0
    pneumatic-gym train --algo ppo --residual fuzzy-pd --residual-scale 0.5 --out runs/res-0
    pneumatic-gym train --algo recurrent-ppo --seed 0 --out runs/rppo-0
    pneumatic-gym train --algo sac --seed 0 --out runs/sac-1 \
        --resume runs/sac-0/checkpoints/last.zip

Hyperparameters come from ``pneumatic_gym/studies/hyperparams/<algo>.yml`` in rl-zoo3's format (top-level
key the
env id; ``n_envs``, ``n_timesteps``, ``policy``, ``normalize``, ``env_wrapper`` (a ``TimeLimit`` only),
``noise_type``/``noise_std``, ``frame_stack``, ``policy_kwargs`` as a string, the rest passed to the
algorithm), plus two keys of ours: ``action_repeat`` and ``env_kwargs`` (the training env's arguments,
e.g. ``"{'observe_pressures': True}"``; those that change the observation are recorded in meta.json's
``env_requirements``, and the harness gives the agent an env with them).
Loads are drawn from `LoadContext`'s training range.

``--residual ID --residual-scale S`` trains a residual policy: the action applied is
``clip(base(obs) + S * policy(obs), -1, 1)``, the base the hand-written controller ``ID`` with the
plant's tuned parameters, run batched inside the training env at every native step (also within an
``action_repeat``), each episode from its initial state (`controllers.rl.EpisodeBase`). The policy does
not observe the base action: the base is a function of the observation and of the episode so far,
which the policy sees. Without ``--hyperparams`` a residual run reads ``hyperparams/<algo>_residual.yml``
where it exists (a small initial exploration scale). ``meta.json`` records
``"residual": {"base": ID, "base_params": {...}, "scale": S}``, from which `controllers.rl.load_agent`
rebuilds the whole controller. ``--algo recurrent-ppo`` is sb3-contrib's ``RecurrentPPO``
(``hyperparams/recurrent-ppo.yml``). The run directory gets:

* ``model.zip`` + ``vecnormalize.pkl``: the final agent and its observation normalisation;
* ``best_model.zip`` + ``best_model_vecnormalize.pkl``: the agent with the lowest evaluation IAE;
* ``checkpoints/last.zip`` (+ ``last_vecnormalize.pkl``): periodic checkpoints, written atomically;
* ``learning_curve.csv`` / ``learning_curve.png``: evaluation IAE over training;
* ``meta.json``: the command, seed, wall time, timesteps, hyperparameters, final and best eval IAE, the
  plant (``plant``) and, with ``--plant-params FILE`` (your own cylinder,
  `pneumatic_gym.studies.plant_file`; a NonlinearParams file implies ``--plant nonlinear``),
  ``plant_params_file``: its name, content hash, class and fields (None without it).
  `controllers.rl.LoadedAgent.trained_on` reads them back.

Evaluation runs every ``--eval-freq`` steps on a fixed held set of seeds (``--eval-episodes`` 10 s
random-step episodes, deterministic actions) and reports the IAE (m s) of
`pneumatic_gym.evaluation.metrics.iae`. ``controllers.rl.load_agent(run_dir)`` loads the result.
"""

from __future__ import annotations

import argparse
import ast
import csv
import json
import shlex
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from controllers.rl import (
    ALGOS,
    PLANT_ENV_IDS,
    LoadedAgent,
    algo_class,
    import_sb3,
    make_sb3_vec_env,
    residual_spec,
    rollout_iae,
)
from pneumatic_gym.evaluation.io import write_atomic_path, write_json_atomic
from pneumatic_gym.studies import prog_name
from pneumatic_gym.studies.jobs import (
    Job,
    WithFiles,
    add_backend_arguments,
    backend_options,
    parse_seeds,
    run_jobs,
)
from pneumatic_gym.studies.plant_file import add_plant_params_argument, resolve_plant_params

ENV_ID = PLANT_ENV_IDS["linear"]
"""The env of the default plant; ``--plant nonlinear`` trains on ``PLANT_ENV_IDS["nonlinear"]``."""
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
EVAL_SEED_BASE = 1_000_000
"""Evaluation episodes use seeds ``EVAL_SEED_BASE + i``: disjoint from training seeds."""


# ------------------------------------------------------------------------------------------------
# hyperparameters
# ------------------------------------------------------------------------------------------------
def hyperparams_path(algo: str, path: Path | None = None, residual: bool = False) -> Path:
    """The hyperparameter file of a run: ``path`` if given, else ``hyperparams/<algo>_residual.yml`` for a
    residual run where it exists, else ``hyperparams/<algo>.yml``."""
    if path is not None:
        return Path(path)
    if residual and (HYPERPARAMS_DIR / f"{algo}_residual.yml").is_file():
        return HYPERPARAMS_DIR / f"{algo}_residual.yml"
    return HYPERPARAMS_DIR / f"{algo}.yml"


def load_hyperparams(algo: str, path: Path | None = None, env_id: str = ENV_ID) -> dict[str, Any]:
    """The ``env_id`` entry of ``hyperparams/<algo>.yml`` (rl-zoo3 format), as a dict."""
    import yaml

    path = hyperparams_path(algo, path)
    with open(path) as fh:
        doc = yaml.safe_load(fh)
    if not isinstance(doc, dict) or env_id not in doc:
        raise ValueError(f"{path} has no top-level {env_id!r} entry")
    return dict(doc[env_id])


def _eval_policy_kwargs(text: Any) -> dict[str, Any]:
    """rl-zoo3 writes ``policy_kwargs`` as Python source, e.g. ``"dict(net_arch=[64, 64])"``."""
    if isinstance(text, dict):
        return dict(text)
    import torch.nn as nn

    tree = ast.parse(str(text), mode="eval")
    for node in ast.walk(tree):  # names allowed: dict and torch.nn activations
        if isinstance(node, ast.Name) and node.id not in ("dict", "nn"):
            raise ValueError(f"policy_kwargs may only use dict(...) and nn.*, got {node.id!r}")
    return eval(compile(tree, "<policy_kwargs>", "eval"), {"__builtins__": {}, "dict": dict, "nn": nn})


OBSERVATION_KWARGS = ("observe_pressures", "observe_spring")
"""Env kwargs that change the observation: an agent trained with them needs them to act (they go to
meta.json's ``env_requirements``, which the harness applies); the others shape training only."""


def _env_kwargs(value: Any) -> dict[str, Any]:
    """The ``env_kwargs`` entry (a dict, or its Python literal as a string), checked against the env."""
    if value is None or value == "":
        return {}
    kwargs = ast.literal_eval(value) if isinstance(value, str) else value
    if not isinstance(kwargs, dict):
        raise ValueError(f"env_kwargs must be a dict of PneumaticPositionEnv arguments, got {value!r}")
    from pneumatic_gym.envs.core import EnvConfig

    try:
        EnvConfig(**kwargs)
    except TypeError as exc:
        raise ValueError(f"env_kwargs: {exc}") from None
    return dict(kwargs)


def env_requirements_of(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The observation-changing part of a training run's env kwargs (`OBSERVATION_KWARGS`)."""
    return {key: env_kwargs[key] for key in OBSERVATION_KWARGS if key in env_kwargs}


def _schedule(value: Any) -> Any:
    """rl-zoo3's ``lin_<x>`` linear schedules; numbers pass through."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress: progress * start
    return float(value) if isinstance(value, str) else value


def split_hyperparams(hp: dict[str, Any], n_actions: int = 1) -> dict[str, Any]:
    """Separate the zoo's wrapper/env keys from the algorithm's keyword arguments."""
    hp = dict(hp)
    out: dict[str, Any] = {
        "n_envs": int(hp.pop("n_envs", 1)),
        "n_timesteps": int(float(hp.pop("n_timesteps", 1e5))),
        "policy": hp.pop("policy", "MlpPolicy"),
        "max_episode_steps": 2000,
        "frame_stack": int(hp.pop("frame_stack", 1) or 1),
        "action_repeat": int(hp.pop("action_repeat", 1) or 1),  # ours, not an rl-zoo3 key
        "env_kwargs": _env_kwargs(hp.pop("env_kwargs", None)),  # rl-zoo3's --env-kwargs, as a key
    }
    norm = hp.pop("normalize", False)
    if isinstance(norm, str):
        norm = ast.literal_eval(norm) if norm.strip().startswith("{") else norm.lower() == "true"
    out["normalize"] = dict(norm) if isinstance(norm, dict) else ({} if norm else None)
    wrappers = hp.pop("env_wrapper", None) or []
    for w in wrappers if isinstance(wrappers, list) else [wrappers]:
        name, kwargs = next(iter(w.items())) if isinstance(w, dict) else (w, {})
        if name.split(".")[-1] != "TimeLimit":
            raise ValueError(f"only a TimeLimit env_wrapper is supported, got {name!r}")
        out["max_episode_steps"] = int(kwargs["max_episode_steps"])
    noise_type, noise_std = hp.pop("noise_type", None), hp.pop("noise_std", None)
    if noise_type is not None:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        cls = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}[noise_type]
        hp["action_noise"] = cls(np.zeros(n_actions), float(noise_std) * np.ones(n_actions))
    if "policy_kwargs" in hp:
        hp["policy_kwargs"] = _eval_policy_kwargs(hp["policy_kwargs"])
    for key in ("learning_rate", "clip_range"):
        if key in hp:
            hp[key] = _schedule(hp[key])
    if isinstance(hp.get("train_freq"), list):
        hp["train_freq"] = tuple(hp["train_freq"])
    out["algo_kwargs"] = hp
    return out


# ------------------------------------------------------------------------------------------------
# saving
# ------------------------------------------------------------------------------------------------
_atomic = write_atomic_path  # a reader never sees a half-written file


def save_agent(model: Any, vecnorm: Any, model_path: Path, norm_path: Path) -> None:
    """Save model zip and (if any) VecNormalize statistics, each atomically."""
    _atomic(model_path, lambda tmp: model.save(tmp))
    if vecnorm is not None:
        _atomic(norm_path, lambda tmp: vecnorm.save(tmp))


def _callbacks(
    args: argparse.Namespace,
    out: Path,
    vecnorm_getter: Any,
    t0: float,
    frame_stack: int = 1,
    action_repeat: int = 1,
    env_requirements: dict[str, Any] | None = None,
    residual: dict[str, Any] | None = None,
) -> list[Any]:
    from stable_baselines3.common.callbacks import BaseCallback

    class TrainCallback(BaseCallback):
        """Periodic evaluation (IAE on held seeds), atomic checkpoints, and a wall-time limit."""

        def __init__(self) -> None:
            super().__init__()
            self.rows: list[dict[str, Any]] = []
            self.wall_times: list[float] = []
            self.best = np.inf
            self.last_eval = -np.inf
            self.last_ckpt = 0
            self.stopped_on_time = False

        def _on_training_start(self) -> None:
            self.last_ckpt = self.num_timesteps
            if args.eval_freq > 0 and self.num_timesteps == 0:
                self.evaluate()

        def evaluate(self) -> None:
            # the model being trained with the current normalisation, as load_agent would give it
            policy = LoadedAgent.from_model(
                self.model, vecnorm_getter(), frame_stack=frame_stack, action_repeat=action_repeat,
                env_requirements=env_requirements, residual=residual,
            )  # fmt: skip
            seeds = range(EVAL_SEED_BASE, EVAL_SEED_BASE + args.eval_episodes)
            scores = rollout_iae(policy, seeds, n_steps=args.eval_steps, plant=args.plant, **_own_env(args))
            ep_rew = [e["r"] for e in self.model.ep_info_buffer] if self.model.ep_info_buffer else []
            wall = round(time.time() - t0, 2)
            self.wall_times.append(wall)  # machine-dependent: meta.json's "timings", not the curve
            row = {
                "timesteps": int(self.num_timesteps),
                "eval_iae_mean": float(np.mean(scores)),
                "eval_iae_median": float(np.median(scores)),
                "eval_iae_std": float(np.std(scores)),
                "train_ep_reward_mean": float(np.mean(ep_rew)) if ep_rew else float("nan"),
            }
            self.rows.append(row)
            self.logger.record("eval/iae_median", row["eval_iae_median"])
            self.logger.record("eval/iae_mean", row["eval_iae_mean"])
            self.last_eval = self.num_timesteps
            if row["eval_iae_median"] < self.best:
                self.best = row["eval_iae_median"]
                save_agent(self.model, vecnorm_getter(), out / "best_model.zip",
                           out / "best_model_vecnormalize.pkl")  # fmt: skip
            write_curve(out, self.rows)
            if args.verbose:
                print(f"[eval] t={row['timesteps']} IAE median {row['eval_iae_median']:.4f} "
                      f"mean {row['eval_iae_mean']:.4f} m s ({wall:.0f} s)",
                      flush=True)  # fmt: skip

        def _on_step(self) -> bool:
            if args.eval_freq > 0 and self.num_timesteps - self.last_eval >= args.eval_freq:
                self.evaluate()
            if args.checkpoint_freq > 0 and self.num_timesteps - self.last_ckpt >= args.checkpoint_freq:
                self.last_ckpt = self.num_timesteps
                save_agent(self.model, vecnorm_getter(), out / "checkpoints" / "last.zip",
                           out / "checkpoints" / "last_vecnormalize.pkl")  # fmt: skip
            if args.max_minutes and time.time() - t0 > 60.0 * args.max_minutes:
                self.stopped_on_time = True
                return False
            return True

    return [TrainCallback()]


def write_curve(out: Path, rows: list[dict[str, Any]]) -> None:
    """Learning curve as CSV and (if matplotlib is installed) PNG."""
    if not rows:
        return
    csv_path = out / "learning_curve.csv"

    def write_csv(tmp: str) -> None:
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)

    _atomic(csv_path, write_csv)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    t = [r["timesteps"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, [r["eval_iae_median"] for r in rows], marker="o", label="median")
    ax.plot(t, [r["eval_iae_mean"] for r in rows], marker=".", alpha=0.6, label="mean")
    ax.set_yscale("log")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("eval IAE per 10 s episode (m s)")
    ax.set_title(out.name)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    _atomic(out / "learning_curve.png", lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# main
# ------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog_name(), description=__doc__.split("\n")[0])
    p.add_argument("--algo", choices=ALGOS, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plant", choices=tuple(PLANT_ENV_IDS), default=None,
                   help="train (and evaluate) on PneumaticPosition-v0 (linear, default) or "
                   "PneumaticPositionNonlinear-v0 (nonlinear); the YAML entry of that env id is "
                   "used")  # fmt: skip
    add_plant_params_argument(p)
    p.add_argument("--timesteps", type=int, default=None, help="default: the YAML's n_timesteps")
    p.add_argument("--out", type=Path, required=True, help="run directory")
    p.add_argument("--resume", type=Path, default=None, help="model zip to continue from")
    p.add_argument(
        "--replay-buffer",
        type=Path,
        default=None,
        help="SAC/TD3: replay buffer to load on --resume (runs save replay_buffer.pkl)",
    )
    p.add_argument("--tensorboard", type=Path, default=None, help="TensorBoard log directory")
    p.add_argument("--n-envs", type=int, default=None, help="default: the YAML's n_envs")
    p.add_argument("--hyperparams", type=Path, default=None,
                   help="default: pneumatic_gym/studies/hyperparams/<algo>.yml")  # fmt: skip
    p.add_argument("--eval-freq", type=int, default=10_000, help="env steps between evaluations (0: none)")
    p.add_argument("--eval-episodes", type=int, default=16)
    p.add_argument("--eval-steps", type=int, default=2000, help="samples per evaluation episode")
    p.add_argument("--checkpoint-freq", type=int, default=20_000, help="env steps between checkpoints")
    p.add_argument("--max-minutes", type=float, default=None, help="stop (and save) after this wall time")
    p.add_argument("--threads", type=int, default=None, help="torch threads (1 when running several)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--verbose", type=int, default=1)
    p.add_argument("--residual", default=None, metavar="ID",
                   help="train a residual policy on the hand-written controller ID (with the plant's tuned "
                   "parameters): action = clip(base(obs) + S * policy(obs), -1, 1)")  # fmt: skip
    p.add_argument("--residual-scale", type=float, default=None, metavar="S",
                   help="S of --residual: the largest correction, in full valve voltage "
                   "(default 0.5)")  # fmt: skip
    p.add_argument("--seeds", default=None, metavar="0-4",
                   help="train one run per seed as a job list (benchmarks.jobs): --out is then the study "
                   "folder, each run in <out>/<algo>-<seed>/, one torch thread each; resumable")  # fmt: skip
    add_backend_arguments(p)
    return p


SEED_RUN_OPTIONS = ("plant", "timesteps", "n_envs", "eval_freq", "eval_episodes", "eval_steps",
                    "checkpoint_freq", "threads", "verbose", "residual", "residual_scale")  # fmt: skip
"""`train` options a job of ``--seeds`` passes on (the others name places, or depend on the machine)."""


def _parse(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """Parse, then settle ``--plant`` and ``--plant-params`` (`pneumatic_gym.studies.plant_file`)."""
    args = parser.parse_args(argv)
    resolve_plant_params(args, parser)
    return args


def _own_env(args: argparse.Namespace) -> dict[str, Any]:
    """The env keyword of ``--plant-params``: ``{"params": <its parameters>}``, or nothing."""
    return {} if args.plant_file is None else {"params": args.plant_file.params}


def train_job(algo: str, seed: int, options: list[str], hyperparams_yaml: str | None = None,
              keep_replay_buffer: bool = False, plant_params: dict[str, Any] | None = None
              ) -> WithFiles:  # fmt: skip
    """One training run as a job: `train` into a temporary folder, its files shipped back.

    ``options`` are `train`'s command-line options (no ``--out``/``--seed``); ``hyperparams_yaml`` the
    text of the hyperparameter file (default: ``pneumatic_gym/studies/hyperparams/<algo>.yml`` as it is
    now), so
    that the job's description holds everything it depends on. The result is meta.json's content
    without its ``timings`` and ``provenance``. SAC/TD3's replay buffer is left out unless
    ``keep_replay_buffer`` (it is large, and only a ``--resume`` needs it). ``plant_params``: the
    ``--plant-params`` file's content (`pneumatic_gym.studies.plant_file.PlantFile.document`), written
    to a file of the same name in the temporary folder for `train` (never the study machine's path).
    """
    import tempfile

    from pneumatic_gym.params_file import save_params
    from pneumatic_gym.studies.plant_file import plant_file_from_document

    with tempfile.TemporaryDirectory(prefix=f"train-{algo}-{seed}-") as tmp:
        out = Path(tmp) / "run"
        argv = ["--algo", algo, "--seed", str(seed), "--out", str(out), "--no-progress", *options]
        if hyperparams_yaml is not None:
            hp = Path(tmp) / f"{algo}.yml"
            hp.write_text(hyperparams_yaml)
            argv += ["--hyperparams", str(hp)]
        file = plant_file_from_document(plant_params)
        if file is not None:
            folder = Path(tmp) / "plant"
            folder.mkdir()
            argv += ["--plant-params", str(save_params(file.params, folder / file.name))]
        meta = train(argv)
        files = {
            p.relative_to(out).as_posix(): p.read_bytes()
            for p in sorted(out.rglob("*"))
            if p.is_file() and (keep_replay_buffer or p.name != "replay_buffer.pkl")
        }
    return WithFiles({k: v for k, v in meta.items() if k not in ("timings", "provenance")}, files)


def seed_jobs(algo: str, seeds: list[int], options: list[str], hyperparams: Path | None = None,
              plant_params: dict[str, Any] | None = None) -> list[Job]:  # fmt: skip
    """The jobs of one training run per seed (keys ``<algo>-<seed>``), hyperparameters read now (the
    file a single run with these ``options`` would read, `hyperparams_path`); ``plant_params`` the
    ``--plant-params`` file's content (`PlantFile.document`), carried by each job."""
    text = hyperparams_path(algo, hyperparams, residual="--residual" in options).read_text()
    own = {} if plant_params is None else {"plant_params": plant_params}
    return [Job(f"{algo}-{seed}", train_job,
                {"algo": algo, "seed": seed, "options": list(options), "hyperparams_yaml": text, **own})
            for seed in seeds]  # fmt: skip


def _seed_options(args: argparse.Namespace) -> list[str]:
    out: list[str] = []
    for name in SEED_RUN_OPTIONS:
        value = getattr(args, name)
        if name == "threads" and value is None:
            value = 1  # several runs side by side, and the same numbers wherever a run lands
        if name == "plant" and value == "linear":
            continue  # the default: the jobs of linear studies stay as they were
        if value is not None:
            out += [f"--{name.replace('_', '-')}", str(value)]
    return out


def main(argv: list[str] | None = None) -> Any:
    """``pneumatic-gym train``: one run (`train`), or with ``--seeds`` one job per seed."""
    parser = build_parser()
    args = _parse(parser, argv)
    _check_residual(args, parser)
    options = backend_options(args, parser)
    if args.seeds is None:
        if args.backend != "local" or args.jobs is not None:
            parser.error("--backend and --jobs run several seeds: give --seeds")
        return train(argv)
    for name in ("resume", "replay_buffer", "tensorboard", "max_minutes"):
        if getattr(args, name) is not None:
            parser.error(f"--{name.replace('_', '-')} is not available with --seeds (one run only: it names "
                         "a place on this machine or depends on its speed)")  # fmt: skip
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        parser.error(str(exc))
    document = None if args.plant_file is None else args.plant_file.document()
    jobs = seed_jobs(args.algo, seeds, _seed_options(args), args.hyperparams, document)
    study = run_jobs(jobs, args.out, name=f"train_rl {args.algo}", **options).exit_on_failure()
    for job, meta in zip(jobs, study.results, strict=True):
        print(f"{job.key}: best eval IAE {meta['best_eval_iae_median']} m s, run in {args.out / job.key}")
    return study


def _check_residual(args: argparse.Namespace, parser: argparse.ArgumentParser) -> dict[str, Any] | None:
    """The run's residual spec (`controllers.rl.residual_spec`), or None; bad flags are parser errors."""
    if args.residual is None:
        if args.residual_scale is not None:
            parser.error("--residual-scale needs --residual ID (the hand-written base)")
        return None
    try:
        return residual_spec(args.residual, 0.5 if args.residual_scale is None else args.residual_scale,
                             args.plant)  # fmt: skip
    except ValueError as exc:
        parser.error(f"--residual: {exc}")


def train(argv: list[str] | None = None) -> dict[str, Any]:
    """Run a training from command-line arguments; returns the run's metadata (also in meta.json)."""
    parser = build_parser()
    args = _parse(parser, argv)
    residual = _check_residual(args, parser)
    import_sb3()
    import torch
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecFrameStack, VecMonitor, VecNormalize

    if args.threads:
        torch.set_num_threads(args.threads)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    env_id = PLANT_ENV_IDS[args.plant]
    hp_raw = load_hyperparams(args.algo, hyperparams_path(args.algo, args.hyperparams, residual is not None),
                              env_id)  # fmt: skip
    hp = split_hyperparams(hp_raw)
    n_envs = args.n_envs or hp["n_envs"]
    timesteps = args.timesteps or hp["n_timesteps"]
    algo_kwargs = hp["algo_kwargs"]

    set_random_seed(args.seed)
    adapter = make_sb3_vec_env(n_envs, max_episode_steps=hp["max_episode_steps"], seed=args.seed,
                               info_keys=(), action_repeat=hp["action_repeat"], plant=args.plant,
                               residual=residual, **hp["env_kwargs"], **_own_env(args))  # fmt: skip
    env = VecMonitor(adapter)
    if hp["frame_stack"] > 1:
        # stack before normalising: SB3's off-policy buffers store VecNormalize's original observations,
        # which must have the stacked shape (the statistics are then per stacked column)
        env = VecFrameStack(env, hp["frame_stack"])
    vecnorm = None
    if hp["normalize"] is not None:
        norm_kwargs = {"gamma": algo_kwargs.get("gamma", 0.99), **hp["normalize"]}
        if args.resume is not None:
            norm_file = args.resume.with_name(args.resume.stem + "_vecnormalize.pkl")
            if not norm_file.is_file():
                norm_file = args.resume.parent / "vecnormalize.pkl"
            vecnorm = VecNormalize.load(str(norm_file), env)
            vecnorm.training = True
        else:
            vecnorm = VecNormalize(env, **norm_kwargs)
        env = vecnorm
    sb3 = import_sb3()
    cls = algo_class(args.algo)
    tb = str(args.tensorboard) if args.tensorboard else None
    if args.resume is not None:
        model = cls.load(str(args.resume), env=env, device="cpu", tensorboard_log=tb)
        start_steps = model.num_timesteps
        if args.replay_buffer is not None and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(str(args.replay_buffer))
    else:
        model = cls(hp["policy"], env, seed=args.seed, device="cpu", tensorboard_log=tb, verbose=0,
                    **algo_kwargs)  # fmt: skip
        start_steps = 0

    requirements = env_requirements_of(hp["env_kwargs"])
    command = "python -m benchmarks.train_rl " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    # a first meta.json now, so that checkpoints written during training load with the right
    # action repeat and frame stack (the final one below replaces it)
    # --plant-params: the cylinder trained on (name, content hash, class, fields); None: the package's plant
    plant_file = None if args.plant_file is None else args.plant_file.describe()
    early = {"algo": args.algo, "env_id": env_id, "plant": args.plant, "plant_params_file": plant_file,
             "provenance": {"command": command},
             "seed": args.seed, "frame_stack": hp["frame_stack"], "action_repeat": hp["action_repeat"],
             "env_requirements": requirements, "residual": residual, "complete": False}  # fmt: skip
    write_json_atomic(out / "meta.json", early)
    t0 = time.time()
    callbacks = _callbacks(args, out, lambda: vecnorm, t0, hp["frame_stack"], hp["action_repeat"],
                           requirements, residual)  # fmt: skip
    if not args.no_progress:
        try:
            from stable_baselines3.common.callbacks import ProgressBarCallback

            callbacks.append(ProgressBarCallback())
        except ImportError:  # pragma: no cover - tqdm/rich missing
            pass
    model.learn(
        total_timesteps=max(0, timesteps - start_steps) if args.resume is not None else timesteps,
        callback=callbacks,
        reset_num_timesteps=args.resume is None,
        tb_log_name=f"{args.algo}_seed{args.seed}",
    )
    wall = time.time() - t0
    cb = callbacks[0]
    if args.eval_freq > 0 and cb.last_eval != model.num_timesteps:
        cb.evaluate()
    save_agent(model, vecnorm, out / "model.zip", out / "vecnormalize.pkl")
    if hasattr(model, "save_replay_buffer"):  # off-policy: keep the buffer for a later --resume
        _atomic(out / "replay_buffer.pkl", lambda tmp: model.save_replay_buffer(tmp))
    final = cb.rows[-1] if cb.rows else {}
    decisions = model.num_timesteps - start_steps  # one per agent step; action_repeat env steps each
    meta = {
        "algo": args.algo,
        "env_id": env_id,
        "plant": args.plant,
        "plant_params_file": plant_file,
        "seed": args.seed,
        "timesteps": int(model.num_timesteps),
        "env_steps": int(model.num_timesteps) * hp["action_repeat"],
        "timesteps_requested": int(timesteps),
        "resumed_from": None if args.resume is None else str(args.resume),
        "start_timesteps": int(start_steps),
        "stopped_on_wall_time": cb.stopped_on_time,
        "n_envs": n_envs,
        "max_episode_steps_train": hp["max_episode_steps"],
        "frame_stack": hp["frame_stack"],
        "action_repeat": hp["action_repeat"],
        "norm_obs": bool(vecnorm is not None and vecnorm.norm_obs),  # load_agent needs its statistics
        "load_split_train": "train",
        "hyperparams": {
            k: (v if isinstance(v, (int, float, str, bool, type(None))) else str(v))
            for k, v in hp_raw.items()
        },
        "eval": {
            "episodes": args.eval_episodes,
            "seeds": f"{EVAL_SEED_BASE}..{EVAL_SEED_BASE + args.eval_episodes - 1}",
            "episode_steps": args.eval_steps,
            "metric": "IAE per 10 s random-step episode (m s), deterministic actions, train load range",
            "plant": args.plant,
        },
        "final_eval_iae_median": final.get("eval_iae_median"),
        "final_eval_iae_mean": final.get("eval_iae_mean"),
        "best_eval_iae_median": None if not np.isfinite(cb.best) else float(cb.best),
        "env_requirements": requirements,
        "residual": residual,
        "env_kwargs_train": {k: repr(v) for k, v in hp["env_kwargs"].items()},
        "torch_threads": torch.get_num_threads(),
        "complete": True,
        # what depends on the machine or the run's place, kept apart (the rest is the same on any backend)
        "timings": {
            "wall_time_s": round(wall, 1),
            "env_steps_per_s": round(decisions * hp["action_repeat"] / max(wall, 1e-9), 1),
            "decisions_per_s": round(decisions / max(wall, 1e-9), 1),
            "eval_wall_time_s": cb.wall_times,  # since training started, per learning-curve row
        },
        "provenance": {
            "command": command,
            "versions": {"stable_baselines3": sb3.__version__, "torch": torch.__version__},
        },
    }
    write_json_atomic(out / "meta.json", meta)
    if args.verbose:
        keys = ("algo", "seed", "timesteps", "final_eval_iae_median", "best_eval_iae_median")
        print(json.dumps({**{k: meta[k] for k in keys}, "wall_time_s": meta["timings"]["wall_time_s"]}))
    env.close()
    return meta


def plot_learning_curves(runs: dict[str, Path], out_png: Path, title: str = "") -> None:
    """Eval-IAE curves (median over the held seeds) of several runs in one PNG (``{label: run_dir}``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pneumatic_gym.studies.rl_curves import read_curve

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for label, run in runs.items():
        steps, values = read_curve(Path(run))
        ax.plot(steps, values, marker=".", label=label)
    ax.set_yscale("log")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("eval IAE, median of 16 x 10 s (m s)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    _atomic(out_png, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)


def ship(run_dir: Path, algo: str, use_best: bool = True) -> Path:
    """Copy a run's agent into ``controllers/checkpoints/<algo>/`` (model, normalisation, meta, curve)."""
    from controllers.rl import CHECKPOINT_DIR

    dest = CHECKPOINT_DIR / algo
    dest.mkdir(parents=True, exist_ok=True)
    src_model = run_dir / ("best_model.zip" if use_best else "model.zip")
    src_norm = run_dir / ("best_model_vecnormalize.pkl" if use_best else "vecnormalize.pkl")
    _atomic(dest / "model.zip", lambda tmp: shutil.copyfile(src_model, tmp))
    if src_norm.is_file():
        _atomic(dest / "vecnormalize.pkl", lambda tmp: shutil.copyfile(src_norm, tmp))
    meta = json.loads((run_dir / "meta.json").read_text())
    meta["shipped_model"] = src_model.name
    meta.setdefault("action_repeat", 1)
    meta.setdefault("env_steps", int(meta["timesteps"]) * int(meta["action_repeat"]))
    curve = run_dir / "learning_curve.csv"
    if use_best and curve.is_file():
        with open(curve) as fh:
            rows = list(csv.DictReader(fh))
        best = min(rows, key=lambda r: float(r["eval_iae_median"]))
        meta["shipped_model_timesteps"] = int(best["timesteps"])
        meta["shipped_model_eval_iae_median"] = float(best["eval_iae_median"])
    write_json_atomic(dest / "meta.json", meta)
    for name in ("learning_curve.png", "learning_curve.csv"):
        if (run_dir / name).is_file():
            _atomic(dest / name, lambda tmp, name=name: shutil.copyfile(run_dir / name, tmp))
    return dest


def ship_seeds(runs: dict[int, Path], agent_id: str, use_best: bool = True) -> Path:
    """Ship one agent trained on several seeds: every run into ``controllers/checkpoints/<agent_id>/seeds/
    <seed>/`` (model, normalisation, meta, curve: `ship`'s files), and at the top level the seed with the
    lowest ``best_eval_iae_median`` (the held training-evaluation seeds ``EVAL_SEED_BASE ...``, never a
    scored seed); the top level's meta.json says so in ``selection``.

    Parameters
    ----------
    runs : dict of int to Path
        ``{training seed: run directory}``.
    agent_id : str
        The shipped id (e.g. ``"ppo-res"``).
    use_best : bool
        Ship each run's ``best_model.zip`` (default) or its final ``model.zip``.

    Returns
    -------
    Path
        The top-level checkpoint directory.

    Raises
    ------
    ValueError
        No runs, or a run whose meta.json has no ``best_eval_iae_median``.
    """
    from controllers.rl import CHECKPOINT_DIR

    if not runs:
        raise ValueError("ship_seeds needs at least one run")
    scores: dict[int, float] = {}
    for seed, run in sorted(runs.items()):
        meta = json.loads((Path(run) / "meta.json").read_text())
        if meta.get("best_eval_iae_median") is None:
            raise ValueError(f"{Path(run) / 'meta.json'} has no best_eval_iae_median (a run never evaluated)")
        scores[seed] = float(meta["best_eval_iae_median"])
        ship(Path(run), f"{agent_id}/seeds/{seed}", use_best)
    chosen = min(scores, key=lambda k: (scores[k], k))
    dest = ship(Path(runs[chosen]), agent_id, use_best)
    meta = json.loads((dest / "meta.json").read_text())
    meta["selection"] = (f"best of seeds {', '.join(map(str, sorted(scores)))} on the held training-"
                         f"evaluation seeds ({meta['eval']['seeds']}), median eval IAE (m s): "
                         + ", ".join(f"seed {k} {v:.4f}" for k, v in sorted(scores.items())))  # fmt: skip
    meta["selected_seed"] = chosen
    write_json_atomic(dest / "meta.json", meta)
    assert dest == CHECKPOINT_DIR / agent_id
    return dest


if __name__ == "__main__":
    main()
