"""How long the simulated cameras take to draw a frame (target: at most 150 ms at 1280x720).

    python benchmarks/render_speed.py [--rig RIG] [--frames N]

Renders every camera of the rig for a spread of configurations, single-threaded
(cv2.setNumThreads(1)), and prints the time per frame: mean, median and worst.
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2

from ruanvision.configs import all_configurations
from ruanvision.rig import resolve_rig
from ruanvision.sim.render import SimCameras
from ruanvision.sim.robot import SimRobot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    ap.add_argument("--frames", type=int, default=60, help="frames per camera")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    rig = resolve_rig(args.rig)
    robot = SimRobot(rig)
    cams = SimCameras(rig)
    configs = list(all_configurations(rig.robot.n_segments))
    shapes = [robot.settled_shape(configs[i * 7 % len(configs)]) for i in range(args.frames)]
    cams.render(shapes[0])  # warm-up
    times: dict[str, list[float]] = {name: [] for name in cams.names}
    for shape in shapes:
        for name, renderer in cams.renderers.items():
            t0 = time.perf_counter()
            renderer.render(shape)
            times[name].append(time.perf_counter() - t0)
    print(f"{rig.name}: {args.frames} frames per camera, one thread")
    for name, ts in times.items():
        w, h = rig.camera(name).size_px
        ms = [t * 1e3 for t in ts]
        print(f"  {name:8s} {w}x{h}: mean {statistics.mean(ms):6.1f} ms  median "
              f"{statistics.median(ms):6.1f} ms  worst {max(ms):6.1f} ms  (target <= 150 ms)")


if __name__ == "__main__":
    main()
