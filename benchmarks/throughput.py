"""Throughput of the environments (and the controllers' ``predict``) against peers measured in the same run.

    python -m benchmarks.throughput            # full: 7 interleaved rounds per case
    python -m benchmarks.throughput --quick    # a smoke run (fewer steps and rounds)

Every case runs interleaved with its peers, round after round, and the table quotes medians over the
rounds, so the ratios survive a noisy shared machine. Peers: Gymnasium's CartPole-v1 and
MountainCarContinuous-v0 (single env, through ``gym.make``); Gymnasium's ``CartPoleVectorEnv`` and the bare
numpy state update ``x @ Ad.T + u * Bd`` of our 4-state model (vector env, load randomised per sub-env);
simpful's Sugeno evaluation of the same 49-rule system (controllers).

The vector cases start each round from a fresh reset (not timed), so at 1024 and 8192 envs they time
the step itself: the first setpoint switch comes after 200 steps, the first episode end after some 600.
The "steady" case times a second env of the same size after
2500 warm-up steps, over whole time limits (2000 steps a round): the long-run average of a rollout,
with its autoresets: some sub-envs end at an end stop in every step, and the rest reach the time limit
together once per round (the episodes all started at the first reset). CartPole's short episodes are
at steady state from the start. The
autoreset path is also timed on its own ("reset path"): the cost of resetting m sub-envs in one step.
docs/performance.md has the figures.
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

import pneumatic_gym
from pneumatic_gym.plant import discretize

SINGLE_PEERS = ("PneumaticPosition-v0", "CartPole-v1", "MountainCarContinuous-v0")
VECTOR_SIZES = (1, 64, 1024, 8192)
EPISODE_STEPS = 2000  # the vector envs' time limit (the registered one)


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
    rng = np.random.default_rng(0)
    if isinstance(env.action_space, gym.spaces.Discrete):
        actions = list(rng.integers(0, env.action_space.n, 4096).tolist())
    else:
        low, high = env.action_space.low, env.action_space.high
        actions = list(rng.uniform(low, high, (4096,) + env.action_space.shape).astype(np.float32))

    def run() -> float:
        step, reset = env.step, env.reset
        t0 = time.perf_counter()
        for i in range(steps):
            _, _, term, trunc, _ = step(actions[i & 4095])
            if term or trunc:
                reset()
        return steps / (time.perf_counter() - t0)

    return run


def _tracking_actions(n: int, count: int) -> np.ndarray:
    # random actions around zero: the piston wanders and now and then hits an end stop (autoreset)
    return np.random.default_rng(1).uniform(-0.3, 0.3, (count, n, 1)).astype(np.float32)


def _vector_cases(n: int, steps: int, warmup: int = 0) -> dict[str, Callable[[], float]]:
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    ours = pneumatic_gym.PneumaticPositionVectorEnv(num_envs=n, max_episode_steps=EPISODE_STEPS)
    ours.reset(seed=0)
    acts = _tracking_actions(n, 64)
    steady = None
    if warmup:  # a second env stepped until its episodes have ended and desynchronised
        steady = pneumatic_gym.PneumaticPositionVectorEnv(num_envs=n, max_episode_steps=EPISODE_STEPS)
        steady.reset(seed=1)
        for i in range(warmup):
            steady.step(acts[i & 63])
    cart = CartPoleVectorEnv(num_envs=n)
    cart.reset(seed=0)
    cart_acts = np.random.default_rng(2).integers(0, 2, (64, n))
    d = discretize(pneumatic_gym.PlantParams(), ours.dt)
    ad, bd = np.array(d.ad), np.array(d.bd)
    x = np.zeros((n, 4))

    def timed(
        fn: Callable[[int], object], before: Callable[[], object] | None = None, count: int = steps
    ) -> Callable[[], float]:
        def run() -> float:
            if before is not None:  # untimed
                before()
            t0 = time.perf_counter()
            for i in range(count):
                fn(i & 63)
            return count * n / (time.perf_counter() - t0)

        return run

    def bare(i: int) -> None:
        nonlocal x
        x = x @ ad.T + acts[i] * bd

    cases = {
        # each round from a fresh reset: the first steps of an episode, before any setpoint switch
        f"PneumaticPositionVectorEnv[{n}]": timed(lambda i: ours.step(acts[i]), lambda: ours.reset(seed=0)),
        f"CartPoleVectorEnv[{n}]": timed(lambda i: cart.step(cart_acts[i])),
        f"bare numpy update[{n}]": timed(bare),
    }
    if steady is not None:  # a whole time limit per round: exactly one wave of truncations in each
        cases[f"PneumaticPositionVectorEnv[{n}], steady"] = timed(lambda i: steady.step(acts[i]),
                                                                  count=EPISODE_STEPS)  # fmt: skip
    return cases


def _reset_cases(n: int, sizes: tuple[int, ...]) -> dict[str, Callable[[], float]]:
    """Calls/s of the NEXT_STEP autoreset of m sub-envs (the env's own `_reset_rows`, as a step runs it)."""
    env = pneumatic_gym.PneumaticPositionVectorEnv(num_envs=n, max_episode_steps=2000)
    env.reset(seed=0)
    cases: dict[str, Callable[[], float]] = {}
    for m in sizes:
        rows = np.arange(0, n, n // m)[:m]

        def run(rows=rows, calls=20) -> float:
            t0 = time.perf_counter()
            for _ in range(calls):
                env._reset_rows(rows, None)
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
    from pneumatic_gym.nonlinear import SPRING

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
    """Issue 11's speed figures, measured in one run: single env / CartPole-v1, vector env / bare kernel,
    vector env / single env."""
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


def _controller_cases(calls: int) -> dict[str, Callable[[], float]]:
    """Seconds per predict call (returned as calls/s) for the fuzzy controllers and simpful."""
    import controllers

    env = pneumatic_gym.PneumaticPositionEnv()
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(3)
    obs_single = [obs.copy() for _ in range(64)]
    for o in obs_single:
        o[2:4] = rng.uniform([-0.05, -0.5], [0.05, 0.5])
    batch = np.tile(obs, (1024, 1))
    batch[:, 2:4] = rng.uniform([-0.05, -0.5], [0.05, 0.5], (1024, 2))
    cases: dict[str, Callable[[], float]] = {}
    for name, factory in (("anfc", controllers.ANFC), ("afpdc", controllers.AFPDC)):
        single = factory()
        batched = factory()
        batched.predict(batch)

        def run_single(c=single) -> float:
            t0 = time.perf_counter()
            for i in range(calls):
                c.predict(obs_single[i & 63])
            return calls / (time.perf_counter() - t0)

        def run_batch(c=batched) -> float:
            t0 = time.perf_counter()
            for _ in range(max(1, calls // 100)):
                c.predict(batch)
            return max(1, calls // 100) * 1024 / (time.perf_counter() - t0)

        cases[f"{name} predict, single"] = run_single
        cases[f"{name} predict, batched 1024 (per env)"] = run_batch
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a short smoke run")
    parser.add_argument("--rounds", type=int, default=None, help="interleaved rounds per case (default 7)")
    parser.add_argument("--out", type=Path, default=None, help="also write the figures as JSON here")
    parser.add_argument("--no-controllers", action="store_true", help="skip the predict timings")
    parser.add_argument("--no-nonlinear", action="store_true", help="skip the nonlinear plant's cases")
    args = parser.parse_args(argv)
    rounds = args.rounds or (3 if args.quick else 7)
    single_steps = 2000 if args.quick else 20000
    results: dict[str, dict[str, float]] = {}

    print(f"single env through gym.make, steps/s (median of {rounds} interleaved rounds)")
    single = _rounds({env_id: _single_case(env_id, single_steps) for env_id in SINGLE_PEERS}, rounds)
    ours = single["PneumaticPosition-v0"]
    for env_id, rate in single.items():
        print(f"  {env_id:28s} {rate:12,.0f}   ours / this = {ours / rate:5.2f}")
    results["single"] = single

    print("\nvector envs, env-steps/s (load randomised per sub-env)")
    results["vector"] = {}
    for n in VECTOR_SIZES:
        # at least 60 steps a round in the full run (20 in a quick one): long enough to time
        steps = max(20 if args.quick else 60, (200_000 if not args.quick else 20_000) // (n * 4))
        warmup = 2500 if n >= 1024 else 0  # past the first wave of time limits (step 2000)
        vec = _rounds(_vector_cases(n, steps, warmup), rounds)
        mine = vec[f"PneumaticPositionVectorEnv[{n}]"]
        for name, rate in vec.items():
            ratio = "" if name.endswith(", steady") else f"   ours / this = {mine / rate:5.2f}"
            print(f"  {name:40s} {rate:14,.0f}{ratio}")
        if warmup:
            ratio = vec[f"PneumaticPositionVectorEnv[{n}], steady"] / vec[f"CartPoleVectorEnv[{n}]"]
            print(f"  {'steady / CartPoleVectorEnv':40s} {ratio:14.2f}   (after {warmup} warm-up steps)")
        results["vector"].update(vec)

    print(f"\nreset path of the vector env (8192 envs), microseconds per call (median of {rounds})")
    resets = _rounds(_reset_cases(8192, (1, 8)), rounds)
    for name, rate in resets.items():
        print(f"  {name:40s} {1e6 / rate:10.1f} us")
    results["reset_us"] = {k: 1e6 / v for k, v in resets.items()}

    if not args.no_nonlinear:
        results["nonlinear"] = _nonlinear_report(
            3000 if args.quick else 30000, 1024 if args.quick else 8192, 200 if args.quick else 2000,
            500 if args.quick else 2500, rounds,
        )

    if not args.no_controllers:
        print("\ncontroller predict, microseconds per call (per env when batched)")
        ctrl = _rounds(_controller_cases(2000 if args.quick else 20000), rounds)
        for name, rate in ctrl.items():
            print(f"  {name:40s} {1e6 / rate:10.3f} us")
        results["controllers_us"] = {k: 1e6 / v for k, v in ctrl.items()}

    if args.out is not None:
        from pneumatic_gym.evaluation.io import write_json_atomic

        write_json_atomic(args.out, results)
        print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
