"""The vector env's compiled load draws (`kernels.env.load_draw`) against `LoadContext.draw`, bit for bit.

The autoreset draws ``LoadContext.draw``'s uniforms with ``rng.random`` and computes each
``rng.uniform(lo, hi)`` as ``lo + (hi - lo) * d``: numpy's ``uniform`` is that expression of one
``next_double``, so the floats and the stream are the same. Checked here over many draws.
"""

from __future__ import annotations

import numpy as np
import pytest

from pneumatic_gym.envs.vector import PneumaticPositionVectorEnv
from pneumatic_gym.kernels import env as ke
from pneumatic_gym.loads import LoadContext

RANGES = [(0.0, 1.0), (500.0, 3000.0), (2.5, 2.5), (-7.0, -3.0), (-1e3, 2e-3), (-1e300, 1e300),
          (5e-324, 1e-300), (0.0, 0.0), (-0.0, 0.0)]  # fmt: skip


@pytest.mark.parametrize(("lo", "hi"), RANGES)
def test_uniform_is_lo_plus_range_times_random(lo: float, hi: float) -> None:
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(20_000):
        x = a.uniform(lo, hi)
        y = lo + (hi - lo) * b.random()
        assert np.float64(x).tobytes() == np.float64(y).tobytes()
    assert a.random() == b.random()  # the same stream consumed


def _draw_many(load: LoadContext, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(LoadContext.draw per generator, the kernel's)`` for n generators."""
    ref = np.array([load.draw(np.random.default_rng(seed + i), 1234.0) for i in range(n)])
    ld = ke.load_constants(load, 1234.0)
    k0 = int(ld[ke.LD_DOUBLES])
    got = np.empty((n, 3))
    for i in range(n):
        rng = np.random.default_rng(seed + i)
        row = np.empty(4)
        rng.random(out=row[:k0])
        if k0 == 2 and row[1] < ld[ke.LD_P]:
            rng.random(out=row[k0:])
        ke.load_draw.py_func(row, ld, got[i])
    return ref, got


@pytest.mark.parametrize(
    "load",
    [LoadContext(), LoadContext(split="test"), LoadContext(distribution="log-uniform"),
     LoadContext(change_probability=0.0), LoadContext(change_probability=1.0),
     LoadContext(randomize=False), LoadContext(train_range=(800.0, 800.0), change_time_range=(2.0, 2.0)),
     LoadContext(distribution="log-uniform", train_range=(1.0, 1e6), change_time_range=(0.0, 1e-3))],
)  # fmt: skip
def test_load_draw_matches_loadcontext(load: LoadContext) -> None:
    ref, got = _draw_many(load, 3000, 11)
    assert ref.tobytes() == got.tobytes()


@pytest.mark.parametrize("distribution", ["uniform", "log-uniform"])
def test_autoreset_draws_compiled_match_python(distribution: str) -> None:
    """The compiled path and `LoadContext.draw`'s (the fallback) give the same autoresets and streams."""
    kw = {"load": LoadContext(distribution=distribution, change_probability=0.7)}
    envs = [PneumaticPositionVectorEnv(num_envs=64, max_episode_steps=40, **kw) for _ in range(2)]
    envs[1]._ld = None  # the Python draws
    rng = np.random.default_rng(3)
    outs = [env.reset(seed=5) for env in envs]
    for _ in range(130):
        a = rng.uniform(-1, 1, (64, 1)).astype(np.float32)
        outs = [env.step(a) for env in envs]
        for x, y in zip(outs[0][:4], outs[1][:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(envs[0].spring_constants, envs[1].spring_constants)
    for r0, r1 in zip(envs[0]._rngs, envs[1]._rngs, strict=True):
        assert r0.random() == r1.random()


def test_compiled_draws_are_generator_random_bit_for_bit() -> None:
    """`kernels.env.next_double` (what `reset_rows` draws an autoreset's uniforms with) gives
    ``Generator.random()``'s doubles and leaves each generator where NumPy's calls would, for every
    bit generator NumPy ships."""
    from numba import njit

    from pneumatic_gym.kernels.env import bitgen_table, next_double

    @njit
    def draw(bitgens, count):  # type: ignore[no-untyped-def]
        out = np.empty((bitgens.shape[0], count))
        for i in range(bitgens.shape[0]):
            for w in range(count):
                out[i, w] = next_double(bitgens[i])
        return out

    kinds = (np.random.PCG64, np.random.PCG64DXSM, np.random.MT19937, np.random.Philox, np.random.SFC64)
    ours = [np.random.Generator(kind(seed)) for seed, kind in enumerate(kinds)]
    numpy = [np.random.Generator(kind(seed)) for seed, kind in enumerate(kinds)]
    got = draw(bitgen_table(ours), 1000)
    want = np.array([rng.random(1000) for rng in numpy])
    np.testing.assert_array_equal(got, want, strict=True)
    for a, b in zip(ours, numpy, strict=True):
        assert a.random() == b.random() and a.standard_normal() == b.standard_normal()
