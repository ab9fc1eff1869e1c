"""``ruanvision track``: the ring markers in one image per camera.

Its ``--json`` output is a contract other programs read: one object
``{"markers": [...]}`` with every marker of the rig once, in rig order, either
``{"name", "found": true, "position_mm", "axis", "tilt_deg", "direction_deg",
"reprojection_px"}`` (world frame, unit axis away from the base, tilt from +z,
direction atan2(uy, ux), RMS over the views that saw it) or ``{"name", "found":
false, "reason"}``. Exit 0 when it ran (markers not found included), 2 with a
one-line message for bad input.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..inputs import MAX_IMAGE_BYTES, SizeMismatch, decode_image, read_regular_file
from ..rig import Rig, resolve_rig
from ..rigcheck import require_workable
from ..tracking import FrameResult, Tracker
from . import add_rig_argument, parse_assignments


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track", help="find the ring markers in one image per camera: 3-D positions and tilts",
        description="Find every ring marker of the rig in one image per camera and fuse the views "
                    "into each marker's 3-D position (world frame, mm), axis, tilt and bending "
                    "direction. Every marker is reported once, in rig order: found, or not found "
                    "with the reason. Exit status 0 when it ran (even with markers not found), 2 "
                    "for bad input (a missing, unreadable or wrong-sized image, an unknown, "
                    "missing or repeated camera, a bad rig file, a rig with errors in `rig check`). "
                    "Images: PNG, JPEG, BMP, TIFF, WebP or PNM regular files of at most 250 MB; the "
                    "size in the header is checked before decoding (at most 50 megapixels, and the "
                    "camera's size).")
    add_rig_argument(p)
    p.add_argument("--image", action="append", default=[], metavar="CAMERA=PATH",
                   help="an image of camera CAMERA (names as in the rig); one per camera")
    p.add_argument("--json", action="store_true",
                   help='print one JSON object {"markers": [...]} instead of a table')
    p.set_defaults(func=run_track)


def run_track(args: argparse.Namespace) -> int:
    rig = resolve_rig(args.rig)
    require_workable(rig)  # a rig with errors would give nonsense, not a measurement
    images = load_images(rig, args.image)
    result = Tracker(rig).track(images)
    if args.json:
        print(json.dumps(result.to_dict()))
    else:
        print(format_table(rig, result))
    return 0


def load_images(rig: Rig, items: Sequence[str]) -> dict[str, np.ndarray]:
    """``["front=a.png", ...]`` -> one BGR image per camera of the rig; InputError otherwise."""
    paths = parse_assignments(items, "--image", value="PATH", names=rig.camera_names,
                              rig_name=rig.name)
    missing = [n for n in rig.camera_names if n not in paths]
    if missing:
        raise InputError(f"no image for camera {missing[0]!r}: give --image {missing[0]}=PATH "
                         f"for each of {', '.join(rig.camera_names)}")
    images = {}
    for name in rig.camera_names:
        file = Path(paths[name])
        w, h = rig.camera(name).size_px
        data = read_regular_file(file, what="image file", max_bytes=MAX_IMAGE_BYTES)
        try:
            images[name] = decode_image(data, str(file), expected_px=(w, h))
        except SizeMismatch as exc:
            raise InputError(f"{file}: image is {exc.got_px[0]}x{exc.got_px[1]}, camera {name} "
                             f"is {w}x{h} in rig {rig.name}") from None
    return images


def format_table(rig: Rig, result: FrameResult) -> str:
    """The readable form: one row per marker."""
    head = (f"{'marker':10s} {'found':5s} {'x_mm':>8s} {'y_mm':>8s} {'z_mm':>8s} "
            f"{'tilt_deg':>8s} {'dir_deg':>8s} {'reproj_px':>9s}  views / reason")
    lines = [f"{rig.name}: {len(result.markers)} marker(s), cameras {', '.join(rig.camera_names)}",
             head]
    for m in result.markers:
        if m.found:
            x, y, z = m.position_mm
            lines.append(f"{m.name:10s} {'yes':5s} {x:8.2f} {y:8.2f} {z:8.2f} {m.tilt_deg:8.2f} "
                         f"{m.direction_deg:8.1f} {m.reprojection_px:9.2f}  {', '.join(m.views)}")
        else:
            dash = "-"
            lines.append(f"{m.name:10s} {'no':5s} {dash:>8s} {dash:>8s} {dash:>8s} {dash:>8s} "
                         f"{dash:>8s} {dash:>9s}  {m.reason}")
    return "\n".join(lines)
