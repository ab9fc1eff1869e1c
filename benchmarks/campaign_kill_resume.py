"""Kill a simulated campaign with SIGKILL at random moments, resume it each time.

    python benchmarks/campaign_kill_resume.py [--kills 10] [--seed 1]

Target: after ten kills and resumes, the campaign ends with each of the 49
configurations measured exactly once and a recording that `rerun rrd verify`
accepts. Prints every kill (when, how many steps were committed), then the checks.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def committed(folder: Path) -> int:
    try:
        data = (folder / "journal.jsonl").read_bytes()
    except FileNotFoundError:
        return 0
    return sum(1 for line in data.splitlines() if b'"type":"step"' in line)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--speed", type=float, default=None)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    env = {**os.environ, "CI": "1"}
    base = [sys.executable, "-m", "ruanvision", "campaign", "--no-progress"]
    if args.speed:
        base += ["--speed", str(args.speed)]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "campaign"
        kills = 0
        while kills < args.kills:
            started = (folder / "journal.jsonl").exists()
            cmd = [*base, "--resume", str(folder)] if started else [*base, "--out", str(folder)]
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
            delay = rng.uniform(0.5, 6.0)
            time.sleep(delay)
            if proc.poll() is not None:
                err = proc.stderr.read().decode().strip()
                proc.stderr.close()
                if proc.returncode != 0:
                    sys.exit(f"the campaign stopped by itself ({proc.returncode}): {err}")
                print(f"kill {kills + 1}: the campaign had already finished")
                break
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            proc.stderr.close()
            kills += 1
            print(f"kill {kills}: SIGKILL after {delay:.1f} s "
                  f"({'resumed' if started else 'new'} run), {committed(folder)} steps committed")
        proc = subprocess.run([*base, "--resume", str(folder), "--json"], capture_output=True,
                              text=True, env=env)
        if proc.returncode != 0:
            sys.exit(f"final resume failed ({proc.returncode}): {proc.stderr.strip()}")
        records = [json.loads(line) for line in (folder / "journal.jsonl").read_text().splitlines()]
        steps = [r for r in records if r["type"] == "step"]
        counts = collections.Counter(s["config"] for s in steps)
        plan = records[0]["plan"]
        once = all(counts[p["config"]] == 1 for p in plan) and len(steps) == len(plan)
        print(f"configurations planned {len(plan)}, steps recorded {len(steps)}, "
              f"each exactly once: {once}")
        verify = subprocess.run(["rerun", "rrd", "verify", str(folder / "campaign.rrd")],
                                capture_output=True, text=True, env=env)
        print(f"rerun rrd verify campaign.rrd: {'ok' if verify.returncode == 0 else 'FAILED'}")
        if verify.returncode != 0:
            print(verify.stderr.strip()[-2000:])
        if not once or verify.returncode != 0:
            sys.exit(1)


if __name__ == "__main__":
    main()
