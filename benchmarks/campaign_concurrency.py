"""Two runs at once on one campaign folder, 20 times: the folder stays valid every time.

    python benchmarks/campaign_concurrency.py [--pairs 20] [--seed 1] [--configs 6] [--speed 400]

Each round starts two real processes (``python -m ruanvision``) on the same
folder, the second 0 to 0.5 s after the first, chosen at random among
``campaign --out DIR`` (a new campaign), ``campaign --resume DIR``, ``dataset DIR``
and ``reprocess DIR/campaign.rrd --out DIR-re`` (two of those share their
--out); one run of the pair is stopped with SIGTERM at a random moment in a
third of the rounds. After each round the folder is checked
(:func:`ruanvision.campaign.repair.verify_folder`: the journal reads, no step
twice, every frame as committed, measurements.csv and campaign.rrd holding
exactly the journal's steps) and the committed steps are compared with the
round before: none may be lost or changed. Prints a line per round, then the
figures; targets: invalid folders 0, steps lost 0, tracebacks 0, exits other
than 0, 2 or a SIGTERM stop 0, and every refused run named the holder's PID.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ruanvision.campaign.journal import JOURNAL_NAME, read_journal
from ruanvision.campaign.repair import verify_folder
from ruanvision.configs import all_configurations

KINDS = ("new", "resume", "dataset", "reprocess")


def argv_for(kind: str, folder: Path, configs: str, speed: float, round_no: int) -> list[str]:
    run = ["--no-progress", "--no-rest-check", "--speed", str(speed)]
    if kind == "new":
        return ["campaign", "--out", str(folder), "--configs", configs, "--frames", "1", *run]
    if kind == "resume":
        return ["campaign", "--resume", str(folder), *run]
    if kind == "dataset":
        return ["dataset", str(folder)]
    return ["reprocess", str(folder / "campaign.rrd"), "--out", f"{folder}-re{round_no}", "--no-progress"]


def committed(folder: Path) -> dict[int, str]:
    """Step index -> its journal line, of the steps the journal holds now."""
    try:
        contents = read_journal(folder / JOURNAL_NAME)
    except Exception:
        return {}
    return {int(s["index"]): json.dumps(s, sort_keys=True) for s in contents.steps}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--configs", type=int, default=6, help="configurations in the plan")
    ap.add_argument("--speed", type=float, default=400.0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    configs = ",".join(c.code for c in list(all_configurations(2))[: args.configs])
    env = {**os.environ, "CI": "1"}
    figures = {"runs": 0, "ran": 0, "refused_busy": 0, "refused_other": 0, "stopped": 0,
               "tracebacks": 0, "bad_exits": 0, "refusals_without_pid": 0, "invalid": 0,
               "steps_lost": 0}
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "campaign"
        before: dict[int, str] = {}
        for r in range(1, args.pairs + 1):
            kinds = [rng.choice(KINDS), rng.choice(KINDS)]
            if not (folder / JOURNAL_NAME).exists() and "new" not in kinds:
                kinds[0] = "new"  # something to work on
            # SIGTERM stops a campaign cleanly (143); the other commands it would simply kill.
            stoppable = [i for i, k in enumerate(kinds) if k in ("new", "resume")]
            stop = rng.choice(stoppable) if stoppable and rng.random() < 1 / 3 else None
            procs = []
            for i, kind in enumerate(kinds):
                if i:
                    time.sleep(rng.uniform(0.0, 0.5))
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "ruanvision", *argv_for(kind, folder, configs, args.speed, r)],
                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env))
            if stop is not None:
                time.sleep(rng.uniform(0.5, 6.0))
                if procs[stop].poll() is None:
                    procs[stop].send_signal(signal.SIGTERM)
            said = []
            for kind, p in zip(kinds, procs, strict=True):
                _, err = p.communicate(timeout=600)
                figures["runs"] += 1
                code = p.returncode
                if "Traceback" in err:
                    figures["tracebacks"] += 1
                if code not in (0, 2, 143, -signal.SIGTERM):
                    figures["bad_exits"] += 1
                if code == 0:
                    figures["ran"] += 1
                elif code in (143, -signal.SIGTERM):  # before its handler is set: the default
                    figures["stopped"] += 1
                elif "in use by another ruanvision" in err:
                    figures["refused_busy"] += 1
                    if "PID " not in err:
                        figures["refusals_without_pid"] += 1
                else:
                    figures["refused_other"] += 1
                last = err.strip().splitlines()[-1] if err.strip() else ""
                said.append(f"{kind}={code}" + (f" ({last[:90]})" if code not in (0,) and last else ""))
            problems = verify_folder(folder) if (folder / JOURNAL_NAME).exists() else []
            after = committed(folder)
            lost = [i for i, line in before.items() if after.get(i) != line]
            figures["invalid"] += bool(problems)
            figures["steps_lost"] += len(lost)
            print(f"round {r:2d}: {'; '.join(said)}; {len(after)} step(s) committed"
                  + (f"; INVALID: {problems[0]}" if problems else "")
                  + (f"; LOST steps {lost}" if lost else ""), flush=True)
            before = after
    wall = time.monotonic() - t_start
    print(f"\n{args.pairs} pairs, {figures['runs']} runs in {wall:.0f} s: {figures['ran']} ran to the end, "
          f"{figures['stopped']} stopped by SIGTERM, {figures['refused_busy']} refused as the folder "
          f"was in use, {figures['refused_other']} refused otherwise (a campaign already there, "
          "nothing to resume or re-process yet)")
    for key in ("invalid", "steps_lost", "tracebacks", "bad_exits", "refusals_without_pid"):
        print(f"  {key.replace('_', ' ')}: {figures[key]} (target 0)")
    ok = all(figures[k] == 0 for k in ("invalid", "steps_lost", "tracebacks", "bad_exits",
                                       "refusals_without_pid"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
