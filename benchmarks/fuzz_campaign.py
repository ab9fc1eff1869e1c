"""Fuzz the campaign folder: mutated journal lines, frames and recordings at --resume and dataset.

    python benchmarks/fuzz_campaign.py [--cases 10000] [--seed 1] [--subprocess 40] [--only NAMES]
                                       [--keep DIR]

Each case copies a small finished (or half-finished) campaign folder, mutates it
(1 to 3 of: journal lines deleted, duplicated, swapped, cut, replaced by other
JSON or bytes; a field of a record given another type, a huge, negative or
non-finite number, deep nesting; bits flipped; frames deleted, zeroed, cut,
flipped, swapped, taken from another campaign, replaced by a folder, a FIFO, a
link to /dev/zero or a 2 GB sparse file; the recording deleted, cut, flipped or
another campaign's) and runs one command on it, in this process
(``ruanvision.cli.main(argv)``, SystemExit caught; ``campaign --resume`` runs on
the fake driver and 8x8 frames of the tests, sometimes with --recover-frames).
A sample then runs as real subprocesses (``campaign --dry-run --resume`` and
``dataset``: no hardware) for the real exit status. Per target it prints, all
of which must be 0 (the format of ``benchmarks/fuzz_inputs.py``):

- tracebacks: an exception escaped the command (in-process), or "Traceback" on
  stderr (subprocess);
- hangs: a case over 30 s (interrupted by SIGALRM);
- bad exits: an exit status other than 0, 1 or 2;
- unclear: a failing case whose stderr is not ``ruanvision: ...`` lines;
- changed: folders whose completed measurements changed: a step whose journal
  line and frames the mutation left intact no longer has that line in the
  journal or those frames on disk;
- refusal wrote: a command that refused (exit 2) but changed a file of the folder (a run
  that began and then failed, exit 1, journals that it did).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from ruanvision.campaign import session  # noqa: E402
from ruanvision.campaign.plan import build_plan  # noqa: E402
from ruanvision.cli import main  # noqa: E402
from ruanvision.clock import ManualClock  # noqa: E402
from ruanvision.configs import Configuration  # noqa: E402
from ruanvision.rig import calibration_dir, load_rig  # noqa: E402
from ruanvision.sim.robot import SimRobot  # noqa: E402
from tests.campaign_fakes import BlankCameraSource, FakeDriver, TruthTracker  # noqa: E402

HANG_S = 30.0
LOCK_NAME = ".ruanvision-lock"
BIG = 2 * 1024 ** 3


# -- the bases: small campaigns on the fake hardware ------------------------------------------

class NoisyCameraSource(BlankCameraSource):
    """8x8 frames of noise: each campaign's frames differ."""

    def __init__(self, rig, robot, clock, seed):
        super().__init__(rig, robot, clock)
        self.rng = np.random.default_rng(seed)

    def grab(self):
        frames = super().grab()
        for name in frames.images:
            frames.images[name] = self.rng.integers(0, 256, (8, 8, 3), dtype=np.uint8)
        return frames


_SEEDS = iter(range(10**6))


def fake_hardware(rig, unplug_at=None):
    clock = ManualClock()
    robot = SimRobot(rig)
    source = NoisyCameraSource(rig, robot, clock, next(_SEEDS))
    driver = FakeDriver(robot, clock, n_segments=rig.robot.n_segments, unplug_at=unplug_at)
    return session.Hardware(driver=driver, cameras=source, tracker=TruthTracker(source, rig),
                            clock=clock, description={"driver": "fake"}, close=driver.close)


def make_campaign(folder: Path, rig, codes: list[str], unplug_at=None) -> Path:
    plan = build_plan(rig.robot.n_segments, rig.campaign, [Configuration.parse(c) for c in codes])
    camp = session.create(folder, rig, plan, {})
    try:
        session.run(camp, fake_hardware(rig, unplug_at), check_rest=False)
    except Exception:
        if unplug_at is None:
            raise
    return folder


@dataclass
class Bases:
    folders: list[Path]  # finished, half-finished
    other: Path  # another campaign (the same plan, other frames)


def make_bases(root: Path) -> Bases:
    import tomlkit

    from ruanvision.rig import parse_rig

    rig = load_rig(calibration_dir() / "ruan-sim.toml")
    doc = tomlkit.parse(rig.text)
    doc.setdefault("campaign", tomlkit.table())["frames"] = 2
    rig = parse_rig(tomlkit.dumps(doc), rig.source)
    codes = ["0/0", "A/0", "0/BC", "B/0"]
    return Bases([make_campaign(root / "done", rig, codes), make_campaign(root / "half", rig, codes, 3)],
                 make_campaign(root / "other", rig, codes))


# -- mutations ----------------------------------------------------------------------------------

JUNK_VALUES: list[Any] = [None, True, False, 0, -1, 1, 2, 99, 10**30, -(10**30), 1e308, -1e308,
                          float("nan"), float("inf"), float("-inf"), 0.5, "", "two", "0", "A/0",
                          "../../etc/passwd", "x" * 5000, [], [1, 2, 3], [[]], {}, {"a": 1},
                          {"type": "step"}, [None] * 3, ["front", "side"]]


def deep(n: int) -> str:
    return "[" * n + "]" * n


def random_value(rng: random.Random) -> Any:
    return rng.choice(JUNK_VALUES)


def _paths(obj: Any, prefix: tuple = (), out: list | None = None, limit: int = 4000) -> list:
    out = [] if out is None else out
    if len(out) > limit:
        return out
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.append((*prefix, k))
            _paths(v, (*prefix, k), out, limit)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.append((*prefix, i))
            _paths(v, (*prefix, i), out, limit)
    return out


def mutate_record(rng: random.Random, rec: Any) -> str:
    """A JSON-aware mutation of one record: a key removed or a value replaced."""
    paths = _paths(rec)
    if not paths:
        return json.dumps(random_value(rng))
    path = rng.choice(paths)
    parent = rec
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    op = rng.randrange(5)
    if op == 0 and isinstance(parent, dict):
        del parent[key]
    elif op == 1 and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
        parent[key] = parent[key] + rng.choice([1, -1, 0.5, 1e9, -1e9])
    elif op == 2 and isinstance(parent, list):
        parent.append(parent[key])
    else:
        parent[key] = random_value(rng)
    text = json.dumps(rec, allow_nan=True)
    if rng.random() < 0.05:  # deep nesting where a value was
        text = text.replace("null", deep(rng.choice([50, 2000, 20000])), 1)
    return text


def mutate_bytes(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 6)):
        if not b:
            b += bytes([rng.randrange(256)])
        i = rng.randrange(len(b))
        op = rng.randrange(4)
        if op == 0:
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            b[i] = rng.choice(b'"[]{},:0123456789-eE\n\\ \x00\xff')
        elif op == 2:
            del b[i:i + rng.randint(1, 40)]
        else:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 20)))
    return bytes(b)


def mutate_journal(rng: random.Random, folder: Path) -> None:
    path = folder / "journal.jsonl"
    lines = path.read_bytes().split(b"\n")[:-1]
    if not lines:
        path.write_bytes(mutate_bytes(rng, path.read_bytes()))
        return
    op = rng.randrange(12)
    k = rng.randrange(len(lines))
    if op == 0 and len(lines) > 1:
        del lines[rng.randrange(1, len(lines))]
    elif op == 1:
        lines.insert(rng.randrange(1, len(lines) + 1), lines[k])
    elif op == 2 and len(lines) > 2:
        i, j = rng.sample(range(1, len(lines)), 2)
        lines[i], lines[j] = lines[j], lines[i]
    elif op == 3:
        lines[k] = lines[k][: rng.randrange(len(lines[k]) + 1)]
    elif op == 4:
        path.write_bytes(path.read_bytes()[: rng.randrange(path.stat().st_size + 1)])
        return
    elif op == 5:
        lines.insert(rng.randrange(1, len(lines) + 1), json.dumps(random_value(rng)).encode())
    elif op == 6:
        lines[k] = mutate_bytes(rng, lines[k])
    elif op == 7:
        path.write_bytes(mutate_bytes(rng, path.read_bytes()))
        return
    else:  # JSON-aware, most often on a step record
        steps = [i for i, ln in enumerate(lines) if b'"type":"step"' in ln]
        i = rng.choice(steps) if steps and rng.random() < 0.8 else k
        try:
            rec = json.loads(lines[i])
        except ValueError:
            rec = None
        lines[i] = mutate_record(rng, rec).encode()
    path.write_bytes(b"".join(ln + b"\n" for ln in lines))


def _frames(folder: Path) -> list[Path]:
    return sorted((folder / "frames").glob("step-*/*.jpg"))


def mutate_frames(rng: random.Random, folder: Path, bases: Bases) -> None:
    frames = [f for f in _frames(folder) if f.is_file() and not f.is_symlink()]
    if not frames:
        return
    f = rng.choice(frames)
    op = rng.randrange(12)
    if op == 0:
        f.unlink()
    elif op == 1:
        f.write_bytes(b"\0" * f.stat().st_size)
    elif op == 2:
        f.write_bytes(f.read_bytes()[: rng.randrange(f.stat().st_size + 1)])
    elif op == 3:
        f.write_bytes(mutate_bytes(rng, f.read_bytes()))
    elif op == 4:
        g = rng.choice(frames)
        a, b = f.read_bytes(), g.read_bytes()
        f.write_bytes(b)
        g.write_bytes(a)
    elif op == 5:
        other = bases.other / f.relative_to(folder)
        if other.exists():
            shutil.copy(other, f)
    elif op == 6:
        f.unlink()
        f.mkdir()
    elif op == 7:
        f.unlink()
        os.mkfifo(f)
    elif op == 8:
        f.unlink()
        f.symlink_to("/dev/zero")
    elif op == 9:
        with open(f, "r+b") as fh:
            fh.truncate(BIG)
    elif op == 10:
        shutil.rmtree(f.parent)
    else:
        shutil.rmtree(folder / "frames")


def mutate_recording(rng: random.Random, folder: Path, bases: Bases) -> None:
    rrd = folder / "campaign.rrd"
    op = rng.randrange(6)
    if not rrd.is_file() or rrd.is_symlink():
        return
    if op == 0:
        rrd.unlink()
    elif op == 1:
        rrd.write_bytes(rrd.read_bytes()[: rng.randrange(rrd.stat().st_size + 1)])
    elif op == 2:
        rrd.write_bytes(mutate_bytes(rng, rrd.read_bytes()))
    elif op == 3:
        shutil.copy(bases.other / "campaign.rrd", rrd)
    elif op == 4:
        rrd.write_bytes(b"")
    else:
        rrd.unlink()
        os.mkfifo(rrd)


def mutate(rng: random.Random, folder: Path, bases: Bases) -> None:
    for _ in range(rng.choice([1, 1, 1, 2, 3])):
        r = rng.random()
        if r < 0.6:
            mutate_journal(rng, folder)
        elif r < 0.88:
            mutate_frames(rng, folder, bases)
        else:
            mutate_recording(rng, folder, bases)


# -- what must not change -------------------------------------------------------------------------

def _digest(p: Path) -> str:
    try:
        if p.is_symlink():
            return "link:" + os.readlink(p)
        if not p.is_file():
            return "fifo" if p.is_fifo() else "dir" if p.is_dir() else "other"
        size = p.stat().st_size
        if size > 64 * 1024 ** 2:
            return f"size:{size}"
        return hashlib.sha256(p.read_bytes()).hexdigest()
    except OSError as exc:
        return f"error:{exc.errno}"


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): _digest(p) for p in sorted(folder.rglob("*"))
            if p.name != LOCK_NAME and not p.is_dir()}


def intact_steps(base: Path, folder: Path) -> dict[str, str]:
    """The journal lines (by step) and frames the mutation left as they were: the completed
    measurements that must survive whatever the command does."""
    base_lines = (base / "journal.jsonl").read_bytes().split(b"\n")
    now = (folder / "journal.jsonl").read_bytes().split(b"\n") if (folder / "journal.jsonl").is_file() else []
    out: dict[str, str] = {}
    for line in base_lines:
        if b'"type":"step"' not in line or now.count(line) != 1:
            continue
        index = json.loads(line)["index"]
        step = f"frames/step-{index:04d}"
        base_frames = {str(p.relative_to(base)): _digest(p) for p in (base / step).glob("*")}
        now_frames = {k: _digest(folder / k) for k in base_frames}
        if base_frames == now_frames:
            out[f"line:{index}"] = line.decode()
            out.update(base_frames)
    return out


def still_there(folder: Path, intact: dict[str, str]) -> str:
    lines = (folder / "journal.jsonl").read_bytes().decode(errors="replace").split("\n") \
        if (folder / "journal.jsonl").is_file() else []
    for key, want in intact.items():
        if key.startswith("line:"):
            if want not in lines:
                return f"the journal line of step {key[5:]} is gone"
        elif _digest(folder / key) != want:
            return f"{key} changed"
    return ""


# -- targets ------------------------------------------------------------------------------------

@dataclass
class Target:
    name: str
    share: float
    argv: Callable[[random.Random, Path], list[str]]


TARGETS = [
    Target("campaign --resume", 0.6, lambda rng, d: [
        "campaign", "--resume", str(d), "--no-progress", "--no-rest-check",
        *(["--recover-frames"] if rng.random() < 0.2 else [])]),
    Target("dataset", 0.4, lambda rng, d: ["dataset", str(d)]),
]


# -- running ------------------------------------------------------------------------------------

class _Hang(BaseException):
    pass


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise _Hang()


@dataclass
class Tally:
    cases: int = 0
    exits: dict[int, int] = field(default_factory=dict)
    tracebacks: int = 0
    hangs: int = 0
    bad_exits: int = 0
    unclear: int = 0
    changed: int = 0
    refusal_wrote: int = 0
    seconds: float = 0.0
    examples: list[str] = field(default_factory=list)

    def note(self, text: str) -> None:
        if len(self.examples) < 5:
            self.examples.append(text)


def unclear_error(code: int, err: str) -> bool:
    if code == 0:
        return False
    lines = [ln for ln in err.splitlines() if ln.strip()]
    return not lines or any(not ln.startswith(("ruanvision: ", "note: ")) for ln in lines)


def run_in_process(argv: list[str]) -> tuple[int | None, str, BaseException | None]:
    out, err = io.StringIO(), io.StringIO()
    signal.setitimer(signal.ITIMER_REAL, HANG_S)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code: int | None = main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except BaseException as exc:  # _Hang, or a traceback a user would see
        return None, err.getvalue(), exc
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    return code, err.getvalue(), None


def _remove(folder: Path) -> None:
    for p in folder.rglob("*"):
        if p.is_fifo() or p.is_symlink():
            p.unlink()
    shutil.rmtree(folder, ignore_errors=True)


def one_case(rng: random.Random, bases: Bases, root: Path, name: str, i: int) -> tuple[Path, Path]:
    base = rng.choice(bases.folders)
    folder = root / f"{name.replace(' ', '').replace('-', '')}-{i:05d}"
    shutil.copytree(base, folder)
    mutate(rng, folder, bases)
    return base, folder


def fuzz(counts: dict[str, int], seed: int, bases: Bases, root: Path, keep: Path | None) -> dict[str, Tally]:
    import ruanvision.commands.campaign as cc

    cc.open_hardware = lambda rig, args: fake_hardware(rig)  # the fake driver and frames
    tallies = {t.name: Tally() for t in TARGETS if counts.get(t.name)}
    signal.signal(signal.SIGALRM, _on_alarm)
    for t in TARGETS:
        if t.name not in tallies:
            continue
        tally = tallies[t.name]
        for i in range(counts[t.name]):
            rng = random.Random(f"{seed}:{t.name}:{i}")
            base, folder = one_case(rng, bases, root, t.name, i)
            intact = intact_steps(base, folder)
            before = snapshot(folder)
            argv = t.argv(rng, folder)
            t0 = time.monotonic()
            code, err, exc = run_in_process(argv)
            tally.seconds += time.monotonic() - t0
            tally.cases += 1
            bad = ""
            if isinstance(exc, _Hang):
                tally.hangs += 1
                bad = "hang"
            elif exc is not None:
                tally.tracebacks += 1
                bad = f"{type(exc).__name__}: {str(exc)[:200]}"
            else:
                assert code is not None
                tally.exits[code] = tally.exits.get(code, 0) + 1
                if code not in (0, 1, 2):
                    tally.bad_exits += 1
                    bad = f"exit {code}"
                elif unclear_error(code, err):
                    tally.unclear += 1
                    bad = f"unclear error output: {err.strip()[:300]!r}"
            if not isinstance(exc, _Hang):
                gone = still_there(folder, intact)
                if gone:
                    tally.changed += 1
                    bad = bad or f"completed measurement changed: {gone}"
                if code == 2 and snapshot(folder) != before:
                    after = snapshot(folder)
                    diff = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
                    tally.refusal_wrote += 1
                    bad = bad or f"exit {code} but changed {diff[:3]}: {err.strip()[:200]!r}"
            if bad:
                tally.note(f"case {i}: {bad}")
                if keep is not None:
                    with contextlib.suppress(shutil.Error, OSError):  # FIFOs are not copied
                        shutil.copytree(folder, keep / folder.name, symlinks=True, dirs_exist_ok=True)
            _remove(folder)
    return tallies


def sample_subprocesses(n: int, seed: int, bases: Bases, root: Path) -> dict[str, Tally]:
    """Real processes on mutated folders: commands that need no hardware."""
    targets = {"campaign --dry-run": ["campaign", "--dry-run", "--resume"], "dataset": ["dataset"]}
    tallies = {name: Tally() for name in targets}
    rng = random.Random(f"{seed}:subprocess")
    env = {**os.environ, "PYTHONPATH": str(REPO), "CI": "1"}
    for i in range(n):
        name = rng.choice(list(targets))
        _, folder = one_case(random.Random(f"{seed}:sub:{i}"), bases, root, "sub", i)
        tally = tallies[name]
        tally.cases += 1
        t0 = time.monotonic()
        try:
            done = subprocess.run([sys.executable, "-m", "ruanvision", *targets[name], str(folder)],
                                  capture_output=True, text=True, timeout=HANG_S, env=env)
        except subprocess.TimeoutExpired:
            tally.hangs += 1
            _remove(folder)
            continue
        tally.seconds += time.monotonic() - t0
        tally.exits[done.returncode] = tally.exits.get(done.returncode, 0) + 1
        if "Traceback" in done.stderr:
            tally.tracebacks += 1
            tally.note(f"case {i}: traceback: {done.stderr.strip().splitlines()[-1][:200]}")
        elif done.returncode not in (0, 1, 2):
            tally.bad_exits += 1
            tally.note(f"case {i}: exit {done.returncode}: {done.stderr.strip()[:200]}")
        elif unclear_error(done.returncode, done.stderr):
            tally.unclear += 1
            tally.note(f"case {i}: unclear error output: {done.stderr.strip()[:200]!r}")
        _remove(folder)
    return tallies


def report(title: str, tallies: dict[str, Tally]) -> int:
    print(f"\n{title}")
    print(f"{'target':22s} {'cases':>6s} {'exit 0/1/2':>15s} {'tracebacks':>10s} {'hangs':>6s} "
          f"{'bad exits':>9s} {'unclear':>7s} {'changed':>7s} {'refusal wrote':>13s} {'ms/case':>8s}")
    failures = 0
    for name, t in tallies.items():
        if not t.cases:
            continue
        exits = "/".join(str(t.exits.get(c, 0)) for c in (0, 1, 2))
        print(f"{name:22s} {t.cases:6d} {exits:>15s} {t.tracebacks:10d} {t.hangs:6d} {t.bad_exits:9d} "
              f"{t.unclear:7d} {t.changed:7d} {t.refusal_wrote:13d} "
              f"{1000 * t.seconds / max(t.cases, 1):8.0f}")
        for ex in t.examples:
            print(f"    {ex}")
        failures += t.tracebacks + t.hangs + t.bad_exits + t.unclear + t.changed + t.refusal_wrote
    total = sum(t.cases for t in tallies.values())
    print(f"{'all':22s} {total:6d}  failures: {failures}")
    return failures


def main_(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=10_000, help="in-process cases in all")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--subprocess", type=int, default=40, help="cases run as real subprocesses")
    ap.add_argument("--only", help="comma-separated target names (as printed) to run")
    ap.add_argument("--keep", type=Path, help="copy every failing case into this folder")
    args = ap.parse_args(argv)
    targets = TARGETS
    if args.only:
        wanted = {w.strip() for w in args.only.split(",")}
        targets = [t for t in TARGETS if t.name in wanted]
        if not targets:
            ap.error(f"--only: no target among {', '.join(t.name for t in TARGETS)}")
    share = sum(t.share for t in targets)
    counts = {t.name: max(1, round(args.cases * t.share / share)) for t in targets}
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
    os.environ.pop("RERUN", None)  # the recordings are part of what is fuzzed
    os.environ["CI"] = "1"
    with tempfile.TemporaryDirectory(prefix="ruanvision-fuzz-campaign-") as tmp:
        root = Path(tmp)
        bases = make_bases(root / "bases")
        (root / "cases").mkdir()
        t0 = time.monotonic()
        inproc = fuzz(counts, args.seed, bases, root / "cases", args.keep)
        failures = report(f"in-process: {sum(counts.values())} cases, seed {args.seed}, "
                          f"{time.monotonic() - t0:.0f} s", inproc)
        if args.subprocess:
            (root / "sub").mkdir()
            t0 = time.monotonic()
            sub = sample_subprocesses(args.subprocess, args.seed, bases, root / "sub")
            failures += report(f"subprocesses: {args.subprocess} cases, real exit status, "
                               f"{time.monotonic() - t0:.0f} s", sub)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main_())
