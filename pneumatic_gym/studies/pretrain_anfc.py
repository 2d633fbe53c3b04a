"""Pre-train the (tuned) ANFC online on random steps and save it as ``anfc-pretrained``.

    pneumatic-gym pretrain-anfc                       # 192 s on tuning seed 10000 (~1 s): anfc_pretrained.npz
    pneumatic-gym pretrain-anfc --write-package       # the same, as the package's anfc-pretrained weights
    pneumatic-gym pretrain-anfc --seconds 600 --out anfc_600s.npz

The ANFC learns from its experience; scored from zero weights on 10-20 s episodes it has little time
to. This gives it experience first, on episodes the scoring never sees: one run of ``--seconds`` of the
``random-steps`` task (random setpoint steps, training loads drawn and changed at random) on the first
of the reserved tuning seeds (`pneumatic_gym.evaluation.scenarios.TUNING_SEEDS`), with the tuned
parameters of ``controllers/tuned_params.json`` and learning on (eqs. 7-8), exactly as the harness runs
the ANFC. The learned rule weights become the controller's *initial* weights: in the benchmark
(``anfc-pretrained``) every episode starts from them and keeps learning. The default, 192 s, is the
learning time the paper's Fig. 6 gives its ANFC before the comparison.

Writes the controller (``ANFC.save``, ``.npz``) and a sibling ``.json`` with the command, seed,
duration, parameters and the IAE over the first and last 20 s of the pre-training run.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from pneumatic_gym.envs.pneumatic_position import PneumaticPositionEnv
from pneumatic_gym.evaluation.io import write_json_atomic
from pneumatic_gym.evaluation.metrics import iae
from pneumatic_gym.evaluation.runner import make_env_kwargs
from pneumatic_gym.evaluation.scenarios import TUNING_SEEDS, get_scenario
from pneumatic_gym.studies.registry import PRETRAINED_ANFC, load_overrides, make_controller


def pretrain(
    seconds: float, seed: int = TUNING_SEEDS[0], params: str = "tuned"
) -> tuple[Any, dict[str, Any]]:
    """Run the ANFC (learning) for ``seconds`` of the random-steps task; returns it and a summary.

    The returned controller's initial weights are the learned ones (``forget()`` returns to them).
    """
    from controllers import ANFC

    if not (np.isfinite(seconds) and seconds > 0.0):
        raise ValueError(f"seconds must be a positive duration, got {seconds!r}")
    if int(seed) not in TUNING_SEEDS:
        raise ValueError(f"seed must be a tuning seed ({TUNING_SEEDS[0]}..{TUNING_SEEDS[-1]}), got {seed!r}")
    scenario = replace(get_scenario("random-steps"), duration=float(seconds), seeds=(int(seed),))
    anfc = make_controller("anfc", dt=scenario.dt, overrides=load_overrides(params), tuned=False)
    anfc.learning = True
    anfc.forget()  # from zero weights, as the harness starts it
    env = PneumaticPositionEnv(**make_env_kwargs(scenario, anfc))
    obs, info = env.reset(seed=int(seed), options=scenario.reset_options or None)
    errors = [info["setpoint"] - info["position"]]
    state = None
    for _ in range(scenario.num_steps):
        action, state = anfc.predict(obs, state=state, deterministic=True)
        obs, _, terminated, _, info = env.step(np.asarray(action, dtype=np.float32).reshape(1))
        errors.append(info["setpoint"] - info["position"])
        if terminated:
            raise RuntimeError(f"the ANFC hit an end stop during pre-training at t = {info['time']:.2f} s")
    err = np.asarray(errors)
    t = np.arange(err.size) * scenario.dt
    window = min(20.0, 0.5 * seconds)
    first, last = t <= window, t >= t[-1] - window
    learned = ANFC(**{**anfc.config(), "learning": True}, weights=anfc.weights)
    summary = {
        "seed": int(seed),
        "seconds": float(seconds),
        "task": "random-steps env kwargs (RandomSteps, training loads with random changes), one run",
        "params": anfc.config(),
        "iae_first_window_m_s": iae(t[first], err[first]),
        "iae_last_window_m_s": iae(t[last] - t[last][0], err[last]),
        "window_s": window,
        "weights_abs_max": float(np.abs(learned.weights).max()),
    }
    return learned, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=192.0, help="pre-training time (s), default 192")
    parser.add_argument("--seed", type=int, default=TUNING_SEEDS[0], help="a tuning seed (default 10000)")
    parser.add_argument("--params", default="tuned", help="tuned (default), defaults, or a JSON file")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"weights file (default: {PRETRAINED_ANFC.name} in the working directory)")
    parser.add_argument("--write-package", action="store_true",
                        help="write the package's own anfc-pretrained weights (what the benchmark scores)")
    args = parser.parse_args(argv)
    if args.write_package and args.out is not None:
        parser.error("--write-package writes the package's weights: give it or --out, not both")
    args.out = PRETRAINED_ANFC if args.write_package else args.out or Path(PRETRAINED_ANFC.name)
    if not (np.isfinite(args.seconds) and args.seconds > 0.0):
        parser.error(f"--seconds must be a positive duration, got {args.seconds}")
    if args.seed not in TUNING_SEEDS:
        parser.error(f"--seed must be a tuning seed ({TUNING_SEEDS[0]}..{TUNING_SEEDS[-1]}), "
                     "not a scoring one")  # fmt: skip
    learned, summary = pretrain(args.seconds, args.seed, args.params)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    learned.save(args.out)
    command = "python -m benchmarks.pretrain_anfc " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    write_json_atomic(args.out.with_suffix(".json"), {"command": command.strip(), **summary})
    first, last, window = summary["iae_first_window_m_s"], summary["iae_last_window_m_s"], summary["window_s"]
    print(f"pre-trained {args.seconds:g} s on seed {args.seed}: IAE {first:.4f} m s over the first "
          f"{window:g} s, {last:.4f} over the last")  # fmt: skip
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
