"""Campaign-folder cases for ``benchmarks/fuzz_inputs.py``: mutated journals, frames, recordings.

A case copies a small finished (or half-finished) campaign folder, made once on
the fake driver and 8x8 frames of the tests, and mutates it: 1 to 3 of journal
lines deleted, duplicated, swapped, cut, replaced by other JSON or bytes; a
field of a record given another type, a huge, negative or non-finite number,
deep nesting; bits flipped; frames deleted, zeroed, cut, flipped, swapped, taken
from another campaign, replaced by a folder, a FIFO, a link to /dev/zero or a
2 GB sparse file; the recording deleted, cut, flipped, emptied, made a FIFO or
another campaign's. ``campaign --resume`` runs on the same fake hardware
(:func:`use_fake_hardware`), sometimes with ``--recover-frames``.

The check after each case (:func:`check`): a step whose journal line and frames
the mutation left intact still has that line in the journal and those frames on
disk (its completed measurement did not change), and a command that refused
(exit 2) changed no file of the folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ruanvision.campaign import session
from ruanvision.campaign.plan import build_plan
from ruanvision.clock import ManualClock
from ruanvision.configs import Configuration
from ruanvision.rig import calibration_dir, load_rig
from ruanvision.sim.robot import SimRobot
from tests.campaign_fakes import BlankCameraSource, FakeDriver, TruthTracker

LOCK_NAME = ".ruanvision-lock"
BIG = 2 * 1024 ** 3
CAMPAIGN = "c"  # the campaign folder inside a case's folder
EXPECT = "expect.json"  # what must survive, written beside it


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



# -- making a case and checking it -------------------------------------------------------------

def use_fake_hardware() -> None:
    """``campaign`` in this process runs on the fake driver and frames (no rendering, no pty)."""
    import ruanvision.commands.campaign as cc

    cc.open_hardware = lambda rig, args: fake_hardware(rig)


def make_case(rng: random.Random, bases: Bases, folder: Path) -> Path:
    """A mutated campaign folder inside ``folder``, and what must survive, beside it."""
    base = rng.choice(bases.folders)
    case = folder / CAMPAIGN
    shutil.copytree(base, case)
    mutate(rng, case, bases)
    (folder / EXPECT).write_text(json.dumps({"intact": intact_steps(base, case),
                                             "before": snapshot(case)}))
    return case


def check(folder: Path, code: int) -> str | None:
    """The complaint about a case after its command ran (None: all is well)."""
    case = folder / CAMPAIGN
    expect = json.loads((folder / EXPECT).read_text())
    gone = still_there(case, expect["intact"])
    if gone:
        return f"completed measurement changed: {gone}"
    if code == 2:
        before, after = expect["before"], snapshot(case)
        diff = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
        if diff:
            return f"refused (exit 2) but changed {diff[:3]}"
    return None
