"""The validation dataset, the pose-to-springs matrix, and "which springs reach this point".

Built from a campaign's journal only (the record of truth), so a resumed
campaign gives the same dataset as an uninterrupted one with the same steps.

``dataset.csv``: one row per measured point (plan order): ``config`` (the
configuration's code), ``point`` (the code and the springs heated below full
power, ``0/AB@2A=50+2B=25``: a duty sweep measures a configuration at several
points; otherwise the same as ``config``), one 0/1 column per spring,
``duty_S`` per spring S (its heating power 0-1, 0 when off), then per marker
``M_x_mm, M_y_mm, M_z_mm`` (median over every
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

``hysteresis.csv`` and ``hysteresis_loops.csv`` (a hysteresis sweep: points
measured from two sides; :mod:`ruanvision.hysteresis`), when there are any.
Every column of these files is described, with its unit, in :data:`COLUMNS` (one
entry per kind of column); ``COLUMNS.md`` is written beside them and
``ruanvision dataset --describe`` prints the same. A new column needs its entry
there (a test fails for any column written without one).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .campaign.folder import staged
from .campaign.journal import JOURNAL_NAME, JournalContents, read_journal
from .campaign.plan import parse_point
from .configs import Configuration, spring_names
from .errors import CampaignError, DatasetError
from .geometry.pcc import PccRobot, SegmentArc, direction_deg, fit_arcs, tilt_deg
from .hysteresis import HYSTERESIS_NAME, LOOPS_NAME
from .rig import Rig, parse_rig

DATASET_NAME = "dataset.csv"
MATRIX_NAME = "matrix.csv"
FAILED_NAME = "failed.csv"
COLUMNS_NAME = "COLUMNS.md"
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


def duty_columns(springs: Sequence[str]) -> list[str]:
    """``duty_1A``...: each spring's heating power (0-1; 0 when off) at a point."""
    return [f"duty_{sp}" for sp in springs]


@dataclass(frozen=True)
class Dataset:
    rig: Rig
    table: pd.DataFrame  # dataset.csv
    matrix: pd.DataFrame  # matrix.csv
    failed: pd.DataFrame  # failed.csv
    end_effector: str  # the marker taken as the end effector
    hysteresis: pd.DataFrame = dataclasses.field(default_factory=pd.DataFrame)  # hysteresis.csv
    loops: pd.DataFrame = dataclasses.field(default_factory=pd.DataFrame)  # hysteresis_loops.csv


# -- what every column means ------------------------------------------------------

@dataclass(frozen=True)
class Column:
    """One kind of column: ``pattern`` and ``meaning`` may hold the placeholders
    ``{marker}`` (a marker's name), ``{spring}`` (``1A``...), ``{k}`` (a segment,
    1 at the base), ``{axis}`` (x, y or z) and ``{ee}`` (the end-effector marker)."""

    pattern: str
    unit: str  # "mm", "deg", "1/mm", "0/1", "0-1", "count", "unit vector" or "" (text)
    meaning: str


#: The frame and units every file shares (the report's Definitions say the same).
FRAME_NOTE = ("Positions and axes are in the rig's world frame: origin at the centre of the base "
              "disc's lower face, +z down the hanging robot's rest axis, x and y horizontal, "
              "right-handed; millimetres and degrees. An empty cell is a value that was not "
              "measured or is undefined.")

_POSE = "median over the frames of every repeat that succeeded (failed steps are left out)"
_PHI_EMPTY = "empty where the plane is undefined (rest, or a bend under 1 deg)"

#: Per file, every kind of column it holds, in the file's order.
COLUMNS: Mapping[str, tuple[Column, ...]] = {
    DATASET_NAME: (
        Column("config", "", "the configuration: per segment from the base, the springs heated "
               "(A, B, C; 0 for none), segments separated by '/', e.g. A/BC"),
        Column("point", "", "the point measured: the configuration and, for springs heated below "
               "full power (a duty sweep), their duties in per cent, e.g. 0/AB@2A=50+2B=75 (springs "
               "not listed heat at full power); the configuration itself when all are at full power"),
        Column("{spring}", "0/1", "1 when spring {spring} (segment, spring letter) is heated in "
               "this configuration"),
        Column("duty_{spring}", "0-1", "spring {spring}'s heating power at this point: its PWM duty "
               "(1 full power, 0 off)"),
        Column("{marker}_{axis}_mm", "mm", f"marker {{marker}}'s position, {{axis}} coordinate: {_POSE}"),
        Column("{marker}_axis_{axis}", "unit vector", "{axis} component of marker {marker}'s axis "
               "(the backbone's tangent at the band, pointing away from the base): the median of "
               "the frames' axes, normalised"),
        Column("{marker}_tilt_deg", "deg", "angle between marker {marker}'s median axis and +z "
               "(its direction at rest)"),
        Column("{marker}_direction_deg", "deg", "bending direction of marker {marker}'s median axis: "
               "atan2(axis_y, axis_x), from +x toward +y"),
        Column("{marker}_{axis}_std_mm", "mm", "standard deviation of marker {marker}'s {axis} "
               "coordinate over the frames of the repeats that succeeded (0 for a single frame)"),
        Column("{marker}_spread_mm", "mm", "RMS distance of marker {marker}'s frames from its "
               "median position"),
        Column("{marker}_repeat_std_mm", "mm", "repeatability: RMS distance of the repeats' median "
               "positions of marker {marker} from their mean (empty with fewer than two repeats)"),
        Column("{marker}_n", "count", "frames marker {marker}'s medians are taken over"),
        Column("{marker}_{axis}_sigma_mm", "mm", "the tracker's 1-sigma uncertainty of one frame's "
               "{axis} coordinate of marker {marker}, RMS over those frames (the error bar of a "
               "position: a still pose's frames share their systematic errors, so it is not divided "
               "down by their number); empty where the journal has none (older campaigns)"),
        Column("{marker}_axis_sigma_deg", "deg", "the tracker's 1-sigma uncertainty of marker "
               "{marker}'s axis direction in one frame, RMS over those frames"),
        Column("{marker}_radius_mm", "mm", "the radius of marker {marker}'s band the tracker fitted "
               "or held (measured at the rest pose and held for the run), median over those frames"),
        Column("s{k}_kappa_per_mm", "1/mm", "segment {k}'s curvature, of the piecewise-constant-"
               "curvature (PCC) arc fitted to the median markers"),
        Column("s{k}_phi_deg", "deg", "segment {k}'s bending plane, about its base frame's z from x "
               f"toward y (PCC; a segment's base frame is the previous one's tip frame); {_PHI_EMPTY}"),
        Column("s{k}_s_mm", "mm", "segment {k}'s arc length (PCC)"),
        Column("s{k}_sin_phi", "", f"sin of s{{k}}_phi_deg; {_PHI_EMPTY}"),
        Column("s{k}_cos_phi", "", f"cos of s{{k}}_phi_deg; {_PHI_EMPTY}"),
        Column("s{k}_bend_deg", "deg", "angle segment {k} turns through: kappa x s"),
        Column("s{k}_phi_defined", "0/1", "1 when segment {k}'s bending plane is defined (its bend is "
               "at least 1 deg)"),
        Column("status", "", "ok (every step of the configuration measured), partial (some repeats "
               "failed), failed (none good) or not measured"),
        Column("steps", "count", "steps of the plan that measured this configuration (its repeats)"),
        Column("failed_steps", "count", "those of them that failed (see failed.csv)"),
        Column("{marker}_d{axis}_mm", "mm", "displacement of marker {marker} from its position in the "
               "rest configuration (all springs off), {axis} coordinate; empty when rest was not measured"),
    ),
    MATRIX_NAME: (
        Column("config", "", "the configuration, as in dataset.csv"),
        Column("point", "", "the point (configuration and duties), as in dataset.csv"),
        Column("springs", "", "the springs to heat to reach this pose, e.g. '1A 2B' ('-' for none)"),
        Column("ee_{axis}_mm", "mm", "the end effector's position (marker {ee}, the most distal), "
               "{axis} coordinate: as {ee}_{axis}_mm in dataset.csv"),
        Column("ee_tilt_deg", "deg", "the end effector's tilt: angle between its axis and +z"),
        Column("ee_direction_deg", "deg", "the end effector's bending direction, atan2(axis_y, axis_x)"),
        Column("{spring}", "0/1", "1 when spring {spring} is heated"),
        Column("duty_{spring}", "0-1", "the duty to heat spring {spring} at (1 full power, 0 off)"),
        Column("status", "", "as in dataset.csv: ok, partial, failed or not measured"),
    ),
    FAILED_NAME: (
        Column("step", "count", "the step's index in the campaign's plan (0 first)"),
        Column("config", "", "the configuration it measured"),
        Column("repeat", "count", "which repeat of that configuration (1 first)"),
        Column("reason", "", "why it failed, as the journal says (markers not found and why, "
               "reprojection over the limit)"),
    ),
    HYSTERESIS_NAME: (
        Column("point", "", "the point measured from two sides (configuration and duties, as in "
               "dataset.csv)"),
        Column("config", "", "its configuration"),
        Column("from_a", "", "where the first approach came from: rest, or the point of the held "
               "step before it"),
        Column("from_b", "", "where the second approach came from"),
        Column("kind", "", "unloading (b came down from the same springs at a higher duty) or "
               "sequence (b came from another configuration)"),
        Column("n_a", "count", "steps that measured the point from a (their median poses are used)"),
        Column("n_b", "count", "steps that measured the point from b"),
        Column("{marker}_d{axis}_mm", "mm", "difference b - a of marker {marker}'s median position, "
               "{axis} coordinate"),
        Column("{marker}_d_mm", "mm", "length of that difference: how far apart the two approaches "
               "left marker {marker}"),
        Column("{marker}_dtilt_deg", "deg", "difference b - a of marker {marker}'s tilt"),
        Column("{marker}_dangle_deg", "deg", "angle between marker {marker}'s axes from a and from b"),
    ),
    LOOPS_NAME: (
        Column("spring", "", "the spring heated alone, e.g. 1A"),
        Column("duty", "0-1", "its duty at this level"),
        Column("branch", "", "loading (the level reached from rest) or unloading (coming down from a "
               "higher duty)"),
        Column("point", "", "the point measured (configuration and duty)"),
        Column("from", "", "where the step came from: rest, or the held point before it"),
        Column("n", "count", "steps measured at this level and branch (their median poses are used)"),
        Column("{marker}_{axis}_mm", "mm", "marker {marker}'s median position, {axis} coordinate"),
        Column("{marker}_tilt_deg", "deg", "marker {marker}'s tilt: angle between its axis and +z"),
    ),
}


def _column_regex(pattern: str, values: Mapping[str, Sequence[str]]) -> re.Pattern[str]:
    parts = re.split(r"\{(\w+)\}", pattern)
    out = []
    for i, part in enumerate(parts):
        if i % 2 == 0:
            out.append(re.escape(part))
        else:
            names = sorted(values[part], key=len, reverse=True)
            out.append(f"(?P<{part}>{'|'.join(map(re.escape, names))})")
    return re.compile("".join(out))


@dataclass(frozen=True)
class ColumnDescription:
    """One column of a written file, described."""

    file: str
    name: str
    unit: str
    meaning: str
    kind: str  # the :class:`Column` pattern it is an instance of


def describe_columns(file: str, columns: Sequence[str],
                     rig: Rig) -> tuple[list[ColumnDescription], list[str]]:
    """The descriptions of ``columns`` of ``file`` (a key of :data:`COLUMNS`) for ``rig``'s markers,
    springs and segments, and the columns no entry describes."""
    values: dict[str, Sequence[str]] = {
        "marker": rig.marker_names, "spring": spring_names(rig.robot.n_segments),
        "k": [str(k) for k in range(1, rig.robot.n_segments + 1)], "axis": AXES,
        "ee": (rig.end_effector,)}
    kinds = [(c, _column_regex(c.pattern, values)) for c in COLUMNS[file]]
    out: list[ColumnDescription] = []
    missing: list[str] = []
    for name in columns:
        for kind, regex in kinds:
            m = regex.fullmatch(name)
            if m is not None:
                meaning = kind.meaning.format(ee=rig.end_effector, **m.groupdict())
                out.append(ColumnDescription(file, name, kind.unit, meaning, kind.pattern))
                break
        else:
            missing.append(name)
    return out, missing


def dataset_files(ds: Dataset) -> dict[str, pd.DataFrame]:
    """The tables a dataset writes, by file name (the hysteresis tables when there are any)."""
    out = {DATASET_NAME: ds.table, MATRIX_NAME: ds.matrix, FAILED_NAME: ds.failed}
    if not ds.hysteresis.empty:
        out[HYSTERESIS_NAME] = ds.hysteresis
    if not ds.loops.empty:
        out[LOOPS_NAME] = ds.loops
    return out


def describe(ds: Dataset) -> list[ColumnDescription]:
    """Every column of the files the dataset writes, in file order, described (a
    column :data:`COLUMNS` lacks says so rather than hold the data back: the tests keep
    that from happening)."""
    out: list[ColumnDescription] = []
    for file, table in dataset_files(ds).items():
        described, _ = describe_columns(file, list(table.columns), ds.rig)
        by_name = {d.name: d for d in described}
        out += [by_name.get(c) or ColumnDescription(file, c, "?", "(no description)", "")
                for c in table.columns]
    return out


_FILE_ROWS = {DATASET_NAME: "one row per configuration, in plan order",
              MATRIX_NAME: "per configuration, the end effector's pose and the springs that reach it",
              FAILED_NAME: "one row per failed step",
              HYSTERESIS_NAME: "one row per point measured from two sides and pair of approaches",
              LOOPS_NAME: "per spring heated alone, one row per duty level and branch"}


def _md(text: str) -> str:
    return text.replace("|", "\\|")


def columns_markdown(ds: Dataset) -> str:
    """``COLUMNS.md``: every column of the files written with its unit and meaning."""
    rig = ds.rig
    lines = ["# The dataset's columns", "",
             f"Rig {rig.name}: markers {', '.join(rig.marker_names)} (end effector {ds.end_effector}), "
             f"springs {', '.join(spring_names(rig.robot.n_segments))}. {FRAME_NOTE}", ""]
    by_file: dict[str, list[ColumnDescription]] = {}
    for d in describe(ds):
        by_file.setdefault(d.file, []).append(d)
    for file, rows in by_file.items():
        lines += [f"## {file}: {_FILE_ROWS[file]}", "", "| column | unit | meaning |", "|:---|:---|:---|"]
        lines += [f"| `{d.name}` | {_md(d.unit)} | {_md(d.meaning)} |" for d in rows]
        lines.append("")
    return "\n".join(lines)


def columns_patterns() -> str:
    """Every kind of column of the files, with its placeholders: the dataset's columns
    without a campaign to name them."""
    lines = ["Columns of the files `ruanvision dataset` writes (and COLUMNS.md beside them, with "
             "the campaign's own names). {marker}: a marker's name; {spring}: 1A, 1B, ... (segment "
             "from the base, spring letter); {k}: a segment, 1 at the base; {axis}: x, y or z; "
             "{ee}: the end-effector marker (the most distal).", "", FRAME_NOTE]
    for file, kinds in COLUMNS.items():
        lines += ["", f"{file}: {_FILE_ROWS[file]}"]
        width = max(len(c.pattern) for c in kinds)
        unit_w = max(len(c.unit) for c in kinds)
        lines += [f"  {c.pattern:{width}s}  {c.unit:{unit_w}s}  {c.meaning}" for c in kinds]
    return "\n".join(lines)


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
    from . import hysteresis

    try:
        rig = parse_rig(h["rig_text"], f"{where} (its copy of {h['rig_file']})")
        plan_codes = [d.get("point", d["config"]) for d in h["plan"]]
    except KeyError as exc:
        raise DatasetError(f"{where}: the campaign record lacks {exc}") from None
    n = rig.robot.n_segments
    names = list(rig.marker_names)
    springs = spring_names(n)
    order = list(dict.fromkeys(plan_codes))  # points in plan order, once each
    by_point: dict[str, list[dict[str, Any]]] = {c: [] for c in order}
    for step in sorted(contents.steps, key=lambda s: int(s["index"])):
        by_point.setdefault(hysteresis.step_point(step, n), []).append(step)
    pcc = PccRobot.from_rig(rig)
    rows = []
    failed_rows = []
    for point in by_point:
        config, duty = parse_point(point, n)
        code = config.code
        steps = by_point[point]
        good = [s for s in steps if s["status"] == "ok"]
        bad = [s for s in steps if s["status"] != "ok"]
        for s in bad:
            failed_rows.append({"step": s["index"], "config": code, "repeat": s["repeat"],
                                "reason": s.get("reason", "")})
        row: dict[str, Any] = {"config": code, "point": point}
        row.update({sp: v for sp, v in zip(springs, config.spring_vector(), strict=True)})
        row.update({col: duty.get(sp, 0.0) for sp, col in zip(springs, duty_columns(springs),
                                                               strict=True)})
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
        "point": table["point"],
        "springs": [" ".join(Configuration.parse(c, n).springs) or "-" for c in table["config"]],
        **{f"ee_{a}_mm": table[col] for a, col in zip(AXES, position_columns(ee), strict=True)},
        "ee_tilt_deg": table[f"{ee}_tilt_deg"],
        "ee_direction_deg": table[f"{ee}_direction_deg"],
        **{sp: table[sp] for sp in springs},
        **{col: table[col] for col in duty_columns(springs)},
        "status": table["status"],
    })
    failed = pd.DataFrame(failed_rows, columns=["step", "config", "repeat", "reason"])
    return Dataset(rig, table, matrix, failed, ee, hysteresis.hysteresis_table(contents, names, n),
                   hysteresis.loops_table(contents, names, n))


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
    rest_row = table[table["config"] == Configuration.rest(n_segments).code][:1]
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
    if not ds.hysteresis.empty:
        tables["hysteresis"] = ds.hysteresis
    if not ds.loops.empty:
        tables["hysteresis_loops"] = ds.loops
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
        p = folder / COLUMNS_NAME
        with staged(p) as new:
            new.write_text(columns_markdown(ds), encoding="utf-8")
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
            str(r["point"]) if "point" in r.index else str(r["config"]), str(r["springs"]),
            (float(P[i, 0]), float(P[i, 1]), float(P[i, 2])),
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
