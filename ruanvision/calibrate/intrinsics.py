"""A camera's intrinsics (K and dist) from views of a board, by ``cv2.calibrateCamera``.

Views that show no usable board are rejected first, with the detector's
reason. Then OpenCV fits K, dist and every view's pose; a view whose RMS
reprojection error stands far above the others' (motion blur, a bent board, a
wrong detection) is dropped and the fit repeated, one view at a time, while
enough views remain. Too few views, or views whose corners leave much of the
image uncovered, raise :class:`CalibrationError` with what to do next.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from .._types import F64
from ..errors import CalibrationError
from .boards import Board, Detection
from .coverage import Coverage

#: OpenCV distortion models by coefficient count: 4 = k1 k2 p1 p2 (k3 held at 0),
#: 5 = k1 k2 p1 p2 k3, 8 = the rational model (k4 k5 k6 too, for wide lenses).
DIST_MODELS = {4: cv2.CALIB_FIX_K3, 5: 0, 8: cv2.CALIB_RATIONAL_MODEL}
DEFAULT_MIN_VIEWS = 8
DEFAULT_MIN_COVERAGE = 0.5
#: A view is an outlier above OUTLIER_FACTOR x the median view error, and above OUTLIER_FLOOR_PX.
OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_PX = 0.5
#: Relative uncertainty of a focal length above which the views are called too flat.
FOCAL_UNCERTAIN = 0.005
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)


@dataclass(frozen=True)
class ViewReport:
    """One view's part in the calibration."""

    source: str
    used: bool
    n_corners: int
    error_px: float = math.nan  # RMS reprojection of its corners in the final fit
    reason: str | None = None  # why it was rejected

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"source": self.source, "used": self.used, "corners": self.n_corners}
        if math.isfinite(self.error_px):
            out["error_px"] = round(self.error_px, 4)
        if self.reason:
            out["reason"] = self.reason
        return out


@dataclass(frozen=True, eq=False)
class Intrinsics:
    """The result of an intrinsic calibration. Pixels; K is OpenCV's camera matrix."""

    camera: str
    board: str
    size_px: tuple[int, int]
    K: F64  # (3, 3)
    dist: F64  # (k,) OpenCV order
    rms_px: float  # RMS reprojection error over every corner of the views used
    std_px: F64  # (4,) standard deviations of fx, fy, cx, cy
    coverage: float  # share of the image grid the used views' corners reach, 0..1
    views: tuple[ViewReport, ...]
    poses: tuple[tuple[F64, F64], ...]  # board-to-camera (rvec, tvec_mm) of each used view
    warnings: tuple[str, ...] = field(default=())

    @property
    def n_used(self) -> int:
        return sum(v.used for v in self.views)

    def to_dict(self) -> dict[str, Any]:
        return {
            "camera": self.camera, "board": self.board, "size_px": list(self.size_px),
            "K": [[float(v) for v in row] for row in self.K],
            "dist": [float(v) for v in self.dist],
            "rms_px": round(self.rms_px, 4),
            "std_px": {k: round(float(v), 4) for k, v in zip(("fx", "fy", "cx", "cy"), self.std_px,
                                                             strict=True)},
            "coverage": round(self.coverage, 3),
            "views_used": self.n_used, "views_total": len(self.views),
            "views": [v.to_dict() for v in self.views],
            "warnings": list(self.warnings),
        }


def _reason_summary(reports: Sequence[ViewReport]) -> str:
    counts: dict[str, int] = {}
    for r in reports:
        if r.reason:
            key = r.reason.split(" (")[0]
            counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{n} {why}" for why, n in sorted(counts.items(), key=lambda kv: -kv[1]))


def calibrate_intrinsics(detections: Sequence[Detection], board: Board, size_px: tuple[int, int], *,
                         camera: str = "camera", dist_coeffs: int = 5,
                         min_views: int = DEFAULT_MIN_VIEWS,
                         min_coverage: float = DEFAULT_MIN_COVERAGE) -> Intrinsics:
    """Fit K and dist to ``detections`` (one per view) of ``board``.

    size_px: (width, height) every view must have (the rig's ``size_px``).
    dist_coeffs: 4, 5 or 8 (see :data:`DIST_MODELS`). Raises CalibrationError
    with the camera's name and what to do when the views cannot give a good fit.
    """
    if dist_coeffs not in DIST_MODELS:
        raise ValueError(f"dist_coeffs must be one of {sorted(DIST_MODELS)}, got {dist_coeffs!r}")
    if min_views < 3:
        raise ValueError(f"min_views must be at least 3, got {min_views!r}")
    size = (int(size_px[0]), int(size_px[1]))
    for d in detections:
        check_view_size(camera, d.source, d.size_px, size)
    reports: list[ViewReport] = []
    usable: list[int] = []
    for i, d in enumerate(detections):
        if d.usable:
            usable.append(i)
            reports.append(ViewReport(d.source, True, d.n_seen))
        else:
            reports.append(ViewReport(d.source, False, d.n_seen, reason=d.reason))
    if not usable:
        raise CalibrationError(
            f"{camera}: none of the {len(detections)} views shows the board {board.spec}: check the "
            "board spec (a chessboard counts inner corners: 9x6 for 10x7 squares), the focus and "
            "the lighting")
    if len(usable) < min_views:
        raise CalibrationError(
            f"{camera}: only {len(usable)} of {len(detections)} views show the board "
            f"({_reason_summary(reports)}); at least {min_views} are needed: capture more views "
            "of the board, tilted and spread over the image")
    _check_coverage(camera, [detections[i] for i in usable], size, min_coverage)

    flags = DIST_MODELS[dist_coeffs]
    used = list(usable)
    while True:
        fit = _fit(board, [detections[i] for i in used], size, flags)
        errors = fit["errors"]
        median = float(np.median(errors))
        limit = max(OUTLIER_FACTOR * median, OUTLIER_FLOOR_PX)
        worst = int(np.argmax(errors))
        if errors[worst] <= limit or len(used) <= min_views:
            break
        idx = used.pop(worst)
        reports[idx] = ViewReport(
            detections[idx].source, False, detections[idx].n_seen, float(errors[worst]),
            f"reprojection {errors[worst]:.2f} px, over {OUTLIER_FACTOR:g}x the median "
            f"{median:.2f} px (motion blur, a bent board, or a wrong detection)")
    for k, idx in enumerate(used):
        reports[idx] = ViewReport(detections[idx].source, True, detections[idx].n_seen,
                                  float(fit["errors"][k]))
    coverage = Coverage.of([detections[i].points_px for i in used], size)
    if len(used) < len(usable):
        _check_coverage(camera, [detections[i] for i in used], size, min_coverage)
    K, dist, std = fit["K"], fit["dist"], fit["std"]
    warnings = []
    rel = std[:2] / np.array([K[0, 0], K[1, 1]])
    if (rel > FOCAL_UNCERTAIN).any():
        warnings.append(f"{camera}: the focal length is uncertain to {100 * rel.max():.2f} %: "
                        "add views with the board tilted 20-45 degrees toward each side")
    errors = fit["errors"]
    if errors.max() > limit:
        warnings.append(f"{camera}: some views still reproject worse than {limit:.2f} px but "
                        f"only {min_views} are left to reject from: capture more, sharper views")
    return Intrinsics(
        camera=camera, board=str(board.spec), size_px=size, K=K,
        dist=_model_coefficients(dist, dist_coeffs),
        rms_px=float(fit["rms"]), std_px=std, coverage=coverage.fraction, views=tuple(reports),
        poses=tuple(zip(fit["rvecs"], fit["tvecs"], strict=True)), warnings=tuple(warnings))


def check_view_size(camera: str, source: str, size_px: tuple[int, int],
                    expected_px: tuple[int, int]) -> None:
    """CalibrationError unless a view of ``camera`` has the camera's (width, height)."""
    if tuple(size_px) != tuple(expected_px):
        raise CalibrationError(
            f"{camera}: {source} is {size_px[0]}x{size_px[1]} pixels but the camera's size_px is "
            f"{expected_px[0]}x{expected_px[1]}: capture every view at the camera's resolution")


def _model_coefficients(dist: F64, n: int) -> F64:
    """The model's coefficients only: OpenCV may return 14 (the unused ones zero); 4 -> k3 = 0."""
    out = np.zeros(5 if n == 4 else n)
    k = min(n, len(dist))
    out[:k] = dist[:k]
    return out


def _check_coverage(camera: str, views: Sequence[Detection], size: tuple[int, int],
                    min_coverage: float) -> None:
    cov = Coverage.of([d.points_px for d in views], size)
    if cov.fraction < min_coverage:
        raise CalibrationError(
            f"{camera}: the board's corners cover only {100 * cov.fraction:.0f} % of the image "
            f"(need {100 * min_coverage:.0f} %): {cov.guidance()}, then calibrate again "
            "(or lower --min-coverage)")


def view_points(board: Board, detection: Detection) -> tuple[F64, F64]:
    """The seen corners of one view: (K, 3) board mm and (K, 2) pixels, float32 for OpenCV."""
    seen = detection.seen
    return (board.object_points_mm[seen].astype(np.float32),
            detection.points_px[seen].astype(np.float32))


def _fit(board: Board, views: Sequence[Detection], size: tuple[int, int], flags: int) -> dict[str, Any]:
    obj, img = zip(*(view_points(board, d) for d in views), strict=True)
    try:
        rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(  # type: ignore[call-overload]
            list(obj), list(img), size, None, None, flags=flags, criteria=_CRITERIA)
    except cv2.error as exc:
        raise CalibrationError(f"OpenCV could not calibrate from {len(views)} views: "
                               f"{exc.err or exc}") from exc
    return {"rms": float(rms), "K": np.asarray(K, dtype=np.float64),
            "dist": np.asarray(dist, dtype=np.float64).ravel(),
            "rvecs": [np.asarray(r, dtype=np.float64).ravel() for r in rvecs],
            "tvecs": [np.asarray(t, dtype=np.float64).ravel() for t in tvecs],
            "std": np.asarray(std_in, dtype=np.float64).ravel()[:4],
            "errors": np.asarray(per_view, dtype=np.float64).ravel()}
