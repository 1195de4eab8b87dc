"""Tests of the headless pygame rendering helpers."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import importlib.util  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from types import ModuleType  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip("pygame")


def _load_rendering() -> ModuleType:
    try:
        from nmpc_gym.envs import rendering

        return rendering
    except Exception:
        path = Path(__file__).resolve().parents[2] / "nmpc_gym" / "envs" / "rendering.py"
        spec = importlib.util.spec_from_file_location("_nmpc_gym_rendering", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        return module


rendering = _load_rendering()
from nmpc_gym.plants.arm.drawing import draw_arm  # noqa: E402
from nmpc_gym.plants.crane.drawing import draw_crane  # noqa: E402
from nmpc_gym.plants.mobile_robot.drawing import draw_mobile_robot  # noqa: E402

Renderer = rendering.Renderer
BG = np.array(rendering.BACKGROUND, dtype=np.uint8)


def _is_bg(frame: np.ndarray, row: int, col: int) -> bool:
    return bool(np.all(frame[row, col] == BG))


def _blank(frame: np.ndarray, row: int, col: int) -> bool:
    pixel = tuple(int(c) for c in frame[row, col])
    return pixel in (rendering.BACKGROUND, rendering.GRID_COLOR)


def _non_bg(frame: np.ndarray) -> np.ndarray:
    return np.any(frame != BG, axis=-1)


def _rgb(bounds=(-1.0, 1.0, -1.0, 1.0), size=(200, 160)) -> Renderer:
    return Renderer("rgb_array", bounds, size=size)


def test_rgb_array_frame_shape_dtype_and_background() -> None:
    r = _rgb(size=(120, 80))
    r.begin()
    frame = r.finish()
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (80, 120, 3)
    assert frame.dtype == np.uint8
    assert np.all(frame == BG)
    r.close()
    r.close()


def test_begin_background_colour() -> None:
    r = _rgb(size=(30, 20))
    r.begin((10, 20, 30))
    frame = r.finish()
    assert np.all(frame == np.array([10, 20, 30], dtype=np.uint8))


def test_frames_are_independent_copies() -> None:
    r = _rgb()
    r.begin()
    first = r.finish()
    r.line((-1.0, 0.0), (1.0, 0.0), (0, 0, 0), 3)
    second = r.finish()
    assert np.all(first == BG)
    assert not np.all(second == BG)


def test_line_across_centre_marks_centre_pixel() -> None:
    r = _rgb(size=(101, 81))
    r.begin()
    assert _is_bg(r.finish(), 40, 50)
    r.line((-1.0, 0.0), (1.0, 0.0), (255, 0, 0), 3)
    frame = r.finish()
    assert tuple(frame[40, 50]) == (255, 0, 0)
    assert _is_bg(frame, 5, 50)


def test_to_screen_y_up_and_centred_aspect() -> None:
    r = _rgb(bounds=(0.0, 2.0, 0.0, 1.0), size=(400, 400))
    assert r.scale == pytest.approx(200.0)
    assert r.to_screen((1.0, 0.5)) == (200, 200)
    col_low, row_low = r.to_screen((1.0, 0.0))
    col_high, row_high = r.to_screen((1.0, 1.0))
    assert row_high < row_low
    assert col_high == col_low
    assert r.to_screen((0.0, 0.5))[0] < r.to_screen((2.0, 0.5))[0]
    assert r.to_screen((0.0, 0.0)) == (0, 300)
    xmin, xmax, ymin, ymax = r.view_bounds
    assert (xmin, xmax) == pytest.approx((0.0, 2.0))
    assert (ymin, ymax) == pytest.approx((-0.5, 1.5))


def test_set_view_recentres_and_keeps_aspect() -> None:
    r = _rgb(size=(200, 100))
    r.set_view((5.0, -3.0), 2.0)
    assert r.to_screen((5.0, -3.0)) == (100, 50)
    assert r.scale == pytest.approx(50.0)
    assert r.view_bounds == pytest.approx((3.0, 7.0, -4.0, -2.0))
    with pytest.raises(ValueError):
        r.set_view((0.0, 0.0), 0.0)
    with pytest.raises(ValueError):
        r.set_view((0.0, 0.0, 1.0), 1.0)


@pytest.mark.parametrize("mode", ["rgb", "ansi", "", "RGB_ARRAY"])
def test_invalid_render_mode(mode: str) -> None:
    with pytest.raises(ValueError, match="rgb_array"):
        Renderer(mode, (0.0, 1.0, 0.0, 1.0))


@pytest.mark.parametrize(
    "bounds",
    [
        (1.0, 1.0, 0.0, 1.0),
        (1.0, 0.0, 0.0, 1.0),
        (0.0, 1.0, 2.0, 1.0),
        (0.0, math.inf, 0.0, 1.0),
        (0.0, 1.0, 0.0),
    ],
)
def test_bad_world_bounds(bounds) -> None:
    with pytest.raises(ValueError):
        Renderer("rgb_array", bounds)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        Renderer("rgb_array", (0.0, 1.0, 0.0, 1.0), size=(0, 10))
    with pytest.raises(TypeError):
        Renderer("rgb_array", (0.0, 1.0, 0.0, 1.0), size=(10.5, 10))
    with pytest.raises(ValueError):
        Renderer("rgb_array", (0.0, 1.0, 0.0, 1.0), fps=0)
    r = _rgb()
    with pytest.raises(ValueError):
        r.circle((0.0, 0.0), color=(0, 0, 0))
    with pytest.raises(ValueError):
        r.circle((0.0, 0.0), radius_m=0.1, radius_px=3)
    with pytest.raises(ValueError):
        r.line((0.0, 0.0), (1.0, 0.0), (0, 0, 300))
    with pytest.raises(ValueError):
        r.polygon([(0.0, 0.0), (1.0, 0.0)], (0, 0, 0))
    with pytest.raises(ValueError):
        r.to_screen((math.nan, 0.0))
    with pytest.raises(ValueError):
        r.polyline(np.zeros((3, 3)), (0, 0, 0))


def test_drawing_helpers_draw_where_expected() -> None:
    r = _rgb(size=(200, 200))
    r.begin()
    r.circle((0.5, 0.5), radius_m=0.1, color=(0, 0, 255))
    r.circle((-0.5, -0.5), radius_px=5, color=(0, 255, 0), width_px=1)
    r.polygon([(-0.6, 0.4), (-0.4, 0.4), (-0.5, 0.6)], (255, 0, 0))
    r.polyline([(0.2, -0.5), (0.8, -0.5)], (0, 0, 0), 3)
    r.dashed_polyline([(-1.0, 0.0), (1.0, 0.0)], (0, 0, 0), 1)
    r.polyline([(0.0, 0.0)], (0, 0, 0))
    r.text("t = 1.00 s", (2, 2))
    frame = r.finish()
    assert tuple(frame[r.to_screen((0.5, 0.5))[::-1]]) == (0, 0, 255)
    assert _is_bg(frame, *r.to_screen((-0.5, -0.5))[::-1])
    assert tuple(frame[r.to_screen((-0.5, 0.45))[::-1]]) == (255, 0, 0)
    assert tuple(frame[r.to_screen((0.5, -0.5))[::-1]]) == (0, 0, 0)
    assert _non_bg(frame[100, :]).sum() < 200
    assert _non_bg(frame[100, :]).sum() > 50


def test_text_draws_pixels() -> None:
    r = _rgb(size=(200, 100))
    r.begin()
    r.text("t = 1.23 s", (5, 5))
    frame = r.finish()
    assert _non_bg(frame[:40, :120]).any()


def test_arm_at_zero_extends_to_the_right_only() -> None:
    r = _rgb(bounds=(-1.2, 1.2, -1.2, 1.2), size=(240, 240))
    frame = draw_arm(r, (0.0, 0.0), 0.5, 0.5, time=1.23)
    assert frame.shape == (240, 240, 3)
    _, row0 = r.to_screen((0.0, 0.0))
    right = frame[row0, r.to_screen((0.3, 0.0))[0]]
    tip = frame[row0, r.to_screen((0.95, 0.0))[0]]
    assert not np.all(right == BG)
    assert not np.all(tip == BG)
    for x in (-0.4, -0.7, -0.95):
        assert _is_bg(frame, row0, r.to_screen((x, 0.0))[0])
    above = frame[r.to_screen((0.5, 0.5))[1], r.to_screen((0.5, 0.5))[0]]
    assert np.all(above == BG)
    assert _non_bg(frame[:30, :120]).any()


def test_arm_configuration_and_ghost() -> None:
    r = _rgb(bounds=(-1.2, 1.2, -1.2, 1.2), size=(240, 240))
    up = draw_arm(r, (math.pi / 2, 0.0), 0.5, 0.5)
    col, row = r.to_screen((0.0, 0.7))
    assert not _is_bg(up, row, col)
    assert _is_bg(up, *r.to_screen((0.7, 0.0))[::-1])
    ghost = draw_arm(r, (math.pi / 2, 0.0), 0.5, 0.5, q_ref=(0.0, 0.0))
    pixel = ghost[r.to_screen((0.7, 0.0))[1], r.to_screen((0.7, 0.0))[0]]
    assert tuple(pixel) == rendering.GREY
    with pytest.raises(ValueError):
        draw_arm(r, (0.0, 0.0), -0.5, 0.5)
    with pytest.raises(ValueError):
        draw_arm(r, (0.0, 0.0, 0.0), 0.5, 0.5)


def test_crane_load_is_below_pivot() -> None:
    r = _rgb(bounds=(-0.5, 2.5, -0.2, 2.0), size=(300, 220))
    load = (1.5, 0.4)
    frame = draw_crane(
        r,
        pivot=(0.0, 0.2),
        boom_tip=(1.5, 1.6),
        point_a=(0.1, 0.5),
        pulley_b=(1.0, 1.2),
        load=load,
        load_ref=(2.0, 0.6),
        path=np.array([[1.5, 0.4], [1.75, 0.5], [2.0, 0.6]]),
        time=0.5,
    )
    assert frame.shape == (220, 300, 3)
    lc, lr = r.to_screen(load)
    pc, pr = r.to_screen((0.0, 0.2))
    assert tuple(frame[lr, lc]) == rendering.LOAD_COLOR
    _, tip_r = r.to_screen((1.5, 1.6))
    assert lr > tip_r
    assert not _is_bg(frame, pr, pc)
    ground_row = r.to_screen((0.0, 0.0))[1]
    assert ground_row > lr
    assert _non_bg(frame[ground_row]).all()
    ref_c, ref_r = r.to_screen((2.0, 0.6))
    assert _is_bg(frame, ref_r, ref_c)
    ref_mask = np.all(frame == np.array(rendering.REF_COLOR, dtype=np.uint8), axis=-1)
    assert ref_mask[ref_r - 14 : ref_r + 15, ref_c - 14 : ref_c + 15].any()
    assert not ref_mask[ref_r - 5 : ref_r + 6, ref_c - 5 : ref_c + 6].any()
    mid_c, mid_r = r.to_screen((0.55, 0.85))
    assert not _is_bg(frame, mid_r, mid_c) or not _is_bg(frame, mid_r + 1, mid_c)


def test_crane_load_pixel_follows_load() -> None:
    r = _rgb(bounds=(-0.5, 2.5, -0.2, 2.0), size=(300, 220))
    kwargs = dict(pivot=(0.0, 0.2), boom_tip=(1.5, 1.6), point_a=(0.1, 0.5), pulley_b=(1.0, 1.2))
    low = draw_crane(r, load=(1.5, 0.3), **kwargs)
    high = draw_crane(r, load=(1.5, 0.9), **kwargs)
    c, row = r.to_screen((1.5, 0.3))
    assert tuple(low[row, c]) == rendering.LOAD_COLOR
    assert tuple(high[row, c]) != rendering.LOAD_COLOR


def test_mobile_robot_frames_differ_with_pose() -> None:
    r = _rgb(bounds=(-2.0, 2.0, -2.0, 2.0), size=(200, 200))
    trail = np.array([[-1.5, -1.5], [-1.0, -1.2], [-0.5, -0.4]])
    a = draw_mobile_robot(
        r, (0.0, 0.0, 0.0), ref_pose=(1.0, 1.0, 0.5), trail=trail, ref_trail=trail + 0.2, time=2.0
    )
    b = draw_mobile_robot(
        r, (0.5, -0.5, 1.0), ref_pose=(1.0, 1.0, 0.5), trail=trail, ref_trail=trail + 0.2, time=2.0
    )
    assert a.shape == b.shape == (200, 200, 3)
    assert not np.array_equal(a, b)
    col, row = r.to_screen((0.1, 0.0))
    assert tuple(a[row, col]) in (rendering.ROBOT_COLOR, rendering.HEADING_COLOR)
    rc, rr = r.to_screen((1.0, 1.0))
    ref_pixels = np.all(a == np.array(rendering.REF_COLOR, dtype=np.uint8), axis=-1)
    assert ref_pixels[rr - 20 : rr + 20, rc - 20 : rc + 20].any()


def test_mobile_robot_heading_points_forward() -> None:
    r = _rgb(bounds=(-1.0, 1.0, -1.0, 1.0), size=(200, 200))
    east = draw_mobile_robot(r, (0.0, 0.0, 0.0), body_length=0.5)
    north = draw_mobile_robot(r, (0.0, 0.0, math.pi / 2), body_length=0.5)
    ahead_e = r.to_screen((0.25, 0.0))
    ahead_n = r.to_screen((0.0, 0.25))
    assert not _is_bg(east, ahead_e[1], ahead_e[0])
    assert not _is_bg(north, ahead_n[1], ahead_n[0])
    behind = r.to_screen((-0.5, 0.0))
    assert _blank(east, behind[1], behind[0])
    with pytest.raises(ValueError):
        draw_mobile_robot(r, (0.0, 0.0))


def test_mobile_robot_with_set_view() -> None:
    r = _rgb(size=(160, 120))
    r.set_view((10.0, 10.0), 1.0)
    frame = draw_mobile_robot(r, (10.0, 10.0, 0.3), trail=[(9.0, 9.5), (10.0, 10.0)])
    col, row = r.to_screen((10.0, 10.0))
    assert (col, row) == (80, 60)
    assert not _is_bg(frame, row, col)


def test_human_mode_headless() -> None:
    r = Renderer("human", (-1.0, 1.0, -1.0, 1.0), size=(64, 48), fps=1000, title="test")
    assert draw_arm(r, (0.3, 0.2), 0.4, 0.4, time=0.0) is None
    r.begin()
    r.line((-1.0, 0.0), (1.0, 0.0), (0, 0, 0))
    assert r.finish() is None
    r.close()
    r.close()
    assert r.finish() is None
    r.close()


def test_draw_functions_reject_non_renderer() -> None:
    with pytest.raises(TypeError):
        draw_arm(None, (0.0, 0.0), 1.0, 1.0)


def test_missing_pygame_raises_dependency_error(monkeypatch: pytest.MonkeyPatch) -> None:
    from gymnasium.error import DependencyNotInstalled

    monkeypatch.setitem(sys.modules, "pygame", None)
    with pytest.raises(DependencyNotInstalled, match="pygame-ce"):
        Renderer("rgb_array", (0.0, 1.0, 0.0, 1.0))
