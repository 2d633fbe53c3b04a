"""Throughput of the environments (and the controllers' ``predict``) against peers measured in the same run.

    pneumatic-gym throughput            # full: 3 interleaved rounds per case
    pneumatic-gym throughput --quick    # a smoke run (fewer steps, smaller batches)
    pneumatic-gym throughput --controllers-only   # only the controllers' predict timings

Every case runs interleaved with its peers, round after round, and the table quotes medians over the
rounds, so the ratios survive a noisy shared machine. The cases are those the speed targets name:

* single env: each env through ``gym.make`` (its wrappers included), 30,000 steps of pre-sampled
  ``action_space.sample()`` actions, resetting when an episode ends; peers CartPole-v1 and
  MountainCarContinuous-v0 the same way;
* long run: ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``,
  ``reset(seed=0)``, 2,500 warm-up steps, then 2,000 timed steps (a whole time limit: its wave of
  truncations included) of pre-sampled ``action_space.sample()`` actions, against CartPoleVectorEnv the
  same way (the same timed loop: only ``step(a)``); the episodes ended per step are counted over the
  next 2,000 steps, untimed (counting them inside the timed loop would add a cost the peer's loop does
  not have);
* between resets: the same env, reset (not timed) before each round, then 60 timed steps (only
  ``step(a)``; before any setpoint switch, load change or time limit: the episodes ended in the same
  steps are counted on a second, untimed pass), against the bare compiled
  plant update (`bare_plant_update`: the linear plant's kernel over the batch with per-sub-env
  coefficients, nothing else) and CartPoleVectorEnv;
* the autoreset path on its own: the cost of resetting m sub-envs in one step;
* the controllers' ``predict`` (`_controller_cases`): the ANFC, AFPDC, FuzzyPD, PID and oracle single
  and batched at 1024, the MPC single, simpful and scikit-fuzzy single (where installed).

docs/performance.md has the env figures, docs/reproduction-controllers.md the controllers'.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
from numba import njit

import pneumatic_gym
from pneumatic_gym.kernels import KERNEL_OPTIONS
from pneumatic_gym.kernels.linear import plant_step

SINGLE_PEERS = ("PneumaticPosition-v0", "CartPole-v1", "MountainCarContinuous-v0")
VECTOR_PEER = "CartPole-v1"  # its vector entry point is CartPoleVectorEnv
OURS = "PneumaticPosition-v0"
STEP_SIZES = (1, 64, 1024, 8192)
LONG_SIZES = (1024, 8192)
WARMUP, TIMED, FIRST_STEPS = 2500, 2000, 60


def _rounds(cases: dict[str, Callable[[], float]], rounds: int) -> dict[str, float]:
    """Run each case once per round, interleaved; return the median of each case's rate."""
    rates: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):
        for name, case in cases.items():
            rates[name].append(case())
    return {name: statistics.median(r) for name, r in rates.items()}


def _single_case(env_id: str, steps: int, **kwargs: object) -> Callable[[], float]:
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]

    def run() -> float:
        step, reset = env.step, env.reset
        t0 = time.perf_counter()
        for a in actions:
            _, _, term, trunc, _ = step(a)
            if term or trunc:
                reset()
        return steps / (time.perf_counter() - t0)

    return run


@njit(**KERNEL_OPTIONS)
def bare_plant_update(z, c, pc, actions, vmax):  # type: ignore[no-untyped-def]
    """The linear plant's kernel over the batch (`kernels.linear.plant_step`), nothing else: the physical
    limit of the env's step. It reads the env's own tables (field-major, `pneumatic_gym.kernels`) and is
    compiled as the env kernels are (`KERNEL_OPTIONS`: the noalias pipeline, no NRT), so that it gets the
    same compiler help (LLVM vectorises it as it does the env's main pass) and the comparison is
    honest."""
    for i in range(actions.shape[0]):
        plant_step(z, c, pc, i, float(actions[i]) * vmax)


def _vector(env_id: str, n: int) -> gym.vector.VectorEnv:
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")


def _long_cases(n: int, warmup: int, timed: int, ends: dict[str, float]) -> dict[str, Callable[[], float]]:
    """The long run of ours and CartPoleVectorEnv; ``ends`` receives our episodes ended per step."""
    cases: dict[str, Callable[[], float]] = {}
    for env_id in (OURS, VECTOR_PEER):
        env = _vector(env_id, n)
        env.reset(seed=0)
        env.action_space.seed(0)
        actions = [env.action_space.sample() for _ in range(timed)]
        for i in range(warmup):
            env.step(actions[i % timed])

        def run(env=env, actions=actions, env_id=env_id) -> float:
            step = env.step
            t0 = time.perf_counter()
            for a in actions:  # the same loop for both envs: nothing but the steps is timed
                step(a)
            rate = timed * n / (time.perf_counter() - t0)
            if env_id == OURS:  # the ends, counted over the next time limit (the same phase), untimed
                ended = 0
                for a in actions:
                    _, _, term, trunc, _ = step(a)
                    ended += int(term.sum() + trunc.sum())
                ends[f"long run[{n}]"] = ended / timed
            return rate

        cases[f"{env_id.split('-')[0]}, long run[{n}]"] = run
    return cases


def _first_steps_cases(n: int, steps: int, ends: dict[str, float]) -> dict[str, Callable[[], float]]:
    """Ours from a fresh reset (not timed), CartPoleVectorEnv, and the bare compiled plant update."""
    ours = _vector(OURS, n)
    ours.reset(seed=0)
    ours.action_space.seed(0)
    actions = [ours.action_space.sample() for _ in range(steps)]
    cart = _vector(VECTOR_PEER, n)
    cart.reset(seed=0)
    cart.action_space.seed(0)
    cart_actions = [cart.action_space.sample() for _ in range(steps)]
    u = ours.unwrapped
    z, c, pc = u._z.copy(), u._c.copy(), u._pc
    flat = [a.reshape(n) for a in actions]
    vmax = u.params.max_voltage
    bare_plant_update(z, c, pc, flat[0], vmax)

    def run_ours() -> float:
        step = ours.step
        ours.reset(seed=0)
        t0 = time.perf_counter()
        for a in actions:  # as for CartPoleVectorEnv: nothing but the steps is timed
            step(a)
        rate = steps * n / (time.perf_counter() - t0)
        ours.reset(seed=0)  # the same steps again, untimed, to count the episodes ended in them
        ended = 0
        for a in actions:
            _, _, term, trunc, _ = step(a)
            ended += int(term.sum() + trunc.sum())
        ends[f"between resets[{n}]"] = ended / steps
        return rate

    def run_cart() -> float:
        t0 = time.perf_counter()
        for a in cart_actions:
            cart.step(a)
        return steps * n / (time.perf_counter() - t0)

    def run_bare() -> float:
        t0 = time.perf_counter()
        for a in flat:
            bare_plant_update(z, c, pc, a, vmax)
        return steps * n / (time.perf_counter() - t0)

    return {f"PneumaticPosition, between resets[{n}]": run_ours, f"CartPole[{n}]": run_cart,
            f"bare compiled plant update[{n}]": run_bare}  # fmt: skip


def _reset_cases(n: int, sizes: tuple[int, ...]) -> dict[str, Callable[[], float]]:
    """Calls/s of the autoreset of m sub-envs (the env's own `_reset_rows`, as a step runs it)."""
    env = pneumatic_gym.PneumaticPositionVectorEnv(num_envs=n, max_episode_steps=2000)
    env.reset(seed=0)
    cases: dict[str, Callable[[], float]] = {}
    for m in sizes:
        rows = np.arange(0, n, n // m, dtype=np.int64)[:m]

        def run(rows=rows, calls=20) -> float:
            out = env._outputs()
            t0 = time.perf_counter()
            for _ in range(calls):
                env._reset_rows(rows, None, out)
            return calls / (time.perf_counter() - t0)

        cases[f"reset {m} sub-env(s) in one step"] = run
    return cases


NONLINEAR_VALVES = {"project valve": 2.17e-9, "MPYE-5-1/8 LF (350 l/min)": 1.38e-8}
"""Valves of the nonlinear single-env cases: sonic conductance (m^3/(s Pa)); docs/nonlinear.md."""


def _nonlinear_single_cases(steps: int) -> dict[str, Callable[[], float]]:
    """The nonlinear env through ``gym.make`` at the project's valve and a larger one, beside CartPole-v1
    (`_single_case`: pre-sampled uniform actions, resets included)."""
    cases = {"CartPole-v1": _single_case("CartPole-v1", steps)}
    for name, conductance in NONLINEAR_VALVES.items():
        params = pneumatic_gym.NonlinearParams(sonic_conductance=conductance)
        cases[f"PneumaticPositionNonlinear-v0, {name}"] = _single_case("PneumaticPositionNonlinear-v0", steps,
                                                                       params=params)  # fmt: skip
    return cases


def _nonlinear_vector_cases(n: int, steps: int, warmup: int) -> dict[str, Callable[[], float]]:
    """The native nonlinear vector env over a long run (after ``warmup`` steps: autoresets and time limits
    included, ``action_space.sample()`` actions) and the bare compiled integration kernel of the same
    substeps over the same batch (no env bookkeeping)."""
    from pneumatic_gym.kernels.nonlinear import PC_SUBSTEPS, integrate, rest_states
    from pneumatic_gym.plants.nonlinear import SPRING

    env = gym.make_vec("PneumaticPositionNonlinear-v0", num_envs=n, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = np.stack([env.action_space.sample() for _ in range(64)])
    for i in range(warmup):
        env.step(actions[i & 63])
    inner = env.unwrapped
    substeps = int(inner._pc[PC_SUBSTEPS])
    params = inner.config.params
    rows = np.tile(params.row, (n, 1))
    rows[:, SPRING] = inner.spring_constants  # each sub-env's spring
    states = rest_states(params, n)
    volts = actions[..., 0].astype(float) * params.max_voltage
    integrate(rows, states, volts[0], inner.dt, substeps)  # compiled before timing

    def run_env() -> float:
        step = env.step
        t0 = time.perf_counter()
        for i in range(steps):
            step(actions[i & 63])
        return steps * n / (time.perf_counter() - t0)

    def run_bare() -> float:
        dt = inner.dt
        t0 = time.perf_counter()
        for i in range(steps):
            integrate(rows, states, volts[i & 63], dt, substeps)
        return steps * n / (time.perf_counter() - t0)

    return {f"PneumaticPositionNonlinearVectorEnv[{n}], long run": run_env,
            f"bare compiled integration kernel[{n}] ({substeps} substeps)": run_bare}  # fmt: skip


def _nonlinear_report(single_steps: int, n: int, vector_steps: int, warmup: int, rounds: int) -> dict:
    """The nonlinear plant's speed figures, measured in one run: single env / CartPole-v1, vector env /
    bare kernel, vector env / single env."""
    print(f"\nnonlinear plant: single env through gym.make, steps/s (median of {rounds} interleaved rounds)")
    single = _rounds(_nonlinear_single_cases(single_steps), rounds)
    cart = single["CartPole-v1"]
    for name, rate in single.items():
        print(f"  {name:58s} {rate:12,.0f}   this / CartPole-v1 = {rate / cart:5.2f}")
    print(f"nonlinear plant: vector env at {n}, env-steps/s (median of {rounds} rounds, after {warmup} "
          "warm-up steps)")
    vec = _rounds(_nonlinear_vector_cases(n, vector_steps, warmup), rounds)
    env_rate, bare_rate = vec.values()
    for name, rate in vec.items():
        print(f"  {name:58s} {rate:12,.0f}")
    ours = single["PneumaticPositionNonlinear-v0, project valve"]
    print(f"  {'vector env / bare kernel':58s} {env_rate / bare_rate:12.2f}")
    print(f"  {'vector env / single env':58s} {env_rate / ours:12.2f}")
    return {"single": single, "vector": vec, "vector_over_bare": env_rate / bare_rate,
            "vector_over_single": env_rate / ours, "single_over_cartpole": ours / cart}  # fmt: skip


CONTROLLERS_TIMED: dict[str, bool] = {"anfc": True, "afpdc": True, "fuzzy-pd": True, "pid": True,
                                      "oracle": True, "mpc": False}  # fmt: skip
"""Controller ids of the predict timings (as `controllers.make_controller` builds them, the leaderboard's
tuned parameters) -> whether they are also timed batched at 1024."""


def _perturbed_observations(obs: np.ndarray, rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray]:
    """64 single observations and a batch of 1024, each ``obs`` with its error and error change (columns
    2 and 3) drawn uniformly from +-0.05 m and +-0.5 m/s."""
    singles = [obs.copy() for _ in range(64)]
    for o in singles:
        o[2:4] = rng.uniform([-0.05, -0.5], [0.05, 0.5])
    batch = np.tile(obs, (1024, 1))
    batch[:, 2:4] = rng.uniform([-0.05, -0.5], [0.05, 0.5], (1024, 2))
    return singles, batch


def _episode_observations(controller: object, env: gym.Env) -> list[np.ndarray]:
    """The observations of one whole episode (to its time limit) of ``controller`` on ``env``
    (``reset(seed=0)``)."""
    obs, _ = env.reset(seed=0)
    seen, done = [], False
    while not done:
        seen.append(obs.copy())
        action, _ = controller.predict(obs)
        obs, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    return seen


def _controller_cases(calls: int, qp_share: dict[str, float]) -> dict[str, Callable[[], float]]:
    """Calls/s (per env when batched) of ``predict`` for the controllers of `CONTROLLERS_TIMED`, simpful
    and scikit-fuzzy.

    Each controller sees observations of ``gym.make(OURS, ...)`` with what it asks for (its
    ``env_requirements``: the oracle's pressures and load, the MPC's load). All but the MPC: the env's
    first observation with random error and error change (`_perturbed_observations`; the model-based
    oracle reads the position, setpoint, pressures and load, so its inputs stay at the first
    observation's), single and batched at 1024. The MPC, whose cost depends on whether a step needs a
    QP: single, on the observations of one whole episode of its own (2000 steps: setpoint steps and a
    load change; ``qp_share`` receives the share of its calls that solved a QP), replayed after a
    ``reset`` each round, so each round makes the same calls."""
    import controllers
    from pneumatic_gym.evaluation.protocol import env_requirements

    ids, skipped = controllers.registry.available_controllers(CONTROLLERS_TIMED)
    for cid, why in skipped.items():
        print(f"  (skipping {cid}: {why})")
    rng = np.random.default_rng(3)
    cases: dict[str, Callable[[], float]] = {}
    for cid in ids:
        batched = CONTROLLERS_TIMED[cid]
        single = controllers.make_controller(cid)
        env = gym.make(OURS, **env_requirements(single))
        if not batched:
            replay = _episode_observations(controllers.make_controller(cid), env)

            def run_replay(c=single, replay=replay, cid=cid) -> float:
                c.reset()
                solved = c.qp_solves
                t0 = time.perf_counter()
                for o in replay:
                    c.predict(o)
                rate = len(replay) / (time.perf_counter() - t0)
                qp_share[cid] = (c.qp_solves - solved) / len(replay)
                return rate

            run_replay()  # every design of the episode's springs made (and cached) before timing
            cases[f"{cid} predict, single (an episode replayed)"] = run_replay
            continue
        obs_single, batch = _perturbed_observations(env.reset(seed=0)[0], rng)
        batched_c = controllers.make_controller(cid)
        batched_c.predict(batch)
        single.predict(obs_single[0])

        def run_single(c=single, obs_single=obs_single) -> float:
            t0 = time.perf_counter()
            for i in range(calls):
                c.predict(obs_single[i & 63])
            return calls / (time.perf_counter() - t0)

        def run_batch(c=batched_c, batch=batch) -> float:
            t0 = time.perf_counter()
            for _ in range(max(1, calls // 100)):
                c.predict(batch)
            return max(1, calls // 100) * 1024 / (time.perf_counter() - t0)

        cases[f"{cid} predict, single"] = run_single
        cases[f"{cid} predict, batched 1024 (per env)"] = run_batch
    simpful_case = _simpful_case(max(1, calls // 50))
    if simpful_case is not None:
        cases["simpful 49-rule Sugeno, single"] = simpful_case
    skfuzzy_case = _skfuzzy_case(max(1, calls // 1000))
    if skfuzzy_case is not None:
        cases["scikit-fuzzy 49-rule system, single"] = skfuzzy_case
    return cases


def _skfuzzy_case(calls: int) -> Callable[[], float] | None:
    """scikit-fuzzy's control API on Table I (Mamdani; the output sets are narrow triangles at the
    singleton positions, so the centroid is the weighted average of eq. 6 up to the triangles' width)."""
    try:
        import skfuzzy
        from skfuzzy import control as ctrl
    except ImportError:
        return None
    from controllers.fuzzy import DEFAULT_SINGLETONS, INPUT_LABELS, OUTPUT_LABELS, PEAKS, RULES

    universe = np.linspace(-1.0, 1.0, 201)
    width = PEAKS[1] - PEAKS[0]
    e, de = ctrl.Antecedent(universe, "e"), ctrl.Antecedent(universe, "de")
    u = ctrl.Consequent(universe, "u")
    for var in (e, de):
        for label, peak in zip(INPUT_LABELS, PEAKS, strict=True):
            var[label] = skfuzzy.trimf(universe, [peak - width, peak, peak + width])
    for label in OUTPUT_LABELS:
        c = float(DEFAULT_SINGLETONS[label])
        u[label] = skfuzzy.trimf(universe, [c - 0.02, c, c + 0.02])
    rules = [ctrl.Rule(e[ei] & de[dj], u[RULES[i][j]])
             for i, ei in enumerate(INPUT_LABELS) for j, dj in enumerate(INPUT_LABELS)]  # fmt: skip
    sim = ctrl.ControlSystemSimulation(ctrl.ControlSystem(rules), cache=False)
    points = np.random.default_rng(5).uniform(-0.9, 0.9, (64, 2))

    def run() -> float:
        t0 = time.perf_counter()
        for i in range(calls):
            sim.input["e"], sim.input["de"] = float(points[i & 63, 0]), float(points[i & 63, 1])
            sim.compute()
        return calls / (time.perf_counter() - t0)

    return run


def _simpful_case(calls: int) -> Callable[[], float] | None:
    try:
        import simpful as sf
    except ImportError:
        return None
    from controllers.fuzzy import DEFAULT_SINGLETONS, INPUT_LABELS, OUTPUT_LABELS, PEAKS, RULES

    fs = sf.FuzzySystem(show_banner=False)
    width = PEAKS[1] - PEAKS[0]
    for var in ("e", "de"):
        sets = []
        for label, peak in zip(INPUT_LABELS, PEAKS, strict=True):
            sets.append(sf.TriangleFuzzySet(peak - width, peak, peak + width, term=label))
        fs.add_linguistic_variable(var, sf.LinguisticVariable(sets, universe_of_discourse=[-1, 1]))
    for label in OUTPUT_LABELS:
        fs.set_crisp_output_value(label, float(DEFAULT_SINGLETONS[label]))
    fs.add_rules([f"IF (e IS {ei}) AND (de IS {dj}) THEN (u IS {RULES[i][j]})"
                  for i, ei in enumerate(INPUT_LABELS) for j, dj in enumerate(INPUT_LABELS)])  # fmt: skip
    points = np.random.default_rng(4).uniform(-0.9, 0.9, (64, 2))

    def run() -> float:
        t0 = time.perf_counter()
        for i in range(calls):
            fs.set_variable("e", float(points[i & 63, 0]), verbose=False)
            fs.set_variable("de", float(points[i & 63, 1]), verbose=False)
            fs.Sugeno_inference(["u"])
        return calls / (time.perf_counter() - t0)

    return run


def _env_report(args: argparse.Namespace, rounds: int, results: dict) -> None:
    """The env, kernel, reset and nonlinear sections (all but the controllers'), printed and stored in
    ``results``."""
    single_steps = 3000 if args.quick else 30_000
    step_sizes = (1, 64) if args.quick else STEP_SIZES
    long_sizes = (64,) if args.quick else LONG_SIZES
    warmup, timed = (250, 200) if args.quick else (WARMUP, TIMED)

    print(f"single env through gym.make, steps/s (median of {rounds} interleaved rounds)")
    single = _rounds({env_id: _single_case(env_id, single_steps) for env_id in SINGLE_PEERS}, rounds)
    ours = single[OURS]
    for env_id, rate in single.items():
        print(f"  {env_id:44s} {rate:14,.0f}   ours / this = {ours / rate:5.2f}")
    results["single"] = single

    ends: dict[str, float] = {}
    print("\nvector envs through gym.make_vec (vector_entry_point), env-steps/s; action_space.sample()")
    results["vector"] = {}
    for n in long_sizes:
        vec = _rounds(_long_cases(n, warmup, timed, ends), rounds)
        mine, cart = vec[f"PneumaticPosition, long run[{n}]"], vec[f"CartPole, long run[{n}]"]
        for name, rate in vec.items():
            print(f"  {name:44s} {rate:14,.0f}")
        print(f"  {'long run: ours / CartPoleVectorEnv':44s} {mine / cart:14.2f}   "
              f"({ends[f'long run[{n}]']:.2f} episodes ended per step)")  # fmt: skip
        results["vector"].update(vec)
    for n in step_sizes:
        steps = min(FIRST_STEPS, 20) if args.quick else FIRST_STEPS
        vec = _rounds(_first_steps_cases(n, steps, ends), rounds)
        mine = vec[f"PneumaticPosition, between resets[{n}]"]
        for name, rate in vec.items():
            print(f"  {name:44s} {rate:14,.0f}   ours / this = {mine / rate:5.2f}")
        bare = vec[f"bare compiled plant update[{n}]"]
        print(f"  {'between resets: bare update / ours':44s} {bare / mine:14.2f}   (target: "
              f"at most 1.5; {ends[f'between resets[{n}]']:.2f} episodes ended per step)")  # fmt: skip
        results["vector"].update(vec)
        results.setdefault("between_resets_bare_over_ours", {})[str(n)] = bare / mine
    results["episodes_ended_per_step"] = ends

    print(f"\nreset path of the vector env (8192 envs), microseconds per call (median of {rounds})")
    resets = _rounds(_reset_cases(8192, (1, 8)), rounds)
    for name, rate in resets.items():
        print(f"  {name:44s} {1e6 / rate:10.1f} us")
    results["reset_us"] = {k: 1e6 / v for k, v in resets.items()}

    if not args.no_nonlinear:
        results["nonlinear"] = _nonlinear_report(
            3000 if args.quick else 30000, 1024 if args.quick else 8192, 200 if args.quick else 2000,
            500 if args.quick else 2500, rounds,
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a short smoke run")
    parser.add_argument("--rounds", type=int, default=None, help="interleaved rounds per case (default 3)")
    parser.add_argument("--out", type=Path, default=None, help="also write the figures as JSON here")
    only = parser.add_mutually_exclusive_group()
    only.add_argument("--no-controllers", action="store_true", help="skip the predict timings")
    only.add_argument("--controllers-only", action="store_true",
                      help="only the predict timings (no env, kernel or nonlinear cases)")
    parser.add_argument("--no-nonlinear", action="store_true", help="skip the nonlinear plant's cases")
    args = parser.parse_args(argv)
    rounds = args.rounds or 3
    results: dict[str, dict[str, float]] = {}
    if not args.controllers_only:
        _env_report(args, rounds, results)
    if not args.no_controllers:
        print(f"\ncontroller predict, microseconds per call (per env when batched; median of {rounds} "
              "interleaved rounds)")
        qp_share: dict[str, float] = {}
        ctrl = _rounds(_controller_cases(2000 if args.quick else 20000, qp_share), rounds)
        for name, rate in ctrl.items():
            print(f"  {name:48s} {1e6 / rate:10.3f} us")
        for cid, share in qp_share.items():
            print(f"  ({cid}: {share:.1%} of the replayed calls solved a QP)")
        results["controllers_us"] = {k: 1e6 / v for k, v in ctrl.items()}
        results["controllers_qp_share"] = qp_share

    if args.out is not None:
        from pneumatic_gym.evaluation.io import write_json_atomic

        write_json_atomic(args.out, results)
        print(f"\nwrote {args.out}")
    return 0



if __name__ == "__main__":
    sys.exit(main())
