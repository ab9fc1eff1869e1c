"""Ring tracker speed: stereo pairs per second end to end (detect, fuse, refine), one core.

    python benchmarks/tracker_speed.py [--poses 8] [--move 10] [--hold 5] [--passes 3]
        [--rig RIG] [--size 1280x720] [--seed 1] [--instructions N]

Renders (untimed) a sequence such as a campaign sees: the robot moving between
``--poses`` random poses (tilts up to 50 degrees) over ``--move`` frames, then
holding still for ``--hold`` frames, with sensor noise in every frame. Then
tracks it ``--passes`` times with one stateful Tracker (each frame's bands are
searched first where the last fit puts them), and once more "cold" (reset
before every frame: every band searched in the whole image).

Single-threaded: OpenCV, OpenBLAS and OpenMP are held to one thread. Prints
pairs per second from the wall clock and from the process's CPU time (the
two differ when other work shares the machine; the verdict goes by CPU time),
and the wall time per stage (as FrameResult.timing_s reports it).
Target: at least 100 stereo pairs per second at 1280x720 when tracking a sequence.

``--instructions N`` measures instead what a pair costs in CPU instructions,
which other work on the machine does not change (timings on a shared machine
vary by tens of percent): the sequence is tracked by a warm tracker (after five
frames) under valgrind's callgrind, once for N frames and once for none, and
the difference is divided by N. Needs ``valgrind``; about a minute per 10
frames. Prints "M instructions per stereo pair" (sequence, then cold).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import pickle  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ruanvision.rig import resolve_rig  # noqa: E402
from ruanvision.sim.render import SimCameras  # noqa: E402
from ruanvision.sim.scenes import pcc_shape, scale_resolution  # noqa: E402
from ruanvision.tracking import Tracker  # noqa: E402

STAGES = ("detect", "fuse", "refine", "total")


def sequence(rig, rng: np.random.Generator, poses: int, move: int, hold: int) -> list:
    """Shapes of a robot moving between random poses and holding each."""
    n = rig.robot.n_segments
    rest = np.asarray(rig.robot.segment_lengths_mm, dtype=np.float64)

    def pose() -> np.ndarray:
        while True:
            bend = rng.uniform(0.0, 40.0, n) * rng.uniform(0.5, 1.0)
            phi = rng.uniform(-180.0, 180.0, n)
            lengths = rest * (1.0 - rng.uniform(0.0, 0.1, n))
            shape = pcc_shape(rig, bend, phi, lengths)
            if np.degrees(np.arccos(np.clip(shape.marker_axes[:, 2], -1, 1))).max() <= 50.0:
                theta = np.radians(bend) / lengths
                return np.concatenate([theta * np.cos(np.radians(phi)),
                                       theta * np.sin(np.radians(phi)), lengths])

    def shape_of(v: np.ndarray):
        bx, by, lengths = v[:n], v[n:2 * n], v[2 * n:]
        kappa = np.hypot(bx, by)
        return pcc_shape(rig, np.degrees(kappa * lengths), np.degrees(np.arctan2(by, bx)), lengths)

    shapes = []
    a = pose()
    for _ in range(poses):
        b = pose()
        for k in range(1, move + 1):
            shapes.append(shape_of(a + (b - a) * k / move))
        shapes += [shapes[-1]] * hold
        a = b
    return shapes


def run(tracker: Tracker, frames: list[dict[str, np.ndarray]], cold: bool) -> tuple[float, float, dict]:
    stages: dict[str, list[float]] = {k: [] for k in STAGES}
    found = 0
    w0, c0 = time.perf_counter(), time.process_time()
    for images in frames:
        if cold:
            tracker.reset()
        result = tracker.track(images)
        for k in STAGES:
            stages[k].append(result.timing_s[k])
        found += sum(m.found for m in result.markers)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return wall, cpu, {"stages": stages, "found": found}


_WARM_FRAMES = 5  # tracked before the counted ones, in both runs


def _child(frames_file: Path, rig_arg: str | None, size: tuple[int, int], n: int, cold: bool) -> None:
    """What runs under valgrind: track the warm-up frames, then ``n`` more."""
    cv2.setNumThreads(1)
    frames = pickle.loads(frames_file.read_bytes())
    tracker = Tracker(scale_resolution(resolve_rig(rig_arg), size))
    for images in frames[:_WARM_FRAMES]:
        tracker.track(images)
    for images in frames[_WARM_FRAMES:_WARM_FRAMES + n]:
        if cold:
            tracker.reset()
        tracker.track(images)


def instructions(frames: list, args: argparse.Namespace) -> None:
    """Print the instructions per stereo pair (warm sequence, then cold)."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        sys.exit("tracker_speed.py: --instructions needs valgrind (apt-get install valgrind)")
    n = min(args.instructions, len(frames) - _WARM_FRAMES)
    if n < 1:
        sys.exit(f"tracker_speed.py: --instructions: the sequence has only {len(frames)} frames")

    def count(k: int, cold: bool, path: Path) -> int:
        cmd = [valgrind, "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable, __file__,
               "--child", str(path), "--size", args.size, "--child-frames", str(k)]
        cmd += ["--rig", args.rig] if args.rig else []
        cmd += ["--child-cold"] if cold else []
        out = subprocess.run(cmd, capture_output=True, text=True)
        hit = re.search(r"Collected\s*:\s*([\d,]+)", out.stderr)
        if out.returncode != 0 or hit is None:
            sys.exit(f"tracker_speed.py: valgrind run failed:\n{out.stderr[-2000:]}")
        return int(hit.group(1).replace(",", ""))

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.pkl"
        path.write_bytes(pickle.dumps(frames))
        base = count(0, False, path)
        for label, cold in (("sequence", False), ("cold", True)):
            per = (count(n, cold, path) - base) / n
            print(f"{label}: {per / 1e6:.1f} M instructions per stereo pair ({n} pairs after "
                  f"{_WARM_FRAMES} warm-up frames, valgrind callgrind)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--rig", default=None)
    ap.add_argument("--size", default="1280x720", help="image size WIDTHxHEIGHT (K scaled)")
    ap.add_argument("--poses", type=int, default=8)
    ap.add_argument("--move", type=int, default=10, help="frames moving between poses")
    ap.add_argument("--hold", type=int, default=5, help="frames holding each pose")
    ap.add_argument("--passes", type=int, default=3, help="passes over the sequence")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--instructions", type=int, default=0, metavar="N",
                    help="count CPU instructions per pair over N frames under valgrind instead of timing")
    ap.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--child-frames", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--child-cold", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.lower().split("x"))
    if args.child is not None:
        _child(args.child, args.rig, (w, h), args.child_frames, args.child_cold)
        return
    cv2.setNumThreads(1)
    rig = scale_resolution(resolve_rig(args.rig), (w, h))
    rng = np.random.default_rng(args.seed)
    shapes = sequence(rig, rng, args.poses, args.move, args.hold)
    cams = SimCameras(rig, seed=args.seed)
    t = time.perf_counter()
    frames = [cams.render(s) for s in shapes]
    print(f"{rig.name} at {w}x{h}: {len(frames)} frames ({args.poses} poses, {args.move} moving + "
          f"{args.hold} still frames each) rendered in {time.perf_counter() - t:.0f} s; "
          f"cv2 threads {cv2.getNumThreads()}, OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    if args.instructions:
        instructions(frames, args)
        return
    tracker = Tracker(rig)
    tracker.track(frames[0])  # warm-up: imports, caches
    n_markers = len(rig.markers)
    results = {}
    for label, cold, passes in (("sequence", False, args.passes), ("cold", True, 1)):
        walls, cpus, stages = [], [], {k: [] for k in STAGES}
        found = 0
        for _ in range(passes):
            tracker.reset()
            wall, cpu, info = run(tracker, frames, cold)
            walls.append(wall)
            cpus.append(cpu)
            found += info["found"]
            for k in STAGES:
                stages[k] += info["stages"][k]
        n = len(frames) * passes
        best_wall = min(walls) / len(frames)
        results[label] = (len(frames) / min(walls), len(frames) * passes / sum(cpus))
        print(f"\n{label}: {n} pairs ({passes} pass(es)), markers found {found}/{n * n_markers}")
        print(f"  {1.0 / best_wall:6.1f} pairs/s wall (best pass), {len(frames) * passes / sum(walls):6.1f} "
              f"mean; {len(frames) * passes / sum(cpus):6.1f} pairs/s of CPU time")
        for k in STAGES:
            v = [x * 1e3 for x in stages[k]]
            print(f"  {k:7s} mean {statistics.mean(v):6.2f} ms  median {statistics.median(v):6.2f} ms  "
                  f"p95 {sorted(v)[int(0.95 * (len(v) - 1))]:6.2f} ms")
    wall_rate, cpu_rate = results["sequence"]
    ok = cpu_rate >= 100.0
    # The verdict goes by CPU time: what one core spends per pair whatever else
    # runs on the machine (the wall clock, printed too, only adds waiting).
    print(f"\ntarget (>= 100 stereo pairs/s tracking a sequence at 1280x720, one core): "
          f"{'met' if ok else 'NOT met'} ({cpu_rate:.0f} pairs/s of CPU time; wall clock "
          f"{wall_rate:.0f} pairs/s, best pass)")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
