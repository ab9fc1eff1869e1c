"""Intrinsic calibration: accuracy on rendered views, rejected views, and the bad-input messages."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ruanvision.calibrate.boards import Board, Detection
from ruanvision.calibrate.coverage import Coverage, covered_cells, grid_shape
from ruanvision.calibrate.intrinsics import calibrate_intrinsics, view_points
from ruanvision.calibrate.synthetic import calibration_poses
from ruanvision.errors import CalibrationError
from ruanvision.geometry.camera import Camera

from .conftest import SIZE, TRUE_DIST, TRUE_K, projected_detection, true_camera

# The targets on rendered views (12 views of a 9x6 chessboard here).
FOCAL_TOL = 0.003  # relative
PRINCIPAL_TOL_PX = 1.5
# The fitted lens model, compared where it matters: pixels over the whole image,
# corners included (where the fit extrapolates).
LENS_TOL_PX = 0.3


def _lens_error_px(K: np.ndarray, dist: np.ndarray) -> float:
    """Largest pixel distance, over a grid of the image, between where the true and the
    fitted models send the same rays, after removing their mean: a uniform shift is a
    principal point error (bounded apart), which a pose absorbs as a small rotation."""
    w, h = SIZE
    grid = np.stack(np.meshgrid(np.linspace(0, w - 1, 17), np.linspace(0, h - 1, 9)), axis=2)
    grid = grid.reshape(-1, 1, 2)
    rays = cv2.undistortPoints(grid, np.asarray(TRUE_K), np.asarray(TRUE_DIST))
    pts = np.concatenate([rays.reshape(-1, 2), np.ones((len(grid), 1))], axis=1)
    px, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    d = px.reshape(-1, 2) - grid.reshape(-1, 2)
    return float(np.linalg.norm(d - d.mean(axis=0), axis=1).max())


def test_rendered_session_meets_the_targets(chess_scene) -> None:
    res = calibrate_intrinsics(chess_scene.detections, chess_scene.board, SIZE, camera="front")
    K = np.asarray(TRUE_K)
    assert res.n_used == len(chess_scene.detections)
    assert abs(res.K[0, 0] / K[0, 0] - 1) < FOCAL_TOL
    assert abs(res.K[1, 1] / K[1, 1] - 1) < FOCAL_TOL
    assert np.abs(res.K[:2, 2] - K[:2, 2]).max() < PRINCIPAL_TOL_PX
    assert _lens_error_px(res.K, res.dist) < LENS_TOL_PX
    assert res.rms_px < 0.1
    assert res.dist.shape == (5,)
    assert res.coverage > 0.7 and not res.warnings


def test_golden_equals_opencv_on_the_same_points(chess_scene) -> None:
    """What calibrate_intrinsics fits is OpenCV's calibrateCamera on the detected corners."""
    res = calibrate_intrinsics(chess_scene.detections, chess_scene.board, SIZE)
    obj, img = zip(*(view_points(chess_scene.board, d) for d in chess_scene.detections), strict=True)
    rms, K, dist, _, _ = cv2.calibrateCamera(list(obj), list(img), SIZE, None, None)
    np.testing.assert_allclose(res.K, K, rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(res.dist, dist.ravel(), atol=1e-6)
    assert res.rms_px == pytest.approx(rms, rel=1e-6)


def test_a_bad_view_is_rejected_with_its_reason(chess_scene) -> None:
    dets = list(chess_scene.detections)
    bad = dets[3]
    rng = np.random.default_rng(0)
    # A wrong detection: every corner scattered by several pixels.
    dets[3] = Detection(bad.source, bad.size_px, bad.points_px + rng.normal(0, 4.0, bad.points_px.shape))
    blank = Detection("blank.png", SIZE, np.full_like(bad.points_px, np.nan), "no board found")
    res = calibrate_intrinsics([*dets, blank], chess_scene.board, SIZE)
    reports = {v.source: v for v in res.views}
    assert not reports[bad.source].used
    assert "reprojection" in (reports[bad.source].reason or "")
    assert not reports["blank.png"].used and reports["blank.png"].reason == "no board found"
    assert res.n_used == len(dets) - 1
    assert abs(res.K[0, 0] / TRUE_K[0][0] - 1) < FOCAL_TOL


@pytest.mark.parametrize("n", [4, 5, 8])
def test_distortion_models(chess_scene, n: int) -> None:
    res = calibrate_intrinsics(chess_scene.detections, chess_scene.board, SIZE, dist_coeffs=n)
    assert res.dist.shape == ((8,) if n == 8 else (5,))
    if n == 4:
        assert res.dist[4] == 0.0
    assert _lens_error_px(res.K, res.dist) < 2 * LENS_TOL_PX


# -- bad input: one line saying what to do --------------------------------------------

def _projected_session(n: int, **kw: object) -> tuple[Camera, Board, list[Detection]]:
    cam = true_camera()
    board = Board.parse("chessboard:9x6:10")
    rng = np.random.default_rng(3)
    poses = calibration_poses(cam, board, n, rng, **kw)  # type: ignore[arg-type]
    dets = [projected_detection(cam, board, r, t, f"v{k}.png", 0.05, rng) for k, (r, t) in enumerate(poses)]
    return cam, board, dets


def test_no_board_in_any_view() -> None:
    board = Board.parse("chessboard:9x6:10")
    blank = [Detection(f"b{k}.png", SIZE, np.full((54, 2), np.nan), "no board found") for k in range(3)]
    with pytest.raises(CalibrationError, match=r"front: none of the 3 views shows the board "
                                               r"chessboard:9x6:10: check the board spec"):
        calibrate_intrinsics(blank, board, SIZE, camera="front")


def test_too_few_views() -> None:
    _, board, dets = _projected_session(5)
    blank = Detection("b.png", SIZE, np.full((54, 2), np.nan), "no board found")
    with pytest.raises(CalibrationError) as info:
        calibrate_intrinsics([*dets, blank], board, SIZE, camera="side")
    msg = str(info.value)
    assert msg.startswith("side: only 5 of 6 views show the board (1 no board found)")
    assert "at least 8" in msg and "capture more views" in msg and "\n" not in msg


def test_views_only_in_the_centre() -> None:
    cam = true_camera()
    board = Board.parse("chessboard:9x6:10")
    rng = np.random.default_rng(4)
    dets = []
    for k in range(10):
        # A small board held in front of the lens, never leaving the image's middle.
        R = cv2.Rodrigues(np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0]))[0]
        t = np.array([rng.uniform(-10, 10) - 40, rng.uniform(-10, 10) - 25, 900.0])
        dets.append(projected_detection(cam, board, cv2.Rodrigues(R)[0], t, f"c{k}.png", 0.05, rng))
    with pytest.raises(CalibrationError) as info:
        calibrate_intrinsics(dets, board, SIZE, camera="front")
    msg = str(info.value)
    assert msg.startswith("front: the board's corners cover only ")
    assert "move the board toward the top-left, top-right, bottom-left, bottom-right" in msg
    assert "--min-coverage" in msg
    # Asked to, it calibrates anyway.
    calibrate_intrinsics(dets, board, SIZE, camera="front", min_coverage=0.0)


def test_mismatched_image_size_names_the_file() -> None:
    _, board, dets = _projected_session(9)
    odd = Detection("odd.png", (640, 480), dets[0].points_px)
    with pytest.raises(CalibrationError, match=r"front: odd.png is 640x480 pixels but the camera's "
                                               r"size_px is 1280x720"):
        calibrate_intrinsics([*dets, odd], board, SIZE, camera="front")


def test_argument_checks() -> None:
    _, board, dets = _projected_session(9)
    with pytest.raises(ValueError, match="dist_coeffs"):
        calibrate_intrinsics(dets, board, SIZE, dist_coeffs=6)
    with pytest.raises(ValueError, match="min_views"):
        calibrate_intrinsics(dets, board, SIZE, min_views=2)


def test_charuco_partial_views_calibrate() -> None:
    """ChArUco views may be cut by the image edge: their seen corners still count."""
    cam = true_camera()
    board = Board.parse("charuco:9x6:20:15")
    rng = np.random.default_rng(5)
    poses = calibration_poses(cam, board, 20, rng, fill=(0.6, 0.9), whole_board=False)
    dets = [projected_detection(cam, board, r, t, f"v{k}.png", 0.06, rng) for k, (r, t) in enumerate(poses)]
    assert any(0 < d.n_seen < board.n_corners for d in dets)
    res = calibrate_intrinsics(dets, board, SIZE)
    assert abs(res.K[0, 0] / TRUE_K[0][0] - 1) < FOCAL_TOL
    assert np.abs(res.K[:2, 2] - np.asarray(TRUE_K)[:2, 2]).max() < PRINCIPAL_TOL_PX


# -- coverage ---------------------------------------------------------------------------

def test_coverage_grid_and_guidance() -> None:
    nx, ny = grid_shape(SIZE)
    assert (nx, ny) == (12, 7)
    cells = covered_cells([[0.0, 0.0], [1279.0, 719.0], [np.nan, np.nan], [5000.0, 1.0]], SIZE)
    assert cells.sum() == 2 and cells[0, 0] and cells[-1, -1]
    centre = Coverage.of([[[640.0, 360.0]]], SIZE)
    assert centre.uncovered_regions()[:4] == ["top-left", "top-right", "bottom-left", "bottom-right"]
    full = np.stack(np.meshgrid(np.arange(0, 1280, 50.0), np.arange(0, 720, 50.0)), axis=2).reshape(-1, 2)
    cov = Coverage.of([full], SIZE)
    assert cov.fraction == 1.0 and cov.uncovered_regions() == []
    assert cov.guidance() == "the views cover the whole image"


@settings(max_examples=50, deadline=None)
@given(st.lists(st.lists(st.tuples(st.floats(-100, 1400), st.floats(-100, 800)), min_size=1, max_size=30),
                min_size=1, max_size=6))
def test_coverage_only_grows(views: list[list[tuple[float, float]]]) -> None:
    cov = Coverage.of([], SIZE)
    for v in views:
        added = cov.added_by(v)
        bigger = cov.with_view(v)
        assert bigger.fraction >= cov.fraction
        assert int(bigger.cells.sum() - cov.cells.sum()) == added
        cov = bigger
    assert cov.fraction == Coverage.of(views, SIZE).fraction
