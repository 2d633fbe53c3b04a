"""Ship every training seed of a learned setting: ``controllers/checkpoints/<id>/seeds/<seed>/``.

    python -m benchmarks.ship_seeds ppo runs/seeds/ppo/0 runs/seeds/ppo/1 ... --keep-shipped
    python -m benchmarks.ship_seeds sac runs/seeds/sac/0 ... runs/seeds/sac/4 --pick

Each run folder of `benchmarks.train_rl` becomes ``seeds/<its seed>/`` holding ``model.zip`` (its best
evaluated model, the one `train_rl.ship` ships, saved compact: the optimizers' state dropped, so the zip
loads with SB3's ``load`` and predicts the same, but cannot resume training), ``vecnormalize.pkl`` and
``meta.json`` (the run's, the command's absolute paths made relative to where it ran). The top-level
``controllers/checkpoints/<id>/`` stays the shipped (default) agent:

* ``--keep-shipped``: the shipped agent is kept; its own seed's folder is made from the shipped files
  (a run given for that seed is not used: the shipped agent is the one scored);
* ``--pick``: the shipped agent is replaced by the seed with the lowest ``best_eval_iae_median`` of
  `train_rl` (its held training-evaluation seeds 1000000..1000015, before any scored seed ran; the
  selection is written into its meta.json's ``selection``); the setting's ``deploy_action_repeat`` is kept
  and re-measured on those held seeds.

Every seed's meta.json carries ``deploy_action_repeat`` of the setting, so all seeds are deployed alike.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from controllers.registry import LEARNED, SEEDS_DIR, trained_plant
from controllers.rl import CHECKPOINT_DIR, algo_class
from pneumatic_gym.files import write_atomic_path, write_json_atomic
from pneumatic_gym.studies import prog_name

__all__ = ["compact_model", "main", "relative_command", "ship_seed"]

_ABSOLUTE_RUN = re.compile(r"(?<![\w.])/\S*?/(runs/\S*)")


def relative_command(command: str) -> str:
    """A recorded command with absolute run paths made relative (``/x/y/runs/a`` -> ``runs/a``) and any
    other absolute path reduced to its file name."""
    command = _ABSOLUTE_RUN.sub(r"\1", command)
    return re.sub(r"(?<![\w.])/(?:[^\s/]+/)+([^\s/]+)", r"\1", command)


def compact_model(src: Path, dest: Path, algo: str) -> None:
    """Save the SB3 model ``src`` to ``dest`` without its optimizers' state (written whole or not at all)."""
    model = algo_class(algo).load(str(src), device="cpu")  # any algorithm load_agent loads (RecurrentPPO too)
    names, _ = model._get_torch_save_params()
    for name in names:
        if name.endswith("optimizer"):
            obj: Any = model
            for part in name.split("."):
                obj = getattr(obj, part)
            obj.state.clear()
    with tempfile.TemporaryDirectory() as tmp:
        model.save(str(Path(tmp) / "model.zip"))
        write_atomic_path(dest, lambda path: shutil.copyfile(Path(tmp) / "model.zip", path))


def _copy(src: Path, dest: Path) -> None:
    write_atomic_path(dest, lambda path: shutil.copyfile(src, path))


def _clean_meta(meta: Any) -> Any:
    """``meta`` with every absolute path in its strings made relative (`relative_command`)."""
    if isinstance(meta, dict):
        return {k: _clean_meta(v) for k, v in meta.items()}
    if isinstance(meta, list):
        return [_clean_meta(v) for v in meta]
    return relative_command(meta) if isinstance(meta, str) and "/" in meta else meta


def ship_seed(setting: str, run: Path | None, seed: int, deploy_action_repeat: int | None,
              from_shipped: bool = False) -> Path:  # fmt: skip
    """``seeds/<seed>/`` of ``setting`` from a train_rl run folder (its best model) or, with
    ``from_shipped``, from the shipped top-level agent."""
    top = CHECKPOINT_DIR / setting
    dest = top / SEEDS_DIR / str(seed)
    dest.mkdir(parents=True, exist_ok=True)
    if from_shipped:
        model, norm = top / "model.zip", top / "vecnormalize.pkl"
        meta = json.loads((top / "meta.json").read_text())
    else:
        assert run is not None
        model, norm = run / "best_model.zip", run / "best_model_vecnormalize.pkl"
        meta = json.loads((run / "meta.json").read_text())
        meta["shipped_model"] = model.name
        meta["run"] = relative_command(str(run.resolve())) if run.is_absolute() else str(run)
    algo = str(meta["algo"]).lower()
    compact_model(model, dest / "model.zip", algo)
    if norm.is_file():
        _copy(norm, dest / "vecnormalize.pkl")
    meta = _clean_meta(meta)
    meta["seed"] = int(seed)
    meta["shipped"] = bool(from_shipped)
    meta["model_file"] = ("model.zip: the run's best evaluated model with the optimizers' state dropped "
                          "(loads and predicts the same; cannot resume training)")
    if deploy_action_repeat is not None:
        meta["deploy_action_repeat"] = int(deploy_action_repeat)
    write_json_atomic(dest / "meta.json", meta)
    return dest


def _mark_top(setting: str, shipped: int, seeds: Sequence[int]) -> None:
    """The top-level meta.json: marked the shipped default, pointing at the seeds, paths relative."""
    path = CHECKPOINT_DIR / setting / "meta.json"
    meta = _clean_meta(json.loads(path.read_text()))
    meta["shipped"] = True
    meta["training_seeds"] = (f"{SEEDS_DIR}/<seed>/ holds every training seed of this setting "
                              f"({', '.join(map(str, seeds))}); this folder is seed {shipped}, the shipped "
                              "default, which the default benchmark scores")  # fmt: skip
    write_json_atomic(path, meta)


def _seed_of(run: Path) -> int:
    meta = json.loads((run / "meta.json").read_text())
    if not meta.get("complete", False):
        raise ValueError(f"{run}: the training run did not complete (meta.json 'complete' is not true)")
    return int(meta["seed"])


def _held_eval(run_dir: Path, repeat: int, plant: str) -> float:
    """Median eval IAE on train_rl's held evaluation seeds with actions held ``repeat`` samples."""
    import numpy as np

    from controllers.rl import load_agent, rollout_iae

    agent = load_agent(run_dir, action_repeat=repeat)
    return float(np.median(rollout_iae(agent, range(1_000_000, 1_000_016), plant=plant)))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=prog_name(),
                                     description=__doc__.split("\n\n")[0])  # fmt: skip
    parser.add_argument("setting", choices=LEARNED)
    parser.add_argument("runs", nargs="+", type=Path, help="train_rl run folders, one per training seed")
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--keep-shipped", action="store_true", help="keep the shipped agent as the default")
    group.add_argument("--pick", action="store_true",
                       help="make the seed with the lowest held evaluation IAE the shipped default")
    args = parser.parse_args(argv)
    top = CHECKPOINT_DIR / args.setting
    old = json.loads((top / "meta.json").read_text())
    deploy = old.get("deploy_action_repeat")
    runs = {_seed_of(r): r for r in args.runs}
    if args.keep_shipped:
        shipped = int(old["seed"])
        for seed, run in sorted(runs.items()):
            if seed != shipped:
                ship_seed(args.setting, run, seed, deploy)
        ship_seed(args.setting, None, shipped, deploy, from_shipped=True)
        _mark_top(args.setting, shipped, sorted({*runs, shipped}))
        others = {s: float(json.loads((r / "meta.json").read_text())["best_eval_iae_median"])
                  for s, r in sorted(runs.items()) if s != shipped}  # fmt: skip
        meta = json.loads((top / "meta.json").read_text())
        meta["seeds_note"] = (
            f"the other seeds' folders are runs of the same command (--seed {', '.join(map(str, others))}), "
            "trained again for scoring every seed (training is not bit-reproducible from one machine to "
            "another, so they are not the runs the selection above compared); their held-evaluation IAE: "
            + ", ".join(f"seed {k} {v:.4f}" for k, v in others.items()))  # fmt: skip
        write_json_atomic(top / "meta.json", meta)
        print(f"{args.setting}: seeds {sorted({*runs, shipped})} in {top / SEEDS_DIR}; shipped {shipped}")
        return 0
    scores = {s: float(json.loads((r / "meta.json").read_text())["best_eval_iae_median"])
              for s, r in runs.items()}  # fmt: skip
    best = min(scores, key=lambda s: (scores[s], s))
    from pneumatic_gym.studies.train_rl import ship

    ship(runs[best], args.setting)
    meta = _clean_meta(json.loads((top / "meta.json").read_text()))
    command = relative_command(str(json.loads((runs[best] / "meta.json").read_text()).get("provenance", {})
                                   .get("command", meta.get("command", ""))))  # fmt: skip
    meta["command"] = command
    listing = ", ".join(f"seed {s} {v:.4f}" for s, v in sorted(scores.items()))
    meta["selection"] = (
        f"best of seeds {', '.join(map(str, sorted(scores)))} (the same command, --seed 0..{max(scores)}) on "
        "the held training-evaluation seeds 1000000..1000015 (best evaluated model of each run), before any "
        f"harness scenario ran: {listing}")  # fmt: skip
    plant = trained_plant(args.setting)
    if deploy is not None:
        every = _held_eval(top, 1, plant)
        held = _held_eval(top, int(meta.get("action_repeat", 1)), plant)
        meta["deploy_action_repeat"] = int(deploy)
        meta["deploy_action_repeat_reason"] = (
            f"the setting's deployment (deciding every {deploy} sample(s)), kept for every seed; eval IAE "
            f"median on the 16 held training seeds {every:.4f} deciding every sample vs {held:.4f} holding "
            f"{meta.get('action_repeat', 1)} samples")  # fmt: skip
    meta.pop("deploy_note", None)
    write_json_atomic(top / "meta.json", meta)
    for seed, run in sorted(runs.items()):
        ship_seed(args.setting, run, seed, deploy)
    _mark_top(args.setting, best, sorted(runs))
    seeds_meta = json.loads((top / SEEDS_DIR / str(best) / "meta.json").read_text())
    seeds_meta["shipped"] = True
    write_json_atomic(top / SEEDS_DIR / str(best) / "meta.json", seeds_meta)
    print(f"{args.setting}: seeds {sorted(runs)} in {top / SEEDS_DIR}; shipped seed {best} ({listing})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
