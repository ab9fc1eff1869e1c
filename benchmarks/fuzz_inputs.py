"""Fuzz the commands' inputs: mutated rig files, images, recordings and campaign folders.

    python benchmarks/fuzz_inputs.py [--cases 10000] [--seed 1] [--subprocess 40] [--only NAMES]
                                     [--keep DIR]

Every case writes its files into a scratch folder and runs one command on them,
in this process (``ruanvision.cli.main(argv)``, SystemExit caught) for speed. A
sample of cases then runs as real subprocesses (``python -m ruanvision``) to check
the real exit status. Per target it prints, all of which must be 0:

- tracebacks: an exception escaped the command (in-process), or "Traceback" on
  stderr (subprocess);
- hangs: a case that ran over 30 s (in-process: interrupted by SIGALRM);
- bad exits: an exit status other than 0, 1 or 2;
- unclear errors: a failing case whose stderr is empty or has a line that is not
  ``ruanvision: ...`` / ``note: ...`` (one line per problem, naming the file);
- changed: campaign folders whose completed measurements changed (a step whose
  journal line and frames the mutation left intact lost either), or that a
  command which refused (exit 2) changed at all.

Targets (``TARGETS``): rig check, campaign --dry-run and track on mutated rig files
(byte and token mutations of the shipped rigs and the spec example); track on
mutated images (truncated, bit-flipped, header-edited PNG/JPEG/BMP/TIFF/WebP,
headers claiming 60000x60000, FIFOs, folders, devices, sparse giants); review
--summary and reprocess on mutated recordings; campaign --resume (on the fake
driver and frames of the tests, in-process only), campaign --resume --dry-run and
dataset on mutated campaign folders (journal lines, frames, recordings:
``benchmarks/campaign_mutations.py``). A target is a name, a share of --cases and a
``make(rng, folder) -> argv`` that writes one case, with an optional
``check(folder, exit_status)`` run afterwards that returns a complaint.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import random
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import campaign_mutations  # beside this file
import cv2

from ruanvision.cli import main

REPO = Path(__file__).resolve().parents[1]
RIG_SOURCES = [REPO / "calibration" / "ruan-sim.toml", REPO / "calibration" / "ruan-3seg-sim.toml",
               Path("/work/shared/spec/rig.example.toml"), REPO / "calibration" / "ruan-sim.toml"]
RECORDING = REPO / "recordings" / "example" / "campaign.rrd"
HANG_S = 30.0


# -- the bases: rig texts, images of the default rig, a recording -------------------------

@dataclass
class Bases:
    rigs: list[bytes]
    images: dict[str, bytes]  # format -> a front view of the default rig
    side_png: Path
    recording: bytes
    folder: Path
    campaigns: campaign_mutations.Bases


def make_bases(folder: Path) -> Bases:
    rigs = [p.read_bytes() for p in RIG_SOURCES if p.is_file()]
    views = folder / "views"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["sim", "render", "--config", "A/BC", "--out", str(views)]) == 0
    front = cv2.imread(str(views / "front.png"), cv2.IMREAD_COLOR)
    images = {"png": (views / "front.png").read_bytes()}
    for ext, params in ((".jpg", [cv2.IMWRITE_JPEG_QUALITY, 92]), (".bmp", []), (".tif", []),
                        (".webp", [cv2.IMWRITE_WEBP_QUALITY, 90])):
        ok, buf = cv2.imencode(ext, front, params)
        if ok:
            images[ext[1:]] = buf.tobytes()
    return Bases(rigs, images, views / "side.png", RECORDING.read_bytes(), folder,
                 campaign_mutations.make_bases(folder / "campaigns"))


# -- byte mutations -----------------------------------------------------------------------

SPECIAL_BYTES = b'"[]{}=,.#\n\r\t\x00\xff\\\' 0123456789eE-+'


def mutate_bytes(rng: random.Random, data: bytes, n: int | None = None) -> bytes:
    b = bytearray(data)
    for _ in range(n or rng.randint(1, 4)):
        if not b:
            b += bytes([rng.randrange(256)])
        op = rng.randrange(7)
        i = rng.randrange(len(b))
        if op == 0:
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            del b[i:i + rng.randint(1, 64)]
        elif op == 2:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 3:
            j = rng.randrange(len(b))
            b[i:i] = b[j:j + rng.randint(1, 256)]
        elif op == 4:
            del b[i:]
        elif op == 5:
            b[i] = rng.choice(SPECIAL_BYTES)
        else:
            b[i:i + rng.randint(1, 64)] = bytes([rng.choice((0, 0xFF))]) * rng.randint(1, 64)
    return bytes(b)


def flip_bits(rng: random.Random, data: bytes, n: int) -> bytes:
    b = bytearray(data)
    for _ in range(n):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


# -- token mutations of TOML ------------------------------------------------------------------

TOKEN = re.compile(r'"(?:[^"\\\n]|\\.)*"|[-+]?\d[\d_]*(?:\.\d+)?(?:[eE][-+]?\d+)?'
                   r"|[A-Za-z_][A-Za-z0-9_-]*|\[\[|\]\]|#[^\n]*|\s+|.", re.S)
NUMBERS = ["0", "-0.0", "-1", "1", "2", "1e300", "-1e300", "1e-300", "nan", "inf", "-inf", "3000000000",
           "9223372036854775807", "-9223372036854775808", "0.5", "1e6", "65536", "255", "256", "7",
           "1_000", "0x10", "1.5e10", "4000001", "49", "-360", "720", "1280", "100000"]
STRINGS = ['""', '" "', '"."', '".."', '"../../x"', '"/abs/p"', '"a/b"', '"a\\nb"', '"\\u0000"',
           '"' + "x" * 300 + '"', '"sim"', '"shuffled"', '"\\u00e9"', '"front"', '"side"', '"seg1"',
           '"loop://"', "'lit'", '"""multi\nline"""']
OTHERS = ["true", "false", "[]", "[1, 2]", "[[1, 2], [3, 4]]", "{}", "{a = 1}", "1979-05-27", '"1"',
          "[" * 60 + "]" * 60]
HEADERS = ["[cameras.x]", "[[markers]]", "[sim.render]", "[extra]", "[robot]", "[driver]", "[campaign]",
           "[tracker]", "[model]", "[cameras]", '[cameras."../y"]', "[sim]"]


def mutate_toml(rng: random.Random, text: str) -> str:
    lines = text.splitlines(keepends=True)
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(10)
        if op <= 4:  # a token replaced
            tokens = TOKEN.findall("".join(lines))
            idents = [t for t in tokens if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_-]*", t)]
            i = rng.randrange(len(tokens))
            t = tokens[i]
            if re.fullmatch(r"[-+]?\d.*", t):
                if rng.random() < 0.5 and re.fullmatch(r"[-+]?\d+(\.\d+)?([eE][-+]?\d+)?", t):
                    # a plausible slip that keeps the rig loadable: the judgement's work
                    factor = rng.choice((0.0, 0.5, 0.9, 0.99, 1.01, 1.1, 2.0, 10.0, -1.0))
                    value = float(t) * factor + rng.choice((0.0, 0.0, 1.0, -1.0))
                    tokens[i] = str(int(value)) if "." not in t and "e" not in t.lower() else repr(value)
                else:
                    tokens[i] = rng.choice(NUMBERS + OTHERS)
            elif t.startswith('"'):
                tokens[i] = rng.choice(STRINGS + NUMBERS[:4])
            elif idents and re.fullmatch(r"[A-Za-z_].*", t):
                tokens[i] = rng.choice([*idents, "unknown_key", "K", "name"])
            else:
                tokens[i] = rng.choice(["", "[", "]", "=", ",", ".", "\n", "{", "}", '"', "[[", "]]"])
            lines = "".join(tokens).splitlines(keepends=True) or ["\n"]
        elif op == 5 and lines:
            del lines[rng.randrange(len(lines))]
        elif op == 6 and lines:
            i = rng.randrange(len(lines))
            lines.insert(rng.randrange(len(lines) + 1), lines[i])
        elif op == 7:
            lines.insert(rng.randrange(len(lines) + 1), rng.choice(HEADERS) + "\n")
        elif op == 8:
            depth = rng.choice((50, 500, 5000, 100_000))
            lines.append(f"\n[deep]\nx = {'[' * depth}{']' * depth}\n")
        else:
            key = rng.choice(["repeats", "frames", "heat_min_s", "max_iterations", "timeout_s",
                              "supersample", "seed", "blur_px", "noise_std", "cool_s", "order"])
            table = rng.choice(["campaign", "tracker", "driver", "sim.render", "sim"])
            lines.append(f"\n[{table}]\n{key} = {rng.choice(NUMBERS + STRINGS[:3])}\n")
    return "".join(lines)


def rig_text(rng: random.Random, bases: Bases) -> bytes:
    base = rng.choice(bases.rigs)
    if rng.random() < 0.35:
        return mutate_bytes(rng, base)
    return mutate_toml(rng, base.decode("utf-8")).encode("utf-8", "surrogatepass")


# -- image mutations ----------------------------------------------------------------------

SIZES = [0, 1, 15, 720, 1279, 1280, 1281, 60000, 65535, 2**31 - 1, 2**32 - 1]


def edit_header(rng: random.Random, data: bytes, fmt: str) -> bytes:
    b = bytearray(data)
    w, h = rng.choice(SIZES), rng.choice(SIZES)
    if fmt == "png" and len(b) >= 33:
        b[16:24] = struct.pack(">II", w, h)
        if rng.random() < 0.7:
            b[29:33] = struct.pack(">I", zlib.crc32(bytes(b[12:29])))
    elif fmt == "jpeg":
        at = b.find(b"\xff\xc0")
        if at >= 0:
            b[at + 5:at + 9] = struct.pack(">HH", min(h, 65535), min(w, 65535))
    elif fmt == "bmp" and len(b) >= 26:
        b[18:26] = struct.pack("<ii", min(w, 2**31 - 1), min(h, 2**31 - 1) * rng.choice((1, -1)))
    elif fmt == "tif":
        for tag, value in ((256, w), (257, h)):
            for order in ("<", ">"):
                at = bytes(b).find(struct.pack(order + "HH", tag, 4))
                if at >= 0:
                    b[at + 8:at + 12] = struct.pack(order + "I", value)
    elif fmt == "webp" and len(b) >= 30:
        b[26:30] = struct.pack("<HH", w & 0xFFFF, h & 0xFFFF)
    return bytes(b)


def image_case(rng: random.Random, bases: Bases, folder: Path) -> Path:
    """One mutated image (or a non-regular file) in ``folder``."""
    fmt = rng.choice(list(bases.images))
    data = bases.images[fmt]
    path = folder / f"front.{rng.choice([fmt, 'png', 'jpg', 'img'])}"
    op = rng.randrange(12)
    if op == 0:
        data = data[: rng.randrange(len(data))]
    elif op in (1, 2):
        data = flip_bits(rng, data, rng.randint(1, 50))
    elif op in (3, 4):
        data = edit_header(rng, data, fmt)
    elif op == 5:
        data = mutate_bytes(rng, data)
    elif op == 6:
        data = edit_header(rng, data, fmt)[: rng.randrange(8, 200)]
    elif op == 7:
        data = rng.choice([b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"BM", b"II*\x00", b"RIFF",
                           bytes(rng.randrange(256) for _ in range(rng.randint(1, 4096))), b"P6\n1 1\n255\n"])
    elif op == 8:
        kind = rng.randrange(6)
        if kind == 0:
            os.mkfifo(path)
        elif kind == 1:
            path.mkdir()
        elif kind == 2:
            path.symlink_to("/dev/zero")
        elif kind == 3:
            path.symlink_to(folder / "nowhere.png")
        elif kind == 4:
            with open(path, "wb") as fh:
                fh.truncate(rng.choice((251_000_000, 3 * 1024**3)))
        else:
            path.symlink_to(path)  # a loop
        return path
    path.write_bytes(data)
    return path


def recording_case(rng: random.Random, bases: Bases, folder: Path) -> Path:
    path = folder / "campaign.rrd"
    data = bases.recording
    op = rng.randrange(7)
    if op == 0:
        data = data[: rng.randrange(len(data))]
    elif op == 1:
        data = data[: rng.randrange(4, 400)]
    elif op in (2, 3):
        data = flip_bits(rng, data, rng.randint(1, 20))
    elif op == 4:
        data = mutate_bytes(rng, data)
    elif op == 5:
        data = b"RRF2" + bytes(rng.randrange(256) for _ in range(rng.randint(0, 2000)))
    else:
        kind = rng.randrange(3)
        if kind == 0:
            os.mkfifo(path)
        elif kind == 1:
            path.mkdir()
        else:
            path.symlink_to("/dev/zero")
        return path
    path.write_bytes(data)
    return path


# -- the targets ----------------------------------------------------------------------------

Make = Callable[[random.Random, Bases, Path], list[str]]


@dataclass(frozen=True)
class Target:
    name: str
    share: float  # of --cases
    make: Make
    check: Callable[[Path, int], str | None] | None = field(default=None)
    subprocess: bool = True  # also in the sample run as real processes (it needs no hardware)


def _rig_file(rng: random.Random, bases: Bases, folder: Path) -> Path:
    path = folder / "rig.toml"
    path.write_bytes(rig_text(rng, bases))
    return path


def rig_check(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    return ["rig", "check", "--rig", str(_rig_file(rng, bases, folder))] + (
        ["--json"] if rng.random() < 0.2 else [])


def campaign_dry_run(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    return ["campaign", "--dry-run", "--rig", str(_rig_file(rng, bases, folder))]


def track_rig(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    return ["track", "--rig", str(_rig_file(rng, bases, folder)), "--image",
            f"front={folder / 'f.png'}", "--image", f"side={bases.side_png}", "--json"]


def track_rig_with_images(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    argv = track_rig(rng, bases, folder)
    (folder / "f.png").write_bytes(bases.images["png"])
    return argv


def track_image(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    front = image_case(rng, bases, folder)
    side = bases.side_png
    if rng.random() < 0.2:
        sub = folder / "side"
        sub.mkdir()
        side = image_case(rng, bases, sub)
    return ["track", "--image", f"front={front}", "--image", f"side={side}"] + (
        ["--json"] if rng.random() < 0.5 else [])


def review(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    return ["review", "--summary", str(recording_case(rng, bases, folder))] + (
        ["--json"] if rng.random() < 0.5 else [])


def reprocess(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    return ["reprocess", str(recording_case(rng, bases, folder)), "--out", str(folder / "out"),
            "--no-progress"]


def campaign_resume(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    campaign_mutations.use_fake_hardware()
    case = campaign_mutations.make_case(rng, bases.campaigns, folder)
    return ["campaign", "--resume", str(case), "--no-progress", "--no-rest-check",
            *(["--recover-frames"] if rng.random() < 0.2 else [])]


def campaign_resume_dry(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    return ["campaign", "--resume", str(campaign_mutations.make_case(rng, bases.campaigns, folder)),
            "--dry-run"]


def dataset(rng: random.Random, bases: Bases, folder: Path) -> list[str]:
    return ["dataset", str(campaign_mutations.make_case(rng, bases.campaigns, folder))]


TARGETS = [
    Target("rig check", 0.40, rig_check),
    Target("campaign --dry-run", 0.10, campaign_dry_run),
    Target("track (rig)", 0.10, track_rig_with_images),
    Target("track (image)", 0.33, track_image),
    Target("review", 0.05, review),
    Target("reprocess", 0.02, reprocess),
    Target("campaign --resume", 0.20, campaign_resume, campaign_mutations.check, subprocess=False),
    Target("campaign --resume --dry-run", 0.02, campaign_resume_dry, campaign_mutations.check),
    Target("dataset", 0.13, dataset, campaign_mutations.check),
]


# -- running ----------------------------------------------------------------------------------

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
    complaints: int = 0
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


def case_folder(root: Path, name: str, index: int) -> Path:
    folder = root / f"{re.sub(r'[^a-z]+', '-', name)}-{index:05d}"
    folder.mkdir(parents=True)
    return folder


def fuzz(targets: list[Target], counts: dict[str, int], seed: int, bases: Bases, root: Path,
         keep: Path | None) -> dict[str, Tally]:
    tallies = {t.name: Tally() for t in targets}
    signal.signal(signal.SIGALRM, _on_alarm)
    for t in targets:
        tally = tallies[t.name]
        for i in range(counts[t.name]):
            rng = random.Random(f"{seed}:{t.name}:{i}")
            folder = case_folder(root, t.name, i)
            argv = t.make(rng, bases, folder)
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
                    bad = f"unclear error output: {err.strip()[:200]!r}"
                elif t.check is not None and (complaint := t.check(folder, code)):
                    tally.complaints += 1
                    bad = complaint
            if bad:
                tally.note(f"case {i}: {bad}")
                if keep is not None:
                    shutil.copytree(folder, keep / folder.name, symlinks=True,
                                    ignore_dangling_symlinks=True, dirs_exist_ok=True)
            _remove(folder)
    return tallies


def _remove(folder: Path) -> None:
    for p in folder.rglob("*"):
        if p.is_fifo() or p.is_symlink():
            p.unlink()
    shutil.rmtree(folder, ignore_errors=True)


def sample_subprocesses(targets: list[Target], n: int, seed: int, bases: Bases,
                        root: Path) -> dict[str, Tally]:
    targets = [t for t in targets if t.subprocess]
    tallies = {t.name: Tally() for t in targets}
    if not targets:
        return tallies
    weights = [t.share for t in targets]
    rng = random.Random(f"{seed}:subprocess")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for i in range(n):
        t = rng.choices(targets, weights)[0]
        folder = case_folder(root, "sub-" + t.name, i)
        argv = t.make(random.Random(f"{seed}:sub:{t.name}:{i}"), bases, folder)
        tally = tallies[t.name]
        tally.cases += 1
        t0 = time.monotonic()
        try:
            done = subprocess.run([sys.executable, "-m", "ruanvision", *argv], capture_output=True,
                                  text=True, timeout=HANG_S, env=env, cwd=folder)
        except subprocess.TimeoutExpired:
            tally.hangs += 1
            tally.note(f"case {i}: hang: {' '.join(argv)[:200]}")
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
        elif t.check is not None and (complaint := t.check(folder, done.returncode)):
            tally.complaints += 1
            tally.note(f"case {i}: {complaint}")
        _remove(folder)
    return tallies


def report(title: str, tallies: dict[str, Tally]) -> int:
    print(f"\n{title}")
    print(f"{'target':28s} {'cases':>6s} {'exit 0/1/2':>15s} {'tracebacks':>10s} {'hangs':>6s} "
          f"{'bad exits':>9s} {'unclear':>7s} {'changed':>7s} {'ms/case':>8s}")
    failures = 0
    for name, t in tallies.items():
        if not t.cases:
            continue
        exits = "/".join(str(t.exits.get(c, 0)) for c in (0, 1, 2))
        print(f"{name:28s} {t.cases:6d} {exits:>15s} {t.tracebacks:10d} {t.hangs:6d} {t.bad_exits:9d} "
              f"{t.unclear:7d} {t.complaints:7d} {1000 * t.seconds / max(t.cases, 1):8.0f}")
        for ex in t.examples:
            print(f"    {ex}")
        failures += t.tracebacks + t.hangs + t.bad_exits + t.unclear + t.complaints
    total = sum(t.cases for t in tallies.values())
    print(f"{'all':28s} {total:6d}  failures: {failures}")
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
    with tempfile.TemporaryDirectory(prefix="ruanvision-fuzz-") as tmp:
        root = Path(tmp)
        bases = make_bases(root)
        t0 = time.monotonic()
        inproc = fuzz(targets, counts, args.seed, bases, root / "cases", args.keep)
        failures = report(f"in-process: {sum(counts.values())} cases, seed {args.seed}, "
                          f"{time.monotonic() - t0:.0f} s", inproc)
        if args.subprocess:
            t0 = time.monotonic()
            sub = sample_subprocesses(targets, args.subprocess, args.seed, bases, root / "sub")
            failures += report(f"subprocesses: {args.subprocess} cases, real exit status, "
                               f"{time.monotonic() - t0:.0f} s", sub)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main_())
