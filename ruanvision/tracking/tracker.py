"""The per-frame tracker: one image per camera in, one result per marker out.

:class:`Tracker` detects every marker's band in each view
(:mod:`~ruanvision.tracking.detect`), fuses the views into a 3-D position and
axis (:mod:`~ruanvision.tracking.fuse`: triangulation and plane intersection,
then the band model fitted to the edges of all views) and reports, for every
marker of the rig in rig order, either the measurement or why there is none.

It is stateful across calls: a sequence's next frame is searched first near
where the bands were (a region predicted from the last fit), falling back to
the whole frame. :meth:`Tracker.reset` forgets.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .._types import F64
from ..errors import TrackingError
from ..geometry.camera import Camera, cameras_from_rig
from ..geometry.pcc import direction_deg, tilt_deg
from ..rig import Rig
from ..settings import TrackerSettings
from .detect import BandDetection, ViewDetections, colour_groups, detect_view
from .fuse import BandFit, ViewEdges, axis_from_planes, refine_bands, triangulate_centres
from .model import band_boxes_px, marker_models

_NAN3 = np.full(3, np.nan)


@dataclass(frozen=True, eq=False)
class MarkerResult:
    """One marker in one frame: world-frame mm; NaN where not found, with the reason."""

    name: str
    found: bool
    position_mm: F64  # (3,) the backbone point at the band's centre
    axis: F64  # (3,) unit backbone tangent there, away from the base
    tilt_deg: float  # between the axis and +z
    direction_deg: float  # atan2(uy, ux): the bending plane
    reprojection_px: float  # RMS over the views that saw it
    reason: str = ""  # "" when found
    views: tuple[str, ...] = ()  # cameras whose band was used
    width_mm: float = math.nan  # the band's fitted width (a shortened segment narrows it)
    view_reprojection_px: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, object]:
        """The per-marker object of ``ruanvision track --json`` (spec §3)."""
        if not self.found:
            return {"name": self.name, "found": False, "reason": self.reason}
        return {"name": self.name, "found": True,
                "position_mm": [float(v) for v in self.position_mm],
                "axis": [float(v) for v in self.axis],
                "tilt_deg": float(self.tilt_deg), "direction_deg": float(self.direction_deg),
                "reprojection_px": float(self.reprojection_px)}

    @classmethod
    def missing(cls, name: str, reason: str, views: tuple[str, ...] = ()) -> MarkerResult:
        return cls(name, False, _NAN3.copy(), _NAN3.copy(), math.nan, math.nan, math.nan,
                   reason, views)


@dataclass(frozen=True, eq=False)
class FrameResult:
    """Every marker of the rig (rig order), the bands each camera gave, stage timings."""

    markers: tuple[MarkerResult, ...]
    detections: Mapping[str, tuple[BandDetection, ...]]  # per camera
    timing_s: Mapping[str, float]  # detect, fuse, refine, total

    def to_dict(self) -> dict[str, object]:
        """``{"markers": [...]}`` exactly as ``ruanvision track --json`` prints it."""
        return {"markers": [m.to_dict() for m in self.markers]}

    def marker(self, name: str) -> MarkerResult:
        for m in self.markers:
            if m.name == name:
                return m
        raise KeyError(name)

    @property
    def positions_mm(self) -> F64:
        """(M, 3) rig order, NaN rows for markers not found."""
        return np.array([m.position_mm for m in self.markers]).reshape(-1, 3)

    @property
    def axes(self) -> F64:
        return np.array([m.axis for m in self.markers]).reshape(-1, 3)


@dataclass
class _Last:
    centre_mm: F64
    axis: F64
    half_width_mm: float
    bend_per_mm: F64 | None = None  # the fit's, when refined
    linear_mm: F64 | None = None  # the linear estimate of that frame
    linear_axis: F64 | None = None


class Tracker:
    """Tracks the rig's ring markers, frame after frame.

    ``track(images)`` takes one BGR uint8 image per camera of the rig (by
    camera name) and returns a :class:`FrameResult`. Input that cannot be
    tracked at all (a missing or unknown camera, a wrong size or type) raises
    :class:`~ruanvision.errors.TrackingError`; a marker that is not found is
    reported in the result, never raised.
    """

    def __init__(self, rig: Rig, settings: TrackerSettings | None = None) -> None:
        self.rig = rig
        self.settings = settings if settings is not None else rig.tracker
        self.cameras: tuple[Camera, ...] = cameras_from_rig(rig)
        self.models = marker_models(rig, self.settings)
        self.groups = colour_groups(self.models, self.settings)
        self._last: dict[str, _Last] = {}
        self._fits: dict[int, BandFit] = {}  # this frame's, by marker index

    def reset(self) -> None:
        """Forget the previous frames: the next one is searched whole."""
        self._last.clear()

    # -- one frame ------------------------------------------------------------
    def track(self, images: Mapping[str, np.ndarray]) -> FrameResult:
        t0 = time.perf_counter()
        self._check_cameras(images)
        s = self.settings
        views: list[ViewDetections] = []
        for cam in self.cameras:
            rois, expected = self._predict(cam) if s.predict else (None, None)
            views.append(detect_view(images[cam.name], cam, self.groups, s, rois=rois,
                                     expected_px=expected))
        t1 = time.perf_counter()

        M, C = len(self.models), len(self.cameras)
        centres = np.full((C, M, 2), np.nan)
        centroids = np.full((C, M, 2), np.nan)
        dirs = np.full((C, M, 2), np.nan)
        for c, v in enumerate(views):
            for i, m in enumerate(self.models):
                d = v.bands.get(m.name)
                if d is not None:
                    centres[c, i], centroids[c, i], dirs[c, i] = d.centre_px, d.centroid_px, d.axis_dir
        # The paper's method triangulates the blobs' centroids; the refinement
        # starts from the rectangles' centres, which tilt biases less.
        start = centres if s.refine else centroids
        pos, n_views = triangulate_centres(self.cameras, start)
        ax = axis_from_planes(self.cameras, start, dirs)
        t2 = time.perf_counter()

        results: list[MarkerResult | None] = [None] * M
        to_refine = []
        for i, m in enumerate(self.models):
            seen = tuple(self.cameras[c].name for c in range(C) if np.isfinite(centres[c, i]).all())
            if n_views[i] < 2 or not np.isfinite(ax[i]).all():
                results[i] = MarkerResult.missing(m.name, _unseen_reason(m.name, views, seen), seen)
            elif s.refine:
                to_refine.append(i)
            else:
                results[i] = self._linear_result(i, pos[i], ax[i], start, seen)
        if to_refine:
            self._refine(to_refine, views, pos, ax, results)
        t3 = time.perf_counter()

        self._remember(results, pos, ax)
        detections = {cam.name: tuple(v.bands.values()) for cam, v in zip(self.cameras, views,
                                                                          strict=True)}
        timing = {"detect": t1 - t0, "fuse": t2 - t1, "refine": t3 - t2, "total": t3 - t0}
        return FrameResult(tuple(r for r in results if r is not None), detections, timing)

    # -- pieces ---------------------------------------------------------------
    def _check_cameras(self, images: Mapping[str, np.ndarray]) -> None:
        if not isinstance(images, Mapping):
            raise TrackingError(f"expected a mapping of camera name to image, got "
                                f"{type(images).__name__}")
        names = [c.name for c in self.cameras]
        unknown = [k for k in images if k not in names]
        if unknown:
            raise TrackingError(f"no camera named {unknown[0]!r} in rig {self.rig.name} "
                                f"(cameras: {', '.join(names)})")
        missing = [n for n in names if n not in images]
        if missing:
            raise TrackingError(f"no image for camera {missing[0]!r} (the rig's cameras: "
                                f"{', '.join(names)})")

    def _predict(self, cam: Camera) -> tuple[dict[int, tuple[int, int, int, int]] | None,
                                             dict[str, F64] | None]:
        """Search boxes per colour group around the bands of the previous frame."""
        if not self._last:
            return None, None
        w, h = cam.size_px
        margin = self.settings.roi_margin_px
        rois: dict[int, tuple[int, int, int, int]] = {}
        known = [m for m in self.models if m.name in self._last]
        lasts = [self._last[m.name] for m in known]
        all_boxes, centres = band_boxes_px(
            cam, np.array([la.centre_mm for la in lasts]), np.array([la.axis for la in lasts]),
            [m.radius_mm for m in known], [la.half_width_mm for la in lasts])
        box_of = {m.name: all_boxes[k] for k, m in enumerate(known)}
        expected = {m.name: centres[k] for k, m in enumerate(known)}
        for gi, group in enumerate(self.groups):
            if not all(m.name in box_of and np.isfinite(box_of[m.name]).all() for m in group.markers):
                continue
            b = np.array([box_of[m.name] for m in group.markers])
            x0 = int(max(0, math.floor(b[:, 0].min() - margin)))
            y0 = int(max(0, math.floor(b[:, 1].min() - margin)))
            x1 = int(min(w, math.ceil(b[:, 2].max() + margin) + 1))
            y1 = int(min(h, math.ceil(b[:, 3].max() + margin) + 1))
            if x1 - x0 > 8 and y1 - y0 > 8:
                rois[gi] = (x0, y0, x1, y1)
        return rois, expected

    def _linear_result(self, i: int, pos: F64, axis: F64, centres_px: F64,
                       seen: tuple[str, ...]) -> MarkerResult:
        name = self.models[i].name
        errs = {}
        for c, cam in enumerate(self.cameras):
            if np.isfinite(centres_px[c, i]).all():
                errs[cam.name] = float(np.linalg.norm(cam.project(pos[None])[0] - centres_px[c, i]))
        # No model to hold the views to: the paper's method takes what it gets.
        rms = float(np.sqrt(np.mean(np.square(list(errs.values())))))
        return MarkerResult(name, True, pos.copy(), axis.copy(), float(tilt_deg(axis)[0]),
                            float(direction_deg(axis)[0]), rms, "", seen, math.nan, errs)

    def _refine(self, idx: list[int], views: list[ViewDetections], pos: F64, ax: F64,
                results: list[MarkerResult | None]) -> None:
        s = self.settings
        pending = list(idx)
        # Views each marker may use; a view is dropped when it alone spoils the fit.
        use = {i: [c for c, v in enumerate(views) if self.models[i].name in v.bands] for i in idx}
        self._fits = {}
        while pending:
            models = [self.models[i] for i in pending]
            edges = []
            for i in pending:
                name = self.models[i].name
                edges.append([ViewEdges(c, views[c].bands[name].edge_points_px,
                                        views[c].bands[name].edge_kind) for c in use[i]])
            start_c, start_u = pos[pending].copy(), ax[pending].copy()
            half = np.array([m.half_width_mm for m in models])
            bend = np.zeros((len(pending), 3))
            warm = []
            for k, i in enumerate(pending):
                # The last frame's fit, carried along by how much this frame's linear
                # estimate moved, is far nearer the minimum than the linear estimate
                # (whose tilt bias changes slowly with the pose): one or two
                # iterations instead of four or five.
                last = self._last.get(self.models[i].name)
                carried = None if last is None else _carry(last, pos[i], ax[i])
                if carried is not None and last is not None:
                    start_c[k], start_u[k] = carried
                    half[k], bend[k] = last.half_width_mm, last.bend_per_mm
                    warm.append(k)
            fits = refine_bands(self.cameras, models, edges, start_c, start_u,
                                half_widths_mm=half, bends_per_mm=bend,
                                max_iterations=s.max_iterations,
                                warm_start=len(warm) == len(pending))
            retry = []
            for i, fit in zip(pending, fits, strict=True):
                verdict = self._judge(i, fit)
                if verdict and len(use[i]) > 2 and fit.view_rms_px:
                    worst = max(fit.view_rms_px, key=lambda v: fit.view_rms_px[v])
                    use[i] = [c for c in use[i] if c != worst]
                    retry.append(i)
                    continue
                self._fits[i] = fit
                results[i] = self._fit_result(i, fit, use[i], verdict)
            pending = retry

    def _judge(self, i: int, fit: BandFit) -> str:
        """Why a fit cannot be trusted ("" when it can)."""
        s = self.settings
        m = self.models[i]
        if not fit.success or not np.isfinite(fit.centre_mm).all():
            return f"band fit failed: {fit.message}"
        if not fit.rms_px <= s.max_reprojection_px:
            return _misfit_reason(fit.rms_px, s)
        ratio = fit.half_width_mm / m.half_width_mm
        if abs(ratio - 1.0) > s.width_tolerance:
            return (f"fitted band is {2 * fit.half_width_mm:.2f} mm wide, not about its "
                    f"width_mm {2 * m.half_width_mm:g}")
        return ""

    def _fit_result(self, i: int, fit: BandFit, used: list[int], verdict: str) -> MarkerResult:
        name = self.models[i].name
        seen = tuple(self.cameras[c].name for c in used)
        if verdict:
            return MarkerResult.missing(name, verdict, seen)
        per_view = {self.cameras[c].name: r for c, r in fit.view_rms_px.items()}
        u = fit.axis / np.linalg.norm(fit.axis)
        return MarkerResult(name, True, fit.centre_mm.copy(), u, float(tilt_deg(u)[0]),
                            float(direction_deg(u)[0]), fit.rms_px, "", seen,
                            2.0 * fit.half_width_mm, per_view)

    def _remember(self, results: list[MarkerResult | None], pos: F64, ax: F64) -> None:
        fits = self._fits
        for i, r in enumerate(results):
            if r is not None and r.found:
                h = r.width_mm / 2 if np.isfinite(r.width_mm) else self.models[i].half_width_mm
                fit = fits.get(i)
                self._last[r.name] = _Last(r.position_mm.copy(), r.axis.copy(), float(h),
                                           None if fit is None else fit.bend_per_mm.copy(),
                                           pos[i].copy(), ax[i].copy())
            elif r is not None:
                self._last.pop(r.name, None)
        self._fits = {}


def _carry(last: _Last, linear_mm: F64, linear_axis: F64,
           max_move_mm: float = 20.0) -> tuple[F64, F64] | None:
    """The last fit moved as the linear estimate moved since; None when there is
    no fit to carry or the band jumped (more than ``max_move_mm`` or 20 degrees)."""
    if last.bend_per_mm is None or last.linear_mm is None or last.linear_axis is None:
        return None
    shift = linear_mm - last.linear_mm
    cos = float(np.dot(linear_axis, last.linear_axis))
    if not (np.linalg.norm(shift) < max_move_mm and cos > math.cos(math.radians(20.0))):
        return None
    # The rotation taking the old linear axis to the new one, applied to the fit's axis.
    k = np.cross(last.linear_axis, linear_axis)
    sin = float(np.linalg.norm(k))
    u = last.axis.copy()
    if sin > 1e-12:
        k /= sin
        u = u * cos + np.cross(k, u) * sin + k * np.dot(k, u) * (1.0 - cos)
    return last.centre_mm + shift, u / np.linalg.norm(u)


def _misfit_reason(rms: float, s: TrackerSettings) -> str:
    return (f"the band model misfits its edges: {rms:.2f} px RMS > {s.max_reprojection_px:g} px "
            "(tracker.max_reprojection_px)")


def _unseen_reason(name: str, views: list[ViewDetections], seen: tuple[str, ...]) -> str:
    """"not seen by camera side (why)", naming each camera that missed the band."""
    parts = [f"{v.camera} ({v.missing.get(name, 'not found')})" for v in views
             if v.camera not in seen]
    word = "camera" if len(parts) == 1 else "cameras"
    return f"not seen by {word} {', '.join(parts)}"
