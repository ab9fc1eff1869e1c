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
import re
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from ..clock import Clock
from ..configs import Configuration, parse_configurations
from ..errors import CampaignError, CampaignExists
from ..hardware.cameras import CameraSource
from ..hardware.driver import SpringDriver
from ..rig import Rig, parse_rig
from ..settings import CampaignSettings
from ..tables import TableReader, load_section, section_to_dict
from .documents import CapturedFrame, Dispatcher, Document, Event, Measurement, Subscriber
from .documents import Plan as PlanDoc
from .journal import JOURNAL_NAME, Journal, JournalContents, read_journal
from .measure import fit_step
from .outputs import MEASUREMENTS_NAME, JournalWriter, MeasurementsTable, load_jpegs
from .plan import Plan, Step
from .recording import RECORDING_NAME, RerunRecording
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
    """
    check_new_folder(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignError(f"{folder}: cannot create the campaign folder: {exc.strerror}") from exc
    header = {
        "name": folder.name,
        "recording_id": str(uuid.uuid4()),
        "rig_name": rig.name,
        "rig_file": rig.source,
        "rig_text": rig.text,
        "n_segments": rig.robot.n_segments,
        "markers": list(rig.marker_names),
        "cameras": list(rig.camera_names),
        "settings": section_to_dict(plan.settings),
        "hardware": hardware_description,
        "plan": plan.to_dict(),
        **(extra or {}),
    }
    Journal.create(folder / JOURNAL_NAME, header).close()
    return Campaign(folder, rig, plan, header, set())


def check_new_folder(folder: Path) -> None:
    """Refuse a folder that already holds a campaign."""
    if (folder / JOURNAL_NAME).exists():
        raise CampaignExists(f"{folder}: a campaign is already recorded here", folder)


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
    return rig, Plan(steps, settings)


def outputs(campaign: Campaign) -> list[Subscriber]:
    """The outputs rebuilt from the journal: the Rerun recording and the measurements table."""
    return [RerunRecording(campaign.folder / RECORDING_NAME, campaign.rig),
            MeasurementsTable(campaign.folder / MEASUREMENTS_NAME)]


def replay(campaign: Campaign, contents: JournalContents, emit: Callable[[Document], None]) -> None:
    """The journal as documents, to rebuild outputs from it: the campaign record, every
    committed step (its kept frames read back, then its measurement), then the events."""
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


def run(campaign: Campaign, hardware: Hardware, *, subscribers: Sequence[Subscriber] = (),
        resumed: JournalContents | None = None, check_rest: bool = True,
        warn: Callable[[str], None] | None = None) -> RunResult:
    """Run (or continue) ``campaign`` on ``hardware`` until every step is committed.

    The journal subscribes first; the recording and the measurements table are
    rebuilt from it, then they and ``subscribers`` (a progress display) follow the
    run. It starts (and every resumption starts) by measuring the rest pose
    against the rig's geometry: a drifted calibration is warned about (``warn``)
    and journalled. Ctrl-C, SIGTERM and errors leave the springs off, the journal
    consistent and the recording closed; the interruption is written to the journal.
    """
    journal = JournalWriter(campaign.folder)
    contents = journal.contents
    bus = Dispatcher(journal, outputs(campaign))
    try:
        replay(campaign, contents, bus.replay)
        for sub in subscribers:
            bus.subscribe(sub)
        return _run(campaign, hardware, bus, contents, resumed, check_rest, warn)
    finally:
        _quietly(hardware.close)
        bus.close()


def _run(campaign: Campaign, hardware: Hardware, emit: Dispatcher, contents: JournalContents,
         resumed: JournalContents | None, check_rest: bool,
         warn: Callable[[str], None] | None) -> RunResult:
    n_done, n_plan = len(contents.done), len(campaign.plan)
    kind = "resume" if resumed is not None and (contents.steps or contents.events) else "start"
    emit(Event(kind, f"{n_done} of {n_plan} steps done", {"hardware": hardware.description}))
    runner = Runner(campaign.plan, campaign.rig, driver=hardware.driver, cameras=hardware.cameras,
                    tracker=hardware.tracker, clock=hardware.clock, emit=emit)
    try:
        if check_rest and n_done < n_plan:
            rest = runner.check_rest(held_radii(contents))
            said = rest.get("warning") or rest["status"]
            emit(Event("rest_check", said, {"check": rest},
                       level="WARN" if rest["status"] != "ok" else "INFO"))
            if rest["status"] != "ok" and warn is not None:
                warn(rest.get("warning") or f"rest pose {rest['status']}")
        result = runner.run(contents.done)
    except BaseException as exc:
        reason = ("interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt)
                  else f"{type(exc).__name__}: {exc}")
        _quietly(lambda: emit(Event("interrupted", reason, level="ERROR")))
        raise
    detail = (f"{n_done + len(result.measured)} of {n_plan} steps done, "
              f"{len(result.failed)} failed in this run")
    emit(Event("end", detail))
    return result


def held_radii(contents: JournalContents) -> dict[str, tuple[float, float]] | None:
    """The ring radii the campaign's first rest check measured (and every later run
    holds, so that a resumed campaign fits every pose with the same bands), or
    None before there is one."""
    for e in contents.events:
        check = e.get("check") if e.get("kind") == "rest_check" else None
        radii = check.get("ring_radii_mm") if isinstance(check, dict) else None
        if isinstance(radii, dict) and radii:
            try:
                return {str(k): (float(v[0]), float(v[1])) for k, v in radii.items()}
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
