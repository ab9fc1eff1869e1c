"""The learned model from a duty campaign of at most 30 minutes of robot time.

    python benchmarks/duty_model.py [--out DIR] [--levels 40,70,100] [--reuse DIR] [--folds 10]

Runs `ruanvision campaign --plan duty` on the simulated rig (each spring alone and
the pairs a segment allows at the duty levels, every point from rest) into DIR
(default recordings/bench-duty), checks that its plan's robot time is at most 30
minutes, then `ruanvision model fit` with cross-validation by held-out points,
and prints the end effector's held-out error of the learned model, the fitted
PCC model (activation = duty) and the nearest measured point. Targets (issue 15):
learned <= 1.0 mm RMS and no worse than the fitted PCC. --reuse DIR fits the
campaign already in DIR. The model goes to DIR/model.json (benchmarks/reach_go.py
drives with it).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROBOT_TIME_LIMIT_S = 30 * 60


def run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        print(proc.stdout + proc.stderr, file=sys.stderr)
        raise SystemExit(f"failed: {' '.join(cmd)}")
    return proc.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("recordings/bench-duty"))
    ap.add_argument("--levels", default="40,70,100")
    ap.add_argument("--reuse", type=Path, help="fit the campaign already in this folder")
    ap.add_argument("--folds", type=int, default=10)
    ap.add_argument("--speed", type=float)
    args = ap.parse_args()
    rv = [sys.executable, "-m", "ruanvision"]
    folder = args.reuse or args.out
    plan = [*rv, "campaign", "--plan", "duty", "--duty-levels", args.levels]
    dry = run([*plan, "--dry-run"])
    summary = next(line for line in dry.splitlines() if "robot time" in line)
    print(f"duty plan (levels {args.levels} %): {summary}")
    if args.reuse is None:
        t0 = time.monotonic()
        cmd = [*plan, "--out", str(folder), "--no-progress", "--json"]
        if args.speed:
            cmd += ["--speed", str(args.speed)]
        done = json.loads(run(cmd).strip().splitlines()[-1])
        print(f"campaign {folder}: {done['steps']} steps, {len(done['failed'])} failed, "
              f"{time.monotonic() - t0:.0f} s wall")
    journal = [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines()]
    steps = [r for r in journal if r.get("type") == "step"]
    from ruanvision.campaign.plan import Plan, Step
    from ruanvision.campaign.session import from_header

    _, recorded = from_header(journal[0], str(folder))
    robot_s = Plan(tuple(Step.from_dict(d, 2, recorded.settings) for d in journal[0]["plan"]),
                   recorded.settings).duration_s()
    print(f"robot time of the plan: {robot_s / 60:.1f} min (limit {ROBOT_TIME_LIMIT_S / 60:.0f}); "
          f"{len(steps)} steps measured")
    model = folder / "model.json"
    out = json.loads(run([*rv, "model", "fit", str(folder), "--out", str(model), "--folds",
                          str(args.folds), "--json"]))
    e = out["cross_validation"]["end_effector_error"]
    print(f"end effector, held out ({args.folds} folds over {e['points']} points), mm:")
    for name in ("learned", "pcc", "nearest"):
        r = e[name]
        print(f"  {name:8s} RMS {r['rms_mm']:6.2f}  median {r['median_mm']:6.2f}  max {r['max_mm']:6.2f}")
    ok = (robot_s <= ROBOT_TIME_LIMIT_S and e["learned"]["rms_mm"] <= 1.0
          and e["learned"]["rms_mm"] <= e["pcc"]["rms_mm"])
    print(f"targets (<= 30 min robot time, learned <= 1.0 mm RMS and <= fitted PCC): "
          f"{'met' if ok else 'NOT met'}; model in {model}")


if __name__ == "__main__":
    main()
