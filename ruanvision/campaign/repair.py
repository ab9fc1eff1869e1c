"""A campaign folder checked before it is resumed, and the repairs a user can ask for.

:func:`check_resume` reads the journal (every line checked), the identity of
the recording in the folder, and every committed frame against the size and
SHA-256 its step record keeps. It changes nothing: a folder that cannot be
resumed as it is gets one line saying what is wrong and what to do, and the
repairs are planned in memory first, so that a refusal still changes nothing.
The repairs (applied by :func:`apply`, only after everything checked):

- ``remeasure``: step records set aside (a ``set_aside`` event in the journal:
  their lines stay, readers skip them) and measured again; their frames move
  to ``kept/STAMP/frames/``. Damaged journal lines of those steps are set aside
  with them; ``set_aside_lines`` sets aside lines whose step cannot be read.
- ``recover``: a missing or corrupt frame is written back from a recording's
  copy (``campaign.rrd``, or one kept aside in ``kept/``) when that copy's
  SHA-256 is the committed frame's; what lay in its place goes to ``kept/``.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import CampaignError, RecordingError
from .folder import KEPT_DIR, frame_problem, keep_aside, kept_stamp, write_atomically
from .journal import (
    JOURNAL_NAME,
    Journal,
    JournalContents,
    JournalDamaged,
    damage_message,
    parse_journal,
    read_journal,
    set_aside_record,
)
from .outputs import FrameProblem, check_frames, frame_file, step_dir
from .recording import RECORDING_NAME
from .records import StepRecord
from .session import Campaign, check_recording_identity, from_header, read_old_recording, step_dirs

#: Problems named in full in the one-line refusal; the rest are counted.
SHOWN = 3


@dataclass
class Checked:
    """A folder that can be resumed once :func:`apply` has made the repairs listed here."""

    campaign: Campaign
    contents: JournalContents  # as the journal reads once the repairs are made
    set_aside: dict[str, object] | None = None  # the event to append
    move_aside: list[Path] = field(default_factory=list)  # frame folders of steps set aside
    recover: list[tuple[FrameProblem, bytes, Path]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def check_resume(folder: Path, *, remeasure: Sequence[int] = (), set_aside_lines: Sequence[int] = (),
                 recover: bool = False) -> Checked:
    """Check ``folder`` for ``--resume`` and plan the repairs asked for; writes nothing."""
    path = folder / JOURNAL_NAME
    first = read_journal(path, strict=False)
    n_plan = len(first.header["plan"])
    data = path.read_bytes()[: first.valid_size]
    n_lines = data.count(b"\n")
    for i in remeasure:
        if not 0 <= i < n_plan:
            raise CampaignError(f"--remeasure-steps: {i} is not a step of the plan (0 to {n_plan - 1})")
    for n in set_aside_lines:
        if not 2 <= n <= n_lines:
            raise CampaignError(f"--set-aside-lines: {path} has no line {n} to set aside (line 1, "
                                f"the campaign record, cannot be; lines 2 to {n_lines} can)")
    lines = set(set_aside_lines)
    unfixed = []
    for d in first.damaged:
        if d.line in lines:
            continue
        if d.index is not None and d.index in remeasure:
            lines.add(d.line)
        else:
            unfixed.append(d)
    if unfixed:
        more = f" ({len(unfixed) - 1} more damaged line(s) after it)" if len(unfixed) > 1 else ""
        raise JournalDamaged(damage_message(path, unfixed[0]) + more)
    event = None
    if remeasure or lines:
        what = []
        if remeasure:
            what.append(f"step(s) {', '.join(map(str, sorted(remeasure)))} to be measured again")
        if lines:
            what.append(f"line(s) {', '.join(map(str, sorted(lines)))}")
        event = set_aside_record(remeasure, sorted(lines), "set aside: " + "; ".join(what))
        contents = parse_journal(data + (json.dumps(event) + "\n").encode(), path)
    else:
        contents = parse_journal(data, path)
    rig, plan = from_header(contents.header, str(path))
    campaign = Campaign(folder, rig, plan, contents.header, contents.done)
    rrd = folder / RECORDING_NAME
    check_recording_identity(campaign, read_old_recording(rrd), rrd)
    checked = Checked(campaign, contents, event)
    checked.move_aside = [step_dir(folder, i) for i in sorted(set(remeasure)) if step_dir(folder, i).exists()]
    # Frames of steps the journal holds no record of (a run stopped between writing a
    # step's frames and committing it) are no measurement, but they are not deleted or
    # written over either: they go aside too, and those steps are measured into new folders.
    recorded = {StepRecord.from_dict(raw).index for raw in contents.steps}
    stale = [p for p in step_dirs(folder) if (k := _step_index(p.name)) is not None
             and k not in recorded and p not in checked.move_aside]
    checked.move_aside += stale

    problems: list[FrameProblem] = []
    unhashed = total = 0
    for raw in contents.steps:
        record = StepRecord.from_dict(raw)
        unhashed += record.frame_digests is None
        total += len(record.frames) * len(rig.camera_names)
        problems += check_frames(folder, record, rig.camera_names)[1]
    if unhashed:
        checked.notes.append(f"{unhashed} step(s) were recorded before frames were hashed: their "
                             "frames can only be checked to be whole JPEGs, not verified")
    if problems and recover:
        problems = _plan_recovery(checked, problems)
    if problems:
        raise CampaignError(_refusal(folder, problems, total, recover))
    if stale:
        checked.notes.append(f"{len(stale)} frame folder(s) of steps the journal holds no record of "
                             f"go to {folder / KEPT_DIR}/: those steps are measured again")
    if remeasure:
        checked.notes.append(f"step(s) {', '.join(map(str, sorted(remeasure)))} set aside: measured "
                             "again; their old records stay in the journal"
                             + (f", their frames go to {folder / KEPT_DIR}/" if checked.move_aside else ""))
    return checked


def _step_index(name: str) -> int | None:
    """The step a frame folder's name (``step-0007``) is for; None for any other name."""
    digits = name.removeprefix("step-")
    return int(digits) if digits != name and digits.isascii() and digits.isdigit() else None


def _refusal(folder: Path, problems: Sequence[FrameProblem], total: int, recovered: bool) -> str:
    shown = "; ".join(str(p) for p in problems[:SHOWN])
    more = f"; and {len(problems) - SHOWN} more" if len(problems) > SHOWN else ""
    steps = ",".join(str(i) for i in sorted({p.step for p in problems}))
    head = f"{folder}: {len(problems)} committed frame(s) missing or corrupt: {shown}{more}"
    if total >= 2 and len(problems) == total and all(p.problem != "missing" for p in problems):
        head += (" (none of the frames is the one the journal recorded: are frames/ and "
                 "journal.jsonl from the same campaign?)")
    if recovered:
        fix = ("the recordings in the folder hold no copy that matches the journal; measure those "
               f"steps again with: ruanvision campaign --resume {folder} --remeasure-steps {steps}")
    else:
        fix = (f"recover them from the recording's copy with: ruanvision campaign --resume {folder} "
               f"--recover-frames, or measure those steps again with: ruanvision campaign --resume "
               f"{folder} --remeasure-steps {steps}")
    return f"{head}; nothing was changed; {fix}"


def recordings_of(folder: Path) -> list[Path]:
    """The recordings a frame can be recovered from: ``campaign.rrd``, then those kept aside."""
    found = [folder / RECORDING_NAME]
    kept = folder / KEPT_DIR
    if kept.is_dir():
        found += sorted(kept.glob(f"*/{RECORDING_NAME}"), reverse=True)
    return [p for p in found if p.is_file()]


def _plan_recovery(checked: Checked, problems: list[FrameProblem]) -> list[FrameProblem]:
    """Find a good copy of each frame in the folder's recordings; returns the frames left."""
    campaign = checked.campaign
    want = campaign.header.get("recording_id")
    records = {int(s["index"]): StepRecord.from_dict(s) for s in checked.contents.steps}
    left = list(problems)
    for source in recordings_of(campaign.folder):
        old = read_old_recording(source)
        if not left or old is None or (old.recording_id is not None and old.recording_id != want):
            continue
        copies = recording_frames(source, {p.step for p in left}, campaign.rig.camera_names)
        still = []
        for p in left:
            data = copies.get((p.step, p.camera, p.frame))
            digests = records[p.step].frame_digests
            expected = digests.get(frame_file(p.camera, p.frame)) if digests is not None else None
            if data is None or frame_problem(data, expected) is not None:
                still.append(p)
                continue
            checked.recover.append((p, data, source))
        left = still
    if checked.recover:
        unverified = sum(1 for p, _, _ in checked.recover if records[p.step].frame_digests is None)
        checked.notes.append(
            f"{len(checked.recover)} frame(s) recovered from the recording"
            + (f" ({unverified} of them from steps recorded before frames were hashed: "
               "whole JPEGs, but not verified)" if unverified else ", each verified against its SHA-256"))
    return left


def recording_frames(path: Path, steps: Iterable[int],
                     cameras: Sequence[str]) -> dict[tuple[int, str, int], bytes]:
    """(step, camera, frame within the step) -> JPEG kept in the recording, for ``steps``;
    read as far as the recording goes (a killed run's is cut at its tail)."""
    from ..review.rrd import IMAGE_ENTITY, blob_bytes, iter_rows  # review imports campaign

    wanted = set(steps)
    by_step: dict[int, dict[int, dict[str, bytes]]] = {}
    content = [IMAGE_ENTITY.format(camera=c) for c in cameras]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a killed run's recording has no footer: read anyway
        try:
            for entity, row in iter_rows(path, content, components="EncodedImage:blob"):
                if "step" not in row or "frame" not in row or "EncodedImage:blob" not in row:
                    continue
                step = int(row["step"])
                if step in wanted:
                    cam = entity.strip("/").split("/")[2]
                    by_step.setdefault(step, {}).setdefault(int(row["frame"]), {})[cam] = \
                        blob_bytes(row["EncodedImage:blob"])
        except RecordingError:
            pass  # what was read before the damage is still good (and each copy is checked)
    out = {}
    for step, frames in by_step.items():
        for k, f in enumerate(sorted(frames)):  # the recording's frame counter runs on: reindex
            for cam, data in frames[f].items():
                out[(step, cam, k)] = data
    return out


def apply(checked: Checked) -> JournalContents:
    """Make the repairs ``checked`` lists; returns the journal as it now reads."""
    folder = checked.campaign.folder
    path = folder / JOURNAL_NAME
    stamp = kept_stamp()
    if checked.set_aside is not None:
        journal, _ = Journal.open_existing(path, strict=False)
        with journal:
            journal.append(dict(checked.set_aside))
    for where in checked.move_aside:
        keep_aside(folder, where, stamp)
    for problem, data, _source in checked.recover:
        if problem.path.exists() or problem.path.is_symlink():
            keep_aside(folder, problem.path, stamp)  # what lay there (corrupt) is kept, not deleted
        try:
            problem.path.parent.mkdir(parents=True, exist_ok=True)
            write_atomically(problem.path, data)
        except OSError as exc:
            raise CampaignError(f"{problem.path}: cannot write the recovered frame "
                                f"({exc.strerror or exc})") from exc
    contents = read_journal(path)
    checked.campaign.done = contents.done
    return contents


def verify_folder(folder: Path) -> list[str]:
    """What is wrong with a campaign folder that no run is writing to (empty: it is valid).

    Valid: the journal reads (every line checked, no step twice), every committed frame
    is as its record says, ``measurements.csv`` has the rows of exactly the journal's
    steps, and ``campaign.rrd`` holds exactly the journal's step records.
    """
    import csv

    from .outputs import MEASUREMENTS_NAME

    try:
        contents = read_journal(folder / JOURNAL_NAME)
        rig, _ = from_header(contents.header, str(folder / JOURNAL_NAME))
    except CampaignError as exc:
        return [str(exc)]
    problems: list[str] = []
    rows_expected: dict[int, int] = {}
    for raw in contents.steps:
        record = StepRecord.from_dict(raw)
        problems += [str(p) for p in check_frames(folder, record, rig.camera_names)[1]]
        rows_expected[record.index] = len(record.frames) * len(rig.marker_names)
    try:
        if not (folder / MEASUREMENTS_NAME).exists() and not contents.steps:
            raise FileNotFoundError  # a campaign stopped before its first rebuild: nothing to hold
        with open(folder / MEASUREMENTS_NAME, newline="", encoding="utf-8") as fh:
            rows: dict[int, int] = {}
            for row in csv.DictReader(fh):
                rows[int(row["step"])] = rows.get(int(row["step"]), 0) + 1
        if {k: v for k, v in rows_expected.items() if v} != rows:
            problems.append(f"{MEASUREMENTS_NAME}: rows per step {rows} are not the journal's "
                            f"{rows_expected}")
    except FileNotFoundError:
        if contents.steps:
            problems.append(f"{MEASUREMENTS_NAME}: missing")
    except (OSError, ValueError, KeyError) as exc:
        problems.append(f"{MEASUREMENTS_NAME}: cannot be read ({exc})")
    old = read_old_recording(folder / RECORDING_NAME)
    if old is None:
        if contents.steps:
            problems.append(f"{RECORDING_NAME}: missing")
    else:
        if old.recording_id != contents.header.get("recording_id"):
            problems.append(f"{RECORDING_NAME}: recording id {old.recording_id} is not the journal's")
        have = {int(s["index"]): s.get("time") for s in contents.steps}
        kept = {i: r.get("time") for i, r in old.steps.items()}
        if kept != have:
            problems.append(f"{RECORDING_NAME}: holds steps {sorted(kept)}, the journal "
                            f"{sorted(have)} (or their records differ)")
        if not old.readable:
            problems.append(f"{RECORDING_NAME}: {old.problem}")
    return problems
