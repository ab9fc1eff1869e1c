"""Board specs, board geometry, and detection round trips on rendered views."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ruanvision.calibrate.boards import Board, BoardSpec
from ruanvision.calibrate.synthetic import BoardRenderSettings, project_board, render_board
from ruanvision.errors import InputError

from .conftest import true_camera

# Detection against the renderer's truth: corners from findChessboardCornersSB or
# ChArUco interpolation, refined by cornerSubPix, on blurred noisy renders. Over a
# session's random rolls the errors average out; a board square to the pixel grid
# puts every edge pixel at the same sub-pixel phase, which costs about 0.05 px more.
MEAN_ERR_PX = 0.06
MEAN_ERR_ALIGNED_PX = 0.1
MAX_ERR_PX = 0.25


@pytest.mark.parametrize(("text", "expected"), [
    ("chessboard:9x6:10", BoardSpec("chessboard", 9, 6, 10.0)),
    ("chessboard:9X6:12.5", BoardSpec("chessboard", 9, 6, 12.5)),
    ("charuco:7x5:20:15", BoardSpec("charuco", 7, 5, 20.0, 15.0, "DICT_5X5_250")),
    ("charuco:7x5:20:15:DICT_4X4_50", BoardSpec("charuco", 7, 5, 20.0, 15.0, "DICT_4X4_50")),
    ("charuco:8x6:30:22:6x6_250:legacy", BoardSpec("charuco", 8, 6, 30.0, 22.0, "DICT_6X6_250", True)),
])
def test_spec_parses(text: str, expected: BoardSpec) -> None:
    spec = BoardSpec.parse(text)
    assert spec == expected
    assert BoardSpec.parse(str(spec)) == spec


@pytest.mark.parametrize(("text", "needle"), [
    ("chessboard:9x6", "expected chessboard:COLSxROWS:SQUARE_MM"),
    ("chessboard:9x6:-3", "positive"),
    ("chessboard:9-6:10", "'9-6' is not inner corners"),
    ("chessboard:1x6:10", "at least 2x2"),
    ("charuco:7x5:20:25", "must be smaller than the square"),
    ("charuco:7x5:20:15:DICT_NOPE", "unknown ArUco dictionary 'DICT_NOPE'"),
    ("charuco:20x20:20:15:DICT_4X4_50", "need 200 markers but DICT_4X4_50 has 50"),
    ("circles:4x11:20", "unknown board kind 'circles'"),
])
def test_bad_spec_names_the_spec(text: str, needle: str) -> None:
    with pytest.raises(InputError, match="board spec") as info:
        BoardSpec.parse(text)
    assert needle in str(info.value)
    assert repr(text) in str(info.value)


@settings(max_examples=40, deadline=None)
@given(kind=st.sampled_from(["chessboard", "charuco"]), cols=st.integers(3, 14),
       rows=st.integers(3, 14), square=st.floats(1.0, 80.0), ratio=st.floats(0.3, 0.9))
def test_spec_text_round_trip(kind: str, cols: int, rows: int, square: float, ratio: float) -> None:
    square = float(f"{square:g}")
    text = (f"chessboard:{cols}x{rows}:{square:g}" if kind == "chessboard"
            else f"charuco:{cols}x{rows}:{square:g}:{float(f'{square * ratio:g}'):g}:DICT_5X5_1000")
    spec = BoardSpec.parse(text)
    assert BoardSpec.parse(str(spec)) == spec


def test_chessboard_geometry() -> None:
    b = Board.parse("chessboard:9x6:10")
    assert b.n_corners == 54 and b.grid_shape == (9, 6)
    np.testing.assert_allclose(b.object_points_mm[0], [0, 0, 0])
    np.testing.assert_allclose(b.object_points_mm[1], [10, 0, 0])
    np.testing.assert_allclose(b.object_points_mm[9], [0, 10, 0])
    np.testing.assert_allclose(b.object_points_mm[-1], [80, 50, 0])
    assert b.orientation_unique
    assert not Board.parse("chessboard:8x6:10").orientation_unique


def test_charuco_geometry_is_opencvs() -> None:
    """Golden: the ChArUco corners are OpenCV's own board's, in the same order."""
    b = Board.parse("charuco:7x5:20:15:DICT_5X5_250")
    ref = cv2.aruco.CharucoBoard((7, 5), 20.0, 15.0,
                                 cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_250))
    np.testing.assert_allclose(b.object_points_mm, np.asarray(ref.getChessboardCorners()).reshape(-1, 3))
    assert b.grid_shape == (6, 4) and b.n_corners == 24


def _view(board: Board, roll_deg: float, tilt_deg: float = 25.0, depth: float = 420.0,
          shift: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, x1, y1 = board.pattern_mm
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    R = cv2.Rodrigues(np.array([np.radians(tilt_deg), 0.0, 0.0]))[0] @ cv2.Rodrigues(
        np.array([0.0, 0.0, np.radians(roll_deg)]))[0]
    t = np.array([shift[0], shift[1], depth]) - R @ centre
    return cv2.Rodrigues(R)[0].ravel(), t


@pytest.mark.parametrize("spec", ["chessboard:9x6:10", "charuco:7x5:20:15"])
@pytest.mark.parametrize("roll", [0.0, 90.0, 180.0, 270.0])
def test_detection_matches_projection_at_any_roll(spec: str, roll: float) -> None:
    """Corners come back in the board frame's order however the board is turned."""
    cam = true_camera()
    board = Board.parse(spec)
    r, t = _view(board, roll, depth=300.0 if spec.startswith("chess") else 520.0)
    img = render_board(cam, board, r, t, rng=np.random.default_rng(1))
    det = board.detect(img, "view.png")
    assert det.usable, det.reason
    err = np.linalg.norm(det.points_px - project_board(cam, board, r, t), axis=1)
    assert np.nanmean(err) < MEAN_ERR_ALIGNED_PX
    assert np.nanmax(err) < MAX_ERR_PX


def test_detection_accuracy_over_a_session(chess_scene) -> None:
    errs = []
    for (r, t), det in zip(chess_scene.poses, chess_scene.detections, strict=True):
        assert det.usable, det.reason
        errs.append(np.linalg.norm(det.points_px - project_board(chess_scene.camera, chess_scene.board, r, t),
                                   axis=1))
    errs = np.concatenate(errs)
    assert errs.mean() < MEAN_ERR_PX
    assert errs.max() < MAX_ERR_PX


def test_charuco_partial_view_keeps_fixed_shape() -> None:
    cam = true_camera()
    board = Board.parse("charuco:7x5:20:15")
    # Board centre pushed off the right edge: some corners fall outside the image.
    r, t = _view(board, 0.0, tilt_deg=10.0, depth=380.0, shift=(170.0, 0.0))
    truth = project_board(cam, board, r, t)
    assert 6 <= np.isfinite(truth).all(axis=1).sum() < board.n_corners
    det = board.detect(render_board(cam, board, r, t, rng=np.random.default_rng(2)))
    assert det.usable and det.points_px.shape == (board.n_corners, 2)
    assert 6 <= det.n_seen < board.n_corners
    assert np.isnan(det.points_px[~det.seen]).all()
    err = np.linalg.norm(det.points_px[det.seen] - truth[det.seen], axis=1)
    assert err.max() < MAX_ERR_PX


@pytest.mark.parametrize("spec", ["chessboard:9x6:10", "charuco:7x5:20:15"])
def test_no_board_is_a_reason_not_an_error(spec: str) -> None:
    board = Board.parse(spec)
    blank = np.full((480, 640), 90, np.uint8)
    det = board.detect(blank, "blank.png")
    assert not det.usable and det.reason == "no board found"
    assert det.points_px.shape == (board.n_corners, 2) and np.isnan(det.points_px).all()
    assert det.size_px == (640, 480)


def test_wrong_dictionary_finds_nothing() -> None:
    cam = true_camera()
    printed = Board.parse("charuco:7x5:20:15:DICT_5X5_250")
    r, t = _view(printed, 0.0, depth=520.0)
    img = render_board(cam, printed, r, t, settings=BoardRenderSettings(noise_std=0.0))
    det = Board.parse("charuco:7x5:20:15:DICT_6X6_250").detect(img)
    assert not det.usable


def test_detect_accepts_bgr_and_rejects_other_arrays() -> None:
    board = Board.parse("chessboard:9x6:10")
    assert not board.detect(np.zeros((48, 64, 3), np.uint8)).usable
    with pytest.raises(InputError, match="8-bit"):
        board.detect(np.zeros((48, 64), np.float32))
