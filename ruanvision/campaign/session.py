"""Starting and resuming campaigns: the campaign folder, its subscribers, the run.

A campaign folder holds ``journal.jsonl`` (the record of truth), ``frames/``
(the JPEGs of every committed step), ``campaign.rrd`` (the Rerun recording)
and ``measurements.csv`` (a row per step, frame and marker). The journal and
the frames are written by the critical subscriber; the recording and the table
are rebuilt from them at the start of every run (:func:`replay`), so they
always match them, and then follow the run's documents.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import re
import uuid
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from ..clock import Clock
from ..configs import Configuration, parse_configurations
from ..errors import CampaignError, CampaignExists, DriverError, RecordingError, RuanvisionError
from ..hardware.cameras import CameraSource
from ..hardware.driver import SpringDriver
from ..rig import Rig, parse_rig
from ..settings import CampaignSettings
from ..tables import TableReader, load_section, section_to_dict
from .documents import CapturedFrame, Dispatcher, Document, Event, Measurement, Subscriber
from .documents import Plan as PlanDoc
from .folder import keep_aside, kept_stamp, not_writable, staging_path, swap_in
from .journal import (
    JOURNAL_NAME,
    Journal,
    JournalContents,
    JournalEmpty,
    now_iso,
    read_journal,
    rig_sha256,
)
from .measure import fit_step
from .outputs import FRAMES_DIR, MEASUREMENTS_NAME, JournalWriter, MeasurementsTable, load_jpegs
from .plan import Plan, Step
from .recording import CAMPAIGN_ENTITY, RECORDING_NAME, STEPS_ENTITY, RerunRecording
from .records import StepRecord
from .runner import FrameTracker, Runner, RunResult


@dataclass
class Hardware:
    """What a campaign runs on: the real rig, the simulated one, or a replay."""

    driver: SpringDriver
    cameras: CameraSource
    tracker: FrameTracker
    clock: Clock
    description: dict[str, Any]  # how it was opened, for the journal
    close: Callable[[], None]


@dataclass
class Campaign:
    folder: Path
    rig: Rig
    plan: Plan
    header: dict[str, Any]
    done: set[int]


def default_folder(rig: Rig, root: Path = Path("recordings")) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return root / f"{re.sub(r'[^A-Za-z0-9_.-]+', '-', rig.name)}-{stamp}"


def create(folder: Path, rig: Rig, plan: Plan, hardware_description: dict[str, Any],
           extra: dict[str, Any] | None = None) -> Campaign:
    """A new campaign folder with its journal header; refuses a folder that holds one.

    ``extra`` adds keys to the header (``reprocessed_from`` for a re-processed campaign).
    The caller holds the folder's lock (:func:`ruanvision.campaign.folder.lock`) when
    other runs may write there.
    """
    replace_empty = check_new_folder(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignError(f"{folder}: cannot create the campaign folder: {exc.strerror}") from exc
    header = {
        "name": folder.name,
        "campaign_id": str(uuid.uuid4()),
        "recording_id": str(uuid.uuid4()),
        "rig_name": rig.name,
        "rig_file": rig.source,
        "rig_sha256": rig_sha256(rig.text),
        "rig_text": rig.text,
        "n_segments": rig.robot.n_segments,
        "markers": list(rig.marker_names),
        "cameras": list(rig.camera_names),
        "settings": section_to_dict(plan.settings),
        "hardware": hardware_description,
        "plan": plan.to_dict(),
        **(extra or {}),
    }
    try:
        Journal.create(folder / JOURNAL_NAME, header, replace_empty=replace_empty).close()
    except OSError as exc:
        raise not_writable(folder, exc, "a new campaign") from exc
    header = read_journal(folder / JOURNAL_NAME).header  # as written, with its format and time
    return Campaign(folder, rig, plan, header, set())


def check_new_folder(folder: Path) -> bool:
    """Refuse a folder that already holds a campaign; True when it holds a journal with no
    complete first record (a campaign stopped while it was being created), which a new
    campaign may take the place of: nothing was measured in it."""
    path = folder / JOURNAL_NAME
    if not path.exists() and not path.is_symlink():
        return False
    try:
        read_journal(path)
    except JournalEmpty:
        if any(step_dirs(folder)):
            raise CampaignError(f"{folder}: its journal has no complete first record but frames/ "
                                "holds frames: not a folder for a new campaign; choose another "
                                "--out") from None
        return True
    except CampaignError:
        pass  # damaged, but a campaign: not to be overwritten
    raise CampaignExists(f"{folder}: a campaign is already recorded here", folder)


def step_dirs(folder: Path) -> list[Path]:
    try:
        return sorted(p for p in (folder / FRAMES_DIR).iterdir() if p.name.startswith("step-"))
    except OSError:
        return []


def load(folder: Path) -> tuple[Campaign, JournalContents]:
    """A campaign from its folder: rig and plan come from the journal's own copy."""
    contents = read_journal(folder / JOURNAL_NAME)
    rig, plan = from_header(contents.header, str(folder / JOURNAL_NAME))
    return Campaign(folder, rig, plan, contents.header, contents.done), contents


def from_header(header: dict[str, Any], where: str) -> tuple[Rig, Plan]:
    """Rig and plan of a campaign record (a journal's first line, or a recording's copy of it)."""
    try:
        rig = parse_rig(header["rig_text"], f"{where} (its copy of {header['rig_file']})")
        settings = load_section(CampaignSettings, TableReader(where, header["settings"], "settings"))
        steps = tuple(Step.from_dict(d, rig.robot.n_segments, settings) for d in header["plan"])
    except KeyError as exc:
        raise CampaignError(f"{where}: the campaign record lacks {exc}") from None
    except (TypeError, ValueError, AttributeError, RecursionError) as exc:
        raise CampaignError(f"{where}: the campaign record's plan is malformed "
                            f"({type(exc).__name__}: {str(exc)[:200]})") from None
    if list(rig.marker_names) != list(header.get("markers", rig.marker_names)) or \
            list(rig.camera_names) != list(header.get("cameras", rig.camera_names)):
        raise CampaignError(f"{where}: the campaign record's markers and cameras are not its rig "
                            "copy's (edited by hand?)")
    return rig, Plan(steps, settings)


def outputs(campaign: Campaign) -> list[Subscriber]:
    """The outputs rebuilt from the journal: the Rerun recording and the measurements table."""
    return [RerunRecording(campaign.folder / RECORDING_NAME, campaign.rig),
            MeasurementsTable(campaign.folder / MEASUREMENTS_NAME)]


def replay(campaign: Campaign, contents: JournalContents, emit: Callable[[Document], None]) -> None:
    """The journal as documents, to rebuild outputs from it: the campaign record, every
    committed step (its kept frames read back and checked, then its measurement), then the
    events."""
    folder, rig = campaign.folder, campaign.rig
    emit(PlanDoc(campaign.header))
    for raw in contents.steps:
        record = StepRecord.from_dict(raw)
        for frame, jpegs in zip(record.frames, load_jpegs(folder, record, rig.camera_names), strict=True):
            emit(CapturedFrame(record.index, frame, jpegs))
        _, backbone = fit_step(rig, record.summary)
        emit(Measurement(record, backbone))
    for event in contents.events:
        emit(Event.from_dict(event))


# -- rebuilding the outputs: a transaction ------------------------------------------------

@dataclass
class OldRecording:
    """What the campaign.rrd already in a folder holds, as far as it can be read."""

    recording_id: str | None
    steps: dict[int, dict[str, Any]]  # step index -> the step record it keeps
    readable: bool  # read to its end (or cut at its tail only, as a killed run leaves it)
    problem: str = ""


def read_old_recording(path: Path) -> OldRecording | None:
    """The recording at ``path`` (None when there is none), read as far as it goes."""
    from ..review.rrd import RRD_MAGIC, iter_rows  # review reads recordings; it imports us

    if not path.exists() and not path.is_symlink():
        return None
    if not path.is_file():  # a FIFO would block the read, a folder cannot be one
        return OldRecording(None, {}, False, "is not a regular file")
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        return OldRecording(None, {}, False, f"cannot be read ({exc.strerror})")
    if not head.startswith(RRD_MAGIC):
        return OldRecording(None, {}, len(head) == 0, "not a Rerun recording")
    rec_id: str | None = None
    steps: dict[int, dict[str, Any]] = {}
    try:
        with warnings.catch_warnings():
            # The SDK warns about a file without a footer (a killed run's): said below if it matters.
            warnings.simplefilter("ignore")
            rows = list(_rows_until_damage(iter_rows(path, [f"/{CAMPAIGN_ENTITY}", f"/{STEPS_ENTITY}"])))
        for item in rows:
            if isinstance(item, RecordingError):
                break
            entity, row = item
            try:
                if entity.strip("/") == CAMPAIGN_ENTITY and "header" in row and rec_id is None:
                    rec_id = str(json.loads(row["header"][0]).get("recording_id"))
                elif "record" in row:
                    record = json.loads(row["record"][0])
                    steps[int(record["index"])] = record
            except (ValueError, TypeError, KeyError, AttributeError, RecursionError):
                return OldRecording(rec_id, steps, False, "holds a damaged record")
    except RecordingError as exc:  # raised before any row was read
        return OldRecording(None, {}, False, f"cannot be read ({exc})")
    if rows and isinstance(rows[-1], RecordingError):
        # A killed run leaves its last message cut short: nothing lies beyond it.
        damage = rows[-1]
        tail = "exceeds file size" in str(damage)
        return OldRecording(rec_id, steps, tail, "" if tail else f"cannot be read to its end ({damage})")
    return OldRecording(rec_id, steps, True)


def _rows_until_damage(rows: Iterator[tuple[str, dict[str, Any]]]) -> Iterator[Any]:
    """The rows, then the :class:`RecordingError` that stopped them (if one did)."""
    try:
        yield from rows
    except RecordingError as exc:
        yield exc


def check_recording_identity(campaign: Campaign, old: OldRecording | None, path: Path) -> None:
    """Refuse a recording in the folder that belongs to another campaign."""
    want = campaign.header.get("recording_id")
    if old is not None and old.recording_id is not None and old.recording_id != want:
        raise CampaignError(f"{path} and {JOURNAL_NAME} are not from the same campaign (recording "
                            f"ids {old.recording_id} and {want}); nothing was changed: put the "
                            "right one back, or move the other out of the folder, and try again")


def lost_steps(old: OldRecording, contents: JournalContents) -> list[int]:
    """Steps the old recording keeps that the journal does not (a journal cut short, steps set
    aside): the rebuilt recording would not have them."""
    have = {int(s["index"]): s.get("time") for s in contents.steps}
    return sorted(i for i, rec in old.steps.items() if have.get(i, object()) != rec.get("time"))


def rebuild_outputs(campaign: Campaign, contents: JournalContents,
                    warn: Callable[[str], None] | None = None) -> list[Subscriber]:
    """The recording and measurements table rebuilt from the journal and its checked frames,
    each beside the old one, then swapped in; returns them, open, to follow the run.

    A failure leaves the old files as they were. An old recording that holds steps the
    journal lacks (or that cannot be read through) is not overwritten: it is moved to
    ``kept/STAMP/`` first, and ``warn`` is told.
    """
    folder = campaign.folder
    rrd, table_path = folder / RECORDING_NAME, folder / MEASUREMENTS_NAME
    old = read_old_recording(rrd)
    check_recording_identity(campaign, old, rrd)
    recording = RerunRecording(staging_path(rrd), campaign.rig)
    table = MeasurementsTable(staging_path(table_path))
    at: list[int] = []  # the step being replayed, to name it if its record breaks the rebuild

    def emit(doc: Document) -> None:
        if isinstance(doc, CapturedFrame | Measurement):
            at[:] = [doc.index if isinstance(doc, CapturedFrame) else doc.record.index]
        recording(doc)
        table(doc)

    try:
        replay(campaign, contents, emit)
        recording.flush()
    except BaseException as exc:
        recording.close()
        for p in (recording.path, table.path):
            with contextlib.suppress(OSError):
                p.unlink()
        if isinstance(exc, OSError):
            raise CampaignError(f"{folder}: cannot rebuild {RECORDING_NAME} and {MEASUREMENTS_NAME} "
                                f"({exc.strerror or exc}); nothing was changed") from exc
        if isinstance(exc, Exception) and not isinstance(exc, RuanvisionError) and at:
            # A record that passed the journal's checks and still breaks a writer is damaged.
            raise CampaignError(
                f"{folder / JOURNAL_NAME}:{contents.step_lines.get(at[0], '?')}: step {at[0]}'s record "
                f"cannot be shown ({type(exc).__name__}: {str(exc)[:120]}); nothing was changed; "
                f"measure it again with: ruanvision campaign --resume {folder} --remeasure-steps "
                f"{at[0]}") from exc
        raise
    keep = None
    if old is not None:
        lost = lost_steps(old, contents)
        if lost:
            again = [i for i in lost if i not in contents.done]
            keep = (f"it holds step(s) {_ranges(lost)} that the journal does not (a journal cut "
                    "short, or steps set aside)"
                    + (f"; step(s) {_ranges(again)} will be measured again" if again else ""))
        elif not old.readable:
            keep = f"it {old.problem}"
    if keep is not None:
        moved = keep_aside(folder, rrd, kept_stamp())
        if warn is not None:
            warn(f"{rrd} was not rebuilt over: {keep}; it is kept as {moved}")
    swap_in(table.path, table_path)
    swap_in(recording.path, rrd)
    table.path, recording.path = table_path, rrd
    return [recording, table]


def _ranges(indices: Sequence[int]) -> str:
    out: list[str] = []
    for i in sorted(indices):
        if out and out[-1].split("-")[-1] == str(i - 1):
            out[-1] = f"{out[-1].split('-')[0]}-{i}"
        else:
            out.append(str(i))
    return ", ".join(out)


def run(campaign: Campaign, hardware: Hardware, *, subscribers: Sequence[Subscriber] = (),
        resumed: JournalContents | None = None, check_rest: bool = True,
        warn: Callable[[str], None] | None = None) -> RunResult:
    """Run (or continue) ``campaign`` on ``hardware`` until every step is committed.

    The recording and the measurements table are rebuilt from the journal (a
    transaction: :func:`rebuild_outputs`); then the journal subscribes first, and
    they and ``subscribers`` (a progress display) follow the run. It starts (and
    every resumption starts) by measuring the rest pose against the rig's geometry:
    a drifted calibration is warned about (``warn``) and journalled. Ctrl-C,
    SIGTERM and errors leave the springs off, the journal consistent and the
    recording closed; every stop is journalled with the proof that the springs are off.
    """
    try:
        contents = read_journal(campaign.folder / JOURNAL_NAME)
        rebuilt = rebuild_outputs(campaign, contents, warn)
    except BaseException:
        _quietly(hardware.close)
        raise
    bus = Dispatcher(None, rebuilt)
    try:
        journal = JournalWriter(campaign.folder)
        bus.critical = journal
        for sub in subscribers:
            bus.subscribe(sub)
        return _run(campaign, hardware, bus, journal.contents, resumed, check_rest, warn)
    finally:
        _quietly(hardware.close)
        bus.close()


def _run(campaign: Campaign, hardware: Hardware, emit: Dispatcher, contents: JournalContents,
         resumed: JournalContents | None, check_rest: bool,
         warn: Callable[[str], None] | None) -> RunResult:
    n_done, n_plan = len(contents.done), len(campaign.plan)
    kind = "resume" if resumed is not None and (contents.steps or contents.events) else "start"
    fields: dict[str, Any] = {"hardware": hardware.description}
    earlier = held_radii(contents)
    hold = getattr(hardware.tracker, "hold_radii", None)
    if not check_rest and n_done < n_plan and earlier and hold is not None:
        # No rest check in this run: the radii the campaign's first one measured are
        # held all the same, so that every pose is fitted with the same bands.
        hold(earlier)
        fields["held_radii_mm"] = {k: [round(float(x), 4) for x in v] for k, v in earlier.items()}
    emit(Event(kind, f"{n_done} of {n_plan} steps done", fields))
    runner = Runner(campaign.plan, campaign.rig, driver=hardware.driver, cameras=hardware.cameras,
                    tracker=hardware.tracker, clock=hardware.clock, emit=emit)
    try:
        if check_rest and n_done < n_plan:
            rest = runner.check_rest(earlier)
            said = rest.get("warning") or rest["status"]
            emit(Event("rest_check", said, {"check": rest},
                       level="WARN" if rest["status"] != "ok" else "INFO"))
            if rest["status"] != "ok" and warn is not None:
                warn(rest.get("warning") or f"rest pose {rest['status']}")
        result = runner.run(contents.done)
    except BaseException as exc:
        reason = ("interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt)
                  else f"{type(exc).__name__}: {exc}")
        proof = springs_off(hardware.driver, lost=exc if isinstance(exc, DriverError) else None)
        _quietly(lambda: emit(Event("interrupted", reason, {"springs_off": proof}, level="ERROR")))
        raise
    detail = (f"{n_done + len(result.measured)} of {n_plan} steps done, "
              f"{len(result.failed)} failed in this run")
    emit(Event("end", detail, {"springs_off": springs_off(hardware.driver)}))
    return result


def springs_off(driver: SpringDriver, lost: BaseException | None = None) -> dict[str, Any]:
    """The proof, for the journal, that every spring is off after a stop: the board's own
    STATUS after the runner's OFF; or, where the link is gone, that the board's watchdog
    (its ``watchdog_s`` from the handshake) cuts everything that long after the host's
    last line."""
    try:
        status = driver.status()
    except Exception as exc:
        limits = getattr(driver, "limits", None)
        why = str(lost or exc)
        if limits is not None:
            return {"confirmed_by": "watchdog", "watchdog_s": limits.watchdog_s, "time": now_iso(),
                    "detail": f"no answer from the board ({why}): its watchdog switches every "
                              f"spring off {limits.watchdog_s:g} s after the host's last line"}
        return {"confirmed_by": None, "time": now_iso(),
                "detail": f"not confirmed: the driver reports no status ({why})"}
    if status.on_mask:
        with contextlib.suppress(Exception):
            driver.all_off()
            status = driver.status()
    out = {"confirmed_by": "board", "time": now_iso(), "on_mask": status.on_mask,
           "springs_on": list(status.springs_on), "watchdog_tripped": status.watchdog_tripped}
    out["detail"] = ("the board reports every spring off" if not status.on_mask else
                     f"the board still reports {', '.join(status.springs_on)} on")
    return out


def rest_checks(contents: JournalContents) -> list[dict[str, Any]]:
    """The journal's rest checks, first first."""
    return [e["check"] for e in contents.events
            if e.get("kind") == "rest_check" and isinstance(e.get("check"), dict)]


def held_radii(contents: JournalContents) -> dict[str, tuple[float, ...]] | None:
    """The ring radii the campaign's first rest check measured (and every later run
    holds, so that a resumed campaign fits every pose with the same bands), with
    their 1-sigma where it recorded one, or None before there is one."""
    return held_radii_in(rest_checks(contents))


def jpeg_frames_in(checks: Sequence[Mapping[str, Any]]) -> dict[str, bool] | None:
    """Per camera, whether its frames were JPEG as the first rest check that says so
    recorded (the tracker's decision on the camera's own frames), or None."""
    for check in checks:
        flags = check.get("jpeg_frames")
        if isinstance(flags, dict) and flags and all(isinstance(v, bool) for v in flags.values()):
            return {str(k): v for k, v in flags.items()}
    return None


def held_radii_in(checks: Sequence[Mapping[str, Any]]) -> dict[str, tuple[float, ...]] | None:
    """The ring radii of the first of these rest checks that measured some (see
    :func:`held_radii`)."""
    for check in checks:
        radii = check.get("ring_radii_mm")
        if isinstance(radii, dict) and radii:
            sigmas = check.get("ring_radius_sigma_mm")
            sigmas = sigmas if isinstance(sigmas, dict) else {}
            try:
                out: dict[str, tuple[float, ...]] = {}
                for k, v in radii.items():
                    pair = (float(v[0]), float(v[1]))
                    s = sigmas.get(k)
                    if isinstance(s, (int, float)) and math.isfinite(s) and s >= 0:
                        out[str(k)] = (*pair, float(s))
                    else:
                        out[str(k)] = pair
                return out
            except (TypeError, ValueError, IndexError):
                return None
    return None


def _quietly(fn: Callable[[], Any]) -> None:
    # Cleanup on the way out must not mask the first error.
    with contextlib.suppress(Exception):
        fn()


def replace_settings(settings: CampaignSettings, **changes: Any) -> CampaignSettings:
    return dataclasses.replace(settings, **{k: v for k, v in changes.items() if v is not None})


def parse_configs(text: str | None, n_segments: int) -> list[Configuration] | None:
    return list(parse_configurations(text, n_segments)) if text else None
