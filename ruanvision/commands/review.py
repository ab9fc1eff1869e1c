"""``ruanvision review`` and ``ruanvision reprocess``: looking at a campaign long after the run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import CampaignError, CampaignExists, ViewerError
from . import Stopped, rig_argument, stop_on_sigterm


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 1600x900, got {text!r}") from None
    if not (320 <= w <= 7680 and 240 <= h <= 4320):
        raise argparse.ArgumentTypeError(f"{text!r}: between 320x240 and 7680x4320, please")
    return w, h


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "review", help="open, summarise or screenshot a campaign recording (.rrd)",
        description="Review a campaign's recording (its campaign.rrd) with the layout it was recorded "
                    "with: in the Rerun viewer (default), in a browser (--web), as a summary per step "
                    "(--summary), or as a picture of a step (--screenshot). A recording cut short by a "
                    "crash is repaired into a temporary copy first, with a note; one that Rerun's own "
                    "reader crashes on (checked with rerun rrd verify in a child process) is refused "
                    "with one line. The rerun tool is "
                    "always started with its usage analytics off and listens on 127.0.0.1 only.")
    p.add_argument("recording", type=Path, metavar="RECORDING.rrd", help="the recording to review")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--summary", action="store_true",
                      help="print per step the configuration, markers found, positions, tilts, "
                           "reprojection errors and failures (no viewer)")
    mode.add_argument("--web", action="store_true",
                      help="serve the web viewer on 127.0.0.1 and print the address to open; Ctrl-C stops it")
    mode.add_argument("--screenshot", type=Path, metavar="OUT.png",
                      help="render the layout at a step without a screen and save it as PNG")
    p.add_argument("--json", action="store_true", help="with --summary: print it as JSON")
    p.add_argument("--step", type=int, metavar="N",
                   help="with --screenshot: the step shown (default: the last)")
    p.add_argument("--size", type=_size, default="1600x900", metavar="WxH",
                   help="with --screenshot: the picture's size in pixels")
    p.add_argument("--timeout", type=float, default=90.0, metavar="S",
                   help="with --screenshot: give up after this many seconds")
    p.add_argument("--port", type=int, metavar="P",
                   help="the viewer's port on 127.0.0.1: the web page with --web, the viewer's "
                        "gRPC port otherwise (default: a free one)")
    p.add_argument("--grpc-port", type=int, metavar="G",
                   help="with --web: the port the page streams the recording from (default: a free one)")
    p.set_defaults(func=run_review, parser=p)

    r = sub.add_parser(
        "reprocess", help="track a recording's camera frames again with the current tracker",
        description="Run the current ring tracker on the camera frames kept in a campaign recording and "
                    "write a new campaign folder (journal with its rig copy, frames, campaign.rrd, "
                    "measurements.csv, dataset.csv, matrix.csv, failed.csv) without running the robot; "
                    "then print how the measurements changed per configuration. The campaign's plan and "
                    "settings come from the recording (or, for older recordings, the journal.jsonl "
                    "beside it). It refuses to run with RERUN=off in the environment, which would "
                    "leave the new folder without its campaign.rrd. A step whose frames in the "
                    "recording are not the ones its record committed (their SHA-256 differs), or "
                    "whose record is damaged, is skipped with the step, camera and frame named. The "
                    "new folder is locked while it is written. The frames are measured as the run "
                    "measured them: the ring radii its rest check measured are held (see "
                    "--fit-radii), and each camera's frames are taken for JPEG or lossless as the "
                    "run took the camera's own (the kept frames are JPEG whatever the camera gave).")
    r.add_argument("recording", type=Path, metavar="RECORDING.rrd", help="the recording to re-process")
    r.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="the new campaign folder (must not hold a campaign yet)")
    r.add_argument("--rig", metavar="RIG", type=rig_argument,
                   help="track with this rig file instead of the recording's copy (a recalibration); "
                        "it must name the same cameras and markers")
    r.add_argument("--fit-radii", action="store_true",
                   help="fit the ring radii in every frame instead of holding the run's rest-pose "
                        "values (every pose then has bands of its own)")
    r.add_argument("--json", action="store_true", help="print the result and the changes as JSON")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=run_reprocess, parser=r)


def _check(args: argparse.Namespace) -> None:
    parser = args.parser
    if args.json and not args.summary:
        parser.error("--json goes with --summary")
    if args.screenshot is None:
        for flag, value in (("--step", args.step), ("--size", args.size != (1600, 900) or None),
                            ("--timeout", args.timeout != 90.0 or None)):
            if value is not None:
                parser.error(f"{flag} goes with --screenshot")
    if args.grpc_port is not None and not args.web:
        parser.error("--grpc-port goes with --web")
    if args.port is not None and (args.summary or args.screenshot is not None):
        parser.error("--port goes with the viewer or --web")
    if args.step is not None and args.step < 0:
        parser.error(f"--step must not be negative, got {args.step}")
    if not args.timeout > 0:
        parser.error(f"--timeout must be positive, got {args.timeout!r}")


def run_review(args: argparse.Namespace) -> int:
    _check(args)
    from ..review.rrd import open_recording

    with open_recording(args.recording) as opened:
        if args.summary:
            from ..review.summary import format_text, summarize

            summary = summarize(opened)
            print(json.dumps(summary.to_dict()) if args.json else format_text(summary))
            return 0
        if opened.note:
            print(f"note: {opened.note}", file=sys.stderr)
        if args.screenshot is not None:
            from ..review.viewer import screenshot

            shot = screenshot(opened.path, args.screenshot, step=args.step, size=args.size,
                              timeout_s=args.timeout)
            print(f"wrote {shot.path} (step {shot.step}, {args.size[0]}x{args.size[1]}, "
                  f"{shot.seconds:.1f} s)")
            if not shot.settled:
                print("note: the view was still changing when the time ran out; try a larger --timeout",
                      file=sys.stderr)
            return 0
        return _serve(args, opened.path, str(opened.source))


def _serve(args: argparse.Namespace, path: Path, shown: str) -> int:
    from ..review.viewer import WebViewer, display_problem, open_native

    try:
        with stop_on_sigterm():
            if not args.web:
                if (problem := display_problem()) is not None:
                    raise ViewerError(f"{problem}: use --web to review it in a browser, or "
                                      "--screenshot OUT.png")
                return open_native(path, port=args.port)
            with WebViewer(path, port=args.port, grpc_port=args.grpc_port) as web:
                print(f"web viewer for {shown}: open {web.url}", flush=True)
                print("serving on 127.0.0.1 only; Ctrl-C stops it", file=sys.stderr, flush=True)
                web.wait()
    except (KeyboardInterrupt, Stopped):
        print("ruanvision: viewer stopped", file=sys.stderr)
    return 0


def _fmt(v: float | None, spec: str, width: int) -> str:
    return format(v, spec).rjust(width) if v is not None else "-".rjust(width)


def run_reprocess(args: argparse.Namespace) -> int:
    from ..review.reprocess import reprocess
    from ..review.rrd import open_recording
    from ..rig import resolve_rig
    from . import require_recording

    require_recording(f"{args.out / 'campaign.rrd'}, part of the new campaign's record,")
    rig = resolve_rig(args.rig) if args.rig else None
    with open_recording(args.recording) as opened:
        if opened.note:
            print(f"note: {opened.note}", file=sys.stderr)
        bar = None
        if not args.no_progress and sys.stderr.isatty():
            from tqdm import tqdm

            bar = tqdm(unit="step", file=sys.stderr, dynamic_ncols=True, desc="re-tracking")

        def progress(index: int, done: int, total: int) -> None:
            if bar is not None:
                bar.total = total
                bar.update(1)

        try:
            result = reprocess(opened, args.out, rig=rig, progress=progress, fit_radii=args.fit_radii)
        except CampaignExists as exc:
            raise CampaignError(f"{exc}: choose another --out") from None
        finally:
            if bar is not None:
                bar.close()
    if args.json:
        print(json.dumps(result.to_dict()))
        return 0
    counts = ", ".join(f"{v} {k}" for k, v in sorted(result.status_before.items())) or "none"
    now = ", ".join(f"{v} {k}" for k, v in sorted(result.status_after.items())) or "none"
    print(f"re-processed {result.source} with {result.tracker}: {result.steps} step(s) into {result.folder}")
    print(f"  campaign record from {result.campaign_from}")
    held = result.as_recorded.get("held_radii_mm")
    if held:
        radii = ", ".join(f"{k} {v[0]:.3f} mm" for k, v in held.items())
        print(f"  ring radii held at the run's rest pose's ({radii})")
    else:
        why = "--fit-radii" if args.fit_radii else "the run recorded none"
        print(f"  ring radii fitted per frame ({why})")
    flags = result.as_recorded.get("jpeg_frames")
    if flags:
        print("  frames measured as the run's cameras gave them: " + ", ".join(
            f"{k} {'JPEG' if v else 'lossless'}" for k, v in flags.items()))
    else:
        print("  frames taken for JPEG or lossless by their 8x8 blocks (the run recorded no rest "
              "check that says how its cameras' were): kept frames are JPEG, so a lossless "
              "camera's are measured as a webcam's")
    print(f"  steps before: {counts}; after: {now}")
    for step, why in result.skipped:
        print(f"  skipped step {step}: {why}")
    print(f"\n{'config':8s} {'marker':8s} {'found':>7} {'moved mm':>9} {'dx mm':>8} {'dy mm':>8} {'dz mm':>8}"
          f" {'tilt deg before -> after':>25}  status")
    for c in result.changes:
        for k, m in enumerate(c.markers):
            d = m.to_dict()["delta_mm"] or [None, None, None]
            status = f"{c.status_before} -> {c.status_after}" if k == 0 else ""
            tilt = f"{_fmt(m.tilt_before_deg, '.2f', 8)} -> {_fmt(m.tilt_after_deg, '.2f', 8)}"
            print(f"{c.config if k == 0 else '':8s} {m.marker:8s} {m.found_before:>3}->{m.found_after:<3}"
                  f"{_fmt(m.moved_mm, '.3f', 9)} {_fmt(d[0], '+.3f', 8)} {_fmt(d[1], '+.3f', 8)} "
                  f"{_fmt(d[2], '+.3f', 8)} {tilt:>25}  {status}")
    print("\nwrote:")
    for f in result.files:
        print(f"  {f}")
    return 0
