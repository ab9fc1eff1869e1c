"""Ring tracker accuracy on rendered scenes with known truth, against the paper's method.

    python benchmarks/tracker_accuracy.py [--scenes 30] [--seed 1] [--rig RIG]
        [--sizes 1280x720,1920x1080] [--max-tilt 50] [--supersample N]

Per image size, ``--scenes`` random scenes (ruanvision.sim.scenes): any pose of
the robot with marker tilts up to ``--max-tilt`` degrees, every camera moved
off its placement by up to 3 degrees and 30 mm and given another lens
(k1 -0.15..0.05, k2 -0.05..0.12, p1, p2, k3), lighting from anywhere above,
ambient 0.25-0.5, sensor noise 0.5-4 levels, exposure 0.6-1.5, blur 0.3-1.2 px.
The perturbed rig renders the images and is the rig the tracker is given (it
knows the true placement). Each scene is tracked by the tracker (band model
refined over both views) and by the paper's plain method (blob centroids
triangulated, axis from the planes of the image axes: ``[tracker] refine = false``).

Prints, per size and overall: position error RMS and max (mm), axis error RMS
and max (degrees), the same for the plain method, the ratio of the position
RMS, and how many of the rings visible in every view were found.
Targets: position RMS <= 0.15 mm (max <= 0.5), axis RMS <= 0.25 deg (max <= 1),
every visible ring found, and at least 5x better position RMS than the plain method.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ruanvision.geometry.camera import cameras_from_rig  # noqa: E402
from ruanvision.rig import resolve_rig  # noqa: E402
from ruanvision.sim.scenes import random_scene, scale_resolution  # noqa: E402
from ruanvision.tracking import Tracker  # noqa: E402
from ruanvision.tracking.model import band_box_px, marker_models  # noqa: E402


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    return w, h


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def visible_everywhere(rig, positions: np.ndarray, axes: np.ndarray, half_widths: np.ndarray) -> list[bool]:
    """Per marker: its whole band inside every camera's image, 2 px from the border."""
    models = marker_models(rig)
    out = []
    for i, m in enumerate(models):
        ok = True
        for cam in cameras_from_rig(rig):
            box = band_box_px(cam, positions[i], axes[i], m.radius_mm, half_widths[i])
            w, h = cam.size_px
            ok &= bool(np.isfinite(box).all() and box[0] > 2 and box[1] > 2
                       and box[2] < w - 3 and box[3] < h - 3)
        out.append(ok)
    return out


def rms(v: list[float]) -> float:
    return math.sqrt(sum(x * x for x in v) / len(v)) if v else math.nan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--scenes", type=int, default=30, help="scenes per image size")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rig", default=None, help="rig file or shipped name (default: the simulated rig)")
    ap.add_argument("--sizes", default="1280x720,1920x1080",
                    help="image sizes, comma-separated WIDTHxHEIGHT (K scaled to each)")
    ap.add_argument("--max-tilt", type=float, default=50.0, help="largest marker tilt, degrees")
    ap.add_argument("--supersample", type=int, default=None,
                    help="renderer samples per pixel and axis (default: the rig's [sim.render])")
    ap.add_argument("--worst", type=int, default=5, help="list the N worst markers")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    base = resolve_rig(args.rig)
    sizes = [_size(s) for s in args.sizes.split(",") if s.strip()]
    print(f"{base.name}: {args.scenes} scenes per size, seed {args.seed}, tilts up to "
          f"{args.max_tilt:g} deg, cameras moved up to 3 deg / 30 mm with new lenses, "
          f"varied light, noise, exposure, blur; one thread")
    rows = []
    t0 = time.perf_counter()
    for size in sizes:
        rng = np.random.default_rng([args.seed, size[0]])
        rig0 = scale_resolution(base, size)
        for k in range(args.scenes):
            scene = random_scene(rig0, rng, max_tilt_deg=args.max_tilt, supersample=args.supersample)
            rig = scene.rig
            refined = Tracker(rig).track(scene.images)
            plain = Tracker(rig, dataclasses.replace(rig.tracker, refine=False)).track(scene.images)
            vis = visible_everywhere(rig, scene.positions_mm, scene.axes, scene.half_widths_mm)
            for i, name in enumerate(rig.marker_names):
                r, p = refined.markers[i], plain.markers[i]
                tilt = math.degrees(math.acos(max(-1.0, min(1.0, scene.axes[i][2]))))
                rows.append({
                    "size": size, "scene": k, "marker": name, "visible": vis[i], "tilt": tilt,
                    "found": r.found, "reason": r.reason, "reproj": r.reprojection_px,
                    "pos": float(np.linalg.norm(r.position_mm - scene.positions_mm[i])) if r.found
                    else math.nan,
                    "axis": angle_deg(r.axis, scene.axes[i]) if r.found else math.nan,
                    "plain_pos": float(np.linalg.norm(p.position_mm - scene.positions_mm[i]))
                    if p.found else math.nan,
                    "plain_axis": angle_deg(p.axis, scene.axes[i]) if p.found else math.nan,
                })
    wall = time.perf_counter() - t0

    def report(label: str, sel: list[dict]) -> tuple[float, float, float, float, float, bool]:
        vis = [r for r in sel if r["visible"]]
        found = [r for r in vis if r["found"]]
        pos = [r["pos"] for r in found]
        ax = [r["axis"] for r in found]
        ppos = [r["plain_pos"] for r in vis if not math.isnan(r["plain_pos"])]
        pax = [r["plain_axis"] for r in vis if not math.isnan(r["plain_axis"])]
        ratio = rms(ppos) / rms(pos) if pos else math.nan
        print(f"{label:>10}  rings {len(vis):3d} visible, {len(found):3d} found | "
              f"position RMS {rms(pos):.3f} max {max(pos, default=math.nan):.3f} mm | "
              f"axis RMS {rms(ax):.3f} max {max(ax, default=math.nan):.3f} deg | "
              f"plain: position RMS {rms(ppos):.3f} max {max(ppos, default=math.nan):.2f} mm, "
              f"axis RMS {rms(pax):.3f} deg | ratio {ratio:.1f}x")
        return (rms(pos), max(pos, default=math.nan), rms(ax), max(ax, default=math.nan), ratio,
                len(found) == len(vis))

    print()
    for size in sizes:
        report(f"{size[0]}x{size[1]}", [r for r in rows if r["size"] == size])
    print()
    for lo, hi in ((0, 20), (20, 35), (35, 90)):
        report(f"tilt {lo}-{hi if hi < 90 else ''}", [r for r in rows if lo <= r["tilt"] < hi])
    print()
    pos_rms, pos_max, ax_rms, ax_max, ratio, all_found = report("all", rows)
    missed = [r for r in rows if r["visible"] and not r["found"]]
    for r in missed:
        print(f"  missed: {r['size'][0]}x{r['size'][1]} scene {r['scene']} {r['marker']}: {r['reason']}")
    worst = sorted((r for r in rows if r["found"]), key=lambda r: -r["pos"])[: args.worst]
    for r in worst:
        print(f"  worst: {r['size'][0]}x{r['size'][1]} scene {r['scene']} {r['marker']} tilt "
              f"{r['tilt']:.1f} deg: position {r['pos']:.3f} mm, axis {r['axis']:.3f} deg, "
              f"reprojection {r['reproj']:.3f} px")
    ok = (pos_rms <= 0.15 and pos_max <= 0.5 and ax_rms <= 0.25 and ax_max <= 1.0 and ratio >= 5.0
          and all_found)
    print(f"\ntargets (position RMS <= 0.15 mm, max <= 0.5; axis RMS <= 0.25 deg, max <= 1; "
          f"every visible ring found; >= 5x the plain method): {'met' if ok else 'NOT met'} "
          f"({wall:.0f} s)")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
