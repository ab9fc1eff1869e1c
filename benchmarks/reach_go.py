"""`reach --go` on the simulated rig: random targets inside the measured workspace, and outside.

    python benchmarks/reach_go.py --model recordings/bench-duty/model.json [--targets 30]
        [--outside 5] [--seed 1] [--out DIR]

Draws targets uniformly inside the convex hull of the end-effector positions the
model was fitted on (benchmarks/duty_model.py makes one), and a few outside it,
and drives the simulated robot to each with the closed loop (1 mm tolerance, at
most 10 iterations), each target in its own campaign folder under DIR. Prints per
target the iterations and the final miss, then how many inside targets came
within 1 mm, the median and largest number of iterations, and whether every
outside target was reported as outside. Targets (issue 15): all within 1 mm,
median <= 4 iterations, none over 10, every outside target reported.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

from ruanvision import devices
from ruanvision.model import LearnedModel
from ruanvision.reach import go


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--targets", type=int, default=30)
    ap.add_argument("--outside", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tolerance-mm", type=float, default=1.0)
    ap.add_argument("--max-iterations", type=int, default=10)
    ap.add_argument("--out", type=Path, default=Path("recordings/bench-reach"))
    ap.add_argument("--speed", type=float)
    args = ap.parse_args()
    model = LearnedModel.load(args.model)
    P = np.asarray(model.info["end_effector_mm"])
    hull = Delaunay(P)
    rng = np.random.default_rng(args.seed)
    lo, hi = P.min(axis=0), P.max(axis=0)
    inside: list[np.ndarray] = []
    while len(inside) < args.targets:
        t = rng.uniform(lo, hi)
        if hull.find_simplex(t[None])[0] >= 0:
            inside.append(t)
    outside: list[np.ndarray] = []
    while len(outside) < args.outside:
        t = rng.uniform(lo - 15.0, hi + 15.0)
        if hull.find_simplex(t[None])[0] < 0:
            outside.append(t)
    shutil.rmtree(args.out, ignore_errors=True)
    rows = []
    t0 = time.monotonic()
    for k, (t, kind) in enumerate([(t, "inside") for t in inside] + [(t, "outside") for t in outside]):
        hw = devices.open_campaign_hardware(model.rig, port="sim", speed=args.speed)
        r = go(model, hw, args.out / f"target-{k:02d}", t, tolerance_mm=args.tolerance_mm,
               max_iterations=args.max_iterations)
        rows.append((kind, r))
        print(f"{k:2d} {kind:7s} ({t[0]:6.1f}, {t[1]:6.1f}, {t[2]:6.1f}) mm: "
              + (f"reached, {r.miss_mm:.2f} mm in {len(r.iterations)} iteration(s)" if r.reached
                 else f"stopped after {len(r.iterations)} iteration(s): {r.stopped}"), flush=True)
    ins = [r for kind, r in rows if kind == "inside"]
    its = np.array([len(r.iterations) for r in ins])
    reached = sum(r.reached for r in ins)
    outs = [r for kind, r in rows if kind == "outside"]
    told = sum(("outside the workspace" in r.stopped) and not r.iterations for r in outs)
    print(f"inside the hull: {reached} of {len(ins)} within {args.tolerance_mm:g} mm; iterations "
          f"median {np.median(its):g}, max {its.max()}; outside: {told} of {len(outs)} reported as "
          f"outside; {time.monotonic() - t0:.0f} s wall")
    ok = reached == len(ins) and np.median(its) <= 4 and its.max() <= 10 and told == len(outs)
    print(f"targets (all within 1 mm, median <= 4, none over 10, outside reported): "
          f"{'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
