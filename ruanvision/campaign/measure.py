"""From a step's tracked frames to its measurement: movement, quality, median, spread, arcs."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._types import F64
from ..geometry.pcc import PccRobot, SegmentArc, backbone, direction_deg, fit_arcs, tilt_deg
from ..rig import Rig
from .records import MarkerSummary, TrackedMarker

_NAN3 = (math.nan, math.nan, math.nan)


def positions(frame: Sequence[TrackedMarker]) -> F64:
    """(M, 3) positions of a frame's markers, NaN where not found."""
    return np.array([m.position_mm if m.found and m.position_mm is not None else _NAN3 for m in frame],
                    dtype=np.float64).reshape(len(frame), 3)


def axes(frame: Sequence[TrackedMarker]) -> F64:
    """(M, 3) unit axes of a frame's markers, NaN where not found."""
    return np.array([m.axis if m.found and m.axis is not None else _NAN3 for m in frame],
                    dtype=np.float64).reshape(len(frame), 3)


def movement_mm(frames: Sequence[Sequence[TrackedMarker]]) -> float:
    """Largest distance any marker moved between any two of ``frames``; inf if one is missing."""
    P = np.stack([positions(f) for f in frames])  # (F, M, 3)
    if not np.isfinite(P).all():
        return math.inf
    d = np.linalg.norm(P[:, None] - P[None, :], axis=-1)
    return float(d.max())


def frame_problems(frame: Sequence[TrackedMarker], max_reprojection_px: float) -> list[str]:
    """Why a frame is not good: markers not found, reprojection over the limit."""
    out = []
    for m in frame:
        if not m.found:
            out.append(f"{m.name} not found ({m.reason})")
        elif m.reprojection_px is not None and m.reprojection_px > max_reprojection_px:
            out.append(f"{m.name} reprojection {m.reprojection_px:.2f} px > "
                       f"{max_reprojection_px:g} px")
    return out


def summarize(names: Sequence[str], frames: Sequence[Sequence[TrackedMarker]]) -> dict[str, MarkerSummary]:
    """Per marker over the captured frames: median position, axis, tilt, direction, spread
    (see :class:`~ruanvision.campaign.records.MarkerSummary`)."""
    out: dict[str, MarkerSummary] = {}
    P = np.stack([positions(f) for f in frames])  # (F, M, 3)
    A = np.stack([axes(f) for f in frames])
    for i, name in enumerate(names):
        ok = np.isfinite(P[:, i]).all(axis=1)
        n = int(ok.sum())
        if n == 0:
            out[name] = MarkerSummary(0)
            continue
        p = P[ok, i]
        med = np.median(p, axis=0)
        a = np.median(A[ok, i], axis=0)
        a /= np.linalg.norm(a)
        reproj = [float(r) for f in frames if f[i].found and (r := f[i].reprojection_px) is not None]
        spread = np.std(p, axis=0, ddof=1) if n > 1 else np.zeros(3)
        out[name] = MarkerSummary(
            n=n, position_mm=_vec(med), axis=_vec(a), tilt_deg=float(tilt_deg(a)[0]),
            direction_deg=float(direction_deg(a)[0]), spread_mm=_vec(spread),
            spread_max_mm=float(np.linalg.norm(p - med, axis=1).max()),
            reprojection_px=float(np.median(reproj)) if reproj else None)
    return out


def _vec(v: F64) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in v)
    return (x, y, z)


def fit_step(rig: Rig, summary: Mapping[str, MarkerSummary]) -> tuple[tuple[SegmentArc, ...], F64 | None]:
    """PCC arcs per segment fitted to the step's median markers, and the fitted backbone (P, 3) mm
    (None when a segment could not be fitted)."""
    names = rig.marker_names
    nan = MarkerSummary(0)
    P = np.array([s.position_mm if s.n and s.position_mm is not None else _NAN3
                  for s in (summary.get(n, nan) for n in names)])
    A = np.array([s.axis if s.n and s.axis is not None else _NAN3
                  for s in (summary.get(n, nan) for n in names)])
    fit = fit_arcs(PccRobot.from_rig(rig), P, A)
    if not all(math.isfinite(s.kappa_per_mm) for s in fit.segments):
        return fit.segments, None
    pts, _ = backbone(fit.arcs, step_mm=2.0)
    return fit.segments, pts


def rest_radii(names: Sequence[str], results: Sequence[Any]) -> dict[str, tuple[float, float, float]]:
    """Per marker found at rest: the median over frames of its band's and its body's
    fitted radii (mm), and of the band radius's 1-sigma (the frames see one pose, so
    their errors go together: the median is off by about one frame's sigma), from the
    tracker's results (markers with ``radius_mm``, ``body_radius_mm`` and
    ``radius_sigma_mm``; a sigma it does not give counts as 0); markers without a
    fitted radius are left out (fitted per frame)."""
    out: dict[str, tuple[float, float, float]] = {}
    for i, name in enumerate(names):
        band, body, sigma = [], [], []
        for r in results:
            m = r.markers[i]
            rb, rd = getattr(m, "radius_mm", math.nan), getattr(m, "body_radius_mm", math.nan)
            if getattr(m, "found", False) and math.isfinite(rb) and math.isfinite(rd):
                band.append(rb)
                body.append(rd)
                rs = getattr(m, "radius_sigma_mm", math.nan)
                sigma.append(rs if isinstance(rs, (int, float)) and math.isfinite(rs) and rs >= 0 else 0.0)
        if band:
            out[name] = (float(np.median(band)), float(np.median(body)), float(np.median(sigma)))
    return out
