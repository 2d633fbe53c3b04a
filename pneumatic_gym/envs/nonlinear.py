"""`PneumaticPositionNonlinearEnv` and its native vector twin: the same task on the nonlinear plant.

Both are the v0 envs with another plant plugged into the compiled env kernels
(`pneumatic_gym.kernels.nonlinear.NONLINEAR`): observation, action, reward, ``info``, reset options,
loads, references, rig imperfections, autoreset and time limits are v0's, from the same source.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pneumatic_gym.envs.core import observed_pressure_range
from pneumatic_gym.envs.pneumatic_position import PneumaticPositionEnv
from pneumatic_gym.envs.vector import PneumaticPositionVectorEnv
from pneumatic_gym.kernels.nonlinear import NONLINEAR, Z_PN, Z_PP, Z_SPOOL, Z_V, Z_X
from pneumatic_gym.plants.nonlinear import NonlinearParams


def _nonlinear_params(params: Any) -> NonlinearParams:
    if params is None:
        return NonlinearParams()
    if not isinstance(params, NonlinearParams):
        raise ValueError(
            f"params of the nonlinear env must be a NonlinearParams, got {type(params).__name__} "
            "(NonlinearParams.linear_equivalent() gives the linear plant's PlantParams)"
        )
    return params


class PneumaticPositionNonlinearEnv(PneumaticPositionEnv):
    """Position control of a pneumatic cylinder, the plant simulated before linearisation.

    ## Description

    The task of `PneumaticPositionEnv` (``PneumaticPosition-v0``) on the nonlinear plant of
    `pneumatic_gym.nonlinear`: the paper's eqs. 9-11 with an ISO 6358 valve (choked, subsonic and
    laminar flow), chamber volumes that change with the stroke, dead volumes, polytropic exponents,
    Coulomb + Stribeck + viscous friction with stiction, inelastic end stops, and optionally a spool lag,
    a valve dead band and null leakage (``docs/nonlinear.md``). Every controller, agent, wrapper and
    harness function written for v0 runs on it unchanged.

    Each step integrates the plant over ``dt`` with RK4 substeps chosen from the parameters (stable in
    every state the plant can reach; 4 at the defaults), compiled with numba, the valve command held.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the valve command over ``params.max_voltage``, as in v0.

    | Num | Action                                | Min  | Max |
    |-----|---------------------------------------|------|-----|
    | 0   | valve voltage / max_voltage (10 V)    | -1   | 1   |

    ## Observation Space

    v0's columns (``env.unwrapped.observation_fields``). With ``observe_pressures=True`` the two columns
    are the true absolute chamber pressures, inside ``[0, 2 p_supply]``: the plant is physical in every
    state, and a chamber can leave ``[p_atm, p_supply]`` when the piston compresses it faster than the
    valve vents it, or expands it faster than the valve refills it.

    | Num | Observation                                   | Min                | Max                |
    |-----|-----------------------------------------------|--------------------|--------------------|
    | 0   | position x (m), clipped to the stroke         | -stroke/2          | stroke/2           |
    | 1   | setpoint y_r (m)                              | -stroke/2          | stroke/2           |
    | 2   | error e = y_r - x (m)                         | -1.01 stroke       | 1.01 stroke        |
    | 3   | error change (e_k - e_{k-1}) / dt (m/s)       | -2.02 stroke / dt  | 2.02 stroke / dt   |
    | 4,5 | chamber pressures p_p, p_n (Pa abs), optional | 0                  | 2 p_supply         |
    | -1  | spring constant k (N/m), optional             | 0                  | 2 max(load ranges) |

    ## Rewards

    v0's: ``r = -|e| / error_scale - effort_weight * a^2``.

    ## Starting State

    At rest at mid-stroke, both chambers at the rest pressure (`NonlinearParams.rest_pressure`, by
    default the balanced null pressure, 4.54 bar), i.e. ``[lin.p_p0, lin.p_n0, 0, 0]`` with ``lin =
    params.linear_equivalent()``; for `NonlinearParams.ideal` parameters exactly the linearisation point.

    The ``initial_state`` reset option takes the state in the convention ``env.unwrapped.state`` reads:
    absolute ``[p_p, p_n, x, v]`` (Pa abs, Pa abs, m, m/s; with a spool lag a fifth entry, the spool's
    command in V, may follow: without it the spool starts at 0 V), each pressure inside
    ``(0, 2 p_supply]`` (else a ``ValueError`` saying so), the piston inside the stroke. So
    ``reset(options={"initial_state": env.unwrapped.state})`` chains episodes, restoring the state bit
    for bit; the vector env takes one such row per sub-env (its ``state``, shape ``(num_envs, 4)``).
    This differs from v0, whose option and ``state`` are both the paper's deviations ``[dPp, dPn, dx,
    dxdot]``.

    ## Episode End

    * Termination: the piston reaches an end stop (``|x| >= stroke / 2``). The plant stops there as a
      real cylinder does (an inelastic stop), but the episode still ends, as in v0, so that the two envs
      pose the same task and their scores compare. With ``terminate_on_invalid_pressure``, also when a
      chamber pressure leaves ``[p_atm, p_supply]``.
    * Truncation: the time limit, ``max_episode_steps = 2000`` (10 s) when made with ``gym.make``.

    ## Arguments

    ``gym.make("PneumaticPositionNonlinear-v0", **kwargs)`` with v0's keywords (see
    ``help(PneumaticPositionEnv)``), ``params`` a `NonlinearParams` (default ``NonlinearParams()``).

    ``info`` holds v0's keys; ``pressure_valid`` is True while both chamber pressures are inside
    ``[p_atm, p_supply]``. ``env.unwrapped.chamber_pressures`` gives the pressures (Pa abs) and
    ``env.unwrapped.state`` the plant state ``[p_p, p_n, x, v]`` (plus the spool's command with a spool
    lag), the state `pneumatic_gym.nonlinear.derivative` takes.

    ## Version History

    * v0: initial version.
    * v0, since the parameter files and calibration: the ``initial_state`` reset option is absolute
      ``[p_p, p_n, x, v]``, the convention of ``env.unwrapped.state`` (before, it took deviations
      ``[dPp, dPn, dx, dxdot]`` from rest, so the chaining idiom above put some 4.5 bar too much in each
      chamber, silently). A deviation passed today is an absolute pressure: near 0 (a small deviation)
      it is outside ``(0, 2 p_supply]`` and refused with a message naming the convention; a deviation
      of 1 bar or more reads as that absolute pressure. Add ``env.unwrapped.params.rest_pressure`` to
      the pressure entries of an old deviation.
    """

    _plant = NONLINEAR

    def __init__(self, params: NonlinearParams | None = None, **kwargs: Any) -> None:
        super().__init__(params=_nonlinear_params(params), **kwargs)

    @property
    def params(self) -> NonlinearParams:  # type: ignore[override]
        """Plant parameters in force now (the spring changes when the load does)."""
        return super().params  # type: ignore[return-value]

    @property
    def chamber_pressures(self) -> tuple[float, float]:
        """Absolute pressures ``(p_p, p_n)`` of the two chambers (Pa)."""
        z = self._tables()[0]
        return float(z[Z_PP, 0]), float(z[Z_PN, 0])

    @property
    def state(self) -> np.ndarray:
        """The plant state ``[p_p, p_n, x, v]`` (Pa, Pa, m, m/s), plus the spool's command (V) with a lag."""
        z = self._tables()[0][:, 0]
        state = [z[Z_PP], z[Z_PN], z[Z_X], z[Z_V]]
        if self.config.params.has_spool_state:
            state.append(z[Z_SPOOL])
        return np.array(state, dtype=float)


    def _rest_against_stop(self, spring: float) -> None:
        """Nothing to do: the plant's end stops are inelastic, the piston is against the stop already."""

    def _held_pressures(self) -> tuple[list[float], bool]:
        """The true pressures in the observation box, and whether both are inside ``[p_atm, p_supply]``."""
        p = self.config.params
        lo, hi = observed_pressure_range(p)
        pressures = self.chamber_pressures
        valid = all(p.p_atm <= v <= p.p_supply for v in pressures)
        return [min(max(v, lo), hi) for v in pressures], valid


class PneumaticPositionNonlinearVectorEnv(PneumaticPositionVectorEnv):
    """A batch of `PneumaticPositionNonlinearEnv` episodes (see ``help(PneumaticPositionVectorEnv)``).

    The same compiled step as the single env over the batch (serial): equal bit for bit to
    ``gym.make_vec("PneumaticPositionNonlinear-v0", vectorization_mode="sync")`` with the same seeds.
    """

    _plant = NONLINEAR

    def __init__(self, num_envs: int = 1, *args: Any, **env_kwargs: Any) -> None:
        env_kwargs["params"] = _nonlinear_params(env_kwargs.get("params"))
        super().__init__(num_envs, *args, **env_kwargs)

    @property
    def chamber_pressures(self) -> np.ndarray:
        """Absolute chamber pressures of every sub-env, shape ``(2, num_envs)`` (Pa)."""
        return self._z[[Z_PP, Z_PN], : self.num_envs]  # (a new array)

    @property
    def state(self) -> np.ndarray:
        """The plant state of every sub-env, shape ``(num_envs, 4)`` (``(num_envs, 5)`` with a spool lag):
        row ``i`` is sub-env ``i``'s absolute ``[p_p, p_n, x, v]`` (Pa abs, Pa abs, m, m/s; plus the
        spool's command, V), as the single env's ``state``; ``reset(options={"initial_state": env.state})``
        restores it bit for bit."""
        rows = [Z_PP, Z_PN, Z_X, Z_V] + ([Z_SPOOL] if self.config.params.has_spool_state else [])
        return self._z[rows, : self.num_envs].T.copy()
