"""Calibration boards: the spec strings, their geometry, and their detection in images.

Two kinds of planar board, named by a spec string on the command line:

``chessboard:COLSxROWS:SQUARE_MM``
    A chessboard of COLS x ROWS *inner* corners (``chessboard:9x6:10`` is the
    classic 10 x 7-square board with 10 mm squares). Board frame (OpenCV's):
    origin at the first inner corner, x along a row of COLS corners, y along a
    column of ROWS corners, z = x cross y, into the board (away from a camera
    that sees the printed face); corner (i, j) is at (i, j, 0) * SQUARE_MM.
    The outer square next to the origin is black. A board whose COLS + ROWS is
    odd (9x6) looks different turned by 180 degrees, so every camera labels its
    corners alike; one with COLS + ROWS even (8x6) does not, which is enough
    for intrinsics but not for extrinsics.

``charuco:SQUARESXxSQUARESY:SQUARE_MM:MARKER_MM[:DICT][:legacy]``
    A ChArUco board of SQUARESX x SQUARESY squares (``charuco:7x5:20:15`` has
    6 x 4 inner corners, 20 mm squares and 15 mm ArUco markers), dictionary DICT
    (an OpenCV name such as ``DICT_5X5_250``, the default, or ``5X5_250``), and
    ``legacy`` for boards printed with the pre-4.6 layout (calib.io's, for
    instance) when SQUARESY is even. Board frame (OpenCV's): origin at the outer
    corner of the first square, x along SQUARESX, y along SQUARESY, z into the
    board. Corners are labelled by their markers, so partial views count.

Detections are fixed-shape: (N, 2) pixels for the board's N corners, NaN for a
corner not seen.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import cv2
import numpy as np

from .._types import F64, Mask
from ..errors import InputError

BoardKind = Literal["chessboard", "charuco"]

DEFAULT_DICTIONARY = "DICT_5X5_250"
#: Fewest ChArUco corners a view needs to count: fewer barely constrain a pose.
MIN_CHARUCO_CORNERS = 6
#: White border printed around the pattern, in squares (chessboard detection needs it).
MARGIN_SQUARES = 1.0

_SPEC_HELP = ("expected chessboard:COLSxROWS:SQUARE_MM (inner corners, e.g. chessboard:9x6:10) or "
              "charuco:SQUARESXxSQUARESY:SQUARE_MM:MARKER_MM[:DICT][:legacy] "
              "(e.g. charuco:7x5:20:15:DICT_5X5_250)")
_GRID = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")
# findChessboardCornersSB: EXHAUSTIVE costs a little time and finds boards at
# steep angles. Corners are refined by cornerSubPix afterwards (see Board._refine).
_SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)


@dataclass(frozen=True)
class BoardSpec:
    """A parsed board spec; ``str(spec)`` gives its canonical text."""

    kind: BoardKind
    cols: int  # chessboard: inner corners along x; charuco: squares along x
    rows: int  # chessboard: inner corners along y; charuco: squares along y
    square_mm: float
    marker_mm: float | None = None  # charuco only
    dictionary: str | None = None  # charuco only: an OpenCV DICT_* name
    legacy: bool = False  # charuco only: the pre-OpenCV-4.6 layout

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        """``chessboard:9x6:10`` or ``charuco:7x5:20:15[:DICT_5X5_250][:legacy]``."""
        if not isinstance(text, str):
            raise InputError(f"board spec {text!r}: {_SPEC_HELP}")
        parts = [p.strip() for p in text.split(":")]
        kind = parts[0].lower()
        if kind == "chessboard":
            if len(parts) != 3:
                raise InputError(f"board spec {text!r}: {_SPEC_HELP}")
            cols, rows = _grid(text, parts[1], "inner corners", minimum=2)
            return cls("chessboard", cols, rows, _length(text, parts[2], "square size"))
        if kind == "charuco":
            if not 4 <= len(parts) <= 6:
                raise InputError(f"board spec {text!r}: {_SPEC_HELP}")
            cols, rows = _grid(text, parts[1], "squares", minimum=3)
            square = _length(text, parts[2], "square size")
            marker = _length(text, parts[3], "marker size")
            if marker >= square:
                raise InputError(f"board spec {text!r}: the marker ({marker:g} mm) must be smaller "
                                 f"than the square ({square:g} mm)")
            dictionary, legacy = DEFAULT_DICTIONARY, False
            for extra in parts[4:]:
                if extra.lower() == "legacy":
                    legacy = True
                else:
                    dictionary = _dictionary_name(text, extra)
            n_markers = (cols * rows) // 2
            capacity = _dictionary_size(dictionary)
            if n_markers > capacity:
                raise InputError(f"board spec {text!r}: {cols}x{rows} squares need {n_markers} "
                                 f"markers but {dictionary} has {capacity}; choose a larger "
                                 "dictionary such as DICT_5X5_1000")
            return cls("charuco", cols, rows, square, marker, dictionary, legacy)
        raise InputError(f"board spec {text!r}: unknown board kind {parts[0]!r}; {_SPEC_HELP}")

    def __str__(self) -> str:
        if self.kind == "chessboard":
            return f"chessboard:{self.cols}x{self.rows}:{self.square_mm:g}"
        tail = ":legacy" if self.legacy else ""
        return (f"charuco:{self.cols}x{self.rows}:{self.square_mm:g}:{self.marker_mm:g}:"
                f"{self.dictionary}{tail}")


def _grid(text: str, part: str, what: str, minimum: int) -> tuple[int, int]:
    m = _GRID.match(part)
    if not m:
        raise InputError(f"board spec {text!r}: {part!r} is not {what} as COLSxROWS; {_SPEC_HELP}")
    cols, rows = int(m.group(1)), int(m.group(2))
    if cols < minimum or rows < minimum:
        raise InputError(f"board spec {text!r}: needs at least {minimum}x{minimum} {what}, "
                         f"got {cols}x{rows}")
    return cols, rows


def _length(text: str, part: str, what: str) -> float:
    try:
        value = float(part)
    except ValueError:
        raise InputError(f"board spec {text!r}: {what} {part!r} is not a number of mm") from None
    if not math.isfinite(value) or value <= 0:
        raise InputError(f"board spec {text!r}: {what} must be a positive number of mm, got {part!r}")
    return value


def _dictionary_name(text: str, part: str) -> str:
    name = part.upper()
    if not name.startswith("DICT_"):
        name = "DICT_" + name
    if not name.startswith("DICT_") or not isinstance(getattr(cv2.aruco, name, None), int):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n == n.upper())
        raise InputError(f"board spec {text!r}: unknown ArUco dictionary {part!r} "
                         f"(known: {', '.join(known)})")
    return name


def _dictionary_size(name: str) -> int:
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    return int(d.bytesList.shape[0])


@dataclass(frozen=True)
class Texture:
    """A printed board as an image: pixel (u, v) centre is board point
    origin_mm + ((u + 0.5), (v + 0.5)) / px_per_mm. Values are reflectance 0..1."""

    image: np.ndarray  # (H, W) float32
    origin_mm: tuple[float, float]
    px_per_mm: float


@dataclass(frozen=True, eq=False)
class Detection:
    """One image's view of a board: (N, 2) pixels, NaN = corner not seen.

    ``reason`` is None when the view is usable, else why not (one phrase).
    """

    source: str  # file name or frame label, for messages
    size_px: tuple[int, int]  # (width, height) of the image
    points_px: F64  # (N, 2)
    reason: str | None = None

    @property
    def seen(self) -> Mask:
        return np.asarray(np.isfinite(self.points_px).all(axis=1))

    @property
    def n_seen(self) -> int:
        return int(self.seen.sum())

    @property
    def usable(self) -> bool:
        return self.reason is None


class Board:
    """A calibration board: object points, detection, a printable texture."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec = spec
        pts: F64
        if spec.kind == "charuco":
            dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, str(spec.dictionary)))
            self._charuco = cv2.aruco.CharucoBoard((spec.cols, spec.rows), spec.square_mm,
                                                   float(spec.marker_mm or 0.0), dictionary)
            self._charuco.setLegacyPattern(spec.legacy)
            # A corner counts with one adjacent marker found (OpenCV's default wants both):
            # at steep angles and image edges markers go missing, and the corners beside
            # them are then refined on the image like any other.
            charuco_params = cv2.aruco.CharucoParameters()
            charuco_params.minMarkers = 1
            marker_params = cv2.aruco.DetectorParameters()
            marker_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            self._charuco_detector = cv2.aruco.CharucoDetector(self._charuco, charuco_params,
                                                               marker_params)
            pts = np.asarray(self._charuco.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        else:
            i, j = np.meshgrid(np.arange(spec.cols), np.arange(spec.rows))
            pts = np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * spec.square_mm
        pts.setflags(write=False)
        self._points = pts

    @classmethod
    def parse(cls, text: str) -> Board:
        return cls(BoardSpec.parse(text))

    def __repr__(self) -> str:
        return f"Board({str(self.spec)!r})"

    # -- geometry ------------------------------------------------------------
    @property
    def object_points_mm(self) -> F64:
        """(N, 3) corner positions in the board frame, mm (z = 0)."""
        return self._points

    @property
    def n_corners(self) -> int:
        return len(self._points)

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(cols, rows) of the corner grid: corner k is at column k % cols, row k // cols."""
        s = self.spec
        return (s.cols, s.rows) if s.kind == "chessboard" else (s.cols - 1, s.rows - 1)

    @property
    def orientation_unique(self) -> bool:
        """Whether every camera labels the corners alike (needed across cameras)."""
        s = self.spec
        return s.kind == "charuco" or (s.cols + s.rows) % 2 == 1

    @property
    def pattern_mm(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): the printed squares' extent in the board frame, mm."""
        s = self.spec
        if s.kind == "chessboard":
            return (-s.square_mm, -s.square_mm, s.cols * s.square_mm, s.rows * s.square_mm)
        return (0.0, 0.0, s.cols * s.square_mm, s.rows * s.square_mm)

    @property
    def sheet_mm(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): the printed sheet (pattern and white margin), mm."""
        m = MARGIN_SQUARES * self.spec.square_mm
        x0, y0, x1, y1 = self.pattern_mm
        return (x0 - m, y0 - m, x1 + m, y1 + m)

    @property
    def min_corners(self) -> int:
        return self.n_corners if self.spec.kind == "chessboard" else MIN_CHARUCO_CORNERS

    @cached_property
    def pair_distances_mm(self) -> F64:
        """(N, N) true distances between corners, mm."""
        d = self._points[:, None, :] - self._points[None, :, :]
        return np.linalg.norm(d, axis=2)

    # -- detection -------------------------------------------------------------
    def detect(self, image: np.ndarray, source: str = "") -> Detection:
        """Find the board's corners in a grey or BGR uint8 image."""
        gray = _gray(image)
        h, w = gray.shape
        out = np.full((self.n_corners, 2), np.nan)
        if self.spec.kind == "chessboard":
            corners = self._find_chessboard(gray)
            if corners is None:
                return Detection(source, (w, h), out, "no board found")
            out[:] = corners
            return Detection(source, (w, h), out)
        cc, ids, _, marker_ids = self._charuco_detector.detectBoard(gray)
        if ids is None or len(ids) == 0:
            reason = ("no board found" if marker_ids is None or len(marker_ids) == 0
                      else f"{len(marker_ids)} ArUco markers but no ChArUco corner (wrong board "
                           "spec, dictionary, or the legacy layout?)")
            return Detection(source, (w, h), out, reason)
        ids = np.asarray(ids, dtype=np.int64).ravel()
        out[ids] = cc.reshape(-1, 2)
        out = self._refine(gray, out)
        if len(ids) < MIN_CHARUCO_CORNERS:
            return Detection(source, (w, h), out,
                             f"only {len(ids)} board corners (need {MIN_CHARUCO_CORNERS})")
        if self._charuco.checkCharucoCornersCollinear(ids.astype(np.int32).reshape(-1, 1)):
            return Detection(source, (w, h), out, "the corners seen lie on one line")
        return Detection(source, (w, h), out)

    def _find_chessboard(self, gray: np.ndarray) -> F64 | None:
        size = (self.spec.cols, self.spec.rows)
        found, corners = cv2.findChessboardCornersSB(gray, size, flags=_SB_FLAGS)
        if not found:
            # The classic detector finds some boards SB misses (and the reverse).
            found, corners = cv2.findChessboardCorners(
                gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not found:
                return None
        pts = _orient_chessboard(gray, np.asarray(corners, dtype=np.float64).reshape(-1, 2),
                                 self.spec.cols, self.spec.rows)
        return self._refine(gray, pts)

    def _refine(self, gray: np.ndarray, pts: F64) -> F64:
        """Sub-pixel corners by cornerSubPix, its window as large as the pattern allows.

        On rendered views SB's own ACCURACY mode and ChArUco's interpolation leave
        0.05-0.2 px errors; a saddle-point fit over a window that reaches as far
        as the nearest other edge (the next corner, or a ChArUco marker's
        border) brings them to about 0.03 px.
        """
        seen = np.isfinite(pts).all(axis=1)
        cols, rows = self.grid_shape
        grid = pts.reshape(rows, cols, 2)
        steps = np.concatenate([np.linalg.norm(np.diff(grid, axis=1), axis=2).ravel(),
                                np.linalg.norm(np.diff(grid, axis=0), axis=2).ravel()])
        steps = steps[np.isfinite(steps)]
        if len(steps) == 0 or seen.sum() == 0:
            return pts
        s = self.spec
        # Free space around a corner, as a fraction of the square: half a square on a
        # chessboard, the gap between square corner and marker on a ChArUco board.
        marker = float(s.marker_mm or 0.0)
        free = 0.5 if s.kind == "chessboard" else (s.square_mm - marker) / (2 * s.square_mm)
        half = int(np.clip(0.7 * free * np.percentile(steps, 10), 2, 11))
        refined = cv2.cornerSubPix(gray, pts[seen].reshape(-1, 1, 2).astype(np.float32),
                                   (half, half), (-1, -1), _SUBPIX_CRITERIA)
        out = pts.copy()
        out[seen] = refined.reshape(-1, 2)
        return out

    # -- printing and rendering -------------------------------------------------
    def texture(self, px_per_mm: float) -> Texture:
        """The printed sheet as a reflectance image (black 0.04, white 0.92)."""
        s = self.spec
        px0, py0, _, _ = self.pattern_mm
        # Whole pixels per square keep every printed edge on a pixel boundary.
        per_square = max(4, round(s.square_mm * px_per_mm))
        ppmm = per_square / s.square_mm
        margin = round(MARGIN_SQUARES * per_square)
        if s.kind == "chessboard":
            i = np.arange(s.cols + 1)
            j = np.arange(s.rows + 1)
            black = ((i[None, :] + j[:, None]) % 2 == 0).astype(np.uint8)
            pattern = np.where(np.kron(black, np.ones((per_square, per_square), np.uint8)), 0, 255)
        else:
            size = (s.cols * per_square, s.rows * per_square)
            pattern = self._charuco.generateImage(size, marginSize=0, borderBits=1)
        sheet = cv2.copyMakeBorder(pattern.astype(np.uint8), margin, margin, margin, margin,
                                   cv2.BORDER_CONSTANT, value=255)
        refl = (0.04 + (0.92 - 0.04) * (sheet.astype(np.float32) / 255.0)).astype(np.float32)
        return Texture(refl, (px0 - margin / ppmm, py0 - margin / ppmm), ppmm)


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2:
        raise InputError(f"expected a grey or BGR image, got an array of shape {img.shape}")
    if img.dtype != np.uint8:
        raise InputError(f"expected an 8-bit image, got {img.dtype}")
    return img


def _orient_chessboard(gray: np.ndarray, pts: F64, cols: int, rows: int) -> F64:
    """Relabel detected corners into the board frame's order (see the module doc).

    The detectors may return the grid mirrored or turned by 180 degrees. A camera
    sees the printed face, so x cross y must turn clockwise on screen (image y
    down): a mirrored labelling is flipped back. Then, when COLS + ROWS is odd,
    turning the labels by 180 degrees swaps the colour of every square between
    the corners, so the square between corners (0, 0) and (1, 1), black on the
    board, tells the two apart; all inner squares vote, as a few may be glare.
    """
    grid = pts.reshape(rows, cols, 2)
    a = grid[0, -1] - grid[0, 0]
    b = grid[-1, 0] - grid[0, 0]
    if a[0] * b[1] - a[1] * b[0] < 0:
        grid = grid[:, ::-1]
    if (cols + rows) % 2 == 1:
        centres = (grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:]) / 4.0
        h, w = gray.shape
        xs = np.clip(np.rint(centres[..., 0]).astype(int), 0, w - 1)
        ys = np.clip(np.rint(centres[..., 1]).astype(int), 0, h - 1)
        level = gray[ys, xs].astype(np.float64)
        i, j = np.meshgrid(np.arange(cols - 1), np.arange(rows - 1))
        black = (i + j) % 2 == 0  # the square after corner (i, j), as labelled now
        if level[black].mean() > level[~black].mean():
            grid = grid[::-1, ::-1]
    return np.ascontiguousarray(grid.reshape(-1, 2))
