"""Fusing a marker's bands across calibrated views into its 3-D position and axis.

Two stages:

- **Linear** (the paper's method, and the refinement's starting point): the
  band's image centre triangulated from every view (DLT on undistorted
  coordinates; the paper's method takes the blobs' centroids, the refinement
  starts from the rectangles' centres, which tilt biases less), and the axis
  as the intersection of the planes that each view's image axis spans with its
  camera centre.
- **Refined**: the band model (:mod:`ruanvision.tracking.model`: a slice of
  the body's tube, bent with the segment, its visible outline and the joint
  discs that may hide an edge) fitted by least squares to the sub-pixel edge
  points of every view at once. Unknowns per marker: the centre (3), the axis
  (2), the half-width (1: segments shorten), the local bend (2: the two
  edge circles of a bent segment are tilted against each other, which a
  camera seeing the band edge-on notices at once) and the band's radius (1:
  tape stands proud of the body, a cast body is off its nominal diameter, and
  a wrong radius moves the centre by about twice its error; two views'
  silhouettes and edge arcs fix it with the centre) and the body's radius
  beside it (1: the body's silhouettes just beyond the band are the sharpest
  edges in a webcam's JPEG). Each radius has a prior (the rig's diameter and
  ring thickness, within the diameter's tolerance), or is held at a value
  measured before (a campaign's rest pose). The residual of an edge
  point is its signed distance, in pixels, to the boundary of the model's
  visible region: the least of its distances to the curves that bound it
  (edge arcs, silhouettes, disc rims), inward positive.

Frames: world mm (the rig's), camera frame X_cam = R X + t, normalised
undistorted image coordinates for the fit, residuals scaled to pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares

from .._types import F64
from ..geometry.camera import Camera, triangulate
from .model import BODY_BOTTOM, BODY_TOP, TOP, MarkerModel, cross

# -- linear fusion ------------------------------------------------------------

def triangulate_centres(cameras: Sequence[Camera], centres_px: object) -> tuple[F64, F64]:
    """(C, M, 2) band centres in distorted pixels (NaN = not seen) -> (M, 3) world mm
    (NaN where fewer than two views saw it) and (M,) the number of views used."""
    return triangulate(cameras, centres_px)


def axis_from_planes(cameras: Sequence[Camera], centres_px: object, axis_dirs: object,
                     step_px: float = 10.0) -> F64:
    """Axes from the planes each view's image axis spans with its camera centre.

    centres_px: (C, M, 2) distorted pixels, axis_dirs: (C, M, 2) unit image
    directions (NaN = not seen). Each plane is spanned by the rays through the
    centre and ``step_px`` along the axis (through the lens model). Returns
    (M, 3) unit axes, world frame, oriented so that they point the way the
    image axes do; NaN with fewer than two views. With
    more than two views the axis is the direction closest to lying in every
    plane (least squares on the planes' normals).
    """
    pc = np.asarray(centres_px, dtype=np.float64)
    ad = np.asarray(axis_dirs, dtype=np.float64)
    n_cam = len(cameras)
    if pc.shape[0] != n_cam or pc.shape != ad.shape or pc.ndim != 3 or pc.shape[2] != 2:
        raise ValueError(f"centres_px and axis_dirs: expected ({n_cam}, M, 2), got "
                         f"{pc.shape} and {ad.shape}")
    M = pc.shape[1]
    normals = np.full((n_cam, M, 3), np.nan)
    along = np.full((n_cam, M, 3), np.nan)  # world direction the image axis turns the ray
    for c, cam in enumerate(cameras):
        ok = np.isfinite(pc[c]).all(axis=1) & np.isfinite(ad[c]).all(axis=1)
        if not ok.any():
            continue
        rays = cam.rays(np.vstack([pc[c][ok], pc[c][ok] + step_px * ad[c][ok]]))
        a, b = rays[: ok.sum()], rays[ok.sum():]
        n = cross(a, b)
        normals[c, ok] = n / np.linalg.norm(n, axis=1, keepdims=True)
        along[c, ok] = b - a
    out = np.full((M, 3), np.nan)
    for m in range(M):
        seen = np.isfinite(normals[:, m]).all(axis=1)
        if seen.sum() < 2:
            continue
        u = np.linalg.svd(normals[seen, m])[2][-1]
        # Orientation: the axis must point the way the image axes do (it lies in
        # each plane, where the image axis turns the ray along ``along``).
        if float(np.sum(along[seen, m] @ u)) < 0:
            u = -u
        out[m] = u
    return out


# -- the band model, stacked over markers and views ------------------------------

_ARC, _LINE = 0, 1
_N_PAR = 10  # centre (3), axis (2), half-width, bend (2), band radius, body radius
_R, _RB = 8, 9  # the radii's indices
_N_PRIOR = 4  # prior residuals per marker: the bend (2), the two radii
# The body's silhouettes are fitted as lines tangent to the body at this many
# half-widths from the band's centre (the detector samples them 1.3-2.3 away).
_BODY_AT = 1.8
# The radii's priors weigh a sigma's deviation like an edge point this far
# off (px): about the edges' own scatter, so that the priors only settle what
# the images leave open.
_PRIOR_PX = 0.15
# A radius held at a known value: a prior this tight (mm) fixes it.
_HELD_SIGMA_MM = 1e-4
_GRID = 13  # samples of each arc for the closest-point search
_NEWTON = 2  # Gauss-Newton steps from the nearest grid sample
# A point whose nearest point on its curve moved further (px) since the last
# evaluation is measured from there: the tangent's distance is right to second
# order only near it.
_TAU_PX = 0.5
# Or further along an arc than this (rad): where an arc seen nearly edge-on
# folds back, its image barely moves while its tangent turns.
_TAU_RAD = 0.05
# Weak prior on the local bend (1/mm): a bend of this size costs one pixel^2.
_BEND_SCALE = 0.02
# A fit has converged when a step moves the band by less: what is left to the
# minimum is then a few um and hundredths of a degree, which no image can tell.
_STEP_MM, _STEP_RAD = 0.01, 2e-4
# An edge point this far off the fitted outline (px) is a stray, not an edge
# point placed a little off: three times the outliers' threshold at a typical
# edge's scatter (3.5 robust sigmas of 0.2 px, about 1 px).
_STRAY_PX = 3.0
# What the fit's own covariance misses, as a scale on its sigmas, with the
# runs' shifts, tilts and bows below: measured on the benchmark's scenes with
# a real rig's deviations, the simulator's (python benchmarks/tracker_accuracy.py
# --source sim) and three sets of Mitsuba's (--source mitsuba --seed 1, and
# --seed 2 and 3 with 24 scenes at 1280x720), pooled: the scales at which 95 %
# of their errors fall within 2 sigma, position per axis and axis per component
# (the errors' tails are longer than a normal's: scaled to put 68 % within 1
# sigma, only 92 % fell within 2, and a paper's error bars are 2-sigma ones).
# Per set, 77.5 / 95.7 % (the simulator's), 73.0 / 96.1 %, 71.0 / 95.1 % and
# 68.6 / 93.4 % within 1 / 2 sigma: no one scale puts the simulator's under 75 %
# within 1 sigma and the third Mitsuba set's over 93 % within 2 (the
# simulator's axes are the better for their sigmas: 84 % within 1), and the
# independent renderer's sets stand for a real rig. Tested on a fourth Mitsuba
# set, held out (--seed 4, the same sizes): 75.1 / 95.1 %; since a fit drops its
# stray edge points (_STRAY_PX), 74 / 95 % over that set's 24 scenes and 12 more
# at 1920x1080. (Measured on the
# simulator's alone, the scales put only 92.8 and 91.1 % of the second and
# third Mitsuba sets' errors within 2 sigma: their axes' sigmas were too small.)
_SIGMA_SCALE_POSITION = 0.77
_SIGMA_SCALE_AXIS = 0.73
# The same for a marker whose views were all lossless frames (no JPEG blocks:
# a camera's uncompressed mode, PNG files), where the runs' shifts, tilts and
# bows above are smaller: with the JPEG frames' scales, 80-87 % of their errors
# fell within 1 sigma and 98-100 % within 2. By the same rule on the same scenes
# with their frames kept lossless (python benchmarks/tracker_accuracy.py
# --lossless: the simulator's, and Mitsuba's --seed 1, and --seed 3 with 24
# scenes at 1280x720), pooled; tested on --seed 2's, held out: 69 / 97 %.
_SIGMA_SCALE_POSITION_LOSSLESS = 0.59
_SIGMA_SCALE_AXIS_LOSSLESS = 0.52
# How far a run of edge points may sit off the band's outline as a whole (px,
# 1 sigma, each run independently): shading, a webcam's JPEG and light mixed
# linearly but encoded in sRGB shift an edge by tenths of a pixel, whatever
# the resolution, and the fit follows such a shift only in part. Measured on
# the simulator's benchmark scenes (webcam JPEG): at the truth, a run's mean
# residual is 0.3-0.5 px RMS (0.33 and 0.46 for the top and bottom edges, 0.50
# for the silhouettes); the sigmas, scaled to put 68 % of the errors within 1
# sigma, put about as many within 2 for any value from 0 to 0.4 px (91.5-92.0 %).
# 0.3, the smallest run shift measured: with 0.2, the first Mitsuba set's axis
# sigmas were too small (86 % of their errors within 2 sigma).
_RUN_SHIFT_PX = 0.3
# And how far a run may be tilted as a whole (px at its ends, 1 sigma, each
# run independently). At the truth, the runs along the band's edges tilt by
# 0.17-0.19 px at their ends (RMS, their points' own scatter taken out) on the
# simulator's JPEG frames and on the first Mitsuba set's alike; such a tilt
# turns the band, and the axis's sigmas missed it.
_RUN_TILT_PX = 0.2
# And bowed (px at its ends against its middle, 1 sigma): at the truth, a band
# edge's run bows by 0.17-0.19 px (Legendre's P2, its points' own scatter taken
# out) on the simulator and on the first Mitsuba set, as much as it tilts; a
# bowed arc moves an ellipse seen without its silhouettes (a steeply tilted
# band's) sideways.
_RUN_BOW_PX = 0.2
# A body's silhouette beyond the band (runs of a few points) sits further off as
# a whole than the band's edges: at the truth its runs' means are 0.4 px RMS on
# the simulator's JPEG frames and 0.48 px on Mitsuba's (runs within 2 px), the
# band's edges' 0.24-0.35 px. A limb shaded into a dark backdrop ends inside it.
_BODY_SHIFT_PX = 0.5
# Edge points further off the model than this (px) count linearly, not squared.
_HUBER_PX = 0.3
_DIAG = np.diag_indices(_N_PAR)


@dataclass(frozen=True)
class ViewEdges:
    """One marker's edge points in one view: distorted pixels (N, 2), kinds (N,)
    and optionally groups (N,): runs of points along one edge, which the fit
    weighs by their own scatter (by default, one run per kind)."""

    view: int  # index into the cameras
    points_px: F64
    kinds: np.ndarray
    groups: np.ndarray | None = None
    # (N,) 0-1, how sharply each point's edge steps: the fit weighs points by its square.
    steps: np.ndarray | None = None
    # Whether the view's frame was JPEG-compressed (a webcam's MJPEG): the
    # uncertainty's scales then count what its blocks do to the edges.
    jpeg: bool = True


@dataclass(frozen=True)
class BandFit:
    """A marker's refined band. ``rms_px`` over every kept edge point of every view.

    ``position_cov_mm2`` and ``axis_cov`` are the 1-sigma covariances of the
    centre (mm^2) and of the unit axis (3x3, rank 2, tangent to the axis), from
    the fit's normal matrix scaled by its residuals (their variance, and how
    much neighbouring edge points' residuals go together); ``radius_sigma_mm``
    likewise (a held radius's own sigma, or about 0 without one).
    """

    centre_mm: F64  # (3,) world
    axis: F64  # (3,) unit, away from the base
    half_width_mm: float
    bend_per_mm: F64  # (3,) curvature vector at the centre (toward the centre of curvature)
    rms_px: float
    view_rms_px: dict[int, float]  # per view index
    n_points: int
    n_rejected: int
    success: bool
    message: str
    radius_mm: float = math.nan
    radius_sigma_mm: float = math.nan
    position_cov_mm2: F64 = field(default_factory=lambda: np.full((3, 3), np.nan))
    axis_cov: F64 = field(default_factory=lambda: np.full((3, 3), np.nan))
    body_radius_mm: float = math.nan  # the body's beside the band


def _frame(u: F64) -> tuple[F64, F64]:
    """(..., 3) unit vectors -> two unit vectors completing a right-handed frame."""
    helper = np.where(np.abs(u[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    e1 = cross(u, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    return e1, cross(u, e1)


class _Problem:
    """Everything the residuals need, as flat arrays over edge points and curves.

    Curves: per (marker, view) the two edge arcs, the two silhouettes and the
    arcs of the discs next to the band. Each edge point has up to four
    candidate boundaries (its own edge and the discs that may hide it); its
    residual is its least inward distance over them. Residuals are always
    computed for every point; ``active`` says which ones the fit uses.
    """

    def __init__(self, cameras: Sequence[Camera], models: Sequence[MarkerModel],
                 edges: Sequence[Sequence[ViewEdges]], u_ref: F64,
                 held_radii_mm: Sequence[tuple[float, ...] | None] | None = None) -> None:
        self.M = len(models)
        held = list(held_radii_mm) if held_radii_mm is not None else [None] * self.M
        # A held pair's own 1-sigma (mm), where it was measured with one: the fit
        # holds the radii, the covariance counts that they may be off together.
        self.held_sigma = np.array([float(h[2]) if h is not None and len(h) > 2 else 0.0 for h in held])
        # The radii's priors per marker, on the band's radius and on how far the
        # band stands out of the body (A @ (r_band, r_body) = (r_band, step)):
        # centres (mm) and weights (px/mm: _PRIOR_PX a sigma). The step ties
        # the body's radius to the band's, so that one silhouette of the body
        # seen alone places the band instead of bending the body's radius.
        self.r_a = np.array([[1.0, 0.0], [1.0, -1.0]])
        self.r_b = np.array([(m.radius_mm, m.radius_mm - m.expected_body_radius_mm) if h is None
                             else (h[0], h[0] - h[1]) for m, h in zip(models, held, strict=True)],
                            dtype=np.float64).reshape(-1, 2)
        self.r_w = np.array([(_PRIOR_PX / m.radius_sigma_mm, _PRIOR_PX / m.step_sigma_mm) if h is None
                             else (1.0 / _HELD_SIGMA_MM, 1.0 / _HELD_SIGMA_MM)
                             for m, h in zip(models, held, strict=True)]).reshape(-1, 2)
        self.held = np.array([h is not None for h in held])
        # Whether any of a marker's views was a JPEG frame (which scales its sigmas).
        self.jpeg = np.array([any(e.jpeg for e in views) for views in edges], dtype=bool)
        self.R = np.stack([c.R for c in cameras])  # (V, 3, 3)
        self.t = np.stack([c.tvec_mm for c in cameras])  # (V, 3)
        self.u_ref = u_ref / np.linalg.norm(u_ref, axis=1, keepdims=True)
        self.t1, self.t2 = _frame(self.u_ref)
        curves: list[tuple[int, int, int, float, float, float, float, float]] = []
        blocks = []  # (view, marker, points_px, kinds, candidate table (5, 4), groups)

        def curve(*row: float) -> int:
            curves.append(row)  # type: ignore[arg-type]
            return len(curves) - 1

        for m, (model, views) in enumerate(zip(models, edges, strict=True)):
            # The band's own curves take its fitted radius (rho 0 here, flag 1),
            # the body's silhouettes the body's (flag 2); the discs' rims keep theirs.
            for ve in views:
                v = ve.view
                top = curve(m, v, _ARC, -1.0, 0.0, 0.0, +1.0, 1.0)
                bot = curve(m, v, _ARC, +1.0, 0.0, 0.0, -1.0, 1.0)
                la = curve(m, v, _LINE, 0.0, 0.0, +1.0, 0.0, 1.0)
                lb = curve(m, v, _LINE, 0.0, 0.0, -1.0, 0.0, 1.0)
                ba_t = curve(m, v, _LINE, -_BODY_AT, 0.0, +1.0, 0.0, 2.0)
                bb_t = curve(m, v, _LINE, -_BODY_AT, 0.0, -1.0, 0.0, 2.0)
                ba_b = curve(m, v, _LINE, _BODY_AT, 0.0, +1.0, 0.0, 2.0)
                bb_b = curve(m, v, _LINE, _BODY_AT, 0.0, -1.0, 0.0, 2.0)
                occ_tip, occ_base = top, top
                for o in model.occluders:
                    # The band lies on the far side of a disc's face from the disc.
                    if o.axial_ratio > 0:
                        occ_tip = curve(m, v, _ARC, o.axial_ratio, o.radius_mm, 0.0, -1.0, 0.0)
                    else:
                        occ_base = curve(m, v, _ARC, o.axial_ratio, o.radius_mm, 0.0, +1.0, 0.0)
                tip_b = bot if occ_tip == top else occ_tip
                # Rows TOP, BOTTOM, SIDE, BODY_TOP, BODY_BOTTOM: the boundaries
                # that may bound such a point (repeats pad the rows).
                table = np.array([[top, occ_base, top, top],
                                  [bot, tip_b, bot, bot],
                                  [la, lb, la if occ_tip == top else occ_tip,
                                   la if occ_base == top else occ_base],
                                  [ba_t, bb_t, ba_t, ba_t],
                                  [ba_b, bb_b, ba_b, ba_b]], dtype=np.int64)
                kinds = np.asarray(ve.kinds).astype(np.int64)
                # A disc beside the band may stand where the body's silhouette
                # would be: that side's body points are not used.
                if occ_base != top:
                    kinds = np.where(kinds == BODY_TOP, -1, kinds)
                if occ_tip != top:
                    kinds = np.where(kinds == BODY_BOTTOM, -1, kinds)
                groups = np.asarray(ve.kinds if ve.groups is None else ve.groups).astype(np.int64)
                steps = (np.ones(len(kinds)) if ve.steps is None
                         else np.clip(np.asarray(ve.steps, dtype=np.float64), 0.05, 1.0))
                blocks.append((v, m, np.asarray(ve.points_px, dtype=np.float64).reshape(-1, 2),
                               kinds, table, groups, steps))
        cur = np.array(curves, dtype=np.float64).reshape(-1, 8)
        self.cur_m = cur[:, 0].astype(np.int64)
        self.cur_v = cur[:, 1].astype(np.int64)
        self.cur_type = cur[:, 2].astype(np.int64)
        self.cur_k, self.cur_rho, self.cur_sign, self.cur_in = cur[:, 3], cur[:, 4], cur[:, 5], cur[:, 6]
        self.cur_own = cur[:, 7].astype(np.int64)  # 0: fixed radius, 1: the band's, 2: the body's
        # Undistort once per view. The lens's local scale (pixels per normalised
        # unit) varies by a percent or so over a band: one value per band and view.
        q_all: list[F64] = [np.zeros((0, 2))] * len(blocks)
        s_all: list[F64] = [np.zeros(0)] * len(blocks)
        for v in {b[0] for b in blocks}:
            idx = [i for i, b in enumerate(blocks) if b[0] == v]
            pts = np.vstack([blocks[i][2] for i in idx])
            q = cameras[v].normalize(pts)
            start = 0
            for i in idx:
                n = len(blocks[i][2])
                q_all[i] = q[start:start + n]
                finite = q_all[i][np.isfinite(q_all[i]).all(axis=1)]
                centre = finite.mean(axis=0, keepdims=True) if len(finite) else np.zeros((1, 2))
                s_all[i] = np.full(n, _px_scale(cameras[v], centre)[0])
                start += n
        qs, scales, pms, pvs, kind_rows, cands, grps, stps = [], [], [], [], [], [], [], []
        for b, ((v, m, _, kind, table, grp, stp), q, sc) in enumerate(zip(blocks, q_all, s_all,
                                                                          strict=True)):
            ok = np.isfinite(q).all(axis=1) & (kind >= TOP) & (kind <= BODY_BOTTOM)
            qs.append(q[ok])
            scales.append(sc[ok])
            stps.append(stp[ok])
            pms.append(np.full(int(ok.sum()), m))
            pvs.append(np.full(int(ok.sum()), v))
            kind_rows.append(kind[ok])
            cands.append(table[kind[ok]])
            grps.append(b * 64 + grp[ok])
        self.q = np.vstack(qs) if qs else np.zeros((0, 2))
        self.scale = np.concatenate(scales) if scales else np.zeros(0)
        self.pt_m = np.concatenate(pms).astype(np.int64) if pms else np.zeros(0, np.int64)
        self.pt_v = np.concatenate(pvs).astype(np.int64) if pvs else np.zeros(0, np.int64)
        self.pt_kind = np.concatenate(kind_rows) if kind_rows else np.zeros(0, np.int64)
        # Runs of points (per marker and view), numbered 0..G-1; each is weighed
        # by its own scatter once the fit has settled (:meth:`weigh_runs`).
        raw_group = np.concatenate(grps) if grps else np.zeros(0, np.int64)
        _, self.pt_group = np.unique(raw_group, return_inverse=True)
        # A point's residual is scaled by how sharply its edge steps (its weight
        # the square of that) and by its run's weight; raw_residuals undoes both.
        self.pt_step = np.concatenate(stps) if stps else np.zeros(0)
        self.base_scale = self.scale.copy()
        self.run_weight = np.ones(len(self.scale))
        self.scale = self.base_scale * self.pt_step
        cand = np.vstack(cands) if cands else np.zeros((0, 4), np.int64)
        # Distinct (point, curve) pairs, in point order; slot = a pair's column
        # in its point's row of up to four candidates.
        keep = np.ones(cand.shape, dtype=bool)
        for j in range(1, 4):
            keep[:, j] = ~(cand[:, j:j + 1] == cand[:, :j]).any(axis=1)
        rows, cols = np.nonzero(keep)
        self.pair_pt = rows.astype(np.int64)
        self.pair_cur = cand[rows, cols]
        self.pair_tau = np.zeros(len(rows))
        self._tau_entry = self.pair_tau
        self._slot = (rows, cols)
        self._pair_of = np.zeros(cand.shape, dtype=np.int64)
        self._pair_of[rows, cols] = np.arange(len(rows))
        self._d4 = np.full(cand.shape, np.inf)
        # What the evaluations gather again and again, gathered once: the
        # curves' camera poses, the pairs' points and curve kinds, and each
        # point's camera pose (a point's candidate curves are its own marker's
        # and view's).
        self._cur_R, self._cur_t = self.R[self.cur_v], self.t[self.cur_v]
        self._cur_arc = self.cur_type == _ARC
        self._pair_q = self.q[self.pair_pt]
        self._pair_px = self.base_scale[self.pair_pt]
        self._pair_m = self.pt_m[self.pair_pt]
        self._pair_arc = self._cur_arc[self.pair_cur]
        # A point's own edge arc (its first candidate; the others are discs' rims,
        # whose nearest point to a point far from the disc is rightly an end).
        self._pair_own_arc = self._pair_arc & (cols == 0)
        self._pair_arcf = self._pair_arc.astype(np.float64)
        self._pair_linf = 1.0 - self._pair_arcf
        self._pair_neg_arcf = -self._pair_arcf
        self._pt_R, self._pt_t = self.R[self.pt_v], self.t[self.pt_v]
        self._mk_x: bytes | None = None
        self._mk: tuple[F64, ...] = ()
        # Points are stored marker by marker: each marker's rows are a slice.
        bounds = np.searchsorted(self.pt_m, np.arange(self.M + 1))
        self.slices = [slice(int(bounds[m]), int(bounds[m + 1])) for m in range(self.M)]
        self._tau_ready = False
        self._cache_x: bytes | None = None
        self._dmin: F64 = np.zeros(0)
        self._jac_x: bytes | None = None
        self._jac: tuple[F64, np.ndarray] = (np.zeros((0, _N_PAR)), np.zeros(0, np.int64))
        self.active = np.ones(len(self.q), dtype=bool)

    def set_active(self, active: np.ndarray) -> None:
        """Fit only the edge points where ``active`` (N,) is true."""
        self.active = np.asarray(active, dtype=bool).copy()

    def raw_residuals(self, x: F64) -> F64:
        """(N,) pixel residuals before the points' and the runs' weights."""
        return self.residuals(x) / (self.run_weight * self.pt_step)

    def weigh_runs(self, x: F64) -> None:
        """Weigh every run of edge points by the inverse of its scatter about
        the fit at ``x`` (the RMS of its points in use, shrunk toward its
        marker's as if with five more points, at least 0.05 px): a silhouette
        on a dark backdrop or an edge blurred by compression counts for less,
        and the covariance then says so. Weights average about 1 per marker."""
        r = self.raw_residuals(x)
        act = self.active.astype(np.float64)
        G = int(self.pt_group.max()) + 1 if len(self.pt_group) else 0
        n_g = np.bincount(self.pt_group, weights=act, minlength=G)
        ss_g = np.bincount(self.pt_group, weights=act * r * r, minlength=G)
        n_m = np.bincount(self.pt_m, weights=act, minlength=self.M)
        ss_m = np.bincount(self.pt_m, weights=act * r * r, minlength=self.M)
        pooled = np.sqrt(ss_m / np.maximum(n_m, 1.0))
        # Each run belongs to one marker.
        run_m = np.zeros(G, np.int64)
        run_m[self.pt_group] = self.pt_m
        p_g = pooled[run_m]
        sig = np.maximum(np.sqrt((ss_g + 5.0 * p_g**2) / (n_g + 5.0)), 0.05)
        w = np.clip(np.maximum(pooled[self.pt_m], 0.05) / sig[self.pt_group], 0.2, 3.0)
        self.run_weight = w
        self.scale = self.base_scale * self.pt_step * w

    # -- geometry -----------------------------------------------------------
    def _markers(self, x: F64) -> tuple[F64, F64, F64, F64, F64]:
        """(10M,) parameters -> centre, axis, bend vector (M, 3), half-width (M,)
        and the band's and the body's radii (M, 2)."""
        return self._marker_state(x)[:5]  # type: ignore[return-value]

    def _marker_state(self, x: F64) -> tuple[F64, ...]:
        """:meth:`_markers`, then the axis's raw vector's norm (M, 1) and the bend
        frame e1, e2 (M, 3): computed once per ``x`` (the residuals, the Jacobian
        and the covariances all ask)."""
        key = x.tobytes()
        if self._mk_x != key:
            P = x.reshape(self.M, _N_PAR)
            raw = self.u_ref + P[:, 3:4] * self.t1 + P[:, 4:5] * self.t2
            norm = np.sqrt(_dot(raw, raw))[:, None]
            u = raw / norm
            e1, e2 = _frame_about(u, self.t1)
            bend = P[:, 6:7] * e1 + P[:, 7:8] * e2
            self._mk_x = key
            self._mk = (P[:, 0:3].copy(), u, bend, P[:, 5].copy(), P[:, _R:_RB + 1].copy(), norm, e1, e2)
        return self._mk

    def _curves(self, x: F64) -> dict[str, F64]:
        """Every curve (K of them) in one parametric form, camera frame:
        ``X(tau) = A + B f(tau) + C g(tau)`` with (f, g) = (cos, sin) for arcs
        (tau the angle from the point nearest the camera, |tau| <= beta) and
        (0, tau) for silhouettes (tau mm along the axis); plus what the inside
        test and the Jacobian need."""
        c, u, bend, h, radius = self._markers(x)
        m = self.cur_m
        a = self.cur_k * h[m]  # arc length from the band centre to the curve's cross-section
        cm, um, bm = c[m], u[m], bend[m]
        ka = np.sqrt(_dot(bm, bm)) * a
        s1 = a * _sinc(ka / np.pi)  # sin(ka)/k
        s2 = 0.5 * a * a * _sinc(ka / (2 * np.pi)) ** 2  # (1 - cos ka)/k^2
        Xw = cm + s1[:, None] * um + s2[:, None] * bm
        Tw = np.cos(ka)[:, None] * um + s1[:, None] * bm
        Tw /= np.sqrt(_dot(Tw, Tw))[:, None]
        Rv = self._cur_R
        Xc = np.einsum("kij,kj->ki", Rv, Xw) + self._cur_t
        Tc = np.einsum("kij,kj->ki", Rv, Tw)
        perp = _dot(Xc, Tc)[:, None] * Tc - Xc
        d = np.sqrt(_dot(perp, perp))
        n0 = perp / np.maximum(d, 1e-12)[:, None]
        n1 = cross(Tc, n0)
        arc = self._cur_arc
        same_side = np.where(self.cur_in * _dot(Xc, Tc) <= 0, 1.0, -1.0)
        # A band standing proud of the body ends in a step: a camera on the
        # step's side sees the band's colour reach down the step to the body's
        # radius; from the other side the band's own rim hides it.
        own = np.where(arc & (self.cur_own == 1) & (same_side < 0), 2, self.cur_own)
        rho = np.where(own == 1, radius[m, 0], np.where(own == 2, radius[m, 1], self.cur_rho))
        beta = np.arccos(np.clip(rho / np.maximum(d, 1e-12), 0.0, 1.0))
        G = Xc + rho[:, None] * (np.cos(beta)[:, None] * n0
                                 + (self.cur_sign * np.sin(beta))[:, None] * n1)
        A = np.where(arc[:, None], Xc, G)
        B = np.where(arc[:, None], rho[:, None] * n0, 0.0)
        C = np.where(arc[:, None], rho[:, None] * n1, Tc)
        zc = Xc[:, 2]
        # Inside test weights (see _signed): arcs by the ellipse and the axis image.
        w1 = np.where(arc, same_side * zc / rho, 1.0)
        w2 = np.where(arc, self.cur_in * zc, 0.0)
        return {"A": A, "B": B, "C": C, "Tc": Tc, "pc": Xc[:, :2] / zc[:, None],
                "bmax": np.where(arc, beta, np.inf), "arcf": arc.astype(np.float64),
                "w1": w1, "w2": w2, "Xw": Xw, "Tw": Tw, "beta": beta, "Xc": Xc,
                "n0": n0, "n1": n1, "own": own}

    def _gather(self, cur: dict[str, F64], ci: np.ndarray) -> dict[str, F64]:
        g = {k: cur[k][ci] for k in ("A", "B", "C", "bmax")}
        g["arcf"] = self._pair_arcf
        g["linf"] = self._pair_linf
        g["neg_arcf"] = self._pair_neg_arcf
        return g

    @staticmethod
    def _at(g: dict[str, F64], tau: F64) -> tuple[F64, F64, F64]:
        # (arcf 1 on arcs, 0 on lines; linf and neg_arcf its complement and negative)
        """Camera-frame points, their images and the images' d/dtau."""
        arcf, linf, neg = g["arcf"], g["linf"], g["neg_arcf"]
        ct, st = np.cos(tau), np.sin(tau)
        f = arcf * ct
        gg = arcf * st + linf * tau
        df = neg * st
        dg = f + linf
        X = g["A"] + g["B"] * f[:, None] + g["C"] * gg[:, None]
        dX = g["B"] * df[:, None] + g["C"] * dg[:, None]
        z = X[:, 2:3]
        m = X[:, :2] / z
        return X, m, (dX[:, :2] - m * dX[:, 2:3]) / z

    def _grid_start(self, cur: dict[str, F64], ci: np.ndarray, q: F64, pairs: np.ndarray | None = None
                    ) -> F64:
        """Starting curve parameters: the nearest of a few samples of each arc
        (for the pairs ``pairs`` of ``ci`` and ``q``, or all)."""
        g = np.linspace(-1.0, 1.0, _GRID)
        tg = cur["beta"][:, None] * g[None, :]  # (K, G), per curve
        pts = cur["A"][:, None] + (np.cos(tg)[..., None] * cur["B"][:, None]
                                   + np.sin(tg)[..., None] * cur["C"][:, None])
        img = pts[..., :2] / pts[..., 2:3]
        diff = img[ci] - q[:, None]
        best = np.argmin(np.einsum("ngd,ngd->ng", diff, diff), axis=1)
        arc = self._pair_arc if pairs is None else self._pair_arc[pairs]
        return np.where(arc, tg[ci, best], 0.0)

    def _closest(self, g: dict[str, F64], q: F64, tau: F64, steps: int
                 ) -> tuple[F64, F64, F64, F64]:
        """Gauss-Newton steps toward the curve point nearest each ``q``; returns the
        parameters, the points (camera frame), their images and d/dtau there."""
        for _ in range(steps):
            _, m, dm = self._at(g, tau)
            tau = self._newton(g["bmax"], tau, m, dm, q, _dot(dm, dm))
        X, m, dm = self._at(g, tau)
        return tau, X, m, dm

    @staticmethod
    def _newton(bmax: F64, tau: F64, m: F64, dm: F64, q: F64, dm2: F64) -> F64:
        """One Gauss-Newton step of each curve parameter toward the curve point
        nearest its ``q``, held to the curve's visible part: m, dm the images and
        their d/dtau at ``tau``, dm2 = |dm|^2."""
        return np.clip(tau - _dot(m - q, dm) / np.maximum(dm2, 1e-30), -bmax, bmax)

    @staticmethod
    def _signed(cur: dict[str, F64], ci: np.ndarray, X: F64, m: F64, dm: F64, q: F64
                ) -> tuple[F64, F64]:
        """Signed distance (inward positive, normalised units) and the inward normal.

        Which side is inside: for a silhouette, toward the image of the band's
        centre. For an arc, the band's region is inside the circle's image (a
        convex ellipse around the image of the circle's centre) when the camera
        is on the region's side of the circle's plane, else outside; where the
        ellipse is flat (the band seen edge-on) the image of the axis settles
        it, and the two agree wherever both are defined.
        """
        nrm = np.empty_like(dm)
        nrm[:, 0] = -dm[:, 1]
        nrm[:, 1] = dm[:, 0]
        nrm /= np.maximum(np.sqrt(_dot(nrm, nrm)), 1e-30)[:, None]
        Tc = cur["Tc"][ci]
        z = X[:, 2:3]
        t_img = (Tc[:, :2] - m * Tc[:, 2:3]) / z
        ref = cur["w1"][ci][:, None] * (cur["pc"][ci] - m) + cur["w2"][ci][:, None] * t_img
        nrm *= np.where(_dot(nrm, ref) < 0, -1.0, 1.0)[:, None]
        return _dot(q - m, nrm), nrm

    # -- residuals ----------------------------------------------------------
    def residuals(self, x: F64) -> F64:
        """Pixel residual of every edge point, in use or not (N,): its distance to
        the model's outline, scaled by its weights (the geometry is cached by
        ``x``, so that weighing the points again costs no new evaluation)."""
        key = x.tobytes()
        if self._cache_x != key:
            self._geometry(x, key)
        return self._dmin * self.scale

    def _geometry(self, x: F64, key: bytes) -> None:
        cur = self._curves(x)
        ci = self.pair_cur
        q = self._pair_q
        g = self._gather(cur, ci)
        self._tau_entry = self.pair_tau
        if not self._tau_ready:
            tau, X, m, dm = self._closest(g, q, self._grid_start(cur, ci, q), _NEWTON)
        else:
            # Warm start: the distance to the tangent at last call's nearest point
            # is right to second order, and one Newton step readies the next call.
            tau = self.pair_tau
            X, m, dm = self._at(g, tau)
        dm2 = _dot(dm, dm)
        nxt = self._newton(g["bmax"], tau, m, dm, q, dm2)
        if self._tau_ready:
            # Far from last call's nearest points (a long step, or back from a
            # trial one) the tangent's distance is not right: it would make a
            # good step look bad. There the point moves along its curve first.
            moved = np.abs(nxt - tau)
            far = moved * np.sqrt(dm2) * self._pair_px > _TAU_PX
            for _ in range(_NEWTON):
                if not far.any():
                    break
                tau = np.where(far, nxt, tau)
                X, m, dm = self._at(g, tau)
                dm2 = _dot(dm, dm)
                nxt = self._newton(g["bmax"], tau, m, dm, q, dm2)
                moved = np.abs(nxt - tau)
                far = moved * np.sqrt(dm2) * self._pair_px > _TAU_PX
            # Still far, or held at its own arc's end a pixel or more away (the
            # nearest point may be on the arc's far side: an arc seen nearly
            # edge-on folds back), a point is searched for again from the arc's
            # samples, as at the start. (Points just past an arc's end are held
            # there rightly.)
            lost_at = far | (self._pair_arc & (moved > _TAU_RAD))
            ends = np.flatnonzero(self._pair_own_arc & (np.abs(tau) >= g["bmax"]))
            if len(ends):
                off = m[ends] - q[ends]
                lost_at[ends[_dot(off, off) * self._pair_px[ends] ** 2 > 1.0]] = True
            lost = np.flatnonzero(lost_at)
            if len(lost):
                sub = {k: v[lost] for k, v in g.items()}
                ql = q[lost]
                tl, Xl, ml, dml = self._closest(sub, ql, self._grid_start(cur, ci[lost], ql, lost), _NEWTON)
                tau = tau.copy()
                tau[lost], X[lost], m[lost], dm[lost] = tl, Xl, ml, dml
                nxt = nxt.copy()
                nxt[lost] = self._newton(sub["bmax"], tl, ml, dml, ql, _dot(dml, dml))
        self.pair_tau = nxt
        self._tau_ready = True
        d, nrm = self._signed(cur, ci, X, m, dm, q)
        # The least inward distance of each point over its candidate boundaries.
        d4 = self._d4
        d4[self._slot] = d
        best = np.argmin(d4, axis=1) if len(d4) else np.zeros(0, np.int64)
        rows = np.arange(len(d4))
        dmin = d4[rows, best]
        chosen = self._pair_of[rows, best]
        self._chosen = (ci[chosen], X[chosen], nrm[chosen], cur)
        self._cache_x, self._dmin = key, dmin

    def restore_tau(self, markers: np.ndarray) -> None:
        """After a trial evaluation, the points of ``markers`` (M,) bool take back
        the nearest points on their curves that they had before it."""
        back = markers[self._pair_m]
        self.pair_tau = np.where(back, self._tau_entry, self.pair_tau)

    def prior(self, x: F64) -> F64:
        """(4M,) the priors' residuals: per marker the bend's two, then the radii's."""
        P = x.reshape(self.M, _N_PAR)
        return np.column_stack([P[:, 6:8] / _BEND_SCALE,
                                (P[:, _R:_RB + 1] @ self.r_a.T - self.r_b) * self.r_w]).reshape(-1)

    @property
    def radii_start(self) -> F64:
        """(M, 2) the radii the priors expect (band, body)."""
        return np.column_stack([self.r_b[:, 0], self.r_b[:, 0] - self.r_b[:, 1]])

    def radius_normal(self, m: int, x: F64) -> tuple[F64, F64]:
        """Marker ``m``'s radius prior's terms of the normal equations: (2, 2)
        and (2,) for (band, body), to add to H and g."""
        wa = self.r_w[m][:, None] * self.r_a
        res = (x.reshape(self.M, _N_PAR)[m, _R:_RB + 1] @ self.r_a.T - self.r_b[m]) * self.r_w[m]
        return wa.T @ wa, wa.T @ res

    def local_jacobian(self, x: F64) -> tuple[F64, np.ndarray]:
        """d(point residual)/d(its marker's 10 parameters): (N, 10), and each row's marker.

        Analytic, with every point's curve parameter held (a point sliding along
        its curve leaves its distance unchanged to first order) and the band's
        cross-sections moving rigidly; bend terms to first order in the bend.
        A wider band moves each point of its outline straight out from the
        backbone (on a silhouette the grazing point also slides along the ray,
        which its image does not see).
        """
        key = x.tobytes()
        if self._jac_x == key:
            return self._jac[0] * self.scale[:, None], self._jac[1]
        self.residuals(x)
        ci, X, nrm, cur = self._chosen
        scale = self.scale
        z = X[:, 2]
        mx, my = X[:, 0] / z, X[:, 1] / z
        gcam = np.empty((len(z), 3))
        gcam[:, 0] = nrm[:, 0] / z
        gcam[:, 1] = nrm[:, 1] / z
        gcam[:, 2] = -(nrm[:, 0] * mx + nrm[:, 1] * my) / z
        Rv = self._pt_R
        gw = np.einsum("nji,nj->ni", Rv, gcam)  # world-frame gradient of the distance
        Xw = np.einsum("nji,nj->ni", Rv, X - self._pt_t)
        pm = self.pt_m
        c, u, bend, h, _ = self._markers(x)
        omega, e = self._rates(x)
        J = np.empty((len(ci), _N_PAR))
        J[:, 0:3] = gw
        dxg = cross(Xw - c[pm], gw)
        J[:, 3] = _dot(omega[pm, 0], dxg)
        J[:, 4] = _dot(omega[pm, 1], dxg)
        ratio = self.cur_k[ci]
        a = ratio * h[pm]
        Ta = cur["Tw"][ci]
        rel = cross(Xw - cur["Xw"][ci], gw)
        # Per curve and per marker, then per point: the same products, fewer of them.
        J[:, 5] = ratio * (_dot(gw, Ta) + _dot(cross(cur["Tw"], bend[self.cur_m])[ci], rel))
        ue = cross(u[:, None, :], e)[pm]  # (N, 2, 3)
        J[:, 6:8] = 0.5 * (a * a)[:, None] * np.einsum("nd,njd->nj", gw, e[pm]) + a[:, None] * \
            np.einsum("njd,nd->nj", ue, rel)
        out = X - cur["Xc"][ci]
        Tc = cur["Tc"][ci]
        out -= _dot(out, Tc)[:, None] * Tc
        radial = out / np.maximum(np.sqrt(_dot(out, out)), 1e-12)[:, None]
        dr = _dot(gcam, radial)
        own = cur["own"][ci]
        J[:, _R] = np.where(own == 1, dr, 0.0)
        J[:, _RB] = np.where(own == 2, dr, 0.0)
        J *= -1.0
        # Cached before the points' scale, which weighing them again changes.
        self._jac_x, self._jac = key, (J, pm)
        return J * scale[:, None], pm

    def active_residuals(self, x: F64) -> F64:
        """Residuals of the points in use, then the priors: for scipy."""
        return np.concatenate([self.residuals(x)[self.active], self.prior(x)])

    def active_jacobian(self, x: F64) -> F64:
        """The full Jacobian (N_active + 4M, 10M) of :meth:`active_residuals`."""
        Jl, pm = self.local_jacobian(x)
        Jl, pm = Jl[self.active], pm[self.active]
        n = len(Jl)
        J = np.zeros((n + _N_PRIOR * self.M, self.M * _N_PAR))
        cols = pm[:, None] * _N_PAR + np.arange(_N_PAR)[None, :]
        J[np.arange(n)[:, None], cols] = Jl
        for mk in range(self.M):
            row = n + _N_PRIOR * mk
            J[row, mk * _N_PAR + 6] = 1.0 / _BEND_SCALE
            J[row + 1, mk * _N_PAR + 7] = 1.0 / _BEND_SCALE
            wa = self.r_w[mk][:, None] * self.r_a
            J[row + 2:row + 4, mk * _N_PAR + _R:mk * _N_PAR + _RB + 1] = wa
        return J

    def _rates(self, x: F64) -> tuple[F64, F64]:
        """Per marker: the angular velocity of the axis per unit of each axis
        parameter (M, 2, 3), and the bend frame (M, 2, 3)."""
        _, u, _, _, _, norm, e1, e2 = self._marker_state(x)
        omega = []
        for t in (self.t1, self.t2):
            du = (t - _dot(t, u)[:, None] * u) / norm
            omega.append(cross(u, du))
        return np.stack(omega, axis=1), np.stack([e1, e2], axis=1)

    def solution(self, x: F64) -> tuple[F64, F64, F64, F64, F64]:
        return self._markers(x)


_EPS = float(np.finfo(np.float64).eps)


def _sinc(x: F64) -> F64:
    """np.sinc of a float64 array, computed as numpy computes it (without its
    per-call dtype checks)."""
    x = np.pi * x
    y = np.where(x, x, _EPS)
    return np.sin(y) / y


def _dot(a: F64, b: F64) -> F64:
    """Dot product over the last axis (np.sum(a * b, axis=-1) is three times slower)."""
    return np.einsum("...i,...i->...", a, b)


def _frame_about(u: F64, t1: F64) -> tuple[F64, F64]:
    """A frame perpendicular to ``u`` whose first vector follows the reference ``t1``."""
    e1 = t1 - _dot(t1, u)[..., None] * u
    e1 = e1 / np.sqrt(_dot(e1, e1))[..., None]
    return e1, cross(u, e1)


def _px_scale(camera: Camera, q: F64) -> F64:
    """(N,) pixels per unit of normalised coordinates at each point (the lens's local scale)."""
    if len(q) == 0:
        return np.zeros(0)
    eps = 1e-4
    pts = np.vstack([q, q + np.array([eps, 0.0]), q + np.array([0.0, eps])])
    pts3 = np.column_stack([pts, np.ones(len(pts))]).reshape(-1, 1, 3)
    px, _ = cv2.projectPoints(pts3, np.zeros(3), np.zeros(3), camera.K, camera.dist)
    px = px.reshape(3, len(q), 2)
    jx = (px[1] - px[0]) / eps
    jy = (px[2] - px[0]) / eps
    return np.sqrt(np.abs(jx[:, 0] * jy[:, 1] - jx[:, 1] * jy[:, 0]))


def refine_bands(cameras: Sequence[Camera], models: Sequence[MarkerModel],
                 edges: Sequence[Sequence[ViewEdges]], centres_mm: object, axes: object, *,
                 half_widths_mm: object | None = None, bends_per_mm: object | None = None,
                 radii_mm: object | None = None,
                 held_radii_mm: Sequence[tuple[float, ...] | None] | None = None,
                 max_iterations: int = 40, reject_sigma: float = 3.5,
                 solver: str = "lm", warm_start: bool = False) -> list[BandFit]:
    """Fit every marker's band model to its edge points in all views at once.

    models, edges: one entry per marker (each with two or more views);
    centres_mm, axes: (M, 3) starting values (world frame), and optionally the
    half-widths (M,) mm (else the models') and bend vectors (M, 3) 1/mm (else
    straight) and radii (M, 2) mm, the band's and the body's (else the
    priors), as a previous frame's fit gives them. ``held_radii_mm``: per
    marker the two radii to hold (values measured before), optionally with
    their 1-sigma (mm; the two off together, as a rest pose's fit leaves them:
    the sigmas then count what that moves the band by), or None to fit them
    about its model's priors. Edge points whose
    residual exceeds ``reject_sigma`` robust standard deviations (and 0.5 px)
    are dropped once the fit has converged (and already at the start with
    ``warm_start``: the start is then a previous frame's fit, carried), and the
    fit carried on without them.

    The cost is Huber's (squares up to 0.3 px, linear beyond) plus weak
    priors on the bend and the radius. ``solver`` "lm" is a Levenberg-Marquardt, iteratively
    reweighted, on the markers' independent 10x10 blocks, one residual and one
    Jacobian evaluation per iteration; "scipy" runs
    ``scipy.optimize.least_squares`` (trust-region reflective, the same Huber
    loss) on the same residuals: the reference the first is tested against,
    three to five times slower.
    """
    M = len(models)
    if M == 0:
        return []
    c0 = np.asarray(centres_mm, dtype=np.float64).reshape(M, 3)
    u0 = np.asarray(axes, dtype=np.float64).reshape(M, 3)
    if not (np.isfinite(c0).all() and np.isfinite(u0).all()):
        raise ValueError("refine_bands: starting centres and axes must be finite")
    if len(edges) != M:
        raise ValueError(f"refine_bands: {M} models but {len(edges)} edge sets")
    prob = _Problem(cameras, models, edges, u0, held_radii_mm)
    x0 = np.zeros((M, _N_PAR))
    x0[:, _R:_RB + 1] = prob.radii_start if radii_mm is None else np.where(
        prob.held[:, None], prob.radii_start, np.asarray(radii_mm, dtype=np.float64).reshape(M, 2))
    x0[:, :3] = c0
    x0[:, 5] = ([m.half_width_mm for m in models] if half_widths_mm is None
                else np.asarray(half_widths_mm, dtype=np.float64).reshape(M))
    if bends_per_mm is not None:
        b = np.asarray(bends_per_mm, dtype=np.float64).reshape(M, 3)
        x0[:, 6] = _dot(b, prob.t1)
        x0[:, 7] = _dot(b, prob.t2)
    if solver == "lm":
        x, ok, msg = _levenberg_marquardt(prob, x0.reshape(-1), max_iterations, reject_sigma,
                                          warm=warm_start)
    elif solver == "scipy":
        x, ok, msg = _scipy(prob, x0.reshape(-1), max_iterations, reject_sigma)
    else:
        raise ValueError(f"refine_bands: unknown solver {solver!r}")
    r = prob.raw_residuals(x)
    c, u, bend, h, radius = prob.solution(x)
    covs = _covariances(prob, x)
    # RMS per marker and per (marker, view) over the points kept.
    V = len(cameras)
    key = prob.pt_m * V + prob.pt_v
    w = prob.active.astype(np.float64)
    n_mv = np.bincount(key, weights=w, minlength=M * V).reshape(M, V)
    ss_mv = np.bincount(key, weights=w * r * r, minlength=M * V).reshape(M, V)
    n_all = np.bincount(prob.pt_m, minlength=M)
    out = []
    for m in range(M):
        n_m = float(n_mv[m].sum())
        rms = math.sqrt(ss_mv[m].sum() / n_m) if n_m else math.nan
        per_view = {v: math.sqrt(ss_mv[m, v] / n_mv[m, v]) for v in range(V) if n_mv[m, v]}
        enough = n_m >= 2 * _N_PAR
        pos_cov, axis_cov, r_var = covs[m]
        out.append(BandFit(c[m].copy(), u[m].copy(), float(h[m]), bend[m].copy(), rms, per_view,
                           int(n_m), int(n_all[m] - n_m), bool(ok[m]) and enough,
                           msg[m] if enough else "too few edge points", float(radius[m, 0]),
                           math.sqrt(max(r_var, 0.0)), pos_cov, axis_cov, float(radius[m, 1])))
    return out


def _along_runs(q: F64, group: np.ndarray) -> F64:
    """(N,) each point's place along its run, from -1 at one end to +1 at the
    other: along the line from the run's first point to its last, about the
    run's mean (a run's points are listed in order along its edge)."""
    n = len(group)
    if n == 0:
        return np.zeros(0)
    order = None
    g = group
    if not bool(np.all(g[1:] >= g[:-1])):  # (the fit's runs are numbered in order)
        order = np.argsort(g, kind="stable")
        g, q = g[order], q[order]
    brk = np.flatnonzero(g[1:] != g[:-1]) + 1
    starts = np.concatenate(([0], brk))
    ends = np.concatenate((brk, [n]))
    d = q[ends - 1] - q[starts]
    d /= np.maximum(np.sqrt(_dot(d, d)), 1e-12)[:, None]
    count = ends - starts
    run = np.repeat(np.arange(len(starts)), count)
    s = _dot(q - (np.add.reduceat(q, starts, axis=0) / count[:, None])[run], d[run])
    t = s / np.maximum(np.maximum.reduceat(np.abs(s), starts), 1e-12)[run]
    if order is None:
        return t
    out = np.empty(n)
    out[order] = t
    return out


def _covariances(prob: _Problem, x: F64) -> list[tuple[F64, F64, float]]:
    """Per marker: the 1-sigma covariance of its centre (3, 3) mm^2, of its
    unit axis (3, 3) and the variance of its radius, at the solution ``x``.

    Four parts, added: the normal matrix of the Huber-weighted fit (priors
    included) inverted and scaled by the weighted residual variance, inflated
    by what the residuals' correlation between neighbours along each edge
    implies for an AR(1) sequence, (1 + rho) / (1 - rho) (blur and compression
    blocks run along an edge); the cluster-robust ("sandwich") covariance
    with each run of points as a cluster (a whole edge may be off); and each
    run shifted as a whole (by _RUN_SHIFT_PX, a body's silhouette by
    _BODY_SHIFT_PX), tilted by _RUN_TILT_PX at its ends and bowed by
    _RUN_BOW_PX, independently (what the fit follows, so that no residual
    shows it). Then scaled by constants measured on the benchmark
    (_SIGMA_SCALE_*).
    """
    r = prob.residuals(x)
    J, _ = prob.local_jacobian(x)
    a = np.abs(r)
    w = np.where(prob.active, np.where(a <= _HUBER_PX, 1.0, _HUBER_PX / np.maximum(a, 1e-12)), 0.0)
    _, u, _, _, _ = prob.solution(x)
    omega, _ = prob._rates(x)
    along = _along_runs(prob.q, prob.pt_group)  # each point's place along its run, for the tilts
    nan3 = np.full((3, 3), np.nan)
    out: list[tuple[F64, F64, float]] = []
    for m, sl in enumerate(prob.slices):
        Jm, wm, rm = J[sl], w[sl], r[sl]
        n = int((wm > 0).sum())
        free = _N_PAR - 2 * int(prob.held[m])
        if n <= free + 2:
            out.append((nan3, nan3, math.nan))
            continue
        H = Jm.T @ (Jm * wm[:, None])
        H[6, 6] += _BEND_SCALE**-2
        H[7, 7] += _BEND_SCALE**-2
        H_data = H.copy() if prob.held_sigma[m] > 0 else H  # without the radii's priors
        H[_R:_RB + 1, _R:_RB + 1] += prob.radius_normal(m, x)[0]
        s2 = float(np.sum(wm * rm * rm)) / (n - free)
        # Lag-1 correlation of the residuals of consecutive kept points of one
        # edge (same view, same kind: the detector lists them in order along it).
        kept = wm > 0
        same = (kept[1:] & kept[:-1]) & (prob.pt_group[sl][1:] == prob.pt_group[sl][:-1])
        num = float(np.sum((rm[1:] * rm[:-1])[same]))
        den = float(np.sum(rm[kept] ** 2))
        rho = min(max(num / den if den > 0 else 0.0, 0.0), 0.9)
        try:
            Hi = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            out.append((nan3, nan3, math.nan))
            continue
        C_iid = Hi * s2 * (1.0 + rho) / (1.0 - rho)
        # Cluster-robust ("sandwich"): each run of points along an edge may be
        # off as a whole (compression blocks, shading, what the model leaves
        # out), which no per-point variance shows.
        grp = prob.pt_group[sl][kept]
        # And each run shifted as a whole by _RUN_SHIFT_PX, or _BODY_SHIFT_PX on
        # the body (its points' residuals are their pixel distances times their
        # weights: the shift moves each by its weight). The sums per run in one pass.
        f = (prob.scale[sl] / np.maximum(prob.base_scale[sl], 1e-12))[kept]
        Jk = Jm[kept]
        inv = grp - (grp.min() if len(grp) else 0)  # the marker's runs, numbered from 0
        member = np.zeros((int(inv.max()) + 1 if len(inv) else 0, len(inv)))
        member[inv, np.arange(len(inv))] = 1.0
        nG = int(np.count_nonzero(member.any(axis=1)))
        # And tilted as a whole by _RUN_TILT_PX at its ends (by t times it along
        # the run, t from -1 to 1), and bowed by _RUN_BOW_PX (its ends one way by
        # that much, its middle the other by half: Legendre's P2 in t). Each such
        # pattern (px per point, its size in it) moves the fit by Hi S^T; the
        # patterns and the runs are independent, so their covariances add.
        kind = prob.pt_kind[sl][kept]
        t = along[sl][kept]
        patterns = np.column_stack([
            np.where((kind == BODY_TOP) | (kind == BODY_BOTTOM), _BODY_SHIFT_PX, _RUN_SHIFT_PX),
            _RUN_TILT_PX * t, _RUN_BOW_PX * (1.5 * t * t - 0.5)]) * (wm[kept] * f)[:, None]
        moved = (Jk[:, None, :] * patterns[:, :, None]).reshape(len(Jk), -1)
        sums = member @ np.hstack([Jk * (wm * rm)[kept][:, None], moved])
        S, S_fixed = sums[:, :_N_PAR], sums[:, _N_PAR:].reshape(-1, _N_PAR)
        C_cr = Hi @ (S.T @ S) @ Hi * (nG / max(nG - 1, 1))
        C = C_iid + C_cr + Hi @ (S_fixed.T @ S_fixed) @ Hi
        # The axis moves by omega_j x u per unit of its parameter j.
        G = np.column_stack([cross(omega[m, 0], u[m]), cross(omega[m, 1], u[m])])
        s_pos, s_ax = ((_SIGMA_SCALE_POSITION, _SIGMA_SCALE_AXIS) if prob.jpeg[m]
                       else (_SIGMA_SCALE_POSITION_LOSSLESS, _SIGMA_SCALE_AXIS_LOSSLESS))
        pos = C[0:3, 0:3] * s_pos**2
        ax = G @ C[3:5, 3:5] @ G.T * s_ax**2
        r_var = float(C[_R, _R]) * s_pos**2
        sig = float(prob.held_sigma[m])
        if sig > 0:
            # Held radii measured with a sigma (already the benchmark's scale): the
            # band moves as the fit would move it with both radii that much larger.
            v = _held_shift(H_data)
            pos = pos + sig**2 * np.outer(v[0:3], v[0:3])
            ax = ax + sig**2 * (G @ np.outer(v[3:5], v[3:5]) @ G.T)
            r_var += sig**2
        out.append((pos, ax, r_var))
    return out


def _held_shift(H: F64) -> F64:
    """(10,) how a marker's parameters move per mm that both its held radii
    move (the others re-fitted to the same edges, to first order): H, its
    normal matrix without the radii's priors."""
    free = np.r_[0:_R, _RB + 1:_N_PAR]
    v = np.zeros(_N_PAR)
    v[_R] = v[_RB] = 1.0
    # (Least squares: a direction the edges leave open moves by nothing rather than NaN.)
    v[free] = -np.linalg.lstsq(H[np.ix_(free, free)], H[free, _R:_RB + 1].sum(axis=1), rcond=None)[0]
    return v


def _outliers(prob: _Problem, x: F64, reject_sigma: float) -> np.ndarray:
    """(N,) the points to keep: within ``reject_sigma`` robust sigmas of the fit."""
    # Judged before the runs' weights: a run of stray points must not escape by
    # being weighed down for its scatter.
    a = np.abs(prob.raw_residuals(x))
    keep = np.ones(len(a), dtype=bool)
    for sl in prob.slices:
        if sl.stop > sl.start:
            am = a[sl]
            n = len(am)
            med = float(np.partition(am, n // 2)[n // 2])
            keep[sl] = am <= max(reject_sigma * 1.4826 * med, 0.5)
    return keep


def _levenberg_marquardt(prob: _Problem, x0: F64, max_iterations: int, reject_sigma: float,
                         warm: bool = False) -> tuple[F64, list[bool], list[str]]:
    """Damped Gauss-Newton, one damping factor per marker (their blocks are
    independent). A marker has converged when a step moves its centre, width
    and radii by under 10 um and its axis by under 2e-4 rad (0.011 degrees: the
    fit is then within a few um and hundredths of a degree of its minimum, far
    below what the images can tell), or when its steps shrink fast enough that
    what is left of them is that small, or the cost stops falling."""
    M = prob.M
    x = x0.copy()
    lam = np.full(M, 1e-3)
    prior_w = 1.0 / _BEND_SCALE
    done = np.zeros(M, dtype=bool)
    last_step = np.full(M, np.inf)  # the last accepted step's size, in _STEP_MM/_STEP_RAD units

    def costs(r: F64, xv: F64) -> F64:
        a = np.abs(r)
        rho = np.where(a <= _HUBER_PX, r * r, 2.0 * _HUBER_PX * a - _HUBER_PX**2)
        c = np.bincount(prob.pt_m, weights=np.where(prob.active, rho, 0.0), minlength=M)
        return c + np.sum(prob.prior(xv).reshape(M, _N_PRIOR) ** 2, axis=1)

    rejections = 0
    weighed = False
    if warm:
        # Started near a previous frame's minimum: the outliers and the runs'
        # scatter show already.
        rejections = 1
        keep = _outliers(prob, x, reject_sigma)
        if keep.sum() >= 2 * _N_PAR:
            prob.set_active(keep)
        prob.weigh_runs(x)
        weighed = True
    r = prob.residuals(x)
    cost = costs(r, x)
    it = 0
    for it in range(max_iterations):  # noqa: B007 - the count is reported
        J, _ = prob.local_jacobian(x)
        # Huber weights (iteratively reweighted): a few stray edge points must
        # not drag the band off the others before the outliers are dropped.
        a = np.abs(r)
        w = np.where(prob.active, np.where(a <= _HUBER_PX, 1.0, _HUBER_PX / np.maximum(a, 1e-12)), 0.0)
        step = np.zeros((M, _N_PAR))
        P = x.reshape(M, _N_PAR)
        for m, sl in enumerate(prob.slices):
            if done[m]:
                continue
            Jm, wm = J[sl], w[sl]
            H = Jm.T @ (Jm * wm[:, None])
            g = Jm.T @ (wm * r[sl])
            H[6, 6] += prior_w**2
            H[7, 7] += prior_w**2
            g[6:8] += prior_w**2 * P[m, 6:8]
            hr, gr = prob.radius_normal(m, x)
            H[_R:_RB + 1, _R:_RB + 1] += hr
            g[_R:_RB + 1] += gr
            H[_DIAG] *= 1.0 + lam[m]
            try:
                step[m] = -np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                done[m] = True
        x_try = x + step.reshape(-1)
        r_try = prob.residuals(x_try)
        cost_try = costs(r_try, x_try)
        better = (cost_try <= cost) & ~done
        # Accepted markers take their step; the others keep theirs (their
        # residuals do not depend on another marker's parameters).
        x_new = np.where(np.repeat(better, _N_PAR), x_try, x)
        size = np.maximum(np.abs(step[:, [0, 1, 2, 5, _R, _RB]]).max(axis=1) / _STEP_MM,
                          np.abs(step[:, 3:5]).max(axis=1) / _STEP_RAD)
        # Two accepted steps in a row shrinking by a ratio q < 1/2 leave about
        # size q / (1 - q) to go (a geometric series): when that is under the
        # thresholds the fit is as near its minimum as a small step would
        # leave it, one Jacobian sooner.
        q = size / last_step  # 0 when the last step was not accepted: hence isfinite
        small = (size < 1.0) | (better & np.isfinite(last_step) & (q < 0.5) & (size * q < 1.0 - q))
        last_step = np.where(better, size, np.inf)
        flat = better & (cost - cost_try <= 1e-7 * np.maximum(cost, 1e-12))
        # (A marker already done keeps its damping: it would otherwise climb
        # while the others go on, and read as no step lowering its misfit.)
        lam = np.where(done, lam, np.where(better, lam / 3.0, lam * 5.0))
        # A small step ends a marker's fit whether or not it lowered the cost
        # (near the minimum the cost is flat to rounding).
        done |= small | flat | (lam > 1e8)
        if better.all():  # x_new is x_try: its residuals and costs are known
            r, cost = r_try, cost_try
        else:
            # The markers that did not take their step keep their residuals and
            # costs, and the nearest points on their curves, from before the
            # trial: measured again from the trial's, a point may settle on
            # another local nearest point and its marker's cost jump.
            r = np.where(better[prob.pt_m], r_try, r)
            cost = np.where(better, cost_try, cost)
            prob.restore_tau(~better)
        x = x_new
        if done.all():
            # Converged: weigh the runs of points by their scatter, once; then
            # drop the points that do not fit (or take back ones that do, now)
            # and carry on while that changes anything, twice at most.
            if not weighed:
                weighed = True
                prob.weigh_runs(x)
                r = prob.residuals(x)
                cost = costs(r, x)
                done[:] = False
                lam[:] = 1e-3
                last_step[:] = np.inf
                continue
            if rejections >= 2:
                break
            rejections += 1
            keep = _outliers(prob, x, reject_sigma)
            if keep.sum() < 2 * _N_PAR:
                break
            # A handful of points changing sides near the threshold moves the fit by
            # microns: no new round for them. But a few stray points far off (a body's
            # silhouette read on clutter, tens of pixels out), which the Huber loss
            # only weighed down, are dropped and the fit done again, or they fail a
            # good fit's misfit and swell its covariance.
            if np.count_nonzero(keep != prob.active) <= max(2, 0.02 * len(keep)):
                far = prob.active & ~keep & (np.abs(prob.raw_residuals(x)) > _STRAY_PX)
                if not far.any():
                    break
                keep = prob.active & ~far
            prob.set_active(keep)
            cost = costs(r, x)
            done[:] = False
            lam[:] = 1e-3
            last_step[:] = np.inf
    ok = [bool(lam[m] <= 1e8) for m in range(M)]
    msg = ["converged" if ok[m] else "no step lowers the misfit" for m in range(M)]
    if not done.all():
        msg = [f"stopped after {it + 1} iterations" if not done[m] else msg[m] for m in range(M)]
    return x, ok, msg


class _ScipyHuber:
    """scipy's loss callable: Huber on the edge residuals, plain squares on the bend prior."""

    def __init__(self, prob: _Problem) -> None:
        self.prob = prob

    def __call__(self, z: F64) -> F64:
        n = int(self.prob.active.sum())
        k2 = _HUBER_PX**2
        out = np.empty((3, len(z)))
        out[0], out[1], out[2] = z, 1.0, 0.0
        e = z[:n]
        big = e > k2
        root = np.sqrt(np.where(big, e, 1.0))
        out[0, :n] = np.where(big, 2.0 * _HUBER_PX * root - k2, e)
        out[1, :n] = np.where(big, _HUBER_PX / root, 1.0)
        out[2, :n] = np.where(big, -0.5 * _HUBER_PX / (root * np.where(big, e, 1.0)), 0.0)
        return out


def _scipy(prob: _Problem, x0: F64, max_iterations: int, reject_sigma: float
           ) -> tuple[F64, list[bool], list[str]]:
    """The same stages as the Levenberg-Marquardt (fit; weigh the runs; fit;
    drop the outliers; fit), each fit by scipy."""
    x = x0
    sol = None
    for stage in ("fit", "weigh", "reject"):
        if stage == "weigh":
            prob.weigh_runs(x)
        elif stage == "reject":
            keep = _outliers(prob, x, reject_sigma)
            if keep.all():
                break
            prob.set_active(keep)
        sol = least_squares(prob.active_residuals, x, jac=prob.active_jacobian, method="trf",
                            loss=_ScipyHuber(prob), max_nfev=max_iterations * (_N_PAR * prob.M + 1),
                            xtol=1e-10, ftol=1e-10, gtol=1e-10)
        x = sol.x
    assert sol is not None
    return x, [bool(sol.success)] * prob.M, [str(sol.message)] * prob.M
