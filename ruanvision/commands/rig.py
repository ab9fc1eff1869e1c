"""``ruanvision rig``: check a rig file, list the optional tables' keys."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ..rig import resolve_rig, resolve_rig_path
from ..settings import CampaignSettings, DriverSettings, ModelSettings, SimSettings, TrackerSettings
from ..tables import describe_section
from . import add_rig_argument


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="check a rig file; list the optional keys",
                       description="Check a rig file and summarise it, or list every "
                                   "optional key of the rig file with its default.")
    rs = p.add_subparsers(title="actions", metavar="ACTION", required=True)
    c = rs.add_parser(
        "check", help="validate a rig file, judge it as a whole and summarise it",
        description="Validate a rig file (every key, type, shape and limit; camera and marker "
                    "names of letters, digits, '_' and '-'; every mistake names the file and the "
                    "key, such as rig.toml: cameras.side.K: expected 3x3 numbers), then judge it as "
                    "a whole. Errors, where the rig cannot work: marker colours the tracker cannot "
                    "find or tell apart, two cameras at one place, a camera that does not see the "
                    "robot at rest, a lens distortion that folds within the image. Warnings, where "
                    "it is suspicious: a camera that loses part of the robot's reachable envelope "
                    "(its segments bent to their largest bends), close marker hues, views at a "
                    "small angle, a principal point far from the centre, non-square pixels, a band "
                    "crossing its segment's end, and more. Each finding is one line on stderr "
                    "naming the file and key. Exit status 2 with any error (or, with --strict, any "
                    "warning), else 0. track and campaign refuse a rig with errors.")
    add_rig_argument(c)
    c.add_argument("--json", action="store_true",
                   help="print the summary, with the findings, as JSON")
    c.add_argument("--strict", action="store_true",
                   help="warnings count as errors (exit status 2)")
    c.set_defaults(func=run_check)
    k = rs.add_parser(
        "keys", help="list the optional tables' keys with their defaults and ranges",
        description="List every key of the optional tables of a rig file ([sim], [sim.render], "
                    "[driver], [campaign], [model], [tracker]) with its default, meaning and "
                    "allowed range; a rig file without these tables uses the defaults.")
    k.set_defaults(func=run_keys)


def run_check(args: argparse.Namespace) -> int:
    from ..rigcheck import judge

    path = resolve_rig_path(args.rig)
    rig = resolve_rig(args.rig)
    findings = judge(rig)
    errors = [f for f in findings if f.severity == "error"]
    warnings = [f for f in findings if f.severity == "warning"]
    for f in findings:
        print(f"ruanvision: {f.severity}: {f.line(rig.source)}", file=sys.stderr)
    failed = bool(errors) or (args.strict and bool(warnings))
    summary: dict[str, Any] = {
        "file": str(path), "name": rig.name, "segments": rig.robot.n_segments,
        "segment_lengths_mm": list(rig.robot.segment_lengths_mm),
        "markers": [m.name for m in rig.markers],
        "cameras": {c.name: list(c.size_px) for c in rig.cameras},
        "driver": rig.driver.port,
        "ok": not failed,
        "errors": [f.to_dict() for f in errors], "warnings": [f.to_dict() for f in warnings],
    }
    if args.json:
        print(json.dumps(summary))
        return 2 if failed else 0
    if failed:
        what = (f"{len(errors)} error(s)" if errors else
                f"{len(warnings)} warning(s), which --strict counts as errors")
        print(f"{path}: not usable: {what}")
        return 2
    note = f" ({len(warnings)} warning(s) above)" if warnings else ""
    print(f"{path}: ok{note}")
    print(f"  {rig.name}: {rig.robot.n_segments} segment(s) of "
          f"{', '.join(f'{v:g}' for v in rig.robot.segment_lengths_mm)} mm")
    print(f"  markers: {', '.join(summary['markers'])}")
    print("  cameras: " + ", ".join(f"{c.name} {c.size_px[0]}x{c.size_px[1]}"
                                    for c in rig.cameras))
    print(f"  driver: {rig.driver.port} at {rig.driver.baudrate} baud")
    return 0


def run_keys(args: argparse.Namespace) -> int:
    for cls, table in ((SimSettings, "sim"), (DriverSettings, "driver"),
                       (CampaignSettings, "campaign"), (ModelSettings, "model"),
                       (TrackerSettings, "tracker")):
        for line in describe_section(cls, table):
            print(line)
    return 0
