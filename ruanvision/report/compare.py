"""Measured against predicted: the numbers of the report, as pure functions over arrays.

Conventions, stated once (the report repeats them):

- An error is predicted minus measured; a position error is the distance
  between the two (mm); the tilt error is predicted tilt minus measured tilt
  (deg); the axis error is the angle between the two axes (deg).
- RMS is sqrt(mean(e^2)); median and max are of |e|; each over the
  configurations where both sides know the value.
- Ranges (the paper's Tables 3 and 4) are taken over the configurations both
  sides know, so that they compare like with like: min, max and travel
  (max - min) per axis, and the same for the tilt.
- Reach along an axis is measured from the rest pose (configuration 0/0...):
  ``reach_pos = max - rest``, ``reach_neg = rest - min``; the asymmetry is
  ``(reach_pos - reach_neg) / (reach_pos + reach_neg)``, 0 for a symmetric
  workspace, +-1 for one-sided (z always is: the robot only rises).
- The hull is the convex hull of a marker's positions (scipy's Qhull); its
  volume ratio is predicted / measured; the centroid offset is predicted mean
  minus measured mean.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from .._types import F64
from ..configs import Configuration
from ..dataset import AXES
from ..errors import DatasetError
from ..geometry.pcc import tilt_deg
from ..workspaces import Poses, known

QUANTITIES = ("position_error_mm", "tilt_error_deg", "axis_error_deg")
RANGE_AXES = ("x", "y", "z", "tilt")
ALL = "all markers"


# -- elementary measures -----------------------------------------------------

def axis_angle_deg(a: F64, b: F64) -> F64:
    """Angle (deg) between unit axes (..., 3) and (..., 3); NaN where either is unknown."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    # atan2 of |a x b| and a.b stays accurate for small angles, where acos does not.
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.einsum("...i,...i->...", a, b)))


def error_stats(errors: F64, codes: Sequence[str]) -> dict[str, Any]:
    """n, RMS, median and max of |e| over the finite errors, and the configuration of the max."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    ok = np.isfinite(e)
    if not ok.any():
        return {"n": 0, "rms": math.nan, "median": math.nan, "max": math.nan, "worst_config": ""}
    a = np.abs(e[ok])
    worst = int(np.flatnonzero(ok)[int(np.argmax(a))])
    return {"n": int(ok.sum()), "rms": float(np.sqrt(np.mean(a**2))), "median": float(np.median(a)),
            "max": float(a.max()), "worst_config": str(codes[worst])}


def range_stats(values: F64, rest: float) -> dict[str, Any]:
    """Min, max, travel of the finite ``values``; reaches from ``rest`` and the asymmetry."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"n": 0, "min": math.nan, "max": math.nan, "travel": math.nan, "rest": rest,
                "reach_neg": math.nan, "reach_pos": math.nan, "asymmetry": math.nan}
    lo, hi = float(v.min()), float(v.max())
    pos, neg = hi - rest, rest - lo
    total = pos + neg
    asym = (pos - neg) / total if math.isfinite(total) and total > 0 else math.nan
    return {"n": len(v), "min": lo, "max": hi, "travel": hi - lo, "rest": rest,
            "reach_neg": neg, "reach_pos": pos, "asymmetry": asym}


def hull_volume_mm3(points_mm: F64) -> float:
    """Volume of the convex hull of (N, 3) points; NaN when they span no volume."""
    from scipy.spatial import ConvexHull, QhullError

    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < 4:
        return math.nan
    try:
        return float(ConvexHull(p).volume)
    except (QhullError, ValueError):  # coplanar or collinear
        return math.nan


# -- tables ------------------------------------------------------------------

def side_ranges(positions_mm: F64, axes: F64, codes: Sequence[str], markers: Sequence[str]) -> pd.DataFrame:
    """Per marker and axis (x, y, z, tilt): range statistics of one side, NaN rows ignored.

    positions_mm, axes: (C, M, 3). The rest value is that of the rest configuration
    when it is among ``codes`` (and known), else NaN (then reaches and asymmetry are NaN).
    """
    P = np.asarray(positions_mm, dtype=np.float64)
    T = tilt_deg(axes)
    rest_rows = [i for i, c in enumerate(codes) if Configuration.parse(c).is_rest]
    rows = []
    for m, name in enumerate(markers):
        for k, axis in enumerate(RANGE_AXES):
            values = T[:, m] if axis == "tilt" else P[:, m, k]
            rest = float(values[rest_rows[0]]) if rest_rows else math.nan
            stats = range_stats(values, rest)
            if axis == "tilt":  # a tilt is never negative: reaches and asymmetry mean nothing
                stats.update(reach_neg=math.nan, reach_pos=math.nan, asymmetry=math.nan)
            rows.append({"marker": name, "axis": axis, **stats})
    return pd.DataFrame(rows)


def ranges_table(measured: pd.DataFrame, predicted: pd.DataFrame) -> pd.DataFrame:
    """Both sides' :func:`side_ranges` side by side, with differences (predicted - measured)."""
    stats = [c for c in measured.columns if c not in ("marker", "axis")]
    out = measured[["marker", "axis"]].copy()
    for c in stats:
        out[f"measured_{c}"] = measured[c].to_numpy()
    for c in stats:
        out[f"predicted_{c}"] = predicted[c].to_numpy()
    for c in ("min", "max", "travel", "rest"):
        out[f"difference_{c}"] = out[f"predicted_{c}"] - out[f"measured_{c}"]
    return out


@dataclass(frozen=True)
class Comparison:
    """Everything the report shows, computed once."""

    measured: Poses
    predicted: Poses
    configs: tuple[str, ...]  # compared: known on both sides, measured order
    not_predicted: tuple[str, ...]  # measured, but the prediction lacks them
    not_measured: tuple[str, ...]  # predicted, but not measured (absent or failed)
    end_effector: str
    positions_measured_mm: F64  # (C, M, 3) compared rows, NaN where either side lacks it
    positions_predicted_mm: F64
    axes_measured: F64
    axes_predicted: F64
    per_config: pd.DataFrame
    errors: pd.DataFrame  # marker, quantity, n, rms, median, max, worst_config
    ranges: pd.DataFrame  # over the compared configurations
    own_ranges: pd.DataFrame | None  # each side over all its own configurations, if they differ
    workspace: pd.DataFrame
    notes: tuple[str, ...]

    @property
    def markers(self) -> tuple[str, ...]:
        return self.measured.markers

    def error(self, marker: str, quantity: str = "position_error_mm") -> dict[str, Any]:
        row = self.errors[(self.errors["marker"] == marker) & (self.errors["quantity"] == quantity)]
        return row.iloc[0].to_dict()

    def range_row(self, marker: str, axis: str) -> dict[str, Any]:
        r = self.ranges
        return r[(r["marker"] == marker) & (r["axis"] == axis)].iloc[0].to_dict()

    def to_dict(self) -> dict[str, Any]:
        """The summary for scripts (``--json``); NaN stays NaN here (the writer makes it null)."""
        def side(p: Poses) -> dict[str, Any]:
            return {"source": p.source, "description": p.description,
                    "configurations": len(p.predicted_configs()), "axes": p.has_axes,
                    "notes": list(p.notes)}

        errors: dict[str, Any] = {}
        for _, row in self.errors.iterrows():
            errors.setdefault(row["marker"], {})[row["quantity"]] = {
                k: row[k] for k in ("n", "rms", "median", "max", "worst_config")}
        ranges: dict[str, Any] = {}
        for _, row in self.ranges.iterrows():
            entry = {s: {k.removeprefix(f"{s}_"): row[k] for k in row.index if k.startswith(f"{s}_")}
                     for s in ("measured", "predicted", "difference")}
            ranges.setdefault(row["marker"], {})[row["axis"]] = entry
        workspace = {row["marker"]: {k: row[k] for k in row.index if k != "marker"}
                     for _, row in self.workspace.iterrows()}
        return {"measured": side(self.measured), "predicted": side(self.predicted),
                "end_effector": self.end_effector, "compared": len(self.configs),
                "compared_configurations": list(self.configs),
                "not_predicted": list(self.not_predicted), "not_measured": list(self.not_measured),
                "errors": errors, "ranges": ranges, "workspace": workspace, "notes": list(self.notes)}


def compare(measured: Poses, predicted: Poses, end_effector: str) -> Comparison:
    """Align two workspaces by configuration and compute every table of the report."""
    if measured.markers != predicted.markers:
        raise DatasetError(f"{predicted.source}: markers {', '.join(predicted.markers)} differ from "
                           f"{measured.source}'s ({', '.join(measured.markers)})")
    if end_effector not in measured.markers:
        raise DatasetError(f"no marker named {end_effector!r} (markers: {', '.join(measured.markers)})")
    m_ok = set(measured.predicted_configs())
    p_ok = set(predicted.predicted_configs())
    p_index = {c: i for i, c in enumerate(predicted.configs)}
    m_index = {c: i for i, c in enumerate(measured.configs)}
    configs = tuple(c for c in measured.configs if c in m_ok and c in p_ok)
    if not configs:
        raise DatasetError(f"no configuration is known in both {measured.source} and "
                           f"{predicted.source} (measured: {len(m_ok)}, predicted: {len(p_ok)})")
    not_predicted = tuple(c for c in measured.configs if c in m_ok and c not in p_ok)
    not_measured = tuple(c for c in predicted.configs if c in p_ok and c not in m_ok)
    mi = [m_index[c] for c in configs]
    pi = [p_index[c] for c in configs]
    Pm, Pp = measured.positions_mm[mi].copy(), predicted.positions_mm[pi].copy()
    Am, Ap = measured.axes[mi].copy(), predicted.axes[pi].copy()
    both = known(Pm) & known(Pp)  # (C, M)
    Pm[~both], Pp[~both] = np.nan, np.nan
    axes_both = both & known(Am) & known(Ap)
    Am[~axes_both], Ap[~axes_both] = np.nan, np.nan

    notes = list(measured.notes) + [n for n in predicted.notes if n not in measured.notes]
    if not predicted.has_axes:
        notes.append(f"{predicted.source} has no axes: tilt errors are not compared")
    elif not axes_both.any():
        notes.append("no configuration has axes on both sides: tilt errors are not compared")

    diff = Pp - Pm
    dist = np.linalg.norm(diff, axis=2)  # (C, M)
    Tm, Tp = tilt_deg(Am), tilt_deg(Ap)
    tilt_err = Tp - Tm
    axis_err = axis_angle_deg(Am, Ap)
    n = measured.n_segments
    ms, ps = dict(zip(measured.configs, measured.status, strict=True)), dict(
        zip(predicted.configs, predicted.status, strict=True))
    table: dict[str, Any] = {
        "config": list(configs),
        "springs": [" ".join(Configuration.parse(c, n).springs) or "-" for c in configs],
        "measured_status": [ms[c] for c in configs], "predicted_status": [ps[c] for c in configs]}
    for m, name in enumerate(measured.markers):
        for k, a in enumerate(AXES):
            table[f"{name}_measured_{a}_mm"] = Pm[:, m, k]
        for k, a in enumerate(AXES):
            table[f"{name}_predicted_{a}_mm"] = Pp[:, m, k]
        for k, a in enumerate(AXES):
            table[f"{name}_error_{a}_mm"] = diff[:, m, k]
        table[f"{name}_error_mm"] = dist[:, m]
        table[f"{name}_measured_tilt_deg"] = Tm[:, m]
        table[f"{name}_predicted_tilt_deg"] = Tp[:, m]
        table[f"{name}_tilt_error_deg"] = tilt_err[:, m]
        table[f"{name}_axis_error_deg"] = axis_err[:, m]
    per_config = pd.DataFrame(table)

    err_rows = []
    pooled_codes = [c for c in configs for _ in measured.markers]  # row-major, as ravel() is
    selections: list[tuple[str, tuple[slice, int | slice]]] = [
        *((nm, (slice(None), i)) for i, nm in enumerate(measured.markers)),
        (ALL, (slice(None), slice(None)))]
    for name, sel in selections:
        codes = configs if name != ALL else pooled_codes
        for q, values in zip(QUANTITIES, (dist, tilt_err, axis_err), strict=True):
            err_rows.append({"marker": name, "quantity": q, **error_stats(values[sel].ravel(), codes)})
    errors = pd.DataFrame(err_rows)

    ranges = ranges_table(side_ranges(Pm, Am, configs, measured.markers),
                          side_ranges(Pp, Ap, configs, measured.markers))
    own = None
    if not_predicted or not_measured:
        own = ranges_table(side_ranges(measured.positions_mm, measured.axes, measured.configs,
                                       measured.markers),
                           side_ranges(predicted.positions_mm, predicted.axes, predicted.configs,
                                       predicted.markers))
    rest = Configuration.rest(n).code
    if rest not in configs:
        notes.append(f"the rest configuration {rest} is not compared: reaches and asymmetries "
                     "are not defined")

    ws_rows = []
    for m, name in enumerate(measured.markers):
        ok = both[:, m]
        vm, vp = hull_volume_mm3(Pm[ok, m]), hull_volume_mm3(Pp[ok, m])
        cm = Pm[ok, m].mean(axis=0) if ok.any() else np.full(3, np.nan)
        cp = Pp[ok, m].mean(axis=0) if ok.any() else np.full(3, np.nan)
        row: dict[str, Any] = {"marker": name, "n": int(ok.sum()), "measured_hull_mm3": vm,
                               "predicted_hull_mm3": vp,
                               "hull_volume_ratio": vp / vm if vm > 0 else math.nan}
        for k, a in enumerate(AXES):
            row[f"measured_centroid_{a}_mm"] = float(cm[k])
        for k, a in enumerate(AXES):
            row[f"predicted_centroid_{a}_mm"] = float(cp[k])
        for k, a in enumerate(AXES):
            row[f"centroid_offset_{a}_mm"] = float(cp[k] - cm[k])
        row["centroid_offset_mm"] = float(np.linalg.norm(cp - cm))
        ws_rows.append(row)
        if ok.sum() >= 4 and not (math.isfinite(vm) and math.isfinite(vp)):
            notes.append(f"marker {name}: its positions span no volume on one side: no hull ratio")
    return Comparison(measured, predicted, configs, not_predicted, not_measured, end_effector,
                      Pm, Pp, Am, Ap, per_config, errors, ranges, own, pd.DataFrame(ws_rows), tuple(notes))
