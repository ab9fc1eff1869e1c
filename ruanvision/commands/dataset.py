"""``ruanvision dataset`` and ``ruanvision reach``: the validation table, the matrix, the inverse."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from .. import dataset as ds
from ..campaign import folder
from ..campaign.journal import JOURNAL_NAME
from ..errors import CampaignError, DatasetError
from . import stop_on_sigterm


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "dataset", help="build dataset.csv and matrix.csv from a campaign",
        description="Build the validation dataset (dataset.csv: per configuration the median marker "
                    "poses, their spread, the PCC arcs fitted per segment, displacements from rest), "
                    "the pose-to-springs matrix (matrix.csv) and the list of failed steps "
                    "(failed.csv) from a campaign folder's journal, and COLUMNS.md beside them: every "
                    "column with its unit and meaning. A campaign writes them when it ends; run it again "
                    "for other formats, or after a resume. Each file is written beside the old one and "
                    "swapped in whole. Writing into a campaign folder takes its lock (one writer per "
                    "folder): a folder a campaign is running in is refused, naming that run's PID. "
                    "--describe prints what every column means.")
    p.add_argument("folder", type=Path, metavar="DIR", nargs="?",
                   help="campaign folder (optional with --describe)")
    p.add_argument("--format", default="csv", metavar="LIST",
                   help=f"comma-separated formats among {', '.join(ds.FORMATS)} "
                        "(xlsx needs the excel extra)")
    p.add_argument("--out", type=Path, metavar="DIR", help="write there instead of the campaign folder")
    p.add_argument("--describe", action="store_true",
                   help="print every column with its unit and meaning (of DIR's dataset, with its "
                        "marker and spring names; without DIR, every kind of column) and write nothing")
    p.add_argument("--json", action="store_true", help="print a summary as JSON")
    p.set_defaults(func=run_dataset, parser=p)

    r = sub.add_parser(
        "reach", help="which springs bring the end effector to a point (--go: drive it there)",
        description="Find the measured configuration whose end effector is nearest the target "
                    "(position, and orientation when --tilt is given), with the next best few, and "
                    "warn when the target lies outside the measured workspace (its convex hull). "
                    "With --go and a learned model (ruanvision model fit): pick duties from the "
                    "model, drive the robot, measure with the cameras, correct and repeat until "
                    "within --tolerance-mm, at most --max-iterations times, or say why it stopped; "
                    "every iteration is a campaign step in the --out folder, and the springs end off.")
    r.add_argument("--matrix", type=Path, metavar="M",
                   help="matrix.csv, or a campaign folder holding one (the nearest configuration)")
    r.add_argument("x", type=float, help="target x (mm, rig world frame)")
    r.add_argument("y", type=float, help="target y (mm)")
    r.add_argument("z", type=float, help="target z (mm, down from the base)")
    r.add_argument("--tilt", type=float, metavar="DEG", help="wanted tilt of the end effector's axis")
    r.add_argument("--direction", type=float, metavar="DEG",
                   help="wanted bending direction (needs --tilt)")
    r.add_argument("--mm-per-deg", type=float, default=1.0,
                   help="weight of orientation: degrees of error that cost as much as 1 mm")
    r.add_argument("--top", type=int, default=3, help="how many runners-up to show")
    r.add_argument("--json", action="store_true", help="print the answer as JSON")
    g = r.add_argument_group("closed loop (--go)")
    g.add_argument("--go", action="store_true",
                   help="drive the robot there, closed by the cameras (needs --model)")
    g.add_argument("--model", type=Path, metavar="JSON", help="the learned model (ruanvision model fit)")
    g.add_argument("--tolerance-mm", type=float, default=1.0, help="close enough: the end effector's "
                   "measured distance from the target")
    g.add_argument("--max-iterations", type=int, default=10, metavar="N",
                   help="iterations (each a measured step) before giving up")
    g.add_argument("--out", type=Path, metavar="DIR",
                   help="the folder of the iterations (default: recordings/reach-<date>-<time>)")
    g.add_argument("--port", help="SMA driver: 'sim', a serial device or a pyserial URL (default: the "
                   "model's rig's [driver] port)")
    g.add_argument("--camera-device", action="append", default=[], metavar="NAME=DEV",
                   help="use a capture device for camera NAME; give one per camera")
    g.add_argument("--speed", type=float, help="simulated rig only: times faster than real time "
                   "(default: the rig's [campaign] sim_speed)")
    r.set_defaults(func=run_reach, parser=r)


def run_dataset(args: argparse.Namespace) -> int:
    if args.describe:
        return _describe(args)
    if args.folder is None:
        args.parser.error("give the campaign folder DIR (or --describe)")
    formats = [f.strip() for f in args.format.split(",") if f.strip()]
    out = args.out or args.folder
    if not args.folder.is_dir():
        data = ds.build_from_folder(args.folder)  # says what is wrong with it
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DatasetError(f"{out}: cannot create folder: {exc.strerror}") from exc
    with contextlib.ExitStack() as stack:
        if out.resolve() == args.folder.resolve() or (out / JOURNAL_NAME).exists():
            # Writing into a campaign folder: one writer at a time (a running campaign included).
            try:
                stack.enter_context(folder.lock(out, "dataset"))
            except CampaignError as exc:
                raise DatasetError(str(exc)) from exc
        data = ds.build_from_folder(args.folder)
        files = ds.write(data, out, formats)
    counts = data.table["status"].value_counts().to_dict()
    if args.json:
        print(json.dumps({"files": [str(f) for f in files], "configurations": len(data.table),
                          "status": counts, "failed_steps": len(data.failed),
                          "end_effector": data.end_effector}))
        return 0
    print(f"{args.folder}: {len(data.table)} configuration(s) "
          f"({', '.join(f'{v} {k}' for k, v in counts.items())}), "
          f"{len(data.failed)} failed step(s); end effector = marker {data.end_effector}")
    for f in files:
        print(f"  wrote {f}")
    return 0


def _describe(args: argparse.Namespace) -> int:
    for flag, given in (("--out", args.out is not None), ("--format", args.format != "csv")):
        if given:
            args.parser.error(f"--describe writes nothing: {flag} does not go with it")
    if args.folder is None:
        if args.json:
            print(json.dumps({file: [{"pattern": c.pattern, "unit": c.unit, "meaning": c.meaning}
                                     for c in kinds] for file, kinds in ds.COLUMNS.items()}))
        else:
            print(ds.columns_patterns())
        return 0
    data = ds.build_from_folder(args.folder)
    if args.json:
        print(json.dumps([{"file": d.file, "column": d.name, "unit": d.unit, "meaning": d.meaning}
                          for d in ds.describe(data)]))
    else:
        print(ds.columns_markdown(data))
    return 0


def run_reach(args: argparse.Namespace) -> int:
    if args.direction is not None and args.tilt is None:
        args.parser.error("--direction needs --tilt")
    if args.top < 0:
        args.parser.error("--top must not be negative")
    if args.go:
        return run_reach_go(args)
    if args.matrix is None:
        args.parser.error("give --matrix (the nearest measured configuration), or --go with --model")
    matrix = ds.load_matrix(args.matrix)
    answer = ds.reach(matrix, (args.x, args.y, args.z), tilt_deg=args.tilt,
                      direction_deg=args.direction, mm_per_deg=args.mm_per_deg, top=args.top)
    if args.json:
        print(json.dumps(answer.to_dict()))
        return 0
    b = answer.best
    kind = "point" if "@" in b.config else "configuration"
    print(f"target ({args.x:g}, {args.y:g}, {args.z:g}) mm: {kind} {b.config} "
          f"(springs {b.springs}) reaches ({b.position_mm[0]:.1f}, {b.position_mm[1]:.1f}, "
          f"{b.position_mm[2]:.1f}) mm, {b.distance_mm:.1f} mm away"
          + (f", {b.angle_deg:.1f} deg off" if b.angle_deg is not None else ""))
    for c in answer.others:
        print(f"  next: {c.config:8s} springs {c.springs:10s} {c.distance_mm:6.1f} mm"
              + (f" {c.angle_deg:5.1f} deg" if c.angle_deg is not None else ""))
    if answer.inside_hull is False:
        print("warning: the target lies outside the measured workspace (the convex hull of the "
              "measured end-effector positions): no configuration is known to reach it")
    return 0


def run_reach_go(args: argparse.Namespace) -> int:
    """``reach --go``: the closed loop on the rig (see :mod:`ruanvision.reach`)."""
    from .. import devices
    from ..campaign.runner import Terminated
    from ..model import LearnedModel
    from ..reach import go
    from . import device_spec, parse_assignments

    if args.model is None:
        args.parser.error("--go needs --model (a learned model: ruanvision model fit)")
    if args.matrix is not None:
        args.parser.error("--go drives from --model; --matrix is for the nearest configuration")
    if not args.tolerance_mm > 0:
        args.parser.error(f"--tolerance-mm must be positive, got {args.tolerance_mm!r}")
    if args.max_iterations < 1:
        args.parser.error(f"--max-iterations must be at least 1, got {args.max_iterations}")
    model = LearnedModel.load(args.model)
    rig = model.rig
    folder = args.out
    if folder is None:
        from datetime import datetime

        folder = Path("recordings") / f"reach-{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    capture = {k: device_spec(v) for k, v in
               parse_assignments(args.camera_device, "--camera-device").items()}
    hardware = devices.open_campaign_hardware(rig, port=args.port or rig.driver.port,
                                              capture_devices=capture, speed=args.speed)
    def progress(it: object) -> None:
        if not args.json:
            from ..reach import Iteration

            assert isinstance(it, Iteration)
            m = it.measured_mm
            where = f"({m[0]:.2f}, {m[1]:.2f}, {m[2]:.2f})" if m else "not found"
            print(f"  iteration {it.index}: {it.point:24s} measured {where} mm, miss {it.miss_mm:.2f} mm")

    try:
        with stop_on_sigterm(Terminated):
            result = go(model, hardware, folder, (args.x, args.y, args.z), tilt_deg=args.tilt,
                        direction_deg=args.direction, mm_per_deg=args.mm_per_deg,
                        tolerance_mm=args.tolerance_mm, max_iterations=args.max_iterations,
                        progress=progress)
    except (KeyboardInterrupt, Terminated) as exc:
        print(f"ruanvision: reach stopped ({'SIGTERM' if isinstance(exc, Terminated) else 'Ctrl-C'}); "
              f"springs are off; the iterations so far are in {folder}", file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130
    if args.json:
        print(json.dumps(result.to_dict()))
    elif result.reached:
        print(f"reached ({args.x:g}, {args.y:g}, {args.z:g}) mm within {result.miss_mm:.2f} mm in "
              f"{len(result.iterations)} iteration(s); springs off; recorded in {folder}")
    else:
        print(f"not reached: {result.stopped}; springs off; recorded in {folder}")
    return 0 if result.reached else 1
