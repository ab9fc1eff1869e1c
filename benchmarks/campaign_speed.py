"""The simulated campaign end to end: wall time and recording size.

    python benchmarks/campaign_speed.py [--frames 3] [--speed S] [--configs LIST]

Runs `ruanvision campaign` (all 49 configurations of the simulated rig by
default, three frames a step) into a temporary folder and prints the wall time
(target: under 60 s on this 2-core machine), the recording's size per
configuration (target: at most 1 MB), and the steps measured and failed; and,
first, what `campaign --dry-run` estimated for the same run, against what it took.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--speed", type=float, default=None)
    ap.add_argument("--configs", default=None)
    ap.add_argument("--rig", default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "campaign"
        cmd = [sys.executable, "-m", "ruanvision", "campaign", "--out", str(out), "--no-progress",
               "--json", "--frames", str(args.frames)]
        for flag, value in (("--speed", args.speed), ("--configs", args.configs), ("--rig", args.rig)):
            if value is not None:
                cmd += [flag, str(value)]
        dry = subprocess.run([*cmd, "--dry-run"], capture_output=True, text=True)
        if dry.returncode != 0:
            print(dry.stderr, file=sys.stderr)
            sys.exit(f"the dry run failed with exit status {dry.returncode}")
        est = json.loads(dry.stdout)["estimate"]
        t0 = time.monotonic()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.monotonic() - t0
        if proc.returncode != 0:
            print(proc.stderr, file=sys.stderr)
            sys.exit(f"campaign failed with exit status {proc.returncode}")
        summary = json.loads(proc.stdout)
        rrd = out / "campaign.rrd"
        size = rrd.stat().st_size
        frames = sum(f.stat().st_size for f in (out / "frames").rglob("*.jpg"))
        n = summary["steps"]
        print(f"campaign of {n} steps, {args.frames} frames a step: {wall:.1f} s wall "
              f"(process; the run itself {summary['wall_s']:.1f} s; target < 60 s)")
        print(f"recording {size / 1e6:.2f} MB = {size / n / 1e6:.3f} MB per configuration "
              f"(target <= 1 MB); frames kept {frames / 1e6:.2f} MB")
        print(f"failed steps: {len(summary['failed'])}")
        per = (est["render_s"] or 0.0) + est["track_s"]
        print(f"the dry run estimated {est['total_s']:.1f} s for the run ({est['waiting_s']:.1f} s waiting, "
              f"{est['frames']} frames at {per:.3f} s, {est['kept_frames']} encoded at "
              f"{est['encode_s']:.3f} s); it took {summary['wall_s']:.1f} s "
              f"({100 * (est['total_s'] / summary['wall_s'] - 1):+.0f} %)")


if __name__ == "__main__":
    main()
