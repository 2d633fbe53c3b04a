"""Tests for the numpy rasteriser and the pygame human-mode renderer."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pytest

from pneumatic_gym.envs.rendering import (
    HIGH_PRESSURE_COLOR,
    LOW_PRESSURE_COLOR,
    NEGATIVE_VOLTAGE_COLOR,
    PISTON_COLOR,
    POSITIVE_VOLTAGE_COLOR,
    SETPOINT_COLOR,
    HumanRenderer,
    piston_column,
    render_frame,
)

STROKE = 0.2


def _mask(img: np.ndarray, color: tuple[int, int, int]) -> np.ndarray:
    return np.all(img == np.asarray(color, dtype=np.uint8), axis=-1)


def _centroid_x(img: np.ndarray, color: tuple[int, int, int]) -> float:
    ys, xs = np.nonzero(_mask(img, color))
    assert xs.size > 0, f"no pixels of colour {color}"
    return float(xs.mean())


def _chamber_colors(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colours of the chambers just left and right of the piston, on a row above the rod."""
    ys, xs = np.nonzero(_mask(img, PISTON_COLOR))
    y = int(ys.min()) + 2  # near the top of the piston: chamber, not rod
    return img[y, xs.min() - 3].astype(int), img[y, xs.max() + 3].astype(int)


@pytest.mark.parametrize("size", [(600, 240), (64, 64), (320, 100)])
def test_shape_and_dtype(size: tuple[int, int]) -> None:
    w, h = size
    img = render_frame(0.0, 0.0, STROKE, width=w, height=h)
    assert img.shape == (h, w, 3)
    assert img.dtype == np.uint8
    assert img.flags.writeable
    # fresh array each call: drawing into it must not leak into the next frame
    img[:] = 0
    assert render_frame(0.0, 0.0, STROKE, width=w, height=h).any()


def test_piston_moves_right_monotone_and_linear() -> None:
    positions = np.linspace(-STROKE / 2, STROKE / 2, 11)
    cols = np.array([_centroid_x(render_frame(x, 0.0, STROKE), PISTON_COLOR) for x in positions])
    assert np.all(np.diff(cols) > 0)
    slope, intercept = np.polyfit(positions, cols, 1)
    assert slope > 0
    assert np.max(np.abs(cols - (slope * positions + intercept))) < 1.0  # within a pixel
    # the full stroke spans a good part of the picture
    assert cols[-1] - cols[0] > 0.25 * 600
    for x, c in zip(positions, cols, strict=True):
        assert abs(c - piston_column(x, STROKE)) <= 1.0


@pytest.mark.parametrize("setpoint", [-0.1, -0.05, 0.0, 0.033, 0.1])
def test_setpoint_marker_column(setpoint: float) -> None:
    img = render_frame(0.0, setpoint, STROKE)
    ys, xs = np.nonzero(_mask(img, SETPOINT_COLOR))
    assert xs.size > 0
    assert abs(xs.mean() - piston_column(setpoint, STROKE)) <= 1.0
    # marker sits above the barrel (above every piston pixel)
    piston_rows = np.nonzero(_mask(img, PISTON_COLOR))[0]
    assert ys.max() < piston_rows.min()


def test_setpoint_marker_over_piston_when_on_target() -> None:
    img = render_frame(0.04, 0.04, STROKE)
    assert abs(_centroid_x(img, SETPOINT_COLOR) - _centroid_x(img, PISTON_COLOR)) <= 1.0


def test_pressure_shading() -> None:
    low = render_frame(0.0, 0.0, STROKE, p_p=1.013e5, p_n=1.013e5)
    high = render_frame(0.0, 0.0, STROKE, p_p=6e5, p_n=6e5)
    mixed = render_frame(0.0, 0.0, STROKE, p_p=6e5, p_n=1.013e5)
    default = render_frame(0.0, 0.0, STROKE)
    lo_l, lo_r = _chamber_colors(low)
    hi_l, hi_r = _chamber_colors(high)
    mx_l, mx_r = _chamber_colors(mixed)
    df_l, df_r = _chamber_colors(default)
    np.testing.assert_array_equal(lo_l, LOW_PRESSURE_COLOR)
    np.testing.assert_array_equal(lo_r, LOW_PRESSURE_COLOR)
    np.testing.assert_array_equal(hi_l, HIGH_PRESSURE_COLOR)
    np.testing.assert_array_equal(hi_r, HIGH_PRESSURE_COLOR)
    np.testing.assert_array_equal(mx_l, HIGH_PRESSURE_COLOR)
    np.testing.assert_array_equal(mx_r, LOW_PRESSURE_COLOR)
    # None -> mid colour, strictly between the two ends
    mid = (np.asarray(LOW_PRESSURE_COLOR) + np.asarray(HIGH_PRESSURE_COLOR)) / 2
    assert np.all(np.abs(df_l - mid) <= 1) and np.all(np.abs(df_r - mid) <= 1)
    # out-of-range pressures are clipped to the scale ends
    over = render_frame(0.0, 0.0, STROKE, p_p=9e5, p_n=0.5e5)
    ov_l, ov_r = _chamber_colors(over)
    np.testing.assert_array_equal(ov_l, HIGH_PRESSURE_COLOR)
    np.testing.assert_array_equal(ov_r, LOW_PRESSURE_COLOR)
    # custom scale: p_supply at the mid of a wider range is mid colour
    wide = render_frame(0.0, 0.0, STROKE, p_p=6e5, p_atm=1e5, p_supply=11e5)
    assert not np.array_equal(_chamber_colors(wide)[0], HIGH_PRESSURE_COLOR)


def test_clipping_outside_stroke() -> None:
    for far, edge in [(0.5, STROKE / 2), (-3.0, -STROKE / 2)]:
        np.testing.assert_array_equal(
            render_frame(far, far, STROKE), render_frame(edge, edge, STROKE)
        )
    lo = render_frame(-0.5, 0.0, STROKE)
    hi = render_frame(0.5, 0.0, STROKE)
    assert _mask(lo, PISTON_COLOR).any() and _mask(hi, PISTON_COLOR).any()


def test_voltage_bar_signed() -> None:
    zero = render_frame(0.0, 0.0, STROKE, voltage=0.0)
    assert not _mask(zero, POSITIVE_VOLTAGE_COLOR).any()
    assert not _mask(zero, NEGATIVE_VOLTAGE_COLOR).any()
    pos = render_frame(0.0, 0.0, STROKE, voltage=5.0)
    neg = render_frame(0.0, 0.0, STROKE, voltage=-5.0)
    full = render_frame(0.0, 0.0, STROKE, voltage=50.0)  # clipped to max_voltage
    n_pos = _mask(pos, POSITIVE_VOLTAGE_COLOR).sum()
    n_full = _mask(full, POSITIVE_VOLTAGE_COLOR).sum()
    assert n_pos > 0 and not _mask(pos, NEGATIVE_VOLTAGE_COLOR).any()
    assert _mask(neg, NEGATIVE_VOLTAGE_COLOR).any() and not _mask(neg, POSITIVE_VOLTAGE_COLOR).any()
    assert _centroid_x(pos, POSITIVE_VOLTAGE_COLOR) > 300 > _centroid_x(neg, NEGATIVE_VOLTAGE_COLOR)
    assert abs(n_full / n_pos - 2.0) < 0.05
    np.testing.assert_array_equal(full, render_frame(0.0, 0.0, STROKE, voltage=10.0))
    half_scale = render_frame(0.0, 0.0, STROKE, voltage=5.0, max_voltage=5.0)
    np.testing.assert_array_equal(full, half_scale)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"width": 63}, "width"),
        ({"height": 10}, "height"),
        ({"width": 100.5}, "width"),
        ({"height": "big"}, "height"),
        ({"width": float("nan")}, "width"),
        ({"position": float("nan")}, "position"),
        ({"setpoint": float("inf")}, "setpoint"),
        ({"stroke": 0.0}, "stroke"),
        ({"stroke": float("nan")}, "stroke"),
        ({"p_p": float("nan")}, "p_p"),
        ({"voltage": float("nan")}, "voltage"),
        ({"max_voltage": 0.0}, "max_voltage"),
        ({"p_supply": 1e5}, "p_supply"),
    ],
)
def test_bad_arguments(kwargs: dict, word: str) -> None:
    args = {"position": 0.0, "setpoint": 0.0, "stroke": STROKE}
    kw = {k: v for k, v in kwargs.items() if k not in args}
    args.update({k: v for k, v in kwargs.items() if k in args})
    with pytest.raises(ValueError, match=word):
        render_frame(args["position"], args["setpoint"], args["stroke"], **kw)


def test_numpy_scalars_accepted() -> None:
    img = render_frame(np.float32(0.01), np.float64(0.0), STROKE, p_p=np.float64(3e5), width=128)
    assert img.shape == (240, 128, 3)


def test_human_renderer_headless(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    r = HumanRenderer()
    assert not r.is_open  # lazy: nothing opened by the constructor
    try:
        r.show(render_frame(0.0, 0.02, STROKE), fps=1000)
        assert r.is_open and r.headless
        r.show(render_frame(0.01, 0.02, STROKE), fps=None)
        r.show(render_frame(0.01, 0.02, STROKE, width=300, height=120))  # resize
        with pytest.raises(ValueError, match="shape"):
            r.show(np.zeros((10, 10), dtype=np.uint8))
    finally:
        r.close()
    assert not r.is_open
    r.close()  # idempotent


def test_human_renderer_falls_back_without_display(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("pygame")
    monkeypatch.setattr("sys.platform", "linux")
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.setenv(var, "")  # records the original state, so teardown restores it
        monkeypatch.delenv(var)
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    r = HumanRenderer()
    try:
        r.show(render_frame(0.0, 0.0, STROKE))
        assert r.headless
        assert os.environ["SDL_VIDEODRIVER"] == "dummy"
    finally:
        r.close()


def test_human_renderer_import_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real_import = builtins.__import__

    def fake_import(name: str, *args: Any, **kwargs: Any) -> Any:
        if name == "pygame" or name.startswith("pygame."):
            raise ImportError("No module named 'pygame'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    r = HumanRenderer()  # constructing must not need pygame
    with pytest.raises(ImportError, match=r"pneumatic-gym\[render\]"):
        r.show(render_frame(0.0, 0.0, STROKE))
