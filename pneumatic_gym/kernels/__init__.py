"""Compiled step kernels (numba, ``@njit(cache=True)``), one module per plant they step.

Every kernel takes plain arrays and scalars and loops over the batch inside (serial), so the vector env
calls it over its N sub-envs and the single env as N = 1. Under ``NUMBA_DISABLE_JIT=1`` the same source
runs as plain Python: the test oracle and the debugging path.
"""
