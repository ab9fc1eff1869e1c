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

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .._types import F64
from ..errors import TrackingError
from ..geometry.camera import Camera, cameras_from_rig
from ..geometry.pcc import direction_deg, tilt_deg
from ..rig import Rig
from ..settings import TrackerSettings
from .associate import Association, Hypothesis, associate
from .detect import (
    JPEG_BLOCK_RATIO,
    BandDetection,
    ViewDetections,
    check_image,
    colour_groups,
    detect_view,
    jpeg_blocks,
)
from .fuse import BandFit, ViewEdges, axis_from_planes, refine_bands, triangulate_centres
from .model import band_boxes_px, cross, marker_models, reach_regions

_NAN3 = np.full(3, np.nan)
# How far past the rig's diameter tolerance a fitted band's radius may be (mm):
# what the fit itself may be off by.
_RADIUS_SLACK_MM = 0.25
# How far a band cut out of clutter of its colour may fit off the rig's radius (mm).
_CUT_RADIUS_MM = 0.35
# Markers share one cast body and one tape: a band whose fitted radius is further
# than this (mm) from the other markers' is fitted again with theirs (see
# Tracker._agree_radii). Fitted radii scatter by about 0.1 mm.
_RADIUS_AGREE_MM = 0.5
# The fit with the others' radii is kept where its misfit is at most this much
# larger (a factor, and px): the images do not tell the two apart.
_AGREE_RMS_FACTOR, _AGREE_RMS_PX = 1.15, 0.03
# ... and where it misses no view's edges by more than this (RMS, px): a fit
# that needs another's radius is trusted only where it fits as a free band does
# (the worst view of the 404 markers found right on the benchmark's Mitsuba frames
# at 1280x720, two- and three-camera, and its simulator's at both sizes: 0.63 px at
# the 99th percentile, 0.93 px at most). A blue tip band cut out of
# a navy backdrop, held at the other marker's radius, was found 1.8 mm off with
# its uncut view missed by 0.98 px.
_HELD_VIEW_RMS_PX = 0.75


def _num(v: float) -> float | None:
    """A float for JSON: None where it is not a number (the method gives none)."""
    return float(v) if math.isfinite(v) else None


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
    radius_mm: float = math.nan  # the band's radius: measured, or held at a measured value
    radius_sigma_mm: float = math.nan  # 1 sigma of radius_mm (when held, the held value's)
    body_radius_mm: float = math.nan  # the body's radius beside the band
    position_cov_mm2: F64 = field(default_factory=lambda: np.full((3, 3), np.nan))  # 1 sigma
    axis_sigma_deg: float = math.nan  # 1 sigma of the axis's direction, per component

    @property
    def position_sigma_mm(self) -> F64:
        """(3,) 1-sigma uncertainty of x, y, z (the covariance's diagonal, square-rooted)."""
        return np.sqrt(np.clip(np.diag(self.position_cov_mm2), 0.0, None))

    def to_dict(self) -> dict[str, object]:
        """The per-marker object of ``ruanvision track --json``: the contract's keys
        (name, found, position_mm, axis, tilt_deg, direction_deg, reprojection_px;
        reason when not found), then what it adds: the band's radius and the
        1-sigma uncertainties."""
        if not self.found:
            return {"name": self.name, "found": False, "reason": self.reason}
        return {"name": self.name, "found": True,
                "position_mm": [float(v) for v in self.position_mm],
                "axis": [float(v) for v in self.axis],
                "tilt_deg": float(self.tilt_deg), "direction_deg": float(self.direction_deg),
                "reprojection_px": float(self.reprojection_px),
                "radius_mm": _num(self.radius_mm), "radius_sigma_mm": _num(self.radius_sigma_mm),
                "position_sigma_mm": [_num(v) for v in self.position_sigma_mm],
                "position_cov_mm2": [[_num(v) for v in row] for row in self.position_cov_mm2],
                "axis_sigma_deg": _num(self.axis_sigma_deg)}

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
    radii_mm: F64 = field(default_factory=lambda: np.full(2, np.nan))  # the band's, the body's


# A camera's first frames that decide whether it delivers JPEG (Tracker._jpeg).
_JPEG_FRAMES = 3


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
        group_of = {m.name: g for g, grp in enumerate(self.groups) for m in grp.markers}
        self._colour_of = [group_of[m.name] for m in self.models]
        self._regions = [reach_regions(cam, self.groups) for cam in self.cameras]
        self._last: dict[str, _Last] = {}
        self._fits: dict[int, BandFit] = {}  # this frame's, by marker index
        # marker -> (band, body) radii held, mm, and their 1-sigma (0: none given)
        self._held: dict[str, tuple[float, float, float]] = {}
        # camera -> how its first frames' 8x8 blocks stood out (jpeg_blocks): whether
        # it delivers JPEG, decided once _JPEG_FRAMES frames have said so.
        self._blocks: dict[str, list[float]] = {}
        # camera -> told whether its frames are JPEG (assume_jpeg), not measured
        self._told_jpeg: dict[str, bool] = {}

    def reset(self) -> None:
        """Forget the previous frames: the next one is searched whole. Held
        radii stay held (:meth:`release_radii` lets them go)."""
        self._last.clear()

    # -- the bands' radii -------------------------------------------------------
    def hold_radii(self, radii_mm: Mapping[str, Sequence[float]]) -> None:
        """Hold these markers' radii (mm: the band's and the body's beside it,
        and optionally their 1-sigma) instead of fitting them: a campaign
        measures them once at the rest pose and holds them for the run, so that
        every pose is fitted with the same band. With a sigma, each frame's
        uncertainty counts that the held band may be that much off (it moves
        every pose's centre alike); without one, the radii count as exact.
        Raises TrackingError for an unknown marker, a radius that is not a
        positive number or a sigma that is not a number >= 0."""
        names = {m.name for m in self.models}
        for name, pair in radii_mm.items():
            if name not in names:
                raise TrackingError(f"hold_radii: no marker named {name!r} in rig {self.rig.name}")
            ok = isinstance(pair, (tuple, list)) and len(pair) in (2, 3) and all(
                isinstance(r, (int, float)) and math.isfinite(r) and r > 0 for r in pair[:2]) and (
                len(pair) == 2 or (isinstance(pair[2], (int, float)) and math.isfinite(pair[2])
                                   and pair[2] >= 0))
            if not ok:
                raise TrackingError(f"hold_radii: marker {name}: expected two positive radii "
                                    f"(band, body) in mm and optionally their sigma, got {pair!r}")
        self._held.update({k: (float(v[0]), float(v[1]), float(v[2]) if len(v) > 2 else 0.0)
                           for k, v in radii_mm.items()})

    def release_radii(self) -> None:
        """Fit every band's radius again."""
        self._held.clear()

    @property
    def held_radii_mm(self) -> dict[str, tuple[float, float, float]]:
        """The radii held (band, body) and their 1-sigma, mm, per marker."""
        return dict(self._held)

    @property
    def jpeg_frames(self) -> dict[str, bool]:
        """Per camera that has delivered a frame (or been told, :meth:`assume_jpeg`):
        whether its frames are taken for JPEG (a webcam's MJPEG: the JPEG's way of
        placing edges and its wider sigmas) or lossless."""
        out = {name: float(np.median(seen)) > JPEG_BLOCK_RATIO for name, seen in self._blocks.items() if seen}
        out.update(self._told_jpeg)
        return out

    def assume_jpeg(self, flags: Mapping[str, bool]) -> None:
        """Take these cameras' frames for JPEG (True) or lossless (False) rather than
        telling by their 8x8 blocks: frames kept as JPEG after a lossless camera gave
        them (a campaign's) are then measured as the camera's own were."""
        for name, flag in flags.items():
            if name not in self.rig.camera_names:
                raise TrackingError(f"assume_jpeg: no camera named {name!r} in rig {self.rig.name}")
            if not isinstance(flag, bool):
                raise TrackingError(f"assume_jpeg: camera {name}: expected true or false, got {flag!r}")
        self._told_jpeg.update(flags)

    # -- one frame ------------------------------------------------------------
    def track(self, images: Mapping[str, np.ndarray]) -> FrameResult:
        t0 = time.perf_counter()
        self._check_cameras(images)
        s = self.settings
        predicted = s.predict and bool(self._last)
        jpeg = self._jpeg(images)
        views = self._detect(images, predicted, jpeg=jpeg)
        assoc = self._associate(views)
        if predicted and any(h is None for h in assoc.chosen):
            # Searched near the last frame's bands and something is missing:
            # look at the whole frames before calling it lost.
            views = self._detect(images, False, jpeg=jpeg)
            assoc = self._associate(views)
        lost = frozenset(self._colour_of[i] for i, h in enumerate(assoc.chosen) if h is None)
        if lost:
            # A band merged with clutter of its colour behind it can pass for a
            # band with the wrong ends: look for it on the body as well.
            views = self._detect(images, False, on_body=lost, jpeg=jpeg, again=views)
            assoc = self._associate(views)
            still = frozenset(self._colour_of[i] for i, h in enumerate(assoc.chosen) if h is None)
            if still:
                # Nor that: a band in front of clutter of its colour is cut out
                # between the body's silhouettes as well.
                views = self._detect(images, False, on_body=still, strips=still, jpeg=jpeg, again=views)
                assoc = self._associate(views)
        t1 = time.perf_counter()

        M = len(self.models)
        picks, start, pos, ax = self._linear_start(views, assoc, use_centroids=not s.refine)
        t2 = time.perf_counter()

        results: list[MarkerResult | None] = [None] * M
        to_refine = []
        for i, m in enumerate(self.models):
            seen = tuple(self.cameras[c].name for c in sorted(picks[i])) if picks[i] else tuple(
                cam.name for cam, v in zip(self.cameras, views, strict=True)
                if v.candidates[self._colour_of[i]])
            if assoc.chosen[i] is None or not np.isfinite(ax[i]).all():
                results[i] = MarkerResult.missing(
                    m.name, self._unseen_reason(i, views, assoc.reasons[i]), seen)
            elif s.refine:
                to_refine.append(i)
            else:
                results[i] = self._linear_result(i, pos[i], ax[i], start, seen)
        if to_refine:
            self._refine(to_refine, views, picks, assoc, pos, ax, results)
            self._look_again(images, jpeg, to_refine, views, picks, pos, ax, results)
        t3 = time.perf_counter()

        self._remember(results, pos, ax)
        detections = {cam.name: tuple(picks[i][c] for i in range(M) if c in picks[i]
                                      and results[i] is not None and results[i].found)  # type: ignore[union-attr]
                      for c, cam in enumerate(self.cameras)}
        timing = {"detect": t1 - t0, "fuse": t2 - t1, "refine": t3 - t2, "total": t3 - t0}
        return FrameResult(tuple(r for r in results if r is not None), detections, timing)

    def _jpeg(self, images: Mapping[str, np.ndarray]) -> dict[str, bool]:
        """Per camera, whether its frames are JPEG (a webcam's MJPEG): from the
        median of its first few frames' block measure, then kept (a camera's
        stream does not change its encoding); or as told (:meth:`assume_jpeg`)."""
        out = {}
        for cam in self.cameras:
            if cam.name in self._told_jpeg:
                out[cam.name] = self._told_jpeg[cam.name]
                continue
            seen = self._blocks.setdefault(cam.name, [])
            if len(seen) < _JPEG_FRAMES:
                check_image(images[cam.name], cam)  # (a bad image says so, and is not counted)
                seen.append(jpeg_blocks(images[cam.name]))
            out[cam.name] = float(np.median(seen)) > JPEG_BLOCK_RATIO
        return out

    def _detect(self, images: Mapping[str, np.ndarray], predicted: bool,
                on_body: frozenset[int] = frozenset(), strips: frozenset[int] = frozenset(), *,
                jpeg: Mapping[str, bool], again: list[ViewDetections] | None = None
                ) -> list[ViewDetections]:
        """Every view's candidates. ``again``: the views of a whole-frame look, of which
        only the colours ``on_body`` are looked at again (the others' candidates kept)."""
        views = []
        for c, cam in enumerate(self.cameras):
            if again is None:
                rois = self._predict(cam) if predicted else None
                views.append(detect_view(images[cam.name], cam, self.groups, self.settings, rois=rois,
                                         regions=self._regions[c], on_body=on_body, strips=strips,
                                         jpeg=jpeg[cam.name]))
                continue
            which = sorted(on_body)
            sub = {g: k for k, g in enumerate(which)}
            v = detect_view(images[cam.name], cam, [self.groups[g] for g in which], self.settings,
                            regions={sub[g]: r for g, r in self._regions[c].items() if g in sub},
                            on_body=frozenset(sub.values()),
                            strips=frozenset(sub[g] for g in strips if g in sub), jpeg=jpeg[cam.name])
            cands, reasons = list(again[c].candidates), list(again[c].reasons)
            for g, k in sub.items():
                cands[g], reasons[g] = v.candidates[k], v.reasons[k]
            views.append(ViewDetections(cam.name, tuple(cands), tuple(reasons)))
        return views

    def _associate(self, views: list[ViewDetections]) -> Association:
        return associate(self.cameras, self.models, [v.candidates for v in views], self._colour_of)

    def _picked(self, views: list[ViewDetections], i: int, h: Hypothesis | None
                ) -> dict[int, BandDetection]:
        """Camera index -> the band a hypothesis takes for marker ``i`` (named for it)."""
        if h is None:
            return {}
        g = self._colour_of[i]
        name = self.models[i].name
        return {c: views[c].candidates[g][p].with_marker(name) for c, p in enumerate(h.picks)
                if p is not None}

    def _linear_start(self, views: list[ViewDetections], assoc: Association, use_centroids: bool
                      ) -> tuple[list[dict[int, BandDetection]], F64, F64, F64]:
        """The bands each marker's hypothesis takes (:meth:`_picked`), their image
        centres (C, M, 2), and the centres and axes (M, 3) triangulated from them."""
        picks = [self._picked(views, i, h) for i, h in enumerate(assoc.chosen)]
        start, dirs = self._image_arrays(picks, use_centroids=use_centroids)
        pos, _ = triangulate_centres(self.cameras, start)
        return picks, start, pos, axis_from_planes(self.cameras, start, dirs)

    def _image_arrays(self, picks: list[dict[int, BandDetection]], use_centroids: bool
                      ) -> tuple[F64, F64]:
        """(C, M, 2) centres (or the blobs' centroids) and image axis directions, NaN where unused."""
        M, C = len(self.models), len(self.cameras)
        centres = np.full((C, M, 2), np.nan)
        dirs = np.full((C, M, 2), np.nan)
        for i, per_cam in enumerate(picks):
            for c, d in per_cam.items():
                centres[c, i] = d.centroid_px if use_centroids else d.centre_px
                dirs[c, i] = d.axis_dir
        return centres, dirs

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

    def _predict(self, cam: Camera) -> dict[int, tuple[int, int, int, int]] | None:
        """Search boxes per colour group around the bands of the previous frame."""
        if not self._last:
            return None
        w, h = cam.size_px
        margin = self.settings.roi_margin_px
        rois: dict[int, tuple[int, int, int, int]] = {}
        known = [m for m in self.models if m.name in self._last]
        lasts = [self._last[m.name] for m in known]
        radii = [la.radii_mm[0] if np.isfinite(la.radii_mm[0]) else m.radius_mm
                 for m, la in zip(known, lasts, strict=True)]
        all_boxes, _ = band_boxes_px(
            cam, np.array([la.centre_mm for la in lasts]), np.array([la.axis for la in lasts]),
            radii, [la.half_width_mm for la in lasts])
        box_of = {m.name: all_boxes[k] for k, m in enumerate(known)}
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
        return rois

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

    def _refine(self, idx: list[int], views: list[ViewDetections], picks: list[dict[int, BandDetection]],
                assoc: Association, pos: F64, ax: F64, results: list[MarkerResult | None]) -> None:
        """Fit the band model for the markers ``idx``; where the views offered
        another way to see a marker (an alternative hypothesis: clutter of its
        colour that is consistent too), fit that as well and keep the one that
        fits: two that both fit, at different places, leave it not found."""
        self._fits = {}
        fits = self._fit(idx, [picks[i] for i in idx], pos[idx], ax[idx], warm=True)
        fits = self._agree_radii(idx, [picks[i] for i in idx], fits)
        for i, (fit, used, verdict) in zip(idx, fits, strict=True):
            alts = assoc.alternatives[i][: self.settings.max_alternatives]
            if alts:
                fit, used, verdict = self._arbitrate(i, views, (fit, used, verdict), alts, picks[i],
                                                     pos[i], ax[i])
            if fit is not None and not verdict:
                self._fits[i] = fit
            results[i] = self._fit_result(i, fit, used, verdict)

    def _look_again(self, images: Mapping[str, np.ndarray], jpeg: Mapping[str, bool], refined: list[int],
                    views: list[ViewDetections], picks: list[dict[int, BandDetection]], pos: F64, ax: F64,
                    results: list[MarkerResult | None]) -> None:
        """Markers whose fit was refused for its band's shape (a misfit, a band too
        wide or too narrow: _BLOB_REFUSALS; the views agreed on a blob of clutter with
        the band in it) are looked for again, as lost ones are: on the body, opened,
        cut between the body's silhouettes; not those found at two places (what was
        seen there stays so, whatever else a second look finds). A colour only
        when every marker of it was refused (the others' bands stay theirs), and only
        its markers' results change, where the new fit is found. ``views``: the
        frame's (the other colours' candidates stay). In place: ``picks``, ``pos``,
        ``ax`` and ``results`` (what the frame reports)."""
        refused = {i for i in refined if (r := results[i]) is not None and not r.found
                   and r.reason.startswith(_BLOB_REFUSALS)}
        colours = frozenset(g for g in {self._colour_of[i] for i in refused}
                            if all(i in refused for i, c in enumerate(self._colour_of) if c == g))
        if not colours:
            return
        fits = self._fits
        again = self._detect(images, False, on_body=colours, strips=colours, jpeg=jpeg, again=views)
        assoc = self._associate(again)
        new_picks, _, new_pos, new_ax = self._linear_start(again, assoc, use_centroids=False)
        idx = [i for i in sorted(refused) if self._colour_of[i] in colours and assoc.chosen[i] is not None
               and np.isfinite(new_ax[i]).all()]
        if idx:
            new: list[MarkerResult | None] = [None] * len(self.models)
            self._refine(idx, again, new_picks, assoc, new_pos, new_ax, new)
            for i in idx:
                if (r := new[i]) is not None and r.found:
                    results[i], picks[i], pos[i], ax[i] = r, new_picks[i], new_pos[i], new_ax[i]
                    if i in self._fits:
                        fits[i] = self._fits[i]
        self._fits = fits

    def _agree_radii(self, idx: list[int], picks: list[dict[int, BandDetection]],
                     fits: list[tuple[BandFit | None, list[int], str]]
                     ) -> list[tuple[BandFit | None, list[int], str]]:
        """A marker whose band's radius came out more than _RADIUS_AGREE_MM from
        the other markers' (their median) is fitted again with the others' radii
        held (the band's and the body's beside it); where that fits its edges
        about as well, that fit is kept. The markers share one cast body and one
        tape, and a band's radius trades against its place: a band beside a disc
        that stands 2 mm proud of a thin body, with clutter behind, once fitted
        1.5 mm too large, 1.7 mm from its place, at 0.34 px RMS. A band refused
        only for its radius is fitted again the same way; so is one cut out of
        clutter of its colour whose radius is off the rig's and the others' by
        more than _CUT_RADIUS_MM (but at most _RADIUS_AGREE_MM more): its radius is
        then theirs. A fit with their radii must also fit each view about as well as a
        free band does (_HELD_VIEW_RMS_PX). Radii held for the run (a campaign's) have
        nothing to agree on."""
        out = list(fits)
        trusted = {k: (f.radius_mm, f.body_radius_mm) for k, (f, _, why) in enumerate(fits)
                   if f is not None and not why and self.models[idx[k]].name not in self._held}
        if len(trusted) == len(fits):
            band = [r[0] for r in trusted.values()]
            if max(band) - min(band) <= _RADIUS_AGREE_MM:  # (each within it of the others' median)
                return out
        for k, (fit, used, why) in enumerate(fits):
            i = idx[k]
            if fit is None or self.models[i].name in self._held:
                continue
            others = [r for kk, r in trusted.items() if kk != k]
            if not others:
                continue
            ref = np.median(np.array(others), axis=0)
            if not np.isfinite(ref).all():
                continue
            cut = [self.cameras[c].name for c in used if picks[k][c].cut_out]
            off = abs(fit.radius_mm - ref[0])
            if why and why == self._cut_verdict(i, fit, cut, self.models[i].radius_mm):
                # Cut out of clutter, off the rig's radius: trusted when its radius is
                # about the other markers' instead (the rig's may be off); a little
                # further, when held at theirs it fits as well.
                if not self._cut_verdict(i, fit, cut, float(ref[0])):
                    out[k] = (fit, used, "")
                    continue
                if off > _RADIUS_AGREE_MM + _CUT_RADIUS_MM:
                    continue
            elif off <= _RADIUS_AGREE_MM or (why and why != self._radius_verdict(i, fit)):
                continue
            held = self._fit([i], [picks[k]], fit.centre_mm[None], fit.axis[None], warm=False,
                             held={self.models[i].name: (float(ref[0]), float(ref[1]))})[0]
            if held[0] is not None and not held[2] and \
                    held[0].rms_px <= _AGREE_RMS_FACTOR * fit.rms_px + _AGREE_RMS_PX and \
                    max(held[0].view_rms_px.values(), default=math.inf) <= _HELD_VIEW_RMS_PX:
                out[k] = held
        return out

    def _arbitrate(self, i: int, views: list[ViewDetections],
                   first: tuple[BandFit | None, list[int], str], alts: tuple[Hypothesis, ...],
                   first_pick: dict[int, BandDetection], pos: F64, ax: F64
                   ) -> tuple[BandFit | None, list[int], str]:
        """The first hypothesis's fit against its alternatives' (``first_pick``,
        ``pos``, ``ax``: the first's bands and start). With the marker's radii held,
        the readings are judged with them fitted as well: held at a radius, two
        readings of a band merged with clutter can run together at one place that
        neither is (a campaign's run saw one reported 3-5 mm off); where the fitted
        radii say two places, the marker is not found."""
        out = self._choose(i, views, first, alts)
        name = self.models[i].name
        if out[0] is None or out[2] or name not in self._held:
            return out
        held = self._held.pop(name)
        try:
            free_first = self._fit([i], [first_pick], pos[None], ax[None], warm=False)[0]
            free = self._choose(i, views, free_first, alts)
        finally:
            self._held[name] = held
        if free[0] is None and free[2].startswith("ambiguous"):
            return None, out[1], f"{free[2]} (with its radii fitted; held, the two ran together)"
        return out

    def _choose(self, i: int, views: list[ViewDetections],
                first: tuple[BandFit | None, list[int], str], alts: tuple[Hypothesis, ...]
                ) -> tuple[BandFit | None, list[int], str]:
        """Fit each alternative and keep the fit that fits best; two that fit at
        places more than 2 mm apart are ambiguous."""
        tried = [first]
        for h in alts:
            p = self._picked(views, i, h)
            start, dirs = self._image_arrays([p if k == i else {} for k in range(len(self.models))],
                                             use_centroids=False)
            c0, _ = triangulate_centres(self.cameras, start[:, i:i + 1])
            u0 = axis_from_planes(self.cameras, start[:, i:i + 1], dirs[:, i:i + 1])
            if np.isfinite(c0).all() and np.isfinite(u0).all():
                tried.append(self._fit([i], [p], c0, u0, warm=False)[0])
        good = sorted(((f, used, why) for f, used, why in tried if f is not None and not why),
                      key=lambda t: t[0].rms_px)
        if not good:
            return first
        best, used, _ = good[0]
        others = [f for f, _, _ in good[1:]]
        far = [f for f in others if np.linalg.norm(f.centre_mm - best.centre_mm) > 2.0]
        if far:
            places = ", ".join(f"[{v[0]:.1f}, {v[1]:.1f}, {v[2]:.1f}] mm"
                               for v in (best.centre_mm, far[0].centre_mm))
            return (None, used, f"ambiguous: bands of its colour fit in the views at two places "
                                f"({places}); clear the backdrop of its colour")
        if not others:
            return best, used, ""
        # Readings of one band near each other (cut out of clutter of its colour
        # at other lengths): the one that fits best, its uncertainty widened by
        # how far the others lie (each could be the right one).
        d = np.array([f.centre_mm - best.centre_mm for f in others])
        du = np.array([f.axis - best.axis for f in others])
        du -= np.outer(du @ best.axis, best.axis)  # across the axis
        widened = dataclasses.replace(best, position_cov_mm2=best.position_cov_mm2 + 0.5 * d.T @ d,
                                      axis_cov=best.axis_cov + 0.5 * du.T @ du)
        return widened, used, ""

    def _fit(self, idx: list[int], picks: list[dict[int, BandDetection]], pos: F64, ax: F64, *,
             warm: bool, held: dict[str, tuple[float, ...]] | None = None
             ) -> list[tuple[BandFit | None, list[int], str]]:
        """Band-model fits of markers ``idx`` from the bands ``picks`` (one dict per
        marker), starting at ``pos``, ``ax`` (K, 3): per marker the fit, the
        camera indices used and why it cannot be trusted ("" when it can). A
        view is dropped when it alone spoils a fit seen by three or more.
        ``held``: per marker name, radii (band, body) mm to hold besides the run's."""
        s = self.settings
        held_now: dict[str, tuple[float, ...]] = {**self._held, **(held or {})}
        out: dict[int, tuple[BandFit | None, list[int], str]] = {}
        use = {i: sorted(p) for i, p in zip(idx, picks, strict=True)}
        pick_of = dict(zip(idx, picks, strict=True))
        start_of = {i: (pos[k], ax[k]) for k, i in enumerate(idx)}
        pending = list(idx)
        while pending:
            models = [self.models[i] for i in pending]
            edges = [[ViewEdges(c, pick_of[i][c].edge_points_px, pick_of[i][c].edge_kind,
                                pick_of[i][c].edge_group, pick_of[i][c].edge_step, pick_of[i][c].jpeg)
                      for c in use[i]]
                      for i in pending]
            start_c = np.array([start_of[i][0] for i in pending])
            start_u = np.array([start_of[i][1] for i in pending])
            half = np.array([m.half_width_mm for m in models])
            radii = np.array([(m.radius_mm, m.expected_body_radius_mm) for m in models])
            bend = np.zeros((len(pending), 3))
            n_warm = 0
            for k, i in enumerate(pending):
                # The last frame's fit, carried along by how much this frame's linear
                # estimate moved, is far nearer the minimum than the linear estimate
                # (whose tilt bias changes slowly with the pose): one or two
                # iterations instead of four or five.
                last = self._last.get(self.models[i].name) if warm else None
                carried = None if last is None else _carry(last, start_c[k], start_u[k])
                if carried is not None and last is not None:
                    start_c[k], start_u[k] = carried
                    half[k], bend[k] = last.half_width_mm, last.bend_per_mm
                    if np.isfinite(last.radii_mm).all():
                        radii[k] = last.radii_mm
                    n_warm += 1
            fits = refine_bands(self.cameras, models, edges, start_c, start_u,
                                half_widths_mm=half, bends_per_mm=bend, radii_mm=radii,
                                held_radii_mm=[held_now.get(m.name) for m in models],
                                max_iterations=s.max_iterations,
                                warm_start=n_warm == len(pending))
            retry = []
            for i, fit in zip(pending, fits, strict=True):
                cut = [self.cameras[c].name for c in use[i] if pick_of[i][c].cut_out]
                verdict = self._judge(i, fit, cut, self.models[i].name in held_now)
                if verdict and len(use[i]) > 2 and fit.view_rms_px:
                    worst = max(fit.view_rms_px, key=lambda v: fit.view_rms_px[v])
                    use[i] = [c for c in use[i] if c != worst]
                    retry.append(i)
                    continue
                out[i] = (fit, use[i], verdict)
            pending = retry
        return [out[i] for i in idx]

    def _judge(self, i: int, fit: BandFit, cut: Sequence[str] = (), held: bool = False) -> str:
        """Why a fit cannot be trusted ("" when it can). ``cut``: the cameras whose
        band had to be cut out of a blob it made with clutter of its colour;
        ``held``: its radii were held at values measured (for the run, or the
        other markers'), which the radius's checks then have nothing to say of."""
        s = self.settings
        m = self.models[i]
        if not fit.success or not np.isfinite(fit.centre_mm).all():
            return f"band fit failed: {fit.message}"
        if not fit.rms_px <= s.max_reprojection_px:
            return _misfit_reason(fit.rms_px, s)
        ratio = fit.half_width_mm / m.half_width_mm
        if abs(ratio - 1.0) > s.width_tolerance:
            return (f"{_FITTED} {2 * fit.half_width_mm:.2f} mm wide, not about its "
                    f"width_mm {2 * m.half_width_mm:g}")
        if held:
            return ""
        return self._radius_verdict(i, fit) or self._cut_verdict(i, fit, cut, m.radius_mm)

    def _cut_verdict(self, i: int, fit: BandFit, cut: Sequence[str], radius_mm: float) -> str:
        """A band cut out of clutter of its colour has no silhouettes of its own:
        only one that still fits a band of about the radius it should have (the
        rig's, or the other markers' measured: see _agree_radii) is trusted."""
        if cut and abs(fit.radius_mm - radius_mm) > _CUT_RADIUS_MM:
            return (f"its band touches something of its colour in camera {', '.join(cut)} and cannot "
                    f"be measured apart from it; clear the backdrop behind the robot")
        return ""

    def _radius_verdict(self, i: int, fit: BandFit) -> str:
        """A band that cannot be the body's (a blob of clutter fitted as one) is
        not a ring; the rig says how far a body may be off its diameter."""
        m, s = self.models[i], self.settings
        if abs(fit.radius_mm - m.radius_mm) > s.diameter_tolerance_mm + _RADIUS_SLACK_MM:
            return (f"{_FITTED} {2 * fit.radius_mm:.2f} mm across, not about diameter_mm "
                    f"{2 * m.radius_mm:g} (tracker.diameter_tolerance_mm {s.diameter_tolerance_mm:g})")
        return ""

    def _fit_result(self, i: int, fit: BandFit | None, used: list[int], verdict: str) -> MarkerResult:
        name = self.models[i].name
        seen = tuple(self.cameras[c].name for c in used)
        if verdict or fit is None:
            return MarkerResult.missing(name, verdict, seen)
        per_view = {self.cameras[c].name: r for c, r in fit.view_rms_px.items()}
        u = fit.axis / np.linalg.norm(fit.axis)
        axis_sigma = math.degrees(math.sqrt(max(float(np.trace(fit.axis_cov)), 0.0) / 2.0))
        return MarkerResult(name, True, fit.centre_mm.copy(), u, float(tilt_deg(u)[0]),
                            float(direction_deg(u)[0]), fit.rms_px, "", seen,
                            2.0 * fit.half_width_mm, per_view, fit.radius_mm, fit.radius_sigma_mm,
                            fit.body_radius_mm, fit.position_cov_mm2.copy(), axis_sigma)

    def _unseen_reason(self, i: int, views: list[ViewDetections], why: str) -> str:
        """"not seen by camera side (why)", naming each camera without a band of
        the marker's colour; else why the views' bands do not make this marker."""
        g = self._colour_of[i]
        parts = [f"{v.camera} ({v.reasons[g] or 'not found'})" for v in views if not v.candidates[g]]
        if len(views) - len(parts) < 2:
            word = "camera" if len(parts) == 1 else "cameras"
            return f"not seen by {word} {', '.join(parts)}"
        return why or "its colour's bands do not agree across the views"

    def _remember(self, results: list[MarkerResult | None], pos: F64, ax: F64) -> None:
        fits = self._fits
        for i, r in enumerate(results):
            if r is not None and r.found:
                h = r.width_mm / 2 if np.isfinite(r.width_mm) else self.models[i].half_width_mm
                fit = fits.get(i)
                self._last[r.name] = _Last(r.position_mm.copy(), r.axis.copy(), float(h),
                                           None if fit is None else fit.bend_per_mm.copy(),
                                           pos[i].copy(), ax[i].copy(),
                                           np.array([r.radius_mm, r.body_radius_mm]))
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
    k = cross(last.linear_axis, linear_axis)
    sin = float(np.linalg.norm(k))
    u = last.axis.copy()
    if sin > 1e-12:
        k /= sin
        u = u * cos + cross(k, u) * sin + k * np.dot(k, u) * (1.0 - cos)
    return last.centre_mm + shift, u / np.linalg.norm(u)


# The refusals of a fit that say its bands are not the band's shape (the
# model misfits them, or they make a band too wide or narrow for the rig):
# :meth:`Tracker._look_again` looks for such a marker again.
_MISFIT, _FITTED = "the band model misfits its edges", "fitted band is"
_BLOB_REFUSALS = (_MISFIT, _FITTED)


def _misfit_reason(rms: float, s: TrackerSettings) -> str:
    return (f"{_MISFIT}: {rms:.2f} px RMS > {s.max_reprojection_px:g} px "
            "(tracker.max_reprojection_px)")


