"""``ruanvision calibrate``: intrinsics, extrinsics into the robot's frame, and the check.

Results are written into the rig file given by ``--rig`` (its comments and
everything else kept), or into a copy with ``--out``; ``--dry-run`` writes
nothing. The shipped rig files are never rewritten in place.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .. import inputs
from ..calibrate.boards import Board, Detection
from ..calibrate.capture import CapturePolicy, FrameSource, select_views
from ..calibrate.check import (
    DRIFT_TOLERANCE_DEG,
    DRIFT_TOLERANCE_MM,
    MAX_DISTANCE_RMS_MM,
    MAX_REPROJECTION_PX,
    MAX_WORLD_RMS_MM,
    check_board_views,
    check_rest_pose,
    rest_from_track,
)
from ..calibrate.extrinsics import calibrate_extrinsics
from ..calibrate.intrinsics import (
    DEFAULT_MIN_COVERAGE,
    DEFAULT_MIN_VIEWS,
    DIST_MODELS,
    Intrinsics,
    calibrate_intrinsics,
    check_view_size,
)
from ..calibrate.poses import BoardPose, rotation_angle_deg
from ..calibrate.rigfile import changed_lines, is_shipped, update_cameras, write_text_atomic
from ..errors import InputError
from ..geometry.camera import Camera, CameraGroup
from ..hardware.cameras import IMAGE_SUFFIXES, LiveCameraSource, VideoFileSource, image_files
from ..rig import Rig, resolve_rig, resolve_rig_path
from . import FOURCC_HINT, add_rig_argument, bad_fourcc, device_spec, parse_assignments

#: A recalibrated camera this far from its previous pose deserves a second look.
MOVED_WARNING_MM = 20.0
TURNED_WARNING_DEG = 5.0

_BOARD_HELP = ("board spec: chessboard:COLSxROWS:SQUARE_MM (inner corners, e.g. chessboard:9x6:10) or "
               "charuco:SQUARESXxSQUARESY:SQUARE_MM:MARKER_MM[:DICT][:legacy] "
               "(e.g. charuco:7x5:20:15:DICT_5X5_250)")
_POSE_HELP = ("the fixture board's pose in the world frame: X,Y,Z,RX,RY,RZ (origin in mm; rotations in "
              "degrees about world x, then y, then z) or a .toml file with origin_mm and rotation_deg "
              "(or x_axis and y_axis); e.g. -49.5,-49.5,35,90,0,45 stands a charuco:7x5:20:15 board "
              "upright, centred 85 mm below the base, facing -x+y")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="calibrate the cameras: intrinsics, extrinsics in the robot's frame, check",
        description="Calibrate the cameras into the robot's frame. Board specs: chessboard:COLSxROWS:"
                    "SQUARE_MM (inner corners, e.g. chessboard:9x6:10) or charuco:SQUARESXxSQUARESY:"
                    "SQUARE_MM:MARKER_MM[:DICT][:legacy] (e.g. charuco:7x5:20:15:DICT_5X5_250).")
    cs = p.add_subparsers(title="actions", metavar="ACTION", required=True)

    i = cs.add_parser(
        "intrinsics", help="K and dist of one camera from views of a board",
        description="Fit one camera's K and dist (OpenCV calibrateCamera) to views of a board from "
                    "image files, a video, or a live camera, and write them into the rig's "
                    "[cameras.NAME] table. Views without a usable board, and views that reproject "
                    "far worse than the rest, are rejected with the reason.")
    i.add_argument("images", nargs="*", metavar="IMAGE",
                   help="image files, or folders of images (.png .jpg .bmp .tif)")
    i.add_argument("--camera", required=True, metavar="NAME", help="the rig camera to calibrate")
    i.add_argument("--board", required=True, metavar="SPEC", help=_BOARD_HELP)
    src = i.add_argument_group("video and live sources (instead of IMAGE files)")
    src.add_argument("--video", metavar="PATH", help="a video file of the board being moved")
    src.add_argument("--every", type=int, default=5, metavar="N",
                     help="with --video: look at every Nth frame")
    src.add_argument("--live", type=device_spec, metavar="DEVICE",
                     help="a live camera (a cv2.VideoCapture index, or a device path such as "
                          "/dev/video2): views are captured with guidance until the targets are met; "
                          "Ctrl-C stops early and calibrates from the views so far")
    src.add_argument("--camera-format", metavar="FOURCC",
                     help="with --live: ask the camera for this pixel format (e.g. YUYV, MJPG) and "
                          "refuse it if it gives another; calibrate in the format the campaign "
                          "takes (its --camera-format), as a webcam may crop or scale its formats "
                          "differently")
    src.add_argument("--max-frames", type=int, default=None, metavar="N",
                     help="with --video/--live: stop after N frames (default: no limit)")
    src.add_argument("--still-px", type=float, default=CapturePolicy.still_px, metavar="PX",
                     help="with --video/--live: a frame counts only if the board moved less than "
                          "this since the previous one (0 = no test)")
    src.add_argument("--target-views", type=int, default=CapturePolicy.min_views, metavar="N",
                     help="with --live: views to capture before stopping")
    src.add_argument("--save-views", type=Path, metavar="DIR",
                     help="with --video/--live: save the kept frames as PNG, to re-run offline")
    fit = i.add_argument_group("fit")
    fit.add_argument("--dist-coeffs", type=int, choices=sorted(DIST_MODELS), default=5,
                     help="distortion model: 4 = k1 k2 p1 p2, 5 = +k3, 8 = rational (wide lenses)")
    fit.add_argument("--min-views", type=int, default=DEFAULT_MIN_VIEWS, metavar="N",
                     help="fewest usable views to calibrate from")
    fit.add_argument("--min-coverage", type=float, default=DEFAULT_MIN_COVERAGE, metavar="FRACTION",
                     help="share of the image the views' corners must reach (0 = no test)")
    _add_output_arguments(i)
    i.set_defaults(func=run_intrinsics)

    e = cs.add_parser(
        "extrinsics", help="every camera's pose in the robot's frame from a board at a known pose",
        description="A board held by a fixture at a known pose relative to the robot's base "
                    "(--board-pose), seen by each camera (--image NAME=PATH), gives every camera's "
                    "rvec and tvec_mm in the world frame. Moving views (--moving NAME=DIR, images "
                    "paired across cameras by file name) refine the cameras jointly by bundle "
                    "adjustment, anchored by the fixture view. Intrinsics come from the rig.")
    e.add_argument("--board", required=True, metavar="SPEC", help=_BOARD_HELP)
    e.add_argument("--board-pose", required=True, metavar="POSE", help=_POSE_HELP)
    e.add_argument("--image", action="append", default=[], metavar="NAME=PATH", required=True,
                   help="a camera's image of the fixture board (one per camera that sees it)")
    e.add_argument("--moving", action="append", default=[], metavar="NAME=DIR",
                   help="a camera's folder of moving-board images; the same file name in two "
                        "folders is one simultaneous view")
    e.add_argument("--no-refine", action="store_true",
                   help="pose the cameras from single views only, without the joint refinement")
    _add_output_arguments(e)
    e.set_defaults(func=run_extrinsics)

    c = cs.add_parser(
        "check", help="how good the calibration is: pixels, board geometry in mm, rest pose",
        description="Triangulate board corners seen by two or more cameras and compare them with "
                    "the board's geometry (distances between corners, as motion-capture systems "
                    "report their wand error), report their reprojection in pixels, and compare "
                    "the rings' rest positions (from `ruanvision track --json`) with the rig's "
                    "geometry. Exit status 0 when it ran; with --strict, 1 when a measure fails.")
    add_rig_argument(c)
    c.add_argument("--board", metavar="SPEC", help=_BOARD_HELP)
    c.add_argument("--image", action="append", default=[], metavar="NAME=PATH",
                   help="a camera's image of the board, or a folder of them (paired across cameras "
                        "by file name)")
    c.add_argument("--board-pose", metavar="POSE",
                   help="the board's world pose in the --image views, if known (the fixture): "
                        "also reports the corners' error in the world frame")
    c.add_argument("--rest-track", type=Path, metavar="FILE.json",
                   help="the robot at rest as `ruanvision track --json` prints it")
    c.add_argument("--json", action="store_true", help="print the result as one JSON object")
    c.add_argument("--strict", action="store_true", help="exit with status 1 when a measure fails")
    lim = c.add_argument_group("pass marks")
    lim.add_argument("--max-reprojection-px", type=float, default=MAX_REPROJECTION_PX, metavar="PX",
                     help="largest RMS reprojection of the triangulated corners, per camera")
    lim.add_argument("--max-distance-mm", type=float, default=MAX_DISTANCE_RMS_MM, metavar="MM",
                     help="largest RMS error of the distances between corners")
    lim.add_argument("--max-world-mm", type=float, default=MAX_WORLD_RMS_MM, metavar="MM",
                     help="largest RMS corner error in the world frame (with --board-pose)")
    lim.add_argument("--rest-tolerance-mm", type=float, default=DRIFT_TOLERANCE_MM, metavar="MM",
                     help="largest distance of a rest marker from the rig's rest pose")
    lim.add_argument("--rest-tolerance-deg", type=float, default=DRIFT_TOLERANCE_DEG, metavar="DEG",
                     help="largest angle of a rest marker's axis from +z")
    c.set_defaults(func=run_check)

    m = cs.add_parser(
        "simulate", help="render a whole calibration session of the simulated rig, to try the commands on",
        description="Render what the rig's cameras would see in a calibration session (intrinsic "
                    "views per camera, the fixture view, moving views, check views), the fixture's "
                    "board pose, the robot's rest pose in `ruanvision track --json` form, and "
                    "lab.toml: the rig with its cameras' calibration spoiled. Prints the commands "
                    "that calibrate lab.toml back from the images.")
    add_rig_argument(m)
    m.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    m.add_argument("--views", type=int, default=15, metavar="N", help="intrinsic views per camera")
    m.add_argument("--moving", type=int, default=6, metavar="N", help="moving views for the extrinsics")
    m.add_argument("--check-views", type=int, default=3, metavar="N", help="fresh views for the check")
    m.add_argument("--seed", type=int, default=0, help="seed of the poses and the sensor noise")
    m.set_defaults(func=run_simulate)


def _add_output_arguments(p: argparse.ArgumentParser) -> None:
    add_rig_argument(p)
    out = p.add_argument_group("output")
    where = out.add_mutually_exclusive_group()
    where.add_argument("--out", type=Path, metavar="PATH",
                       help="write the updated rig here instead of over --rig")
    where.add_argument("--dry-run", action="store_true", help="print the result, write nothing")
    out.add_argument("--json", action="store_true", help="print the result as one JSON object")


# -- inputs ---------------------------------------------------------------------------

def _camera_paths(items: Sequence[str], option: str) -> list[tuple[str, Path]]:
    pairs = parse_assignments(items, option, key="NAME", value="PATH", example="front=front.png",
                              strip=True)
    return [(name, Path(path)) for name, path in pairs.items()]


def _image_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = image_files(path)
        if not files:
            raise InputError(f"{path}: the folder holds no images ({' '.join(IMAGE_SUFFIXES)})")
        return files
    if not path.exists():
        raise InputError(f"{path}: no such image file or folder")
    return [path]


def read_image(path: Path) -> np.ndarray:
    """A grey uint8 image, or InputError naming the file (see :mod:`ruanvision.inputs`)."""
    return inputs.read_image(path, flags=cv2.IMREAD_GRAYSCALE)


def _detect_for_camera(board: Board, camera: Camera, path: Path, label: str) -> Detection:
    image = read_image(path)
    h, w = image.shape[:2]
    if (w, h) != camera.size_px:
        raise InputError(f"{label}: the image is {w}x{h} pixels but the rig's cameras.{camera.name}."
                         f"size_px is [{camera.size_px[0]}, {camera.size_px[1]}]")
    return board.detect(image, str(path))


def _paired_views(pairs: Sequence[tuple[str, Path]], option: str) -> list[dict[str, Path]]:
    """NAME=PATH arguments as simultaneous views: files form one view; folders pair by file name."""
    dirs = [p.is_dir() for _, p in pairs]
    if any(dirs) and not all(dirs):
        raise InputError(f"{option}: give every camera a file (one view) or every camera a folder "
                         "(views paired by file name), not a mix")
    if not any(dirs):
        for _, p in pairs:
            _image_files(p)
        return [dict(pairs)]
    by_name: dict[str, dict[str, Path]] = {}
    for cam, folder in pairs:
        for f in _image_files(folder):
            by_name.setdefault(f.name, {})[cam] = f
    return [by_name[k] for k in sorted(by_name)]


def _rig_and_cameras(arg: str | None) -> tuple[Path, Rig, CameraGroup]:
    path = resolve_rig_path(arg)
    rig = resolve_rig(arg)
    return path, rig, CameraGroup.from_rig(rig)


def _board_pose(text: str) -> BoardPose:
    try:
        return BoardPose.parse(text)
    except InputError as exc:
        raise InputError(f"--board-pose {exc}") from None


def _board(spec: str | None, needed_for: str) -> Board:
    if not spec:
        raise InputError(f"--board SPEC is needed {needed_for}")
    return Board.parse(spec)


# -- writing --------------------------------------------------------------------------

def _check_target(args: argparse.Namespace, rig_path: Path) -> None:
    """Refuse, before any work, to overwrite a shipped rig file."""
    if not args.dry_run and args.out is None and is_shipped(rig_path):
        raise InputError(f"{rig_path} is a rig file shipped with ruanvision: write the result to "
                         "your own rig with --out PATH (or look first with --dry-run)")


def _write(args: argparse.Namespace, rig_path: Path, rig: Rig, updates: dict[str, dict[str, object]],
           notes: dict[str, dict[str, str]]) -> tuple[str | None, list[str]]:
    """Apply ``updates``; returns the path written (None for a dry run) and the changed lines."""
    new_text, _ = update_cameras(rig.text, str(rig_path), updates, notes)
    lines = list(changed_lines(rig.text, new_text))
    if args.dry_run:
        return None, lines
    _check_target(args, rig_path)
    target = args.out if args.out is not None else rig_path
    write_text_atomic(target, new_text)
    return str(target), lines


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _today() -> str:
    return datetime.date.today().isoformat()


def _emit_written(written: str | None, what: str, lines: Sequence[str]) -> None:
    if written is None:
        print(f"dry run: {what} not written; the rig would change in:")
        for line in lines:
            print(f"  {line}")
    else:
        print(f"wrote {what} to {written}")


# -- intrinsics -----------------------------------------------------------------------

def run_intrinsics(args: argparse.Namespace) -> int:
    sources = sum([bool(args.images), args.video is not None, args.live is not None])
    if sources != 1:
        raise InputError("give the views as IMAGE files, or --video PATH, or --live INDEX (one of them)")
    if args.min_views < 3:
        raise InputError(f"--min-views must be at least 3, got {args.min_views!r}")
    if not 0.0 <= args.min_coverage <= 1.0:
        raise InputError(f"--min-coverage must be between 0 and 1, got {args.min_coverage!r}")
    if args.video is not None and args.every < 1:
        raise InputError(f"--every must be at least 1, got {args.every!r}")
    for flag, value in (("--max-frames", args.max_frames), ("--target-views", args.target_views)):
        if value is not None and value < 1:
            raise InputError(f"{flag} must be at least 1, got {value!r}")
    if args.camera_format and args.live is None:
        raise InputError("--camera-format is asked of a live camera: it goes with --live")
    if args.camera_format and bad_fourcc(args.camera_format):
        raise InputError(f"--camera-format {args.camera_format}: {FOURCC_HINT}")
    rig_path = resolve_rig_path(args.rig)
    rig = resolve_rig(args.rig)
    spec = rig.camera(args.camera)
    board = Board.parse(args.board)
    _check_target(args, rig_path)
    log = sys.stderr if args.json else sys.stdout
    if args.images:
        files = [f for p in args.images for f in _image_files(Path(p))]
        images = [read_image(f) for f in files]
        for f, img in zip(files, images, strict=True):
            # Before any detection, which is the slow part.
            check_view_size(args.camera, str(f), (img.shape[1], img.shape[0]), spec.size_px)
        detections = [board.detect(img, str(f)) for f, img in zip(files, images, strict=True)]
    else:
        source: FrameSource
        if args.video is not None:
            source = VideoFileSource(args.video, args.every)
        else:
            camera = LiveCameraSource(args.live, spec.size_px, fourcc=args.camera_format or "")
            camera.require_format(args.camera)
            source = camera
        live = args.live is not None
        policy = CapturePolicy(
            min_views=max(args.target_views, args.min_views),
            # Capture aims above the calibration's own minimum, so a few rejections don't sink it.
            min_coverage=max(args.min_coverage, CapturePolicy.min_coverage),
            still_px=args.still_px, stop_when_done=live, max_frames=args.max_frames,
            stop_on_interrupt=live)
        try:
            kept = select_views(source, board, spec.size_px, policy,
                                on_message=lambda m: print(f"{args.camera}: {m}", file=log, flush=True))
        finally:
            source.close()
        if args.save_views is not None:
            _save_views(args.save_views, [(v.label, v.image) for v in kept])
        detections = [v.detection for v in kept]
    result = calibrate_intrinsics(detections, board, spec.size_px, camera=args.camera,
                                  dist_coeffs=args.dist_coeffs, min_views=args.min_views,
                                  min_coverage=args.min_coverage)
    note = (f"ruanvision calibrate intrinsics {_today()}: RMS {result.rms_px:.3f} px, "
            f"{_count(result.n_used, 'view')} of {board.spec}")
    written, lines = _write(args, rig_path, rig,
                            {args.camera: {"K": result.K, "dist": result.dist}},
                            {args.camera: {"K": note}})
    if args.json:
        out = result.to_dict()
        out.update({"rig": str(rig_path), "written": written})
        print(json.dumps(out))
        return 0
    _print_intrinsics(result)
    _emit_written(written, f"K and dist of cameras.{args.camera}", lines)
    if written is not None:
        print(f"next: `ruanvision calibrate extrinsics --rig {written} ...`: the camera's pose "
              "(rvec, tvec_mm) was measured through its old intrinsics")
    return 0


def _save_views(folder: Path, frames: Sequence[tuple[str, np.ndarray]]) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot create folder: {exc.strerror}") from exc
    for k, (_, image) in enumerate(frames):
        path = folder / f"view{k + 1:03d}.png"
        if not cv2.imwrite(str(path), image):
            raise InputError(f"{path}: cannot write image")


def _print_intrinsics(r: Intrinsics) -> None:
    K, std = r.K, r.std_px
    print(f"{r.camera}: {r.n_used} of {len(r.views)} views used, RMS {r.rms_px:.3f} px, "
          f"coverage {100 * r.coverage:.0f} % ({r.board})")
    print(f"  fx {K[0, 0]:.2f} ± {std[0]:.2f}  fy {K[1, 1]:.2f} ± {std[1]:.2f}  "
          f"cx {K[0, 2]:.2f} ± {std[2]:.2f}  cy {K[1, 2]:.2f} ± {std[3]:.2f} px")
    print("  dist " + " ".join(f"{v:.6g}" for v in r.dist))
    for v in r.views:
        if not v.used:
            print(f"  rejected {v.source}: {v.reason}")
    for w in r.warnings:
        print(f"  warning: {w}")


# -- extrinsics -----------------------------------------------------------------------

def run_extrinsics(args: argparse.Namespace) -> int:
    rig_path, rig, cams = _rig_and_cameras(args.rig)
    board = Board.parse(args.board)
    pose = _board_pose(args.board_pose)
    _check_target(args, rig_path)
    fixture_pairs = _camera_paths(args.image, "--image")
    for name, _ in fixture_pairs:
        rig.camera(name)
    fixture_views = _paired_views(fixture_pairs, "--image")
    if len(fixture_views) != 1:
        raise InputError("--image: give one image file per camera for the fixture view "
                         "(folders of moving views go to --moving)")
    fixture = {n: _detect_for_camera(board, cams.camera(n), p, f"--image {n}={p}")
               for n, p in fixture_views[0].items()}
    moving_pairs = _camera_paths(args.moving, "--moving")
    for name, folder in moving_pairs:
        rig.camera(name)
        if not folder.is_dir():
            raise InputError(f"--moving {name}={folder}: not a folder of images")
    moving = []
    if moving_pairs:
        for view in _paired_views(moving_pairs, "--moving"):
            moving.append({n: _detect_for_camera(board, cams.camera(n), p, f"--moving {n}={p}")
                           for n, p in view.items()})
    result = calibrate_extrinsics(cams, board, fixture, pose, moving,
                                  refine=not args.no_refine)
    updates: dict[str, dict[str, object]] = {}
    notes: dict[str, dict[str, str]] = {}
    moved = {}
    for cp in result.cameras:
        updates[cp.name] = {"rvec": cp.rvec, "tvec_mm": cp.tvec_mm}
        notes[cp.name] = {"rvec": f"ruanvision calibrate extrinsics {_today()}: RMS {cp.rms_px:.3f} px, "
                                  f"{_count(cp.n_views, 'view')} of {board.spec}"}
        old = cams.camera(cp.name)
        moved[cp.name] = {"moved_mm": float(np.linalg.norm(cp.center_mm - old.center_mm)),
                          "turned_deg": rotation_angle_deg(cp.rvec, old.rvec)}
    warnings = list(result.warnings)
    for name, change in moved.items():
        if change["moved_mm"] > MOVED_WARNING_MM or change["turned_deg"] > TURNED_WARNING_DEG:
            warnings.append(f"{name}: moved {change['moved_mm']:.0f} mm and turned "
                            f"{change['turned_deg']:.1f} deg from the rig's previous pose: if it did "
                            f"not, check that --image {name}= is that camera's image")
    written, lines = _write(args, rig_path, rig, updates, notes)
    if args.json:
        out = result.to_dict()
        out["warnings"] = warnings
        for name, change in moved.items():
            out["cameras"][name]["change_from_rig"] = {k: round(v, 4) for k, v in change.items()}
        out.update({"rig": str(rig_path), "written": written})
        print(json.dumps(out))
        return 0
    print(f"{len(result.cameras)} camera(s) posed from the fixture view"
          + (f" and {result.n_moving} moving views" if result.n_moving else "")
          + f", RMS {result.rms_px:.3f} px ({result.board})")
    for cp in result.cameras:
        c = cp.center_mm
        fix = f", fixture {cp.fixture_px:.3f} px" if math.isfinite(cp.fixture_px) else ""
        print(f"  {cp.name}: centre ({c[0]:.2f}, {c[1]:.2f}, {c[2]:.2f}) mm, RMS {cp.rms_px:.3f} px"
              f"{fix}; {moved[cp.name]['moved_mm']:.2f} mm and {moved[cp.name]['turned_deg']:.3f} deg "
              "from the rig's previous pose")
    untouched = [n for n in rig.camera_names if n not in updates]
    if untouched:
        print(f"  not calibrated (no view): {', '.join(untouched)}")
    for w in warnings:
        print(f"  warning: {w}")
    _emit_written(written, "rvec and tvec_mm of " + ", ".join(f"cameras.{n}" for n in updates), lines)
    return 0


# -- check ----------------------------------------------------------------------------

def run_check(args: argparse.Namespace) -> int:
    if not args.image and args.rest_track is None:
        raise InputError("nothing to check: give board views (--board SPEC --image NAME=PATH ...) "
                         "and/or the rest pose (--rest-track FILE.json)")
    if args.board_pose and not args.image:
        raise InputError("--board-pose describes the --image views: give them too")
    rig_path, rig, cams = _rig_and_cameras(args.rig)
    out: dict[str, Any] = {"rig": str(rig_path)}
    failures: list[str] = []
    if args.image:
        board = _board(args.board, "to find the board in the --image views")
        pose = _board_pose(args.board_pose) if args.board_pose else None
        pairs = _camera_paths(args.image, "--image")
        for name, _ in pairs:
            rig.camera(name)
        views = [{n: _detect_for_camera(board, cams.camera(n), p, f"--image {n}={p}") for n, p in v.items()}
                 for v in _paired_views(pairs, "--image")]
        bc = check_board_views(cams, board, views, pose)
        out["board"] = bc.to_dict()
        failures += bc.failures(args.max_reprojection_px, args.max_distance_mm, args.max_world_mm)
    if args.rest_track is not None:
        try:
            data = json.loads(args.rest_track.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputError(f"{args.rest_track}: no such file") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{args.rest_track}: cannot read it as JSON: {exc}") from exc
        positions, axes = rest_from_track(rig, data, str(args.rest_track))
        rest = check_rest_pose(rig, positions, axes, tolerance_mm=args.rest_tolerance_mm,
                               tolerance_deg=args.rest_tolerance_deg)
        out["rest_pose"] = rest.to_dict()
        if rest.warning:
            failures.append(rest.warning)
    out["ok"] = not failures
    out["failures"] = failures
    if args.json:
        print(json.dumps(out))
    else:
        _print_check(out)
    return 1 if (args.strict and failures) else 0


def _print_check(out: dict[str, Any]) -> None:
    b = out.get("board")
    if b is not None:
        print(f"board: {b['views']} view(s), {b['points']} corners triangulated")
        print("  reprojection: " + ", ".join(f"{n} {v:.3f} px" for n, v in b["reprojection_px"].items()))
        print(f"  distances: {b['pairs']} corner pairs, RMS {b['distance_rms_mm']:.3f} mm, "
              f"max {b['distance_max_mm']:.3f} mm, scale {b['scale_error_pct']:+.3f} %")
        print(f"  rigid fit of the board: RMS {b['fit_rms_mm']:.3f} mm")
        if "world_rms_mm" in b:
            print(f"  world frame (board at --board-pose): RMS {b['world_rms_mm']:.3f} mm, "
                  f"max {b['world_max_mm']:.3f} mm")
    r = out.get("rest_pose")
    if r is not None:
        parts = [f"{m['name']} {m['error_mm']:.2f} mm" if m["found"] else f"{m['name']} not seen"
                 for m in r["markers"]]
        print(f"rest pose: {r['status']}: {', '.join(parts)} (tolerance {r['tolerance_mm']:g} mm, "
              f"{r['tolerance_deg']:g} deg)")
    for f in out["failures"]:
        print(f"warning: {f}")
    print("ok" if out["ok"] else f"{len(out['failures'])} measure(s) failed")


# -- simulate -------------------------------------------------------------------------

def run_simulate(args: argparse.Namespace) -> int:
    from ..calibrate.synthetic import write_session
    from ..sim.robot import SimRobot

    if args.views < 3 or args.moving < 0 or args.check_views < 1:
        raise InputError("--views must be at least 3, --moving at least 0, --check-views at least 1")
    rig_path = resolve_rig_path(args.rig)
    rig = resolve_rig(args.rig)
    cams = CameraGroup.from_rig(rig)
    try:
        files = write_session(cams, args.out, views=args.views, moving=args.moving,
                              check=args.check_views, seed=args.seed)
    except OSError as exc:
        raise InputError(f"{args.out}: cannot write the session: {exc}") from exc
    truth = SimRobot(rig, seed=args.seed).settled_shape("0/0").truth(rig.marker_names)
    rest = args.out / "rest.json"
    rest.write_text(json.dumps({"markers": [dict(m, found=True) for m in truth["markers"]]}, indent=2)
                    + "\n", encoding="utf-8")
    # The rig as it stands before calibration: nominal lenses, cameras placed by eye.
    spoiled: dict[str, dict[str, object]] = {}
    for c in cams:
        K = c.K.copy()
        K[0, 0] = K[1, 1] = round(float(K[0, 0]) * 0.96, -1)
        K[0, 2], K[1, 2] = c.size_px[0] / 2, c.size_px[1] / 2
        spoiled[c.name] = {"K": K, "dist": np.zeros(5), "rvec": c.rvec + 0.01,
                           "tvec_mm": c.tvec_mm + np.array([3.0, -2.0, 5.0])}
    lab_text, _ = update_cameras(rig.text, str(rig_path), spoiled,
                                 {n: {"K": "uncalibrated: nominal lens"} for n in spoiled})
    lab = args.out / "lab.toml"
    write_text_atomic(lab, lab_text)
    q = args.out
    print(f"wrote a calibration session of {rig.name} to {q} (lab.toml: its cameras uncalibrated)")
    print("calibrate it with:")
    for c in cams:
        print(f"  ruanvision calibrate intrinsics --rig {lab} --camera {c.name} "
              f"--board {files.intrinsic_board} {files.intrinsics[c.name]}")
    images = " ".join(f"--image {n}={p}" for n, p in files.fixture.items())
    moving = " ".join(f"--moving {n}={p}" for n, p in files.moving.items()) if args.moving else ""
    print(f"  ruanvision calibrate extrinsics --rig {lab} --board {files.fixture_board} "
          f"--board-pose {files.board_pose} {images} {moving}".rstrip())
    checks = " ".join(f"--image {n}={p}" for n, p in files.check.items())
    print(f"  ruanvision calibrate check --rig {lab} --board {files.fixture_board} {checks} "
          f"--rest-track {rest}")
    return 0
