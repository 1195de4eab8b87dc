"""Headless-capable pygame-ce rendering for the nmpc_gym environments.

A :class:`Renderer` maps a rectangular window of the world (metres, y up) onto a pixel
canvas with a uniform scale, so that shapes keep their aspect ratio and the world window is
centred on the canvas. Drawing helpers take world coordinates; :meth:`Renderer.finish`
either returns the frame as an ``(height, width, 3)`` ``uint8`` array (``"rgb_array"``) or
shows it in a window (``"human"``).

Each plant draws its frames in its own package (``nmpc_gym.plants.<name>.drawing``), from
plain numbers, with a renderer and the checked helpers of this module
(:func:`as_point`, :func:`check_renderer`, :func:`draw_time`, ...), returning whatever
:meth:`Renderer.finish` returns. pygame is imported only when a renderer is
created, so importing this module needs no display and no pygame.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from numbers import Integral, Real
from typing import Any

import numpy as np
from gymnasium.error import DependencyNotInstalled

__all__ = [
    "BACKGROUND",
    "BASE_COLOR",
    "BLACK",
    "BOOM_COLOR",
    "EE_COLOR",
    "GREY",
    "GRID_COLOR",
    "GROUND_COLOR",
    "GROUND_FILL_COLOR",
    "HEADING_COLOR",
    "JOINT_COLOR",
    "LIGHT_GREY",
    "LINK_COLOR",
    "LOAD_COLOR",
    "PATH_COLOR",
    "PULLEY_COLOR",
    "REF_COLOR",
    "REF_TRAIL_COLOR",
    "RENDER_MODES",
    "ROBOT_COLOR",
    "ROPE_COLOR",
    "TEXT_COLOR",
    "TRAIL_COLOR",
    "WHEEL_COLOR",
    "WHITE",
    "Renderer",
    "as_finite",
    "as_point",
    "as_points",
    "as_positive",
    "check_renderer",
    "draw_time",
    "rotation",
]

Color = tuple[int, int, int] | tuple[int, int, int, int]

RENDER_MODES: tuple[str, ...] = ("rgb_array", "human")

WHITE: tuple[int, int, int] = (255, 255, 255)
BLACK: tuple[int, int, int] = (0, 0, 0)
GREY: tuple[int, int, int] = (150, 150, 150)
LIGHT_GREY: tuple[int, int, int] = (205, 205, 205)
BACKGROUND: tuple[int, int, int] = WHITE
TEXT_COLOR: tuple[int, int, int] = BLACK
GRID_COLOR: tuple[int, int, int] = (232, 232, 232)
GROUND_COLOR: tuple[int, int, int] = (90, 70, 50)
GROUND_FILL_COLOR: tuple[int, int, int] = (225, 215, 200)
REF_COLOR: tuple[int, int, int] = (220, 40, 40)

BASE_COLOR: tuple[int, int, int] = (70, 70, 70)
LINK_COLOR: tuple[int, int, int] = (40, 90, 200)
JOINT_COLOR: tuple[int, int, int] = (20, 20, 20)
EE_COLOR: tuple[int, int, int] = (230, 120, 0)

BOOM_COLOR: tuple[int, int, int] = (230, 160, 0)
ROPE_COLOR: tuple[int, int, int] = (40, 40, 40)
PULLEY_COLOR: tuple[int, int, int] = (60, 60, 160)
LOAD_COLOR: tuple[int, int, int] = (40, 90, 200)
PATH_COLOR: tuple[int, int, int] = (120, 180, 120)

ROBOT_COLOR: tuple[int, int, int] = (40, 90, 200)
WHEEL_COLOR: tuple[int, int, int] = (30, 30, 30)
HEADING_COLOR: tuple[int, int, int] = (255, 210, 0)
TRAIL_COLOR: tuple[int, int, int] = (120, 160, 230)
REF_TRAIL_COLOR: tuple[int, int, int] = (240, 150, 150)

_PX_LIMIT = 1_000_000


def _import_pygame() -> Any:
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as exc:
        raise DependencyNotInstalled(
            "pygame-ce is not installed, run `pip install pygame-ce`"
        ) from exc
    return pygame


def _is_real(x: object) -> bool:
    return isinstance(x, Real | np.floating | np.integer) and not isinstance(x, bool | np.bool_)


def _is_int(x: object) -> bool:
    return isinstance(x, Integral | np.integer) and not isinstance(x, bool | np.bool_)


def as_finite(value: object, name: str) -> float:
    if not _is_real(value):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def as_positive(value: object, name: str) -> float:
    v = as_finite(value, name)
    if v <= 0.0:
        raise ValueError(f"{name} must be positive, got {v}")
    return v


def _int_at_least(value: object, name: str, minimum: int) -> int:
    if not _is_int(value):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    v = int(value)
    if v < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {v}")
    return v


def _color(value: object, name: str = "color") -> Color:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise TypeError(f"{name} must be an (r, g, b) or (r, g, b, a) tuple, got {value!r}")
    items = list(value)
    if len(items) not in (3, 4) or not all(_is_int(c) for c in items):
        raise ValueError(f"{name} must be 3 or 4 integers in [0, 255], got {value!r}")
    channels = tuple(int(c) for c in items)
    if not all(0 <= c <= 255 for c in channels):
        raise ValueError(f"{name} channels must lie in [0, 255], got {value!r}")
    return channels  # type: ignore[return-value]


def as_point(p: object, name: str = "point") -> np.ndarray:
    try:
        arr = np.asarray(p, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a pair of numbers, got {p!r}") from exc
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def as_points(points: object, name: str = "points") -> np.ndarray:
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be an (n, 2) array of numbers") from exc
    if arr.size == 0:
        return np.zeros((0, 2))
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _nice_spacing(span: float, target_lines: int = 8) -> float:
    raw = span / target_lines
    exponent = math.floor(math.log10(raw))
    base = 10.0**exponent
    for factor in (1.0, 2.0, 5.0, 10.0):
        if raw <= factor * base:
            return factor * base
    return 10.0 * base


class Renderer:
    """Map a world window (metres, y up) onto a pygame canvas and present frames.

    Parameters
    ----------
    render_mode : str
        ``"rgb_array"`` (:meth:`finish` returns the frame) or ``"human"`` (:meth:`finish`
        shows the frame in a window, created on the first call).
    world_bounds : tuple of float
        ``(xmin, xmax, ymin, ymax)`` of the world window in metres. The window is shown
        with a uniform scale and centred on the canvas, so it is fully visible and may be
        padded along one axis.
    size : tuple of int, optional
        Canvas ``(width, height)`` in pixels.
    fps : int, optional
        Frame rate the ``"human"`` window is throttled to.
    title : str, optional
        Caption of the ``"human"`` window.

    Raises
    ------
    ValueError
        If ``render_mode`` is not one of :data:`RENDER_MODES`, the bounds are empty or not
        finite, or ``size``/``fps`` are not positive.
    TypeError
        If an argument has the wrong type.
    gymnasium.error.DependencyNotInstalled
        If pygame-ce is not installed.
    """

    def __init__(
        self,
        render_mode: str,
        world_bounds: tuple[float, float, float, float],
        size: tuple[int, int] = (600, 600),
        fps: int = 50,
        title: str = "nmpc_gym",
    ) -> None:
        if not isinstance(render_mode, str) or render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode must be one of {list(RENDER_MODES)}, got {render_mode!r}"
            )
        if not isinstance(size, Sequence | np.ndarray) or len(size) != 2:
            raise TypeError(f"size must be a (width, height) pair of ints, got {size!r}")
        width = _int_at_least(size[0], "size[0] (width)", 1)
        height = _int_at_least(size[1], "size[1] (height)", 1)
        if not isinstance(title, str):
            raise TypeError(f"title must be a str, got {type(title).__name__}")
        self.render_mode: str = render_mode
        self.size: tuple[int, int] = (width, height)
        self.fps: int = _int_at_least(fps, "fps", 1)
        self.title: str = title
        self._scale = 1.0
        self._center = np.zeros(2)
        self.world_bounds: tuple[float, float, float, float] = self._check_bounds(world_bounds)
        self.set_bounds(self.world_bounds)

        self._pygame = _import_pygame()
        self._surface = self._pygame.Surface(self.size)
        self._surface.fill(BACKGROUND)
        self._font: Any = None
        self._font_failed = False
        self._window: Any = None
        self._clock: Any = None

    @staticmethod
    def _check_bounds(bounds: object) -> tuple[float, float, float, float]:
        if isinstance(bounds, str) or not isinstance(bounds, Sequence | np.ndarray):
            raise TypeError(f"world_bounds must be (xmin, xmax, ymin, ymax), got {bounds!r}")
        if len(bounds) != 4:
            raise ValueError(
                f"world_bounds must have 4 entries (xmin, xmax, ymin, ymax), got {len(bounds)}"
            )
        xmin, xmax, ymin, ymax = (as_finite(b, f"world_bounds[{i}]") for i, b in enumerate(bounds))
        if xmax <= xmin:
            raise ValueError(f"world_bounds needs xmax > xmin, got xmin={xmin}, xmax={xmax}")
        if ymax <= ymin:
            raise ValueError(f"world_bounds needs ymax > ymin, got ymin={ymin}, ymax={ymax}")
        return xmin, xmax, ymin, ymax

    def set_bounds(self, world_bounds: tuple[float, float, float, float]) -> None:
        """Show the world window ``(xmin, xmax, ymin, ymax)``, centred, uniform scale.

        Parameters
        ----------
        world_bounds : tuple of float
            New world window in metres; requires ``xmax > xmin`` and ``ymax > ymin``.
        """
        xmin, xmax, ymin, ymax = self._check_bounds(world_bounds)
        width, height = self.size
        self._scale = min(width / (xmax - xmin), height / (ymax - ymin))
        self._center = np.array([0.5 * (xmin + xmax), 0.5 * (ymin + ymax)])

    def set_view(self, center: Sequence[float] | np.ndarray, half_width: float) -> None:
        """Centre the view on ``center`` showing ``2 * half_width`` metres horizontally.

        The vertical extent follows from the canvas aspect ratio.

        Parameters
        ----------
        center : array_like, shape (2,)
            World point shown at the canvas centre.
        half_width : float
            Half of the visible width in metres, positive.
        """
        c = as_point(center, "center")
        hw = as_positive(half_width, "half_width")
        self._scale = self.size[0] / (2.0 * hw)
        self._center = c

    @property
    def scale(self) -> float:
        """Pixels per metre."""
        return self._scale

    @property
    def view_bounds(self) -> tuple[float, float, float, float]:
        """World window ``(xmin, xmax, ymin, ymax)`` covered by the whole canvas."""
        hw = 0.5 * self.size[0] / self._scale
        hh = 0.5 * self.size[1] / self._scale
        cx, cy = float(self._center[0]), float(self._center[1])
        return cx - hw, cx + hw, cy - hh, cy + hh

    @property
    def surface(self) -> Any:
        """The pygame surface frames are drawn on."""
        return self._surface

    def to_screen(self, p: Sequence[float] | np.ndarray) -> tuple[int, int]:
        """Map a world point (metres, y up) to integer pixel coordinates (row down).

        Parameters
        ----------
        p : array_like, shape (2,)
            World point ``(x, y)``.

        Returns
        -------
        tuple of int
            Pixel ``(column, row)``; far-away points are clamped to a large finite range.
        """
        return self._to_screen_many(as_point(p)[None, :])[0]

    def _to_screen_many(self, pts: np.ndarray) -> list[tuple[int, int]]:
        width, height = self.size
        sx = 0.5 * width + (pts[:, 0] - self._center[0]) * self._scale
        sy = 0.5 * height - (pts[:, 1] - self._center[1]) * self._scale
        sx = np.clip(np.rint(sx), -_PX_LIMIT, _PX_LIMIT).astype(np.int64)
        sy = np.clip(np.rint(sy), -_PX_LIMIT, _PX_LIMIT).astype(np.int64)
        return [(int(a), int(b)) for a, b in zip(sx, sy, strict=True)]

    def length_px(self, length_m: float, minimum: int = 1) -> int:
        """Convert a world length to whole pixels, at least ``minimum``."""
        return max(int(minimum), int(round(as_finite(length_m, "length_m") * self._scale)))

    def begin(self, background: Color = BACKGROUND) -> None:
        """Start a frame by filling the canvas with ``background``."""
        self._surface.fill(_color(background, "background"))

    def line(
        self,
        p0: Sequence[float] | np.ndarray,
        p1: Sequence[float] | np.ndarray,
        color: Color,
        width_px: int = 2,
    ) -> None:
        """Draw a straight line between two world points."""
        a, b = self._to_screen_many(np.stack([as_point(p0, "p0"), as_point(p1, "p1")]))
        self._pygame.draw.line(
            self._surface, _color(color), a, b, _int_at_least(width_px, "width_px", 1)
        )

    def polyline(
        self,
        points: Sequence[Sequence[float]] | np.ndarray,
        color: Color,
        width_px: int = 1,
        closed: bool = False,
    ) -> None:
        """Draw connected line segments through ``points`` (shape ``(n, 2)``).

        Fewer than two points draw nothing.
        """
        pts = as_points(points)
        col = _color(color)
        width = _int_at_least(width_px, "width_px", 1)
        if len(pts) < 2:
            return
        self._pygame.draw.lines(self._surface, col, bool(closed), self._to_screen_many(pts), width)

    def dashed_polyline(
        self,
        points: Sequence[Sequence[float]] | np.ndarray,
        color: Color,
        width_px: int = 1,
        dash_px: int = 8,
        gap_px: int = 6,
    ) -> None:
        """Draw a dashed polyline through ``points``; dash and gap lengths are in pixels."""
        pts = as_points(points)
        col = _color(color)
        width = _int_at_least(width_px, "width_px", 1)
        dash = _int_at_least(dash_px, "dash_px", 1)
        gap = _int_at_least(gap_px, "gap_px", 0)
        if len(pts) < 2:
            return
        screen = np.asarray(self._to_screen_many(pts), dtype=np.float64)
        period = float(dash + gap)
        phase = 0.0
        draw = self._pygame.draw.line
        for a, b in zip(screen[:-1], screen[1:], strict=True):
            seg = b - a
            seg_len = float(np.hypot(seg[0], seg[1]))
            if seg_len == 0.0:
                continue
            direction = seg / seg_len
            s = 0.0
            while s < seg_len:
                offset = phase % period
                if offset < dash:
                    step = min(dash - offset, seg_len - s)
                    p = a + direction * s
                    q = a + direction * (s + step)
                    draw(self._surface, col, p.round().tolist(), q.round().tolist(), width)
                else:
                    step = min(period - offset, seg_len - s)
                s += step
                phase += step

    def circle(
        self,
        center: Sequence[float] | np.ndarray,
        radius_m: float | None = None,
        radius_px: int | None = None,
        color: Color = BLACK,
        width_px: int = 0,
    ) -> None:
        """Draw a circle; give exactly one of ``radius_m`` (metres) or ``radius_px``.

        ``width_px = 0`` fills the circle, a positive width draws its outline.
        """
        if (radius_m is None) == (radius_px is None):
            raise ValueError("give exactly one of radius_m and radius_px")
        if radius_m is not None:
            radius = self.length_px(as_positive(radius_m, "radius_m"))
        else:
            radius = _int_at_least(radius_px, "radius_px", 1)
        c = self._to_screen_many(as_point(center, "center")[None, :])[0]
        self._pygame.draw.circle(
            self._surface, _color(color), c, radius, _int_at_least(width_px, "width_px", 0)
        )

    def polygon(
        self,
        points: Sequence[Sequence[float]] | np.ndarray,
        color: Color,
        width_px: int = 0,
    ) -> None:
        """Draw a polygon with vertices ``points`` (shape ``(n, 2)``, ``n >= 3``).

        ``width_px = 0`` fills the polygon, a positive width draws its outline.
        """
        pts = as_points(points)
        if len(pts) < 3:
            raise ValueError(f"a polygon needs at least 3 points, got {len(pts)}")
        self._pygame.draw.polygon(
            self._surface,
            _color(color),
            self._to_screen_many(pts),
            _int_at_least(width_px, "width_px", 0),
        )

    def grid(self, spacing: float | None = None, color: Color = GRID_COLOR) -> None:
        """Draw grid lines over the visible world window.

        Parameters
        ----------
        spacing : float, optional
            Grid spacing in metres; by default a round number giving about 8 lines.
        color : tuple of int, optional
            Line colour.
        """
        xmin, xmax, ymin, ymax = self.view_bounds
        if spacing is None:
            step = _nice_spacing(max(xmax - xmin, ymax - ymin))
        else:
            step = as_positive(spacing, "spacing")
        if max(xmax - xmin, ymax - ymin) / step > 500:
            return
        col = _color(color)
        for x in np.arange(math.ceil(xmin / step), math.floor(xmax / step) + 1) * step:
            self.line((x, ymin), (x, ymax), col, 1)
        for y in np.arange(math.ceil(ymin / step), math.floor(ymax / step) + 1) * step:
            self.line((xmin, y), (xmax, y), col, 1)

    def text(
        self,
        s: str,
        pos_px: tuple[int, int],
        color: Color = TEXT_COLOR,
        font_size: int = 20,
    ) -> None:
        """Write ``s`` with its top-left corner at pixel ``pos_px``.

        Uses pygame's default font; does nothing if the font module is unavailable.
        """
        if not isinstance(s, str):
            raise TypeError(f"s must be a str, got {type(s).__name__}")
        if not isinstance(pos_px, Sequence) or len(pos_px) != 2:
            raise TypeError(f"pos_px must be a (column, row) pair of ints, got {pos_px!r}")
        pos = (
            _int_at_least(pos_px[0], "pos_px[0]", -_PX_LIMIT),
            _int_at_least(pos_px[1], "pos_px[1]", -_PX_LIMIT),
        )
        col = _color(color)
        font = self._get_font(_int_at_least(font_size, "font_size", 1))
        if font is None:
            return
        try:
            image = font.render(s, True, col)
        except Exception:
            return
        self._surface.blit(image, pos)

    def _get_font(self, font_size: int) -> Any:
        if self._font_failed:
            return None
        if self._font is not None and self._font[0] == font_size:
            return self._font[1]
        try:
            pg_font = self._pygame.font
            if not pg_font.get_init():
                pg_font.init()
            font = pg_font.Font(None, font_size)
        except Exception:
            self._font_failed = True
            return None
        self._font = (font_size, font)
        return font

    def finish(self) -> np.ndarray | None:
        """End the frame.

        Returns
        -------
        numpy.ndarray or None
            In ``"rgb_array"`` mode a fresh ``uint8`` array of shape ``(height, width, 3)``;
            in ``"human"`` mode ``None`` after the frame was shown and the clock ticked.

        Raises
        ------
        RuntimeError
            If the ``"human"`` window cannot be opened.
        """
        pygame = self._pygame
        if self.render_mode == "rgb_array":
            frame = pygame.surfarray.array3d(self._surface)
            return np.ascontiguousarray(np.transpose(frame, (1, 0, 2)), dtype=np.uint8)
        if self._window is None:
            try:
                pygame.display.init()
                self._window = pygame.display.set_mode(self.size)
            except pygame.error as exc:
                raise RuntimeError(
                    f"could not open a pygame window ({exc}); use render_mode='rgb_array' or "
                    "set SDL_VIDEODRIVER=dummy for headless use"
                ) from exc
            pygame.display.set_caption(self.title)
            self._clock = pygame.time.Clock()
        self._window.blit(self._surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self.fps)
        return None

    def close(self) -> None:
        """Close the window if one was opened; safe to call repeatedly."""
        if self._window is not None:
            self._pygame.display.quit()
            self._window = None
            self._clock = None


def check_renderer(r: object) -> Renderer:
    if not isinstance(r, Renderer):
        raise TypeError(f"r must be a Renderer, got {type(r).__name__}")
    return r


def draw_time(r: Renderer, time: float | None) -> None:
    if time is not None:
        r.text(f"t = {as_finite(time, 'time'):.2f} s", (8, 8))


def rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])
