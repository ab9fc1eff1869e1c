"""The validation dataset, the pose-to-springs matrix, and "which springs reach this point".

Built from a campaign's journal only (the record of truth), so a resumed
campaign gives the same dataset as an uninterrupted one with the same steps.

``dataset.csv``: one row per configuration (plan order): the code, one 0/1
column per spring, then per marker ``M_x_mm, M_y_mm, M_z_mm`` (median over every
good frame of every repeat), ``M_axis_x/y/z``, ``M_tilt_deg``, ``M_direction_deg``,
``M_x_std_mm``... (standard deviation over frames and repeats), ``M_spread_mm``
(RMS distance of the frames from the median), ``M_repeat_std_mm`` (RMS of the
repeats' medians about their mean: repeatability), ``M_n`` (good frames),
``M_x_sigma_mm``, ``M_y_sigma_mm``, ``M_z_sigma_mm`` and ``M_axis_sigma_deg`` (the
tracker's 1-sigma uncertainty of one frame, RMS over the good frames: what a
paper's error bars need; a still pose's frames share their systematic errors,
so it is not divided down by their number), ``M_radius_mm`` (the band's radius the
tracker fitted or held, median),
``M_dx_mm``... (displacement from the rest configuration); per segment k
``sk_kappa_per_mm, sk_phi_deg, sk_s_mm, sk_sin_phi, sk_cos_phi, sk_bend_deg,
sk_phi_defined`` (PCC arc fitted to the medians; phi, sin and cos empty where
the plane is undefined: rest, or a bend under 1 degree); and ``status``
(``ok``, ``partial``: some repeats failed, ``failed``: none good),
``steps``, ``failed_steps``.

``matrix.csv``: per configuration the end effector's pose (the most distal
marker: ``ee_x_mm, ee_y_mm, ee_z_mm, ee_tilt_deg, ee_direction_deg``) and the
springs to actuate (``springs`` as ``1A 2B``, and the 0/1 columns).

``failed.csv``: every failed step with its reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .campaign.folder import staged
from .campaign.journal import JOURNAL_NAME, JournalContents, read_journal
from .configs import Configuration, spring_names
from .errors import CampaignError, DatasetError
from .geometry.pcc import PccRobot, SegmentArc, direction_deg, fit_arcs, tilt_deg
from .rig import Rig, parse_rig

DATASET_NAME = "dataset.csv"
MATRIX_NAME = "matrix.csv"
FAILED_NAME = "failed.csv"
FORMATS = ("csv", "parquet", "xlsx")
AXES = ("x", "y", "z")


def position_columns(marker: str) -> list[str]:
    """``M_x_mm, M_y_mm, M_z_mm``: a marker's position in the dataset's layout."""
    return [f"{marker}_{a}_mm" for a in AXES]


def axis_columns(marker: str) -> list[str]:
    """``M_axis_x, M_axis_y, M_axis_z``: a marker's unit axis."""
    return [f"{marker}_axis_{a}" for a in AXES]


def sigma_columns(marker: str) -> list[str]:
    """The tracker's 1-sigma uncertainty of one frame, per axis."""
    return [f"{marker}_{a}_sigma_mm" for a in AXES]


def spread_columns(marker: str) -> list[str]:
    """``M_x_std_mm``...: the standard deviation of a marker's position over frames and repeats."""
    return [f"{marker}_{a}_std_mm" for a in AXES]


def displacement_columns(marker: str) -> list[str]:
    """``M_dx_mm``...: a marker's displacement from the rest configuration."""
    return [f"{marker}_d{a}_mm" for a in AXES]


@dataclass(frozen=True)
class Dataset:
    rig: Rig
    table: pd.DataFrame  # dataset.csv
    matrix: pd.DataFrame  # matrix.csv
    failed: pd.DataFrame  # failed.csv
    end_effector: str  # the marker taken as the end effector


def _good_frames(step: dict[str, Any], names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(F, M, 3) positions and axes of a step's captured frames, NaN where not found."""
    P, A = [], []
    for frame in step.get("frames", []):
        by = {m["name"]: m for m in frame["markers"]}
        P.append([by[n]["position_mm"] if by.get(n, {}).get("found") else [np.nan] * 3 for n in names])
        A.append([by[n]["axis"] if by.get(n, {}).get("found") else [np.nan] * 3 for n in names])
    return (np.asarray(P, dtype=float).reshape(-1, len(names), 3),
            np.asarray(A, dtype=float).reshape(-1, len(names), 3))


def _frame_extras(step: dict[str, Any], names: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, M, 3) position sigmas, (F, M) axis sigmas and (F, M) radii of a step's
    frames, NaN where not found or where the journal has none (older campaigns)."""
    def get(by: dict[str, Any], n: str, key: str, size: int | None = None) -> Any:
        m = by.get(n, {})
        v = m.get(key) if m.get("found") else None
        if v is None:
            return [np.nan] * size if size else np.nan
        return v

    S, SA, R = [], [], []
    for frame in step.get("frames", []):
        by = {m["name"]: m for m in frame["markers"]}
        S.append([get(by, n, "position_sigma_mm", 3) for n in names])
        SA.append([get(by, n, "axis_sigma_deg") for n in names])
        R.append([get(by, n, "radius_mm") for n in names])
    return (np.asarray(S, dtype=float).reshape(-1, len(names), 3),
            np.asarray(SA, dtype=float).reshape(-1, len(names)),
            np.asarray(R, dtype=float).reshape(-1, len(names)))


def build(contents: JournalContents, where: str = "journal") -> Dataset:
    """The dataset of a campaign journal."""
    h = contents.header
    try:
        rig = parse_rig(h["rig_text"], f"{where} (its copy of {h['rig_file']})")
        plan_codes = [d["config"] for d in h["plan"]]
    except KeyError as exc:
        raise DatasetError(f"{where}: the campaign record lacks {exc}") from None
    n = rig.robot.n_segments
    names = list(rig.marker_names)
    springs = spring_names(n)
    order = list(dict.fromkeys(plan_codes))  # configurations in plan order, once each
    by_config: dict[str, list[dict[str, Any]]] = {c: [] for c in order}
    for step in sorted(contents.steps, key=lambda s: int(s["index"])):
        by_config.setdefault(step["config"], []).append(step)
    pcc = PccRobot.from_rig(rig)
    rows = []
    failed_rows = []
    for code in order:
        config = Configuration.parse(code, n)
        steps = by_config[code]
        good = [s for s in steps if s["status"] == "ok"]
        bad = [s for s in steps if s["status"] != "ok"]
        for s in bad:
            failed_rows.append({"step": s["index"], "config": code, "repeat": s["repeat"],
                                "reason": s.get("reason", "")})
        row: dict[str, Any] = {"config": code}
        row.update({sp: v for sp, v in zip(springs, config.spring_vector(), strict=True)})
        frames = [_good_frames(s, names) for s in good]
        P = np.concatenate([f[0] for f in frames]) if frames else np.full((0, len(names), 3), np.nan)
        A = np.concatenate([f[1] for f in frames]) if frames else np.full((0, len(names), 3), np.nan)
        extras = [_frame_extras(s, names) for s in good]
        SIG = np.concatenate([e[0] for e in extras]) if extras else np.full((0, len(names), 3), np.nan)
        ASIG = np.concatenate([e[1] for e in extras]) if extras else np.full((0, len(names)), np.nan)
        RAD = np.concatenate([e[2] for e in extras]) if extras else np.full((0, len(names)), np.nan)
        med_p = np.full((len(names), 3), np.nan)
        med_a = np.full((len(names), 3), np.nan)
        for i, name in enumerate(names):
            ok = np.isfinite(P[:, i]).all(axis=1) if len(P) else np.zeros(0, bool)
            p, a = P[ok, i], A[ok, i]
            if len(p):
                med_p[i] = np.median(p, axis=0)
                ax = np.median(a, axis=0)
                med_a[i] = ax / np.linalg.norm(ax)
            std = np.std(p, axis=0, ddof=1) if len(p) > 1 else np.full(3, np.nan if not len(p) else 0.0)
            spread = float(np.sqrt(np.mean(np.sum((p - med_p[i]) ** 2, axis=1)))) if len(p) else np.nan
            rep_meds = [np.median(f[0][np.isfinite(f[0][:, i]).all(axis=1), i], axis=0)
                        for f in frames if np.isfinite(f[0][:, i]).all(axis=1).any()]
            if len(rep_meds) > 1:
                rm = np.asarray(rep_meds)
                rep = float(np.sqrt(np.mean(np.sum((rm - rm.mean(axis=0)) ** 2, axis=1))))
            else:
                rep = np.nan
            row.update(zip(position_columns(name), med_p[i], strict=True))
            row.update(zip(axis_columns(name), med_a[i], strict=True))
            row[f"{name}_tilt_deg"] = float(tilt_deg(med_a[i])[0]) if len(p) else np.nan
            row[f"{name}_direction_deg"] = float(direction_deg(med_a[i])[0]) if len(p) else np.nan
            row.update(zip(spread_columns(name), std, strict=True))
            row[f"{name}_spread_mm"] = spread
            row[f"{name}_repeat_std_mm"] = rep
            row[f"{name}_n"] = len(p)
            sig, asig, rad = SIG[ok, i], ASIG[ok, i], RAD[ok, i]
            has = np.isfinite(sig).all(axis=1) if len(sig) else np.zeros(0, bool)
            row.update(zip(sigma_columns(name), np.sqrt(np.mean(sig[has] ** 2, axis=0)) if has.any()
                           else np.full(3, np.nan), strict=True))
            fa = asig[np.isfinite(asig)]
            row[f"{name}_axis_sigma_deg"] = float(np.sqrt(np.mean(fa**2))) if len(fa) else np.nan
            fr = rad[np.isfinite(rad)]
            row[f"{name}_radius_mm"] = float(np.median(fr)) if len(fr) else np.nan
        fit = fit_arcs(pcc, med_p, med_a)
        for seg in fit.segments:
            row.update(arc_columns(seg))
        row["status"] = "failed" if not good else ("partial" if bad else "ok")
        if not steps:
            row["status"] = "not measured"
        row["steps"] = len(steps)
        row["failed_steps"] = len(bad)
        rows.append(row)
    table = add_rest_displacements(pd.DataFrame(rows), names, n)
    ee = rig.end_effector
    matrix = pd.DataFrame({
        "config": table["config"],
        "springs": [" ".join(Configuration.parse(c, n).springs) or "-" for c in table["config"]],
        **{f"ee_{a}_mm": table[col] for a, col in zip(AXES, position_columns(ee), strict=True)},
        "ee_tilt_deg": table[f"{ee}_tilt_deg"],
        "ee_direction_deg": table[f"{ee}_direction_deg"],
        **{sp: table[sp] for sp in springs},
        "status": table["status"],
    })
    failed = pd.DataFrame(failed_rows, columns=["step", "config", "repeat", "reason"])
    return Dataset(rig, table, matrix, failed, ee)


def arc_columns(arc: SegmentArc) -> dict[str, Any]:
    """The dataset's columns for a segment's PCC arc; phi, sin and cos empty where undefined."""
    k, defined = arc.segment, arc.phi_defined
    phi = arc.phi_deg if defined else math.nan
    return {f"s{k}_kappa_per_mm": arc.kappa_per_mm, f"s{k}_phi_deg": phi, f"s{k}_s_mm": arc.s_mm,
            f"s{k}_sin_phi": math.sin(math.radians(phi)) if defined else math.nan,
            f"s{k}_cos_phi": math.cos(math.radians(phi)) if defined else math.nan,
            f"s{k}_bend_deg": arc.bend_deg, f"s{k}_phi_defined": int(defined)}


def add_rest_displacements(table: pd.DataFrame, names: Sequence[str], n_segments: int) -> pd.DataFrame:
    """Add ``M_dx_mm``, ``M_dy_mm``, ``M_dz_mm``: each marker's displacement from the rest
    configuration (NaN when rest is not in the table)."""
    rest_row = table[table["config"] == Configuration.rest(n_segments).code]
    for name in names:
        for col, d_col in zip(position_columns(name), displacement_columns(name), strict=True):
            base = rest_row[col].iloc[0] if len(rest_row) else np.nan
            table[d_col] = table[col] - base
    return table


def build_from_folder(folder: Path) -> Dataset:
    path = folder / JOURNAL_NAME
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such campaign folder")
    try:
        contents = read_journal(path)
    except CampaignError as exc:  # said as a dataset problem
        raise DatasetError(str(exc)) from exc
    if not contents.steps:
        raise DatasetError(f"{path}: no step has been measured yet")
    try:
        return build(contents, str(path))
    except (ValueError, TypeError, KeyError, IndexError, ArithmeticError) as exc:
        # The journal's records passed its checks; numbers that still break the fit are damage.
        raise DatasetError(f"{path}: cannot build the dataset from its steps ({type(exc).__name__}: "
                           f"{str(exc)[:160]}): a step record holds numbers the fit cannot use "
                           "(damaged?)") from exc


def write(ds: Dataset, folder: Path, formats: Sequence[str] = ("csv",)) -> list[Path]:
    """Write dataset, matrix and failed steps in each of ``formats``; returns the files."""
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise DatasetError(f"unknown dataset format {unknown[0]!r} (choose from {', '.join(FORMATS)})")
    out: list[Path] = []
    tables = {"dataset": ds.table, "matrix": ds.matrix, "failed": ds.failed}
    # Each file is written beside the old one and swapped in whole (a failure leaves the old one).
    try:
        for fmt in formats:
            if fmt == "csv":
                for stem, t in tables.items():
                    p = folder / f"{stem}.csv"
                    with staged(p) as new:
                        t.to_csv(new, index=False, float_format="%.9g")
                    out.append(p)
            elif fmt == "parquet":
                for stem, t in tables.items():
                    p = folder / f"{stem}.parquet"
                    try:
                        with staged(p) as new:
                            t.to_parquet(new, index=False)
                    except ImportError as exc:
                        raise DatasetError("Parquet needs pyarrow: pip install pyarrow") from exc
                    out.append(p)
            elif fmt == "xlsx":
                p = folder / "dataset.xlsx"
                try:
                    with staged(p) as new, pd.ExcelWriter(new, engine="openpyxl") as xl:
                        for stem, t in tables.items():
                            t.to_excel(xl, sheet_name=stem, index=False)
                except ImportError as exc:
                    raise DatasetError("spreadsheets need openpyxl: pip install 'ruanvision[excel]'") from exc
                out.append(p)
    except OSError as exc:
        raise DatasetError(f"{folder}: cannot write the dataset ({exc.strerror or exc}); the files "
                           "already there are as they were") from exc
    return out


def load_matrix(path: Path) -> pd.DataFrame:
    """A matrix.csv (or a campaign folder holding one), checked."""
    if path.is_dir():
        path = path / MATRIX_NAME
    try:
        m = pd.read_csv(path)
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such matrix file") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not a matrix CSV ({exc})") from exc
    need = ["config", "springs", "ee_x_mm", "ee_y_mm", "ee_z_mm", "ee_tilt_deg", "ee_direction_deg"]
    missing = [c for c in need if c not in m.columns]
    if missing:
        raise DatasetError(f"{path}: column {missing[0]!r} is missing")
    return m


@dataclass(frozen=True)
class ReachCandidate:
    config: str
    springs: str
    position_mm: tuple[float, float, float]
    tilt_deg: float
    direction_deg: float
    distance_mm: float  # position error
    angle_deg: float | None  # orientation error, when asked for
    cost: float  # what the candidates are ranked by

    def to_dict(self) -> dict[str, Any]:
        return {"config": self.config, "springs": self.springs.split() if self.springs != "-" else [],
                "position_mm": list(self.position_mm), "tilt_deg": self.tilt_deg,
                "direction_deg": self.direction_deg, "distance_mm": self.distance_mm,
                "angle_deg": self.angle_deg, "cost": self.cost}


@dataclass(frozen=True)
class Reach:
    target_mm: tuple[float, float, float]
    best: ReachCandidate
    others: tuple[ReachCandidate, ...]
    inside_hull: bool | None  # None: the measured points span no volume

    def to_dict(self) -> dict[str, Any]:
        return {"target_mm": list(self.target_mm), "best": self.best.to_dict(),
                "next": [c.to_dict() for c in self.others], "inside_workspace": self.inside_hull}


def _axis(tilt: np.ndarray | float, direction: np.ndarray | float) -> np.ndarray:
    t, d = np.radians(tilt), np.radians(direction)
    return np.stack([np.sin(t) * np.cos(d), np.sin(t) * np.sin(d), np.cos(t)], axis=-1)


def reach(matrix: pd.DataFrame, target_mm: Sequence[float], *, tilt_deg: float | None = None,
          direction_deg: float | None = None, mm_per_deg: float = 1.0, top: int = 3) -> Reach:
    """The measured configuration whose end effector is nearest the target (position, and the
    orientation weighted as ``mm_per_deg`` millimetres per degree when a tilt is given)."""
    m = matrix[np.isfinite(matrix[["ee_x_mm", "ee_y_mm", "ee_z_mm"]]).all(axis=1)]
    if m.empty:
        raise DatasetError("the matrix has no measured configuration")
    P = m[["ee_x_mm", "ee_y_mm", "ee_z_mm"]].to_numpy(float)
    target = np.asarray(target_mm, dtype=float)
    dist = np.linalg.norm(P - target, axis=1)
    angle = None
    cost = dist
    if tilt_deg is not None:
        want = _axis(tilt_deg, direction_deg if direction_deg is not None else 0.0)
        have = _axis(m["ee_tilt_deg"].to_numpy(float), m["ee_direction_deg"].to_numpy(float))
        if direction_deg is None:  # only the tilt matters
            angle = np.abs(m["ee_tilt_deg"].to_numpy(float) - tilt_deg)
        else:
            angle = np.degrees(np.arccos(np.clip(have @ want, -1.0, 1.0)))
        cost = np.hypot(dist, mm_per_deg * angle)
    order = np.argsort(cost, kind="stable")
    cands = []
    for i in order[: max(1, top + 1)]:
        r = m.iloc[i]
        cands.append(ReachCandidate(
            str(r["config"]), str(r["springs"]), (float(P[i, 0]), float(P[i, 1]), float(P[i, 2])),
            float(r["ee_tilt_deg"]), float(r["ee_direction_deg"]), float(dist[i]),
            None if angle is None else float(angle[i]), float(cost[i])))
    return Reach((float(target[0]), float(target[1]), float(target[2])), cands[0],
                 tuple(cands[1:]), _inside_hull(P, target))


def _inside_hull(points: np.ndarray, target: np.ndarray) -> bool | None:
    from scipy.spatial import Delaunay, QhullError

    try:
        return bool(Delaunay(points).find_simplex(target[None])[0] >= 0)
    except (QhullError, ValueError):
        return None
