"""Hysteresis: the same point measured coming from different sides, from a campaign's journal.

A step that holds its springs (a hysteresis plan's path, :mod:`ruanvision.campaign.plan`)
hands them to the next step, which is then measured *coming from* the held step's
point; every other step is measured from rest. Per point measured from two sides
(``hysteresis.csv``), one row per pair of approaches ``a`` (rest, or the first in
plan order) and ``b``: the difference b - a of each marker's median position
``M_dx_mm, M_dy_mm, M_dz_mm``, its length ``M_d_mm``, the tilt difference
``M_dtilt_deg`` and the angle between the axes ``M_dangle_deg``. ``kind`` is
``unloading`` (b came down from the same springs at a higher duty) or ``sequence``
(b came from another configuration).

Per spring, the loop of pose against duty (``hysteresis_loops.csv``): each level
of a spring heated alone, on the ``loading`` branch (from rest) and the
``unloading`` branch (coming down from a higher duty), with every marker's
median position and tilt.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from .campaign.journal import JournalContents
from .campaign.plan import parse_point, point_code
from .configs import Configuration

HYSTERESIS_NAME = "hysteresis.csv"
LOOPS_NAME = "hysteresis_loops.csv"
REST = "rest"


def step_point(step: Mapping[str, Any], n_segments: int) -> str:
    """A journalled step's point: its configuration and the duties it recorded."""
    return point_code(Configuration.parse(str(step["config"]), n_segments), step.get("duty"))


def approaches(plan: Sequence[Mapping[str, Any]], n_segments: int) -> dict[int, str]:
    """Per plan step index: where the step came from (``rest``, or the point of the held step
    before it)."""
    out: dict[int, str] = {}
    previous: Mapping[str, Any] | None = None
    for d in plan:
        held = previous is not None and bool(previous.get("holds"))
        out[int(d["index"])] = (str(previous.get("point", previous["config"])) if held and previous
                                else REST)
        previous = d
    return out


def _pose(step: Mapping[str, Any], names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    P = np.full((len(names), 3), np.nan)
    A = np.full((len(names), 3), np.nan)
    for i, name in enumerate(names):
        s = step.get("summary", {}).get(name, {})
        if s.get("n") and s.get("position_mm") is not None:
            P[i] = s["position_mm"]
            A[i] = s["axis"] if s.get("axis") is not None else np.nan
    return P, A


def _sides(contents: JournalContents, names: Sequence[str], n_segments: int
           ) -> dict[str, dict[str, list[tuple[np.ndarray, np.ndarray]]]]:
    """point -> approach -> the poses of its good steps. A retried step that was held is left
    out: its retry started from rest after cooling, so its side is unknown."""
    came = approaches(contents.header.get("plan", []), n_segments)
    out: dict[str, dict[str, list[tuple[np.ndarray, np.ndarray]]]] = {}
    for step in sorted(contents.steps, key=lambda s: int(s["index"])):
        if step.get("status") != "ok":
            continue
        side = came.get(int(step["index"]), REST)
        if side != REST and len(step.get("attempts", [])) > 1:
            continue
        out.setdefault(step_point(step, n_segments), {}).setdefault(side, []).append(_pose(step, names))
    return out


def _median(poses: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    P = np.nanmedian(np.stack([p for p, _ in poses]), axis=0)
    A = np.nanmedian(np.stack([a for _, a in poses]), axis=0)
    norm = np.linalg.norm(A, axis=1, keepdims=True)
    return P, A / np.where(norm > 0, norm, np.nan)


def _tilt(a: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(a[:, 2], -1.0, 1.0)))


def hysteresis_table(contents: JournalContents, names: Sequence[str], n_segments: int) -> pd.DataFrame:
    """``hysteresis.csv`` (see the module doc); empty when no point was measured from two sides."""
    rows = []
    for point, sides in _sides(contents, names, n_segments).items():
        order = sorted(sides, key=lambda s: (s != REST, s))
        config, duty = parse_point(point, n_segments)
        for j, b in enumerate(order[1:], 1):
            for a in order[:j]:
                Pa, Aa = _median(sides[a])
                Pb, Ab = _median(sides[b])
                kind = "sequence"
                if b != REST:
                    cb, db = parse_point(b, n_segments)
                    if cb == config and all(db[sp] >= duty[sp] for sp in duty):
                        kind = "unloading"
                row: dict[str, Any] = {"point": point, "config": config.code, "from_a": a,
                                       "from_b": b, "kind": kind, "n_a": len(sides[a]),
                                       "n_b": len(sides[b])}
                d = Pb - Pa
                dtilt = _tilt(Ab) - _tilt(Aa)
                angle = np.degrees(np.arccos(np.clip(np.sum(Aa * Ab, axis=1), -1.0, 1.0)))
                for i, name in enumerate(names):
                    row.update({f"{name}_dx_mm": d[i, 0], f"{name}_dy_mm": d[i, 1],
                                f"{name}_dz_mm": d[i, 2], f"{name}_d_mm": float(np.linalg.norm(d[i])),
                                f"{name}_dtilt_deg": dtilt[i], f"{name}_dangle_deg": angle[i]})
                rows.append(row)
    return pd.DataFrame(rows)


def loops_table(contents: JournalContents, names: Sequence[str], n_segments: int) -> pd.DataFrame:
    """``hysteresis_loops.csv`` (see the module doc); empty without single-spring duty points."""
    rows = []
    for point, sides in _sides(contents, names, n_segments).items():
        config, duty = parse_point(point, n_segments)
        if len(config.springs) != 1:
            continue
        spring = config.springs[0]
        for side, poses in sides.items():
            if side == REST:
                branch = "loading"
            else:
                cb, db = parse_point(side, n_segments)
                if cb != config or db[spring] <= duty[spring]:
                    continue
                branch = "unloading"
            P, A = _median(poses)
            row: dict[str, Any] = {"spring": spring, "duty": duty[spring], "branch": branch,
                                   "point": point, "from": side, "n": len(poses)}
            tilt = _tilt(A)
            for i, name in enumerate(names):
                row.update({f"{name}_x_mm": P[i, 0], f"{name}_y_mm": P[i, 1], f"{name}_z_mm": P[i, 2],
                            f"{name}_tilt_deg": tilt[i]})
            rows.append(row)
    if not rows:
        return pd.DataFrame()
    out = pd.DataFrame(rows)
    # A loop needs both branches; a spring measured only from rest is no loop.
    has = out.groupby("spring")["branch"].nunique()
    out = out[out["spring"].isin(has[has > 1].index)]
    return out.sort_values(["spring", "branch", "duty"], kind="stable").reset_index(drop=True)


def summary(table: pd.DataFrame, marker: str) -> dict[str, float]:
    """RMS and largest position difference of ``marker`` over the table's rows, per kind."""
    out: dict[str, float] = {}
    if table.empty:
        return out
    for kind, g in table.groupby("kind"):
        d = g[f"{marker}_d_mm"].to_numpy(float)
        out[f"{kind}_rms_mm"] = float(np.sqrt(np.nanmean(d ** 2)))
        out[f"{kind}_max_mm"] = float(np.nanmax(d))
        out[f"{kind}_max_dangle_deg"] = float(np.nanmax(g[f"{marker}_dangle_deg"].to_numpy(float)))
    return {k: v for k, v in out.items() if math.isfinite(v)}
