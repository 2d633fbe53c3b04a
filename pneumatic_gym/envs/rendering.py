"""Rendering for the pneumatic cylinder environments.

Two pieces:

* `render_frame` -- a pure-numpy rasteriser (no pygame, no matplotlib) that draws the
  cylinder as an ``(height, width, 3)`` ``uint8`` RGB image. It is what ``render_mode="rgb_array"``
  returns; it works headless and takes well under a millisecond for a 600x240 frame.
* `HumanRenderer` -- shows such frames in a pygame window (``render_mode="human"``).
  pygame is imported lazily, only when a frame is first shown, so it is needed for human mode
  only (``pip install "pneumatic-gym[render]"``).

Picture layout, left to right: the barrel with its cap-side chamber (pressure ``p_p``, pushes the
piston towards positive ``x``), the piston, the rod-side chamber (``p_n``), the rod leaving the
barrel's right end, a rod-end plate, the load spring and a fixed wall. Above the barrel a scale
shows the stroke (end-stop ticks at ``+-stroke/2``, a centre tick at mid-stroke) and the setpoint
as a downward triangle; the piston's centre line and the triangle's tip share one position-to-pixel
map, so the piston sits right under the triangle when it is on target. Below the barrel a
horizontal bar shows the valve voltage, signed, growing from the centre.
"""

from __future__ import annotations

import math
import os
import sys
from typing import Any

import numpy as np

__all__ = [
    "BACKGROUND_COLOR",
    "HIGH_PRESSURE_COLOR",
    "HumanRenderer",
    "LOW_PRESSURE_COLOR",
    "NEGATIVE_VOLTAGE_COLOR",
    "OUTLINE_COLOR",
    "PISTON_COLOR",
    "POSITIVE_VOLTAGE_COLOR",
    "ROD_COLOR",
    "SETPOINT_COLOR",
    "SPRING_COLOR",
    "piston_column",
    "render_frame",
]

BACKGROUND_COLOR = (245, 245, 240)
OUTLINE_COLOR = (30, 30, 30)
LOW_PRESSURE_COLOR = (190, 215, 245)  # p = p_atm: pale blue
HIGH_PRESSURE_COLOR = (215, 45, 35)  # p = p_supply: red
PISTON_COLOR = (70, 75, 95)
ROD_COLOR = (160, 160, 165)
SETPOINT_COLOR = (255, 140, 0)
SPRING_COLOR = (40, 110, 40)
WALL_COLOR = (110, 100, 90)
SCALE_COLOR = (120, 120, 120)
POSITIVE_VOLTAGE_COLOR = (30, 150, 60)
NEGATIVE_VOLTAGE_COLOR = (140, 50, 160)
BAR_FRAME_COLOR = (200, 200, 200)

_MIN_SIZE = 64


# --------------------------------------------------------------------------------------------
# primitives (all clip to the image and draw in place)
# --------------------------------------------------------------------------------------------
def _fill_rect(img: np.ndarray, x0: int, y0: int, x1: int, y1: int, color: Any) -> None:
    """Fill the half-open pixel rectangle ``[x0, x1) x [y0, y1)``, clipped to ``img``."""
    h, w = img.shape[:2]
    x0, x1 = max(0, min(x0, x1)), min(w, max(x0, x1))
    y0, y1 = max(0, min(y0, y1)), min(h, max(y0, y1))
    if x0 < x1 and y0 < y1:
        img[y0:y1, x0:x1] = color


def _rect_outline(
    img: np.ndarray, x0: int, y0: int, x1: int, y1: int, color: Any, t: int = 1
) -> None:
    """Draw the outline (thickness ``t``, inwards) of the rectangle ``[x0, x1) x [y0, y1)``."""
    _fill_rect(img, x0, y0, x1, y0 + t, color)
    _fill_rect(img, x0, y1 - t, x1, y1, color)
    _fill_rect(img, x0, y0, x0 + t, y1, color)
    _fill_rect(img, x1 - t, y0, x1, y1, color)


def _line(
    img: np.ndarray, xa: float, ya: float, xb: float, yb: float, color: Any, t: int = 1
) -> None:
    """Draw a line segment of thickness ``t`` by sampling points and indexing."""
    h, w = img.shape[:2]
    n = int(max(abs(xb - xa), abs(yb - ya))) + 1
    xs = np.rint(np.linspace(xa, xb, n)).astype(np.intp)
    ys = np.rint(np.linspace(ya, yb, n)).astype(np.intp)
    if t > 1:
        off = np.arange(t) - (t - 1) // 2
        xs = (xs[:, None, None] + off[None, :, None]).repeat(t, axis=2).ravel()
        ys = (ys[:, None, None] + off[None, None, :]).repeat(t, axis=1).ravel()
    keep = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    img[ys[keep], xs[keep]] = color


def _polyline(img: np.ndarray, xs: np.ndarray, ys: np.ndarray, color: Any, t: int = 1) -> None:
    """Draw connected segments through the vertices ``(xs[i], ys[i])`` in one indexing pass."""
    h, w = img.shape[:2]
    dx, dy = np.diff(xs), np.diff(ys)
    n = (np.maximum(np.abs(dx), np.abs(dy)).astype(np.intp) + 1).clip(min=2)
    seg = np.repeat(np.arange(len(dx)), n)
    # parameter 0..1 along each segment
    start = np.concatenate(([0], np.cumsum(n)[:-1]))
    u = (np.arange(seg.size) - np.repeat(start, n)) / np.repeat(n - 1, n)
    px = np.rint(xs[seg] + u * dx[seg]).astype(np.intp)
    py = np.rint(ys[seg] + u * dy[seg]).astype(np.intp)
    if t > 1:
        off = np.arange(t) - (t - 1) // 2
        px = (px[:, None, None] + off[None, :, None]).repeat(t, axis=2).ravel()
        py = (py[:, None, None] + off[None, None, :]).repeat(t, axis=1).ravel()
    keep = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    img[py[keep], px[keep]] = color


def _paint_mask(img: np.ndarray, x0: int, y0: int, mask: np.ndarray, color: Any) -> None:
    """Paint ``color`` where the boolean ``mask`` is true, its top-left corner at ``(x0, y0)``."""
    h, w = img.shape[:2]
    mh, mw = mask.shape
    cx0, cy0 = max(0, -x0), max(0, -y0)
    cx1, cy1 = min(mw, w - x0), min(mh, h - y0)
    if cx0 < cx1 and cy0 < cy1:
        sub = mask[cy0:cy1, cx0:cx1]
        img[y0 + cy0 : y0 + cy1, x0 + cx0 : x0 + cx1][sub] = color


def _triangle_down_mask(half: int) -> np.ndarray:
    """Boolean mask ``(half + 1, 2 * half + 1)`` of a downward isosceles triangle, tip at bottom."""
    k = half - np.arange(half + 1)[:, None]  # rows from the top: half .. 0 pixels from the tip
    return np.abs(np.arange(-half, half + 1))[None, :] <= k


def _mix(c_low: tuple[int, int, int], c_high: tuple[int, int, int], frac: float) -> np.ndarray:
    """Linear colour interpolation, ``frac`` in [0, 1]."""
    lo = np.asarray(c_low, dtype=np.float64)
    hi = np.asarray(c_high, dtype=np.float64)
    return np.rint(lo + (hi - lo) * frac).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# layout
# --------------------------------------------------------------------------------------------
class _Layout:
    """Pixel geometry of a frame; depends on ``width`` and ``height`` only."""

    def __init__(self, width: int, height: int) -> None:
        w, h = width, height
        self.wall_t = max(2, round(0.006 * w))  # barrel wall thickness
        self.bx0 = round(0.04 * w)  # barrel outer left
        self.bx1 = round(0.45 * w)  # barrel outer right
        self.by0 = round(0.30 * h)  # barrel outer top
        self.by1 = round(0.74 * h)  # barrel outer bottom
        self.ix0, self.ix1 = self.bx0 + self.wall_t, self.bx1 - self.wall_t  # interior
        self.iy0, self.iy1 = self.by0 + self.wall_t, self.by1 - self.wall_t
        self.piston_w = max(4, round(0.03 * w))
        # piston centre pixel for x = -stroke/2 and x = +stroke/2
        self.cx_min = self.ix0 + self.piston_w / 2
        self.cx_max = self.ix1 - self.piston_w / 2
        cy = (self.by0 + self.by1) / 2
        self.cy = cy
        rod_half = max(1, round(0.05 * (self.by1 - self.by0)))
        self.ry0, self.ry1 = round(cy) - rod_half, round(cy) + rod_half + 1
        # rod end (plate) sits this far right of the piston centre: clear of the barrel at x_min
        self.rod_len = (self.cx_max - self.cx_min) + self.piston_w / 2 + self.wall_t + 0.02 * w
        self.plate_w = max(3, round(0.012 * w))
        self.plate_y0 = round(cy - 0.14 * (self.by1 - self.by0))
        self.plate_y1 = round(cy + 0.14 * (self.by1 - self.by0)) + 1
        self.wall_x0 = round(0.97 * w)  # fixed wall the spring rests against
        self.spring_amp = 0.09 * (self.by1 - self.by0)
        # scale and setpoint marker above the barrel
        self.scale_y = round(0.22 * h)
        self.tri_half = max(3, round(0.07 * h))
        self.tick_half = max(2, round(0.04 * h))
        self.tri_mask = _triangle_down_mask(self.tri_half)
        # voltage bar below the barrel
        self.vy0, self.vy1 = round(0.84 * h), round(0.93 * h)
        self.vx0, self.vx1 = round(0.10 * w), round(0.90 * w)
        self.vxc = (self.vx0 + self.vx1) // 2

    def column(self, frac: float) -> float:
        """Pixel column (float) of the piston centre for stroke fraction ``frac`` in [0, 1]."""
        return self.cx_min + frac * (self.cx_max - self.cx_min)


_LAYOUTS: dict[tuple[int, int], tuple[_Layout, np.ndarray]] = {}


def _static(width: int, height: int) -> tuple[_Layout, np.ndarray]:
    """Layout and pre-drawn static background (scale, wall, bar frame) for a frame size."""
    key = (width, height)
    hit = _LAYOUTS.get(key)
    if hit is not None:
        return hit
    lay = _Layout(width, height)
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = BACKGROUND_COLOR
    # stroke scale: baseline, end-stop ticks (thick) and a mid-stroke tick
    xa, xb = round(lay.column(0.0)), round(lay.column(1.0))
    _fill_rect(img, xa, lay.scale_y, xb + 1, lay.scale_y + 1, SCALE_COLOR)
    th = lay.tick_half
    for x in (xa, xb):
        _fill_rect(img, x - 1, lay.scale_y - th, x + 2, lay.scale_y + th + 1, OUTLINE_COLOR)
    xm = round(lay.column(0.5))
    _fill_rect(img, xm, lay.scale_y - th // 2, xm + 1, lay.scale_y + th // 2 + 1, SCALE_COLOR)
    # fixed wall with hatching
    _fill_rect(img, lay.wall_x0, lay.by0, width, lay.by1, WALL_COLOR)
    step = max(4, (lay.by1 - lay.by0) // 8)
    for y in range(lay.by0, lay.by1 - step, step):
        _line(img, lay.wall_x0, y + step, width - 1, y, BACKGROUND_COLOR)
    # voltage bar frame and zero tick
    _fill_rect(img, lay.vx0, lay.vy0, lay.vx1, lay.vy1, BAR_FRAME_COLOR)
    _rect_outline(img, lay.vx0, lay.vy0, lay.vx1, lay.vy1, SCALE_COLOR)
    _fill_rect(img, lay.vxc, lay.vy0 - 3, lay.vxc + 1, lay.vy1 + 3, OUTLINE_COLOR)
    img.setflags(write=False)
    if len(_LAYOUTS) > 16:
        _LAYOUTS.clear()
    _LAYOUTS[key] = (lay, img)
    return lay, img


def _finite(name: str, value: Any) -> float:
    """Convert to float and reject NaN / infinity with a ValueError naming the argument."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _size(name: str, value: Any) -> int:
    """Validate an image dimension: an integer of at least 64 pixels."""
    try:
        ok = not isinstance(value, bool) and int(value) == value and int(value) >= _MIN_SIZE
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be an integer >= {_MIN_SIZE}, got {value!r}")
    return int(value)


def _pressure_color(p: float | None, p_atm: float, p_supply: float) -> np.ndarray:
    """Chamber colour: pale blue at ``p_atm``, red at ``p_supply``, mid colour for ``None``."""
    if p is None:
        frac = 0.5
    else:
        frac = min(1.0, max(0.0, (p - p_atm) / (p_supply - p_atm)))
    return _mix(LOW_PRESSURE_COLOR, HIGH_PRESSURE_COLOR, frac)


# --------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------
def piston_column(position: float, stroke: float, width: int = 600, height: int = 240) -> float:
    """Pixel column of the piston centre (and of the setpoint tip) for a given position.

    Parameters
    ----------
    position : float
        Piston position in metres (deviation from mid-stroke); clipped to ``+-stroke/2``.
    stroke : float
        Stroke length in metres.
    width, height : int
        Frame size in pixels, as passed to `render_frame`.

    Returns
    -------
    float
        Column (sub-pixel) of the piston centre line in a frame of that size.
    """
    lay = _Layout(int(width), int(height))
    frac = min(1.0, max(0.0, float(position) / float(stroke) + 0.5))
    return lay.column(frac)


def render_frame(
    position: float,
    setpoint: float,
    stroke: float,
    *,
    p_p: float | None = None,
    p_n: float | None = None,
    p_atm: float = 1.013e5,
    p_supply: float = 6e5,
    voltage: float = 0.0,
    max_voltage: float = 10.0,
    width: int = 600,
    height: int = 240,
) -> np.ndarray:
    """Draw the cylinder as an RGB image.

    Parameters
    ----------
    position : float
        Piston position in metres, deviation from mid-stroke; the drawing clips it to
        ``+-stroke/2`` (the end stops).
    setpoint : float
        Setpoint in metres, same frame as ``position``; drawn as an orange downward triangle above
        the barrel, clipped to the stroke.
    stroke : float
        Stroke length in metres (positive).
    p_p, p_n : float or None, optional
        Absolute pressures in Pa of the cap-side (left, pushes towards ``+x``) and rod-side
        (right) chambers. Each chamber is shaded from pale blue (``p_atm``) to red (``p_supply``),
        clipped to that range; ``None`` gives the mid colour.
    p_atm, p_supply : float, optional
        Pressures in Pa mapped to the low and high ends of the colour scale.
    voltage : float, optional
        Valve voltage in V; shown as a bar growing from the centre, right (green) for positive,
        left (purple) for negative, full length at ``+-max_voltage`` (clipped).
    max_voltage : float, optional
        Voltage at full bar length (positive).
    width, height : int, optional
        Image size in pixels, each at least 64.

    Returns
    -------
    numpy.ndarray
        Fresh ``uint8`` array of shape ``(height, width, 3)``.

    Raises
    ------
    ValueError
        If ``width`` or ``height`` is below 64, if ``position``, ``setpoint``, ``stroke``, a given
        pressure or ``voltage`` is NaN or infinite, if ``stroke`` or ``max_voltage`` is not
        positive, or if ``p_supply <= p_atm``.
    """
    width = _size("width", width)
    height = _size("height", height)
    position = _finite("position", position)
    setpoint = _finite("setpoint", setpoint)
    stroke = _finite("stroke", stroke)
    if stroke <= 0.0:
        raise ValueError(f"stroke must be positive, got {stroke}")
    p_atm = _finite("p_atm", p_atm)
    p_supply = _finite("p_supply", p_supply)
    if p_supply <= p_atm:
        raise ValueError(f"p_supply ({p_supply}) must exceed p_atm ({p_atm})")
    pp = None if p_p is None else _finite("p_p", p_p)
    pn = None if p_n is None else _finite("p_n", p_n)
    voltage = _finite("voltage", voltage)
    max_voltage = _finite("max_voltage", max_voltage)
    if max_voltage <= 0.0:
        raise ValueError(f"max_voltage must be positive, got {max_voltage}")

    lay, background = _static(width, height)
    img = background.copy()

    frac = min(1.0, max(0.0, position / stroke + 0.5))
    pcx = lay.column(frac)
    px0 = round(pcx - lay.piston_w / 2)
    px1 = px0 + lay.piston_w

    # barrel: chambers, piston, outline
    _fill_rect(img, lay.ix0, lay.iy0, px0, lay.iy1, _pressure_color(pp, p_atm, p_supply))
    _fill_rect(img, px1, lay.iy0, lay.ix1, lay.iy1, _pressure_color(pn, p_atm, p_supply))
    _rect_outline(img, lay.bx0, lay.by0, lay.bx1, lay.by1, OUTLINE_COLOR, lay.wall_t)
    # rod through the right end cap, rod-end plate
    rod_end = round(pcx + lay.rod_len)
    _fill_rect(img, px1, lay.ry0, rod_end, lay.ry1, ROD_COLOR)
    _fill_rect(img, px0, lay.iy0, px1, lay.iy1, PISTON_COLOR)
    plate_x1 = rod_end + lay.plate_w
    _fill_rect(img, rod_end, lay.plate_y0, plate_x1, lay.plate_y1, OUTLINE_COLOR)
    # spring: zigzag between plate and wall
    lead = max(2, round(0.01 * width))
    n_zig = 9  # interior vertices, alternating above / below the axis
    xs = np.concatenate(
        (
            [plate_x1],
            np.linspace(plate_x1 + lead, lay.wall_x0 - 1 - lead, n_zig + 2),
            [lay.wall_x0 - 1],
        )
    )
    ys = np.full(xs.shape, lay.cy)
    ys[2:-2:2] -= lay.spring_amp
    ys[3:-2:2] += lay.spring_amp
    _polyline(img, xs, ys, SPRING_COLOR, 2)

    # setpoint marker
    sfrac = min(1.0, max(0.0, setpoint / stroke + 0.5))
    scx = round(lay.column(sfrac))
    y_tip = lay.scale_y - 2
    _paint_mask(img, scx - lay.tri_half, y_tip - lay.tri_half, lay.tri_mask, SETPOINT_COLOR)

    # voltage bar
    vfrac = min(1.0, max(-1.0, voltage / max_voltage))
    half_len = lay.vxc - lay.vx0 - 1
    vlen = round(abs(vfrac) * half_len)
    if vlen > 0:
        if vfrac > 0:
            _fill_rect(
                img,
                lay.vxc + 1,
                lay.vy0 + 1,
                lay.vxc + 1 + vlen,
                lay.vy1 - 1,
                POSITIVE_VOLTAGE_COLOR,
            )
        else:
            _fill_rect(
                img, lay.vxc - vlen, lay.vy0 + 1, lay.vxc, lay.vy1 - 1, NEGATIVE_VOLTAGE_COLOR
            )
    return img


# --------------------------------------------------------------------------------------------
# human mode
# --------------------------------------------------------------------------------------------
def _headless() -> bool:
    """True on Linux when no X11/Wayland display is set and SDL_VIDEODRIVER is not chosen."""
    return (
        sys.platform.startswith("linux")
        and not os.environ.get("DISPLAY")
        and not os.environ.get("WAYLAND_DISPLAY")
        and not os.environ.get("SDL_VIDEODRIVER")
    )


class HumanRenderer:
    """Show frames from `render_frame` in a pygame window.

    The window opens lazily on the first `show`; pygame is imported only then, so the
    class can be constructed without pygame installed (``rgb_array`` mode never needs it).

    Headless machines: if, on Linux, neither ``DISPLAY`` nor ``WAYLAND_DISPLAY`` is set and
    ``SDL_VIDEODRIVER`` is not set either, `show` sets ``SDL_VIDEODRIVER=dummy`` (SDL's
    offscreen driver) in the process environment before initialising the display, and it does the
    same if initialising the display fails. Frames are then drawn to an invisible surface, so an
    environment made with ``render_mode="human"`` can be constructed and stepped (e.g. by
    Gymnasium's ``check_env``) without a display. `headless` tells which case happened.

    Parameters
    ----------
    title : str, optional
        Window caption.
    """

    def __init__(self, title: str = "pneumatic-gym") -> None:
        self.title = title
        self.headless = False
        self._pg: Any = None
        self._screen: Any = None
        self._clock: Any = None

    @property
    def is_open(self) -> bool:
        """Whether a window (or offscreen surface) is currently open."""
        return self._screen is not None

    def _pygame(self) -> Any:
        if self._pg is None:
            os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
            try:
                import pygame
            except ImportError as exc:
                raise ImportError(
                    'render_mode="human" needs pygame: pip install "pneumatic-gym[render]"'
                ) from exc
            self._pg = pygame
        return self._pg

    def _open(self, width: int, height: int) -> None:
        pg = self._pygame()
        if _headless():
            os.environ["SDL_VIDEODRIVER"] = "dummy"
            self.headless = True
        try:
            pg.display.init()
            screen = pg.display.set_mode((width, height))
        except pg.error:
            # no usable video device: fall back to SDL's offscreen driver
            pg.display.quit()
            os.environ["SDL_VIDEODRIVER"] = "dummy"
            self.headless = True
            pg.display.init()
            screen = pg.display.set_mode((width, height))
        if os.environ.get("SDL_VIDEODRIVER") in ("dummy", "offscreen"):
            self.headless = True
        pg.display.set_caption(self.title)
        self._screen = screen
        self._clock = pg.time.Clock()

    def show(self, frame: np.ndarray, fps: float | None = None) -> None:
        """Display one frame, then wait to keep at most ``fps`` frames per second.

        Parameters
        ----------
        frame : numpy.ndarray
            RGB image of shape ``(height, width, 3)``, e.g. from `render_frame`. The window
            is (re)sized to the frame.
        fps : float or None, optional
            Frame-rate cap; ``None`` or ``<= 0`` shows the frame without waiting.

        Raises
        ------
        ValueError
            If ``frame`` does not have shape ``(height, width, 3)``.
        ImportError
            If pygame is not installed.
        """
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"frame must have shape (height, width, 3), got {frame.shape}")
        if frame.dtype != np.uint8:
            frame = np.clip(frame, 0, 255).astype(np.uint8)
        height, width = frame.shape[:2]
        if self._screen is None or self._screen.get_size() != (width, height):
            if self._screen is None:
                self._open(width, height)
            else:
                self._screen = self._pg.display.set_mode((width, height))
        pg = self._pg
        surface = pg.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1)))
        self._screen.blit(surface, (0, 0))
        pg.event.pump()
        pg.display.flip()
        if fps is not None and fps > 0:
            self._clock.tick(fps)

    def close(self) -> None:
        """Close the window; a later `show` opens a new one. Safe to call repeatedly."""
        if self._screen is not None:
            self._pg.display.quit()
            self._screen = None
            self._clock = None

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter shutdown
        try:
            self.close()
        except Exception:
            pass
