"""The compiled kernels: the same numbers as plain Python (NUMBA_DISABLE_JIT=1); the plant plug-in point."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from reference_trajectories import FIXTURE

from pneumatic_gym import LoadContext, PneumaticPositionEnv, PneumaticPositionVectorEnv
from pneumatic_gym.kernels import NOALIAS, PlantModel, env_kernels
from pneumatic_gym.kernels.linear import LINEAR
from pneumatic_gym.studies.startup import MAKE_AND_STEP

ROOT = Path(__file__).resolve().parent.parent

# small cases of the fixture that between them reach every branch of the kernels: noise, dead band,
# pressures, invalid-pressure termination, an asymmetric cylinder, load changes, reset options, a
# profile evaluated per step, a long setpoint table, SAME_STEP autoresets, time limits of 1 and 300
PLAIN_PYTHON_RUNS = (
    "single-noise-limit300", "vector-noise-limit300", "vector-deadband-limitNone",
    "single-asymmetric-limit300", "vector-asymmetric-limit1", "vector-load_changes-limit300",
    "single-option_change-limitNone", "vector-initial_state-limit300", "vector-sine-limit300",
    "vector-square_wave-limit300", "vector_same_step-load_changes-limit60", "vector-test_split-limitNone",
)  # fmt: skip

_SCRIPT = """
import json, sys
import numpy as np
import numba
from pneumatic_gym.kernels import env_kernels
from pneumatic_gym.kernels.linear import LINEAR
from reference_trajectories import configurations
assert numba.config.DISABLE_JIT and not hasattr(env_kernels(LINEAR).vector_step, "py_func")
runs = dict(configurations())
arrays = {}
for name in json.loads(sys.argv[1]):
    for key, value in runs[name]().items():
        arrays[name + "/" + key] = value
np.savez(sys.argv[2], **arrays)
"""


def test_kernels_as_plain_python_give_the_fixture_bit_for_bit(tmp_path) -> None:
    """One source, checked both ways: the fixture test runs the compiled kernels, this one plain Python."""
    out = tmp_path / "plain.npz"
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])}
    subprocess.run([sys.executable, "-c", _SCRIPT, json.dumps(PLAIN_PYTHON_RUNS), str(out)], env=env,
                   check=True, cwd=ROOT, timeout=600)  # fmt: skip
    with np.load(out) as got, np.load(FIXTURE) as want:
        assert {k.split("/")[0] for k in got.files} == set(PLAIN_PYTHON_RUNS)
        for key in got.files:
            assert got[key].dtype == want[key].dtype, key
            np.testing.assert_array_equal(got[key], want[key], err_msg=key, strict=True)


# -- the plug-in point: a second plant is one more kernel, not a second env ----------------------------


@njit(inline="always")
def _toy_step(z, c, pc, i, u):  # type: ignore[no-untyped-def]
    z[0, i] = z[0, i] + c[0, i] * u  # a pure integrator with a per-sub-env gain


@njit(inline="always")
def _toy_observe(z, c, pc, i):  # type: ignore[no-untyped-def]
    return pc[0], pc[1], z[0, i] < 0.05


@njit(inline="always")
def _toy_load_change(z, c, pc, i, before, after):  # type: ignore[no-untyped-def]
    c[0, i] = c[1, i]


@njit(inline="always")
def _toy_reset(z, c, pc, i, before, after, init):  # type: ignore[no-untyped-def]
    c[0, i] = 1e-7 * before  # gain from the spring constant: m per V and step
    c[1, i] = 1e-7 * after
    z[0, i] = init[0]


TOY = PlantModel(
    name="toy_integrator", n_state=1, n_coef=2,
    functions={"plant_step": _toy_step, "plant_observe": _toy_observe,
               "plant_load_change": _toy_load_change, "plant_reset": _toy_reset},
    constants=lambda config: np.array([config.params.p_p0, config.params.p_n0]),
    initial_state=lambda config, episode: (episode.motion[0],), sources=(__file__,),
)  # fmt: skip


class _ToyVectorEnv(PneumaticPositionVectorEnv):
    _plant = TOY


class _ToySingleEnv(PneumaticPositionEnv):
    _plant = TOY


def test_a_second_plant_plugs_into_the_same_env_kernels() -> None:
    """A toy plant steps through both envs' kernels; the linear env's kernels are not touched."""
    toy, linear = env_kernels(TOY), env_kernels(LINEAR)
    assert toy.vector_step is not linear.vector_step
    assert toy.vector_step.__name__ != linear.vector_step.__name__  # cached under names of their own
    kwargs = {"observe_pressures": True, "load": LoadContext(change_probability=0.0)}
    env = _ToyVectorEnv(3, max_episode_steps=50, **kwargs)
    single = _ToySingleEnv(**kwargs)
    env.reset(seed=4)
    single.reset(seed=6)  # = sub-env 2 of the batch
    springs = env.spring_constants
    x = np.zeros(3)
    for t in range(40):
        a = np.full((3, 1), 0.5 if t < 20 else -0.2, dtype=np.float32)
        obs, _, term, _, info = env.step(a)
        so, _, sterm, _, sinfo = single.step(a[2])
        x = x + 1e-7 * springs * (a[:, 0].astype(float) * env.params.max_voltage)
        np.testing.assert_allclose(info["position"], x, rtol=1e-12)
        np.testing.assert_array_equal(obs[:, 4], np.float32(env.params.p_p0))
        np.testing.assert_array_equal(info["pressure_valid"], x < 0.05)
        assert sinfo["position"] == info["position"][2] and bool(sterm) == bool(term[2])
    lin = PneumaticPositionVectorEnv(3, max_episode_steps=50)
    lin.reset(seed=4)
    assert lin.step(np.full((3, 1), 0.5, dtype=np.float32))[4]["position"][0] != 1e-7 * springs[0] * 5.0


_STARTUP_SCRIPT = MAKE_AND_STEP + """
import sys
deferred = "scipy.linalg" not in sys.modules
import numba.np.arraymath
from numba import njit
have_blas = numba.np.arraymath._HAVE_BLAS
@njit
def dot(a, b, x):
    return a @ b, np.dot(x, x)
a = np.arange(6.0).reshape(2, 3)
m, v = dot(a, a.T.copy(), a[0].copy())
print(json.dumps({"deferred": deferred, "have_blas": have_blas, "matmul": bool(np.array_equal(m, a @ a.T)),
                  "dot": float(v) == float(a[0] @ a[0]), "scipy_after": "scipy.linalg" in sys.modules}))
"""


def test_numba_starts_without_scipy_linalg_and_blas_kernels_still_work() -> None:
    """`kernels._defer_scipy_linalg`: making and stepping both envs imports no ``scipy.linalg``; numba's
    BLAS flag is what its own check gives (scipy is installed here), and a BLAS kernel compiled after
    that works, importing scipy when it compiles."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", _STARTUP_SCRIPT], env=env, check=True, cwd=ROOT, timeout=600,
                         capture_output=True, text=True)  # fmt: skip
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got == {"deferred": True, "have_blas": True, "matmul": True, "dot": True, "scipy_after": True}


_ASM_SCRIPT = """
import json, re
import gymnasium as gym
import pneumatic_gym  # noqa: F401 (registers the ids)
env = gym.make_vec("PneumaticPosition-v0", num_envs=8, vectorization_mode="vector_entry_point")
env.reset(seed=0)
env.step(env.action_space.sample())  # float32 actions: the signature a policy's actions give
vs = env.unwrapped._kernels.vector_step
asm = vs.inspect_asm(vs.signatures[0])
print(json.dumps({"packed": len(re.findall(r"\\bv?mulpd\\b", asm)),
                  "scalar": len(re.findall(r"\\bv?mulsd\\b", asm))}))
"""


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64") or not NOALIAS,
                    reason="the check reads x86-64 assembly of the noalias kernels")  # fmt: skip
def test_the_vector_step_of_the_linear_plant_is_vectorised(tmp_path) -> None:
    """The linear `vector_step`'s main pass is vectorised: its machine code multiplies packed doubles
    (the plant's nine ZOH multiplies at least). A table layout, a plant branch or a lost ``noalias`` that
    kept LLVM from vectorising would leave scalar multiplies only. (Compiled afresh in a subprocess:
    numba shows no assembly for cached code.) It cannot see a vectorised loop whose run-time overlap
    check always fails (a conditional store did that once): docs/performance.md measures the step."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}  # fmt: skip
    out = subprocess.run([sys.executable, "-c", _ASM_SCRIPT], env=env, check=True, cwd=ROOT, timeout=600,
                         capture_output=True, text=True)  # fmt: skip
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["packed"] >= 9, got
