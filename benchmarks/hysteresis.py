"""Hysteresis recovered by the cameras: the hysteresis sweep's measured differences against the truth.

    python benchmarks/hysteresis.py [--out DIR] [--levels 25,50,75,100] [--reuse DIR]

Runs `ruanvision campaign --plan hysteresis` on the simulated rig (each duty level
from rest and coming down from full power; X -> XY -> Y and Y -> XY -> X) into
DIR (default recordings/bench-hysteresis), builds hysteresis.csv from what the
cameras measured, and the same table from the simulated robot's own truth at
each step (what its [sim] settings - the alloy's transformation hysteresis, the
bend's play, the timing of the plan - imply). Prints, per point measured from
two sides, the end effector's loading-versus-unloading difference, measured and
implied, and per kind the RMS of each and their ratio. Target (issue 15): the
implied difference recovered within 20 %.
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ruanvision import dataset, hysteresis
from ruanvision.campaign.journal import read_journal

FLOOR_MM = 0.5  # below this the difference drowns in the robot's repeat-to-repeat scatter


def truth_contents(contents):
    """The journal with every step's summary replaced by the simulated truth of its last frame."""
    out = copy.deepcopy(contents)
    for step in out.steps:
        for m in (step.get("truth") or {}).get("markers", []):
            step["summary"][m["name"]] = {"n": 1, "position_mm": m["position_mm"], "axis": m["axis"]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("recordings/bench-hysteresis"))
    ap.add_argument("--levels", default="25,50,75,100")
    ap.add_argument("--reuse", type=Path)
    args = ap.parse_args()
    folder = args.reuse or args.out
    if args.reuse is None:
        cmd = [sys.executable, "-m", "ruanvision", "campaign", "--plan", "hysteresis", "--duty-levels",
               args.levels, "--out", str(folder), "--no-progress", "--json"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(proc.stdout + proc.stderr)
        done = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"campaign {folder}: {done['steps']} steps, {len(done['failed'])} failed")
    contents = read_journal(folder / "journal.jsonl")
    data = dataset.build(contents)
    ee = data.end_effector
    names, n = list(data.rig.marker_names), data.rig.robot.n_segments
    implied = hysteresis.hysteresis_table(truth_contents(contents), names, n)
    key = ["point", "from_a", "from_b"]
    both = data.hysteresis.merge(implied, on=key, suffixes=("", "_implied"))
    col = f"{ee}_d_mm"
    print(f"end effector ({ee}), difference b - a, mm: measured / implied")
    for _, r in both.iterrows():
        print(f"  {r['point']:12s} {r['kind']:9s} from {r['from_a']:5s} vs {r['from_b']:10s} "
              f"{r[col]:6.2f} / {r[col + '_implied']:6.2f}")
    worst = 0.0
    for kind, g in both.groupby("kind"):
        big = g[g[col + "_implied"] >= FLOOR_MM]
        if big.empty:
            print(f"{kind}: no implied difference above {FLOOR_MM} mm")
            continue
        m, t = big[col].to_numpy(float), big[col + "_implied"].to_numpy(float)
        rms_m, rms_t = float(np.sqrt(np.mean(m**2))), float(np.sqrt(np.mean(t**2)))
        rel = np.abs(m - t) / t
        worst = max(worst, abs(rms_m / rms_t - 1))
        print(f"{kind}: {len(big)} point pair(s) with an implied difference >= {FLOOR_MM} mm: RMS "
              f"measured {rms_m:.2f} mm, implied {rms_t:.2f} mm (ratio {rms_m / rms_t:.3f}); per pair "
              f"median relative error {100 * np.median(rel):.1f} %, largest {100 * rel.max():.1f} %")
    print(f"target (implied difference recovered within 20 %): {'met' if worst <= 0.2 else 'NOT met'} "
          f"(RMS off by {100 * worst:.1f} % at worst)")


if __name__ == "__main__":
    main()
