"""From per-frame marker records to a step's measurement: median, spread, quality, arcs.

Marker records are the per-marker objects of ``ruanvision track --json``
(spec §3): ``{"name", "found", "position_mm", "axis", "tilt_deg",
"direction_deg", "reprojection_px"}`` or ``{"name", "found": false, "reason"}``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .._types import F64
from ..geometry.pcc import PccRobot, backbone, direction_deg, fit_arcs, tilt_deg
from ..rig import Rig

MarkerRecord = dict[str, Any]


def positions(frame: Sequence[MarkerRecord]) -> F64:
    """(M, 3) positions of a frame's markers, NaN where not found."""
    return np.array([m["position_mm"] if m.get("found") else [np.nan] * 3 for m in frame],
                    dtype=np.float64).reshape(len(frame), 3)


def axes(frame: Sequence[MarkerRecord]) -> F64:
    return np.array([m["axis"] if m.get("found") else [np.nan] * 3 for m in frame],
                    dtype=np.float64).reshape(len(frame), 3)


def movement_mm(frames: Sequence[Sequence[MarkerRecord]]) -> float:
    """Largest distance any marker moved between any two of ``frames``; inf if one is missing."""
    P = np.stack([positions(f) for f in frames])  # (F, M, 3)
    if not np.isfinite(P).all():
        return math.inf
    d = np.linalg.norm(P[:, None] - P[None, :], axis=-1)
    return float(d.max())


def frame_problems(frame: Sequence[MarkerRecord], max_reprojection_px: float) -> list[str]:
    """Why a frame is not good: markers not found, reprojection over the limit."""
    out = []
    for m in frame:
        if not m.get("found"):
            out.append(f"{m['name']} not found ({m.get('reason', 'no reason given')})")
        elif m.get("reprojection_px") is not None and m["reprojection_px"] > max_reprojection_px:
            out.append(f"{m['name']} reprojection {m['reprojection_px']:.2f} px > "
                       f"{max_reprojection_px:g} px")
    return out


def summarize(names: Sequence[str], frames: Sequence[Sequence[MarkerRecord]]) -> dict[str, Any]:
    """Per marker over the captured frames: median position, axis, tilt, direction, spread.

    ``spread_mm`` is the per-axis standard deviation over frames (0 for one frame),
    ``spread_max_mm`` the largest distance of a frame from the median; ``n`` the
    frames in which the marker was found.
    """
    out: dict[str, Any] = {}
    P = np.stack([positions(f) for f in frames])  # (F, M, 3)
    A = np.stack([axes(f) for f in frames])
    for i, name in enumerate(names):
        ok = np.isfinite(P[:, i]).all(axis=1)
        n = int(ok.sum())
        if n == 0:
            out[name] = {"n": 0}
            continue
        p = P[ok, i]
        med = np.median(p, axis=0)
        a = np.median(A[ok, i], axis=0)
        a /= np.linalg.norm(a)
        reproj = [float(f[i]["reprojection_px"]) for f in frames
                  if f[i].get("found") and f[i].get("reprojection_px") is not None]
        out[name] = {
            "n": n,
            "position_mm": med.tolist(),
            "axis": a.tolist(),
            "tilt_deg": float(tilt_deg(a)[0]),
            "direction_deg": float(direction_deg(a)[0]),
            "spread_mm": (np.std(p, axis=0, ddof=1) if n > 1 else np.zeros(3)).tolist(),
            "spread_max_mm": float(np.linalg.norm(p - med, axis=1).max()),
            "reprojection_px": float(np.median(reproj)) if reproj else None,
        }
    return out


def fit_step(rig: Rig, summary: dict[str, Any]) -> tuple[list[dict[str, Any]], F64 | None]:
    """PCC arcs per segment fitted to the step's median markers, and the fitted backbone (P, 3)."""
    names = rig.marker_names
    P = np.array([summary[n]["position_mm"] if summary[n].get("n") else [np.nan] * 3 for n in names])
    A = np.array([summary[n]["axis"] if summary[n].get("n") else [np.nan] * 3 for n in names])
    fit = fit_arcs(PccRobot.from_rig(rig), P, A)
    arcs = [s.to_dict() for s in fit.segments]
    for a in arcs:
        for k, v in a.items():
            if isinstance(v, float) and math.isnan(v):
                a[k] = None
    if not all(s.kappa_per_mm == s.kappa_per_mm for s in fit.segments):  # any NaN
        return arcs, None
    pts, _ = backbone(fit.arcs, step_mm=2.0)
    return arcs, pts


def clean(value: Any) -> Any:
    """JSON-ready: NaN becomes null, numpy scalars and arrays become Python values."""
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return clean(value.tolist())
    if isinstance(value, np.generic):
        return clean(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
