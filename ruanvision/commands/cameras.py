"""``ruanvision cameras``: the capture devices of this machine, and the rig's cameras live.

``list`` says which capture devices there are, by the names and paths
``--camera-device`` takes, with the resolutions and formats they accept.
``preview`` streams every camera of the rig to the Rerun viewer (or a browser,
or a file) with the tracked rings drawn over the images, their 3-D positions,
the rest-pose check against the rig and the detector's advice for rings it
cannot find, until Ctrl-C: for aiming and checking the cameras before a campaign.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from .. import devices
from ..errors import CameraStopped, ViewerError
from ..rig import Rig, resolve_rig
from . import (
    Stopped,
    add_rig_argument,
    camera_formats,
    device_spec,
    parse_assignments,
    require_recording,
    stop_on_sigterm,
)

EXIT_CAMERA_FAILED = 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "cameras", help="list the capture devices; preview the rig's cameras live",
        description="The cameras before a campaign: which capture devices this machine has "
                    "(list), and every camera of the rig live with its tracked rings, their 3-D "
                    "positions, the rest-pose check and the detector's advice (preview).")
    cs = p.add_subparsers(title="cameras commands", metavar="COMMAND", required=True)

    ls = cs.add_parser(
        "list", help="the capture devices, with their names, resolutions and formats",
        description="List the capture devices as V4L2 and OpenCV report them (on Linux from "
                    "/sys/class/video4linux; elsewhere OpenCV indices 0-7): the device to give "
                    "--camera-device, the driver's name for it, its resolution, pixel format and "
                    "rate as opened, and which common resolutions and formats it accepts. Says so "
                    "when there is none.")
    ls.add_argument("--no-probe", action="store_true",
                    help="only what each device reports as opened (asking for each resolution and "
                         "format takes a moment per device)")
    ls.add_argument("--json", action="store_true", help="print one JSON object")
    ls.set_defaults(func=run_list)

    pv = cs.add_parser(
        "preview", help="every camera of the rig live: rings, 3-D positions, rest check, advice",
        description="Stream every camera of the rig to the Rerun viewer (--web: a browser; --save: "
                    "a file) with the tracked rings drawn over the images (the detected rectangles "
                    "and the fitted band outlines), the rings' 3-D positions, the rest-pose check "
                    "against the rig (mm, deg) and, for a ring not found, the detector's reason and "
                    "exposure advice; what changes is also printed, a line each. Runs until Ctrl-C "
                    "(or --frames). A camera that delivers no frame for --timeout seconds is named "
                    "in a warning; one whose stream ends (a replay run out, a device unplugged) "
                    "stops the preview, named. The preview only watches: it never opens the driver.")
    add_rig_argument(pv)
    src = pv.add_argument_group("cameras (default: the simulated cameras, showing the simulated "
                                "robot at rest, when the rig's [driver] port is 'sim')")
    src.add_argument("--port", help="'sim' shows the simulated cameras (any other port: give the "
                     "cameras); the driver is never opened (default: the rig's [driver] port)")
    src.add_argument("--camera-device", action="append", default=[], metavar="NAME=DEV",
                     help="a capture device (index or path, see `cameras list`) for camera NAME; "
                          "one per camera")
    src.add_argument("--camera-format", action="append", default=[], metavar="NAME=FOURCC",
                     help="ask camera NAME's capture device for this pixel format (YUYV: uncompressed; "
                          "MJPG), as a campaign's --camera-format does, and refuse it if it gives another")
    src.add_argument("--replay", action="append", default=[], metavar="NAME=PATH",
                     help="replay a video or image folder as camera NAME; one per camera")
    src.add_argument("--loop", action="store_true", help="with --replay: start the replays over at "
                     "their end (else the preview stops there)")
    out = pv.add_argument_group("where it goes (default: the Rerun viewer window)")
    dest = out.add_mutually_exclusive_group()
    dest.add_argument("--web", action="store_true",
                      help="serve the web viewer on 127.0.0.1 and print the address to open")
    dest.add_argument("--save", type=Path, metavar="FILE.rrd",
                      help="write the stream to a recording instead of a viewer")
    out.add_argument("--viewer-port", type=int, metavar="P",
                     help="the viewer's port on 127.0.0.1: the web page with --web, the viewer's "
                          "gRPC port otherwise (default: a free one)")
    run = pv.add_argument_group("running")
    run.add_argument("--frames", type=int, metavar="N", help="stop after N sets of frames (for tests and CI)")
    run.add_argument("--fps", type=float, default=10.0, metavar="F",
                     help="at most F sets of frames a second (0: as fast as they come)")
    run.add_argument("--timeout", type=float, default=5.0, metavar="S",
                     help="warn, naming it, about a camera that delivers no frame for S seconds")
    pv.set_defaults(func=run_preview, parser=pv)


# -- list ---------------------------------------------------------------------------

def _size(s: tuple[int, int] | list[int]) -> str:
    return f"{s[0]}x{s[1]}"


def run_list(args: argparse.Namespace) -> int:
    from ..hardware.video_devices import list_devices

    found, where = list_devices(probe=not args.no_probe)
    if args.json:
        print(json.dumps({"devices": [d.to_dict() for d in found], "note": "" if found else where}))
        return 0
    if not found:
        print(f"no capture devices: {where}")
        return 0
    for d in found:
        name = f' "{d.name}"' if d.name else ""
        if not d.opened:
            print(f"{d.device}{name}: {d.note}")
            continue
        now = _size(d.size_px) if d.size_px else "?"
        rate = f" at {d.fps:g} fps" if d.fps else ""
        print(f"{d.device}{name}  ({d.backend}{', ' + d.bus if d.bus else ''})")
        print(f"  as opened: {now} {d.fourcc or '?'}{rate}")
        if not args.no_probe:
            print(f"  accepts:   {', '.join(map(_size, d.sizes_px)) or '-'}; "
                  f"formats {', '.join(d.formats) or '-'}")
        print(f"  use:       --camera-device NAME={d.device}")
    return 0


# -- preview ------------------------------------------------------------------------

def _check(args: argparse.Namespace) -> None:
    parser = args.parser
    if args.camera_device and args.replay:
        parser.error("--camera-device and --replay both choose the cameras: give one of them")
    if args.loop and not args.replay:
        parser.error("--loop goes with --replay")
    if args.camera_format and not args.camera_device:
        parser.error("--camera-format is asked of capture devices: it goes with --camera-device")
    if args.viewer_port is not None and args.save is not None:
        parser.error("--viewer-port goes with the viewer or --web, not --save")
    if args.frames is not None and args.frames < 1:
        parser.error(f"--frames must be at least 1, got {args.frames}")
    if not args.fps >= 0:
        parser.error(f"--fps must not be negative, got {args.fps!r}")
    if not args.timeout > 0:
        parser.error(f"--timeout must be positive, got {args.timeout!r}")


def _say(text: str, file: Any = None) -> None:
    print(text, file=file or sys.stdout, flush=True)


@contextlib.contextmanager
def _destination(args: argparse.Namespace, rig: Rig) -> Iterator[tuple[Any, Callable[[], bool], Any]]:
    """(recording stream, whether its viewer is still there, the viewer or None) for the flags."""
    from ..preview.recording import open_stream
    from ..review.viewer import ViewerWindow, WebViewer

    if args.save is not None:
        yield open_stream(rig, save=args.save), (lambda: True), None
        return
    if args.web:
        with WebViewer(None, port=args.viewer_port, port_flag="--viewer-port") as web:
            _say(f"web viewer: open {web.url}")
            _say("serving on 127.0.0.1 only; Ctrl-C stops it", sys.stderr)
            yield open_stream(rig, grpc_url=web.grpc_url), web.alive, web
        return
    try:
        window = ViewerWindow(port=args.viewer_port, port_flag="--viewer-port")
    except ViewerError as exc:
        raise ViewerError(f"{exc}: use --web to watch in a browser, or --save FILE.rrd") from None
    with window:
        yield open_stream(rig, grpc_url=window.grpc_url), window.alive, window


def run_preview(args: argparse.Namespace) -> int:
    _check(args)
    require_recording("the preview's stream (to the viewer, or the --save file)")
    from ..hardware.streams import StreamSet
    from ..preview.recording import PreviewRecording

    rig = resolve_rig(args.rig)
    capture = {k: device_spec(v) for k, v in parse_assignments(
        args.camera_device, "--camera-device", names=rig.camera_names, rig_name=rig.name).items()}
    replays = parse_assignments(args.replay, "--replay", value="PATH", names=rig.camera_names,
                                rig_name=rig.name)
    formats = camera_formats(args.camera_format, capture, rig.camera_names, rig.name)
    streams, what = devices.open_preview_streams(rig, port=args.port or rig.driver.port,
                                                 capture_devices=capture, replays=replays, loop=args.loop,
                                                 capture_formats=formats)
    cams = StreamSet(streams, stall_s=args.timeout)  # closes the streams, whatever happens next
    try:
        with stop_on_sigterm(), cams, _destination(args, rig) as (rec, viewer_alive, viewer):
            return _preview(args, rig, cams, what, PreviewRecording(rec, rig), viewer_alive, viewer)
    except (KeyboardInterrupt, Stopped):
        # Ctrl-C again while it was stopping: the with-blocks have closed everything.
        _say("ruanvision: preview stopped", sys.stderr)
        return 0


def _preview(args: argparse.Namespace, rig: Rig, cams: Any, what: str, recording: Any,
             viewer_alive: Callable[[], bool], viewer: Any) -> int:
    """The preview itself, once its cameras and its viewer (or file) are open; the exit status."""
    from ..preview import live

    status = 0

    def say(text: str) -> None:
        _say(text)
        recording.log_text(text)

    def stalled(names: tuple[str, ...], seconds: float) -> None:
        text = (f"camera {', '.join(map(repr, names))} has delivered no frame for {seconds:.1f} s "
                "(unplugged, covered, or still starting?)")
        _say(f"ruanvision: warning: {text}", sys.stderr)
        recording.log_text(text, level="WARN")

    cams.on_stall = stalled
    cams.on_resume = lambda names: say(f"camera {', '.join(map(repr, names))} delivers frames again")
    _say(f"preview of rig {rig.name}: {what}"
         + (f"; writing {args.save}" if args.save is not None else "") + "; Ctrl-C stops it")
    result = live.PreviewRun()
    ended = f"after {args.frames} set(s) of frames"
    try:
        live.run(rig, cams, [recording], max_frames=args.frames, fps=args.fps, say=say,
                 keep_going=viewer_alive, out=result)
        if not viewer_alive():
            ended = "the viewer was closed"
    except CameraStopped as exc:
        ended = str(exc)
        if not exc.finished:
            status = EXIT_CAMERA_FAILED
        recording.log_text(f"stopped: {exc}", level="INFO" if exc.finished else "ERROR")
    except KeyboardInterrupt:
        ended, viewer = "Ctrl-C", None  # the user asked for the end: the viewer goes too
    except Stopped:
        ended, viewer = "SIGTERM", None
    finally:
        recording.close()
    cams.close()
    shown = f"{result.frames} set(s) of frames in {result.seconds:.1f} s"
    if result.seconds > 0:
        shown += f" ({result.frames / result.seconds:.1f} per s)"
    _say(f"preview stopped ({ended}): {shown}", sys.stderr)
    if result.last is not None:
        _say(f"last frame: {live.rest_text(result.last.rest)}")
    if args.save is not None:
        _say(f"wrote {args.save}")
    elif viewer is not None and viewer_alive() and status == 0:
        _wait_for_viewer(args, viewer)
    return status


def _wait_for_viewer(args: argparse.Namespace, viewer: Any) -> None:
    """The stream ended by itself: the viewer keeps what it was shown until Ctrl-C (or, for the
    window, until it is closed)."""
    _say("the viewer keeps the last frames: " + ("Ctrl-C stops it" if args.web else
                                                 "close its window (or Ctrl-C) to finish"), sys.stderr)
    with contextlib.suppress(KeyboardInterrupt, Stopped):
        while viewer.alive():
            time.sleep(0.3)
