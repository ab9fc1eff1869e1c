"""``ruanvision sim``: the simulated rig: its workspace and what its cameras see."""

from __future__ import annotations

import argparse
import json

import pandas as pd

from ..rig import resolve_rig
from ..sim.workspace import PAPER_WORKSPACE, paper_comparison, sweep
from . import add_rig_argument, sim_render


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the simulated rig: workspace sweep, rendered camera views",
                       description="The simulated Ruǎn and its cameras.")
    ss = p.add_subparsers(title="actions", metavar="ACTION", required=True)
    w = ss.add_parser(
        "workspace", help="settle every configuration and tabulate the ranges",
        description="Settle all 7**n configurations of the simulated robot (returning to rest "
                    "between them) and print, per marker, segment end and tip, the range of "
                    "x, y, z and tilt. On a two-segment rig also compares with the paper's measured "
                    "workspace, each figure's distance from the paper's in per cent.")
    add_rig_argument(w)
    w.add_argument("--json", action="store_true", help="print the ranges as JSON")
    w.add_argument("--csv", metavar="PATH", help="also write every configuration's poses")
    w.set_defaults(func=run_workspace)
    sim_render.register(ss)


def run_workspace(args: argparse.Namespace) -> int:
    rig = resolve_rig(args.rig)
    ws = sweep(rig)
    ranges = ws.ranges()
    if args.csv:
        ws.table.to_csv(args.csv, index=False, float_format="%.3f")
    if args.json:
        out = {"rig": rig.name, "points": json.loads(ranges.to_json(orient="index"))}
        if rig.robot.n_segments == 2:
            out["paper"] = {k: paper_comparison(ws)[k] for k in PAPER_WORKSPACE}
        print(json.dumps(out))
        return 0
    print(f"{rig.name}: {ws.table['config'].nunique()} configurations, settled poses (mm, deg)")
    with pd.option_context("display.width", 120, "display.float_format", "{:8.1f}".format):
        print(ranges.rename_axis(None).to_string())
    if rig.robot.n_segments == 2:
        print("\nagainst the paper's measured workspace:")
        for key, value in paper_comparison(ws).items():
            paper = PAPER_WORKSPACE[key]
            if isinstance(paper, tuple):
                inside = "inside" if paper[0] <= value <= paper[1] else "outside"
                print(f"  {key:24s} {value:8.1f}   paper {paper[0]:g} to {paper[1]:g}  ({inside})")
            else:
                print(f"  {key:24s} {value:8.1f}   paper {paper:<4g}  "
                      f"{100 * (value - paper) / abs(paper):+5.1f} %")
    return 0
