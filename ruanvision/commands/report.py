"""``ruanvision report``: measured versus predicted workspace."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ..rig import Rig, resolve_rig
from ..workspaces import campaign_rig, load_poses
from . import add_rig_argument


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report", help="compare a measured workspace with a predicted one",
        description="Compare a measured workspace with a predicted one, configuration by "
                    "configuration: the paper's range tables (per marker and axis: min, max and "
                    "travel, measured, predicted and their difference), position and tilt errors "
                    "(RMS, median, max), hull volume ratio, centroid offset and asymmetry, plots "
                    "(x-y, x-z, y-z planes; per-configuration errors), as report.md, a "
                    "self-contained report.html, CSV tables, summary.json and a Rerun recording "
                    "(report.rrd) in the --out folder.",
        epilog="MEASURED and PREDICTED: a dataset.csv, a `ruanvision predict` output, an external "
               "prediction in the import form (see `ruanvision predict --help`), or a campaign "
               "folder (its dataset.csv, or the dataset built from its journal when there is none "
               "or the journal is newer). The rig (marker names, end effector = the most distal "
               "marker): --rig, else the rig recorded in MEASURED's campaign journal, else the "
               "shipped default.")
    p.add_argument("measured", type=Path, metavar="MEASURED", help="the measured workspace")
    p.add_argument("predicted", type=Path, metavar="PREDICTED", help="the predicted workspace")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the report")
    add_rig_argument(p)
    p.add_argument("--title", default="Measured versus predicted workspace", help="the report's title")
    p.add_argument("--figure-format", default="png", metavar="LIST",
                   help="the figures' formats, comma-separated, of png, svg and pdf (svg and pdf keep "
                        "text as text, for a paper); report.md and report.html show the PNG, else the SVG")
    p.add_argument("--dpi", type=float, default=150.0, metavar="N",
                   help="resolution of the PNG figures, dots per inch (the figures are 13 inches wide)")
    p.add_argument("--no-recording", action="store_true",
                   help="do not write report.rrd (needed with RERUN=off in the environment)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run_report, parser=p)


def _rig_for(args: argparse.Namespace) -> Rig:
    if args.rig is None:
        own = campaign_rig(args.measured)
        if own is not None:
            return own
    return resolve_rig(args.rig)


def _hysteresis_of(measured: Path) -> tuple[Any, Any] | None:
    """The measured campaign's hysteresis tables (a folder's journal, or the CSVs beside a
    dataset.csv), when it measured points from two sides."""
    import pandas as pd

    from .. import dataset
    from ..hysteresis import HYSTERESIS_NAME, LOOPS_NAME

    folder = measured if measured.is_dir() else measured.parent
    if measured.is_dir() and (folder / "journal.jsonl").is_file():
        data = dataset.build_from_folder(folder)
        return (data.hysteresis, data.loops) if len(data.hysteresis) else None
    if (folder / HYSTERESIS_NAME).is_file():
        loops = folder / LOOPS_NAME
        return (pd.read_csv(folder / HYSTERESIS_NAME),
                pd.read_csv(loops) if loops.is_file() else pd.DataFrame())
    return None


def run_report(args: argparse.Namespace) -> int:
    from ..errors import DatasetError
    from ..report import make_report  # matplotlib: only when a report is made
    from ..report.plots import check_formats
    from . import require_recording

    try:
        formats = check_formats(args.figure_format.split(","))
    except DatasetError as exc:
        args.parser.error(f"--figure-format: {exc}")
    if not 20 <= args.dpi <= 1200:
        args.parser.error(f"--dpi must be 20 to 1200, got {args.dpi:g}")
    if not args.no_recording:
        require_recording(f"{args.out / 'report.rrd'}", fix=", or pass --no-recording,")
    rig = _rig_for(args)
    measured = load_poses(args.measured, rig)
    predicted = load_poses(args.predicted, rig)
    report = make_report(measured, predicted, args.out, rig, title=args.title,
                         recording=not args.no_recording, figure_formats=formats, dpi=args.dpi,
                         hysteresis=_hysteresis_of(args.measured))
    c = report.comparison
    for note in c.notes:
        print(f"note: {note}", file=sys.stderr)
    if args.json:
        print(json.dumps(report.summary))
        return 0
    ee = c.end_effector
    e, t = c.error(ee), c.error(ee, "tilt_error_deg")
    x = c.range_row(ee, "x")
    print(f"{len(c.configs)} configurations compared ({measured.source} vs {predicted.source}); "
          f"end effector {ee}:")
    print(f"  position error RMS {e['rms']:.2f} mm, median {e['median']:.2f} mm, "
          f"max {e['max']:.2f} mm ({e['worst_config']})")
    if t["n"]:
        print(f"  tilt error RMS {t['rms']:.2f} deg, median {t['median']:.2f} deg, max {t['max']:.2f} deg")
    print(f"  x travel measured {x['measured_travel']:.2f} mm, predicted {x['predicted_travel']:.2f} mm")
    if c.not_predicted:
        print(f"  {len(c.not_predicted)} measured configuration(s) not predicted")
    if c.not_measured:
        print(f"  {len(c.not_measured)} predicted configuration(s) not measured")
    print(f"  wrote {args.out / 'report.md'}, report.html and {len(report.files) - 2} more files")
    return 0
