"""The campaign journal: append-only JSON Lines, flushed and synced after every record.

The first record describes the campaign (its plan, a copy of the rig file, the
settings) and who it is: ``campaign_id``, ``recording_id`` (the Rerun
recording's) and ``rig_sha256`` (of the rig file's text). Then one record per
completed step (:class:`~ruanvision.campaign.records.StepRecord`, with the size
and SHA-256 of each of its frames), and events (start, resume, interruption,
the springs proven off, end: :class:`~ruanvision.campaign.documents.Event`); the
journal subscriber (:class:`~ruanvision.campaign.outputs.JournalWriter`) writes
them. The header is written whole or not at all (beside, then renamed in); a
crash can only leave a partial last line, which :func:`read_journal` reports and
:meth:`Journal.open_existing` cuts away, so a resumed campaign continues from
the last complete step.

Every line is checked when read: a line that is not a record of the right
shape, a step the plan does not have, a step recorded twice, is one
:class:`JournalDamaged` line naming the file, the line and the value, and
saying what to do. Nothing is ever removed from a journal: a ``set_aside``
event (``campaign --resume --remeasure-steps``) names the step records and
lines that readers skip from then on; the steps are measured again.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeGuard

from ..errors import CampaignError, CampaignExists

JOURNAL_NAME = "journal.jsonl"
FORMAT_VERSION = 1
SET_ASIDE = "set_aside"


def now_iso() -> str:
    """Now, UTC, ISO 8601 to the millisecond: the journal's time stamps."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def rig_sha256(text: str) -> str:
    """The rig file's identity in a campaign record: SHA-256 of its text (UTF-8)."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


class JournalEmpty(CampaignError):
    """The journal has no complete first record: the campaign never began (nothing measured)."""


class JournalDamaged(CampaignError):
    """A journal line is not what a journal holds there."""


@dataclass(frozen=True)
class DamagedLine:
    line: int  # 1-based
    problem: str  # what is wrong, quoting the value
    index: int | None = None  # the step it seems to hold, when that can be read


@dataclass(frozen=True)
class SetAsideStep:
    line: int
    index: int
    record: dict[str, Any]


@dataclass
class JournalContents:
    header: dict[str, Any]
    steps: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    truncated_bytes: int = 0  # a partial last line left by a crash
    valid_size: int = 0  # bytes of complete records
    step_lines: dict[int, int] = field(default_factory=dict)  # step index -> its line
    set_aside: list[SetAsideStep] = field(default_factory=list)  # records readers skip
    damaged: list[DamagedLine] = field(default_factory=list)  # only from a tolerant read

    @property
    def done(self) -> set[int]:
        return {int(s["index"]) for s in self.steps}

    @property
    def ended(self) -> bool:
        return any(e.get("kind") == "end" for e in self.events)


def _kind(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "true/false",
            type(None): "null"}.get(type(value), "a number")


def _is_int(value: Any) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)


def _short(value: Any, limit: int = 60) -> str:
    try:
        text = json.dumps(value, allow_nan=True) if not isinstance(value, str) else repr(value)
    except (ValueError, TypeError, RecursionError):
        text = f"{_kind(value)} nested too deep to show"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_header(header: Any, where: str) -> dict[str, Any]:
    """The campaign record (a journal's first line, or a recording's copy), checked for what
    every reader of a campaign relies on; raises :class:`JournalDamaged` naming the key."""
    if not isinstance(header, dict) or header.get("type") != "campaign":
        raise JournalDamaged(f"{where}: does not start with a campaign record (found "
                             f"{_short(header)})")
    if header.get("format") != FORMAT_VERSION:
        raise CampaignError(f"{where}: journal format {header.get('format')!r} is not "
                            f"{FORMAT_VERSION}; this ruanvision cannot read it")
    for key, kind in (("rig_text", str), ("plan", list), ("settings", dict), ("markers", list),
                      ("cameras", list), ("recording_id", str)):
        if key not in header:
            raise JournalDamaged(f"{where}: the campaign record lacks {key!r}")
        if not isinstance(header[key], kind):
            raise JournalDamaged(f"{where}: the campaign record's {key!r} is {_kind(header[key])} "
                                 f"({_short(header[key])}), not {kind.__name__}")
    for name in ("markers", "cameras"):
        if not all(isinstance(n, str) for n in header[name]):
            raise JournalDamaged(f"{where}: the campaign record's {name!r} are not all names")
    for i, step in enumerate(header["plan"]):
        if (not isinstance(step, dict) or step.get("index") != i or not _is_int(step.get("index"))
                or not isinstance(step.get("config"), str) or not _is_int(step.get("repeat"))):
            raise JournalDamaged(f"{where}: step {i} of the campaign record's plan is "
                                 f"{_short(step)}, not a step {i} with its config and repeat")
    sha = header.get("rig_sha256")
    if sha is not None and sha != rig_sha256(header["rig_text"]):
        raise JournalDamaged(f"{where}: the campaign record's copy of the rig file does not match "
                             "its rig_sha256 (edited by hand?)")
    return header


def check_step(rec: Mapping[str, Any], header: Mapping[str, Any]) -> str | None:
    """Why ``rec`` is not a step record of the campaign ``header`` describes (None: it is)."""
    from .outputs import frame_files  # outputs imports this module
    from .records import StepRecord

    plan = header["plan"]
    value = rec.get("index")
    if not _is_int(value):
        return f"step index {_short(value)} is not a whole number" if "index" in rec else \
            "a step record without an index"
    index = int(value)
    if "reach" in header and not plan:
        # reach --go plans one step at a time: its steps are its iterations, numbered from 0.
        if index < 0:
            return f"step index {index} is not an iteration of the reach (0 or more)"
    else:
        if not 0 <= index < len(plan):
            return f"step index {index} is not a step of the plan (0 to {len(plan) - 1})"
        want = plan[index]
        if rec.get("config") != want["config"]:
            return (f"step {index} is recorded as configuration {_short(rec.get('config'))}, but the "
                    f"plan's step {index} is {want['config']!r}")
        if rec.get("repeat", 1) != want["repeat"]:
            return (f"step {index} is recorded as repeat {_short(rec.get('repeat'))}, but the plan's "
                    f"is {want['repeat']}")
    if rec.get("status") not in ("ok", "failed"):
        return f"step {index} has status {_short(rec.get('status'))}, not 'ok' or 'failed'"
    frames = rec.get("frames")
    if not isinstance(frames, list):
        return (f"step {index} has no frames (its measurement is incomplete)" if frames is None
                else f"step {index}'s frames are {_kind(frames)}, not a list")
    markers = list(header["markers"])
    for k, frame in enumerate(frames):
        names = ([m.get("name") if isinstance(m, dict) else None for m in frame.get("markers", [])]
                 if isinstance(frame, dict) and isinstance(frame.get("markers"), list) else None)
        if names != markers:
            return (f"step {index} frame {k} holds markers {_short(names)}, not the campaign's "
                    f"{markers} (a record of another campaign?)")
    try:
        record = StepRecord.from_dict(rec)
    except KeyError as exc:
        return f"step {index}'s record lacks {exc}"
    except (TypeError, ValueError, AttributeError, IndexError, OverflowError) as exc:
        return f"step {index}'s record is malformed ({type(exc).__name__}: {str(exc)[:120]})"
    for frame in record.frames:
        for m in frame.markers:
            if m.found and (why := _implausible(m.position_mm, m.axis)):
                return f"step {index} frame {frame.frame} marker {m.name}: {why}"
    for name, summary in record.summary.items():
        if summary.n and (why := _implausible(summary.position_mm, summary.axis)):
            return f"step {index}'s median of marker {name}: {why}"
    for frame in record.frames:
        if not (math.isfinite(frame.wall_time) and math.isfinite(frame.t_s)):
            return f"step {index} frame {frame.frame}: its times are not numbers"
    truth = rec.get("truth")
    if truth is not None and not _truth_ok(truth):
        return f"step {index}'s simulated truth is not a list of markers with positions"
    files = set(frame_files([header["cameras"]] * len(frames)))
    if "frame_files" in rec and set(record.frame_files) != files:
        return (f"step {index} lists frame files {_short(list(record.frame_files))}, not the "
                f"{len(frames)} frame(s) of cameras {', '.join(header['cameras'])}")
    if record.frame_digests is not None and set(record.frame_digests) != files:
        return f"step {index}'s frame hashes do not cover its {len(files)} frame files"
    return None


#: No marker of a robot on a bench is this far from its base: a position beyond it is corrupt.
MAX_POSITION_MM = 1e5


def _implausible(position: Sequence[float] | None, axis: Sequence[float] | None) -> str | None:
    """Why a found marker's pose cannot be a measurement (None: it can)."""
    if position is None or not all(math.isfinite(v) and abs(v) <= MAX_POSITION_MM for v in position):
        return f"position {_short(position)} mm is not a place near the robot"
    if axis is None or not all(math.isfinite(v) for v in axis) or \
            not 0.9 <= math.sqrt(sum(v * v for v in axis)) <= 1.1:
        return f"axis {_short(axis)} is not a unit vector"
    return None


def _truth_ok(truth: Any) -> bool:
    markers = truth.get("markers") if isinstance(truth, dict) else None
    return isinstance(markers, list) and all(
        isinstance(m, dict) and isinstance(m.get("position_mm"), list) and len(m["position_mm"]) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in m["position_mm"])
        for m in markers)


def _set_aside_event(rec: Mapping[str, Any]) -> tuple[set[int], set[int]] | None:
    if rec.get("kind") != SET_ASIDE:
        return None
    steps, lines = rec.get("steps", []), rec.get("lines", [])
    if not (isinstance(steps, list) and isinstance(lines, list)
            and all(_is_int(s) for s in steps) and all(_is_int(n) for n in lines)):
        return None
    return set(steps), set(lines)


def read_journal(path: Path, *, strict: bool = True) -> JournalContents:
    """Parse and check a journal; a partial last line (a crash mid-write) is tolerated.

    ``strict`` (the default) raises :class:`JournalDamaged` for the first damaged line;
    otherwise damaged lines are listed in ``damaged`` (to repair them). A journal
    without a complete first record raises :class:`JournalEmpty`.
    """
    try:
        if path.exists() and not path.is_file():
            raise CampaignError(f"{path}: not a regular file")
        data = path.read_bytes()
    except FileNotFoundError:
        raise CampaignError(f"{path}: no journal here (is this a campaign folder?)") from None
    except OSError as exc:
        raise CampaignError(f"{path}: cannot read the journal: {exc.strerror}") from exc
    return parse_journal(data, path, strict=strict)


def parse_journal(data: bytes, path: Path, *, strict: bool = True) -> JournalContents:
    """:func:`read_journal` of the bytes ``data`` of the journal at ``path``."""
    folder = path.parent
    valid = data.rfind(b"\n") + 1
    lines = data[:valid].split(b"\n")[:-1]
    if not lines:
        raise JournalEmpty(f"{folder}: holds no campaign yet: {path.name} has no complete first "
                           "record (the campaign was stopped while it was being created; nothing "
                           f"was measured); start it again with: ruanvision campaign --out {folder}")
    parsed: list[Any] = []
    for line in lines:
        try:
            parsed.append(json.loads(line))
        except (ValueError, RecursionError) as exc:  # JSONDecodeError, bad UTF-8, deep nesting
            parsed.append(_Unreadable(exc.msg if isinstance(exc, json.JSONDecodeError) else
                                      type(exc).__name__))
    if isinstance(parsed[0], _Unreadable):
        raise JournalDamaged(f"{path}:1: the campaign record is not JSON ({parsed[0].why}); the "
                             "journal's first line is damaged (campaign.rrd keeps a copy of it)")
    header = check_header(parsed[0], f"{path}:1")
    out = JournalContents(header, truncated_bytes=len(data) - valid, valid_size=valid)
    # set_aside events first: they name earlier lines and records that readers skip.
    aside_lines: set[int] = set()
    aside_steps: dict[int, int] = {}  # step index -> the line of the last event setting it aside
    for n, rec in enumerate(parsed[1:], 2):
        if isinstance(rec, dict) and rec.get("type") == "event":
            got = _set_aside_event(rec)
            if got is not None:
                aside_lines |= got[1]
                aside_steps.update({s: n for s in got[0]})
    seen: dict[int, int] = {}
    for n, rec in enumerate(parsed[1:], 2):
        if n in aside_lines:
            continue
        problem, index = _line_problem(rec, header)
        if problem is None and isinstance(rec, dict) and rec["type"] == "step":
            index = rec["index"]
            if index in aside_steps and n < aside_steps[index]:
                out.set_aside.append(SetAsideStep(n, index, rec))
                continue
            if index in seen:
                problem = f"step {index} is recorded twice (lines {seen[index]} and {n})"
            else:
                seen[index] = n
                out.step_lines[index] = n
                out.steps.append(rec)
                continue
        elif problem is None:
            out.events.append(rec)
            continue
        damaged = DamagedLine(n, problem or "", index)
        if strict:
            raise JournalDamaged(damage_message(path, damaged))
        out.damaged.append(damaged)
    return out


@dataclass(frozen=True)
class _Unreadable:
    why: str


def _line_problem(rec: Any, header: Mapping[str, Any]) -> tuple[str | None, int | None]:
    """What is wrong with a journal line after the first, and the step it seems to be."""
    if isinstance(rec, _Unreadable):
        return f"not JSON ({rec.why})", None
    if not isinstance(rec, dict):
        return f"{_kind(rec)} ({_short(rec)}), not a journal record", None
    kind = rec.get("type")
    value = rec.get("index")
    guess = int(value) if _is_int(value) and 0 <= int(value) < len(header["plan"]) else None
    if kind == "step":
        return check_step(rec, header), guess
    if kind == "event":
        if not isinstance(rec.get("kind"), str):
            return f"an event without a kind ({_short(rec)})", None
        return None, None
    if kind == "campaign":
        return "a second campaign record (two journals joined into one?)", None
    return f"a record of unknown type {_short(kind)}", guess


def damage_message(path: Path, d: DamagedLine) -> str:
    """One line: where, what, and how to repair it (nothing is deleted by the repair)."""
    folder = path.parent
    if d.index is not None:
        fix = (f"measure step {d.index} again with: ruanvision campaign --resume {folder} "
               f"--remeasure-steps {d.index} (the damaged line stays in the journal, set aside)")
    else:
        fix = (f"if the line cannot be restored from a copy, set it aside with: ruanvision campaign "
               f"--resume {folder} --set-aside-lines {d.line} (it stays in the journal; a step it "
               "held is then measured again)")
    return f"{path}:{d.line}: {d.problem}; {fix}"


class Journal:
    """Appends records durably: each is one line, flushed and fsynced before returning."""

    def __init__(self, path: Path, handle: Any) -> None:
        self.path = path
        self._fh = handle

    @classmethod
    def create(cls, path: Path, header: dict[str, Any], *, replace_empty: bool = False) -> Journal:
        """The journal with its campaign record, whole or not at all: written beside and
        linked in (which refuses an existing journal), or, with ``replace_empty``, put in
        the place of a journal that holds no complete record."""
        from .folder import fsync_dir, staging_path

        record = {"type": "campaign", "format": FORMAT_VERSION, "created": now_iso(), **header}
        new = staging_path(path)
        with open(new, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(record, separators=(",", ":"), allow_nan=True) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        try:
            if replace_empty:
                os.replace(new, path)
            else:
                os.link(new, path)
                new.unlink()
        except FileExistsError:
            new.unlink()
            raise CampaignExists(f"{path.parent}: a campaign is already recorded here",
                                 path.parent) from None
        fsync_dir(path.parent)
        return cls(path, open(path, "a", encoding="utf-8"))

    @classmethod
    def open_existing(cls, path: Path, *, strict: bool = True) -> tuple[Journal, JournalContents]:
        """Open to append, after cutting a partial last line (a crash mid-write)."""
        contents = read_journal(path, strict=strict)
        if contents.truncated_bytes:
            with open(path, "r+b") as fh:
                fh.truncate(contents.valid_size)
                fh.flush()
                os.fsync(fh.fileno())
        return cls(path, open(path, "a", encoding="utf-8")), contents

    def append(self, record: dict[str, Any]) -> None:
        line = json.dumps(record, separators=(",", ":"), allow_nan=True)
        self._fh.write(line + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def set_aside_record(steps: Sequence[int], lines: Sequence[int], reason: str) -> dict[str, Any]:
    """The event that sets step records and lines aside (they stay in the file)."""
    return {"type": "event", "kind": SET_ASIDE, "time": now_iso(),
            "detail": reason, "steps": sorted(steps), "lines": sorted(lines)}
