"""``ruanvision sim render``: what the simulated cameras see for one configuration."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2

from ..configs import Configuration
from ..errors import InputError
from ..rig import resolve_rig
from ..sim.render import SimCameras
from ..sim.robot import SimRobot
from . import add_rig_argument


def register(ss: argparse._SubParsersAction) -> None:
    r = ss.add_parser(
        "render", help="render every camera's view of one configuration, with ground truth",
        description="Settle the simulated robot in CONFIG and write one PNG per camera "
                    "(NAME.png) and truth.json (each marker's true position, axis, tilt and "
                    "direction, in the form `ruanvision track --json` prints).")
    add_rig_argument(r)
    r.add_argument("--config", default=None, metavar="CODE",
                   help="configuration code, base first, e.g. A/BC (default: rest, 0/0...)")
    r.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    r.add_argument("--seed", type=int, default=None,
                   help="seed of scatter and sensor noise (default: the rig's [sim] seed)")
    r.add_argument("--exposure", type=float, default=None,
                   help="exposure multiplier (default: the rig's [sim.render] exposure)")
    r.add_argument("--noise", type=float, default=None, metavar="STD",
                   help="sensor noise std in 8-bit levels (default: the rig's)")
    r.set_defaults(func=run_render)


def run_render(args: argparse.Namespace) -> int:
    rig = resolve_rig(args.rig)
    n = rig.robot.n_segments
    config = Configuration.parse(args.config, n) if args.config else Configuration.rest(n)
    if args.exposure is not None and not args.exposure > 0:
        raise InputError(f"--exposure must be positive, got {args.exposure!r}")
    if args.noise is not None and args.noise < 0:
        raise InputError(f"--noise must not be negative, got {args.noise!r}")
    robot = SimRobot(rig, seed=args.seed)
    shape = robot.settled_shape(config)
    cams = SimCameras(rig, seed=args.seed)
    images = cams.render(shape, exposure=args.exposure, noise_std=args.noise)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{args.out}: cannot create output folder: {exc.strerror}") from exc
    truth: dict[str, object] = {"config": config.code, "rig": rig.name,
                                **shape.truth(rig.marker_names)}
    files = {f"{name}.png": cv2.imencode(".png", image)[1].tobytes() for name, image in images.items()}
    files["truth.json"] = (json.dumps(truth, indent=2) + "\n").encode()
    for name, data in files.items():
        # Encoded first and written by Python: OpenCV's imwrite would print its own warning.
        try:
            (args.out / name).write_bytes(data)
        except OSError as exc:
            raise InputError(f"{args.out / name}: cannot write: {exc.strerror}") from None
    print(f"{config.code}: wrote {', '.join(f'{n}.png' for n in images)} and truth.json "
          f"to {args.out}")
    return 0
