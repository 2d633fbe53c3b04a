"""Figures of docs/nonlinear.md: the nonlinear plant against the linear one and against solve_ivp.

    pneumatic-gym nonlinear-figures [--out docs/figures]   # default figures/

Writes nonlinear_steps.png (open-loop valve steps: compiled RK4, solve_ivp, linear model),
nonlinear_pressures.png (a large move), nonlinear_stick_slip.png (low speed with stiction) and
nonlinear_validity.png (where the linear model stops being valid), and prints the numbers the doc quotes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from pneumatic_gym.kernels.nonlinear import integrate, rest_states, substeps_for
from pneumatic_gym.plants.linear import PlantParams, discretize
from pneumatic_gym.plants.nonlinear import NonlinearParams, derivative

DT = 0.005


def nonlinear_run(p: NonlinearParams, volts: np.ndarray, state: np.ndarray | None = None) -> np.ndarray:
    """Kernel states after each control step, shape (steps + 1, 5), the first row the start."""
    rows, n = np.array([p.row]), substeps_for(p, DT)
    st = rest_states(p) if state is None else np.array([state], dtype=float)
    out = [st[0].copy()]
    for u in volts:
        integrate(rows, st, np.array([u]), DT, n)
        out.append(st[0].copy())
    return np.array(out)


def solve_ivp_run(p: NonlinearParams, volts: np.ndarray) -> np.ndarray:
    z, out = p.rest_state.astype(float), [p.rest_state.astype(float)]
    for u in volts:
        sol = solve_ivp(lambda t, y, u=u: derivative(p, y, u), (0, DT), z, method="DOP853", rtol=1e-10,
                        atol=[1e-4, 1e-4, 1e-12, 1e-10])  # fmt: skip
        z = sol.y[:, -1]
        out.append(z.copy())
    return np.array(out)


def linear_run(lin: PlantParams, volts: np.ndarray) -> np.ndarray:
    """Exact ZOH of eqs. 17-19: deviations [dPp, dPn, dx, dxdot] after each step, with the start row."""
    d = discretize(lin, DT)
    x, out = np.zeros(4), [np.zeros(4)]
    for u in volts:
        x = d.ad @ x + d.bd * u
        out.append(x.copy())
    return np.array(out)


def square_wave_error(p: NonlinearParams, peak: float) -> float:
    """Largest |x_nonlinear - x_linear| over the issue's 2 s, 0.5 s-period square wave, over ``peak``;
    the voltage is scaled so that the linear response peaks at ``peak`` (m)."""
    t = np.arange(400) * DT
    wave = np.where((t % 0.5) < 0.25, 1.0, -1.0)
    lin = linear_run(p.linear_equivalent(), wave)[:, 2]
    scale = peak / np.abs(lin).max()
    if scale > p.max_voltage:
        return float("nan")
    non = nonlinear_run(p, wave * scale)[:, 2]
    return float(np.abs(non - lin * scale).max() / peak)


def main(argv: list[str] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="figures", help="folder of the PNGs (default figures/)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    default, ideal = NonlinearParams(), NonlinearParams.ideal()
    steps = 80  # 0.4 s
    t = np.arange(steps + 1) * DT

    # 1. open-loop valve steps from rest
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    panels = (("ideal()", ideal), ("defaults (friction, R&H exponents)", default))
    for ax, (name, p) in zip(axes, panels, strict=True):
        lin = p.linear_equivalent()
        for k, volts in enumerate((0.5, 1.0, 2.0, 5.0)):
            u = np.full(steps, volts)
            color = f"C{k}"
            ax.plot(t, 1e3 * nonlinear_run(p, u)[:, 2], color=color, label=f"{volts:g} V nonlinear (RK4)")
            ax.plot(t, 1e3 * linear_run(lin, u)[:, 2], "--", color=color, lw=1, label="linear_equivalent()")
            if p.static_friction == 0.0:
                ref = solve_ivp_run(p, u)
                ax.plot(t[::6], 1e3 * ref[::6, 2], "o", color=color, ms=3, mfc="none", label="solve_ivp")
        ax.set(title=name, xlabel="time (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("position x (mm)")
    handles, labels = axes[0].get_legend_handles_labels()
    axes[0].legend(handles[:3], ["nonlinear (RK4)", "linear_equivalent()", "solve_ivp (rtol 1e-10)"],
                   loc="upper left", fontsize=8)  # fmt: skip
    for k, volts in enumerate((0.5, 1.0, 2.0, 5.0)):
        axes[1].text(0.41, 1e3 * nonlinear_run(default, np.full(steps, volts))[-1, 2], f"{volts:g} V",
                     color=f"C{k}", fontsize=8, va="center")  # fmt: skip
    fig.suptitle("Open-loop valve steps from mid-stroke rest (k = 1000 N/m)")
    fig.tight_layout()
    fig.savefig(out / "nonlinear_steps.png", dpi=110)
    plt.close(fig)

    # 2. pressures over a large move: 6 V until the stop, then -6 V back
    u = np.concatenate([np.full(120, 6.0), np.full(160, -6.0)])
    tt = np.arange(u.size + 1) * DT
    non = nonlinear_run(default, u)
    lin_p = default.linear_equivalent()
    lin = linear_run(lin_p, u)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax1.plot(tt, 1e3 * non[:, 2], label="nonlinear")
    ax1.plot(tt, 1e3 * lin[:, 2], "--", label="linear (leaves the stroke)")
    ax1.axhline(100, color="k", lw=0.8)
    ax1.axhline(-100, color="k", lw=0.8)
    ax1.set(ylabel="position (mm)", ylim=(-150, 250))
    ax1.legend(fontsize=8)
    for col, name, color in ((0, "p_p", "C0"), (1, "p_n", "C3")):
        ax2.plot(tt, non[:, col] / 1e5, color=color, label=f"{name} nonlinear")
        ax2.plot(tt, (lin_p.p_p0 + lin[:, col]) / 1e5, "--", color=color, lw=1, label=f"{name} linear")
    ax2.axhline(default.p_supply / 1e5, color="k", lw=0.8)
    ax2.axhline(default.p_atm / 1e5, color="k", lw=0.8)
    ax2.set(xlabel="time (s)", ylabel="pressure (bar abs)", ylim=(-1, 9))
    ax2.legend(fontsize=8, ncol=2)
    fig.suptitle("A large move: +6 V for 0.6 s, then -6 V (defaults)")
    fig.tight_layout()
    fig.savefig(out / "nonlinear_pressures.png", dpi=110)
    plt.close(fig)
    lin_abs = (lin_p.p_p0 + lin[:, :2]) / 1e5
    print(f"large move: pressures {non[:, :2].min() / 1e5:.3f} to {non[:, :2].max() / 1e5:.3f} bar; "
          f"linear {lin_abs.min():.2f} to {lin_abs.max():.2f}")

    # 3. stick-slip at low speed
    p = default.replace(stribeck_velocity=0.005)
    u = np.full(400, 0.25)
    tt = np.arange(u.size + 1) * DT
    non = nonlinear_run(p, u)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax1.plot(tt, 1e3 * non[:, 2])
    ax1.set(ylabel="position (mm)")
    ax2.plot(tt, 1e3 * non[:, 3])
    ax2.set(xlabel="time (s)", ylabel="velocity (mm/s)")
    stuck = non[:, 3] == 0.0
    ax2.fill_between(tt, 0, 1, where=stuck, transform=ax2.get_xaxis_transform(), color="0.85",
                     label="stuck (v = 0 exactly)")  # fmt: skip
    ax2.legend(fontsize=8)
    fig.suptitle("Stick-slip: 0.25 V against friction (F_s 6 N, F_C 4.2 N, v_s 5 mm/s)")
    fig.tight_layout()
    fig.savefig(out / "nonlinear_stick_slip.png", dpi=110)
    plt.close(fig)
    stops = int(np.sum(np.diff(stuck.astype(int)) == 1))
    print(f"stick-slip: stuck {stuck.mean():.0%} of the time, {stops} stops")

    # 4. where the linear model stops being valid
    peaks = np.geomspace(1e-4, 0.05, 12)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for spring, color in ((1000.0, "C0"), (3000.0, "C1"), (6000.0, "C2")):
        for name, base, style in (("ideal()", NonlinearParams.ideal(spring=spring), "-"),
                                  ("defaults", NonlinearParams(spring=spring), "--")):  # fmt: skip
            errors = [square_wave_error(base, peak) for peak in peaks]
            ax.loglog(1e3 * peaks, 100 * np.array(errors), style, color=color, marker="o", ms=3,
                      label=f"{name}, k = {spring:g} N/m")  # fmt: skip
            if name == "ideal()":
                small = 100 * square_wave_error(base, 5e-4)
                print(f"k = {spring:g}: square-wave error at 0.5 mm {small:.2f} %")
    ax.axhline(2.0, color="k", lw=0.8)
    ax.text(0.11, 2.2, "2 % (the issue's small-signal tolerance)", fontsize=8)
    ax.set(xlabel="peak displacement of the linear response (mm)",
           ylabel="max |x_nonlinear - x_linear| / peak (%)",
           title="Square wave, 0.5 s period over 2 s: linear vs nonlinear")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "nonlinear_validity.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
