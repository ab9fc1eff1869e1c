"""Re-processing a campaign: the current tracker on the camera frames a recording keeps.

A better tracker then improves an old campaign without running the robot
again. The output is a proper campaign folder (``journal.jsonl`` with its copy
of the rig, ``frames/``, ``campaign.rrd``, ``measurements.csv``, the dataset),
so every other command works on it; its journal header says where it came from
(``reprocessed_from``), and each step keeps the original status and reason.

What it needs besides the frames: the campaign record (plan, settings, rig) and
each step's record (configuration, repeat, frame times, settling history). A
recording keeps both itself (``campaign`` and ``steps``, see
:mod:`ruanvision.campaign.recording`); for recordings older than that, the ``journal.jsonl``
beside the recording is used if it belongs to the same recording. A different
rig (a recalibrated camera, say) can be given; it must name the same cameras
and markers.

The steps' re-tracked frames are judged as the runner judges them (markers not
found, reprojection over the campaign's limit), but a failed step cannot be
measured again: there is no robot here. They are measured as the run measured
them: the ring radii its rest check measured are held (the rest pose's frames
are not kept, so they cannot be measured again), and each camera's frames are
taken for JPEG or lossless as the run's tracker took the camera's own (the kept
frames are JPEG whatever the camera gave). Both come from the run's rest checks,
kept in the recording (or the journal beside an older one), and are copied into
the new journal.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import dataset
from ..campaign import folder, measure, session
from ..campaign.documents import CapturedFrame, Dispatcher, Event, Measurement
from ..campaign.documents import Plan as PlanDoc
from ..campaign.folder import frame_problem
from ..campaign.journal import FORMAT_VERSION, JOURNAL_NAME, check_header, check_step, now_iso, read_journal
from ..campaign.outputs import MEASUREMENTS_NAME, JournalWriter, frame_file, frame_files
from ..campaign.plan import Plan
from ..campaign.recording import RECORDING_NAME
from ..campaign.records import Attempt, FrameRecord, StepRecord
from ..campaign.runner import FrameTracker, with_digests
from ..errors import InputError, RecordingError, RuanvisionError, TrackingError
from ..hardware.cameras import Frames
from ..inputs import decode_image
from ..rig import Rig
from .rrd import (
    OpenedRecording,
    camera_names,
    campaign_record,
    iter_step_frames,
    rest_checks,
    step_records,
    store_info,
)

TrackerFactory = Callable[[Rig], FrameTracker]
Progress = Callable[[int, int, int], None]  # (step index, steps done, steps in all)


def default_tracker(rig: Rig) -> FrameTracker:
    """The current ring tracker, :class:`ruanvision.tracking.Tracker`."""
    try:
        from ..tracking import Tracker as RingTracker  # type: ignore[import-not-found,unused-ignore]
    except ImportError as exc:
        raise TrackingError("the ring tracker (ruanvision.tracking) is not part of this ruanvision "
                            "installation: nothing to re-process with") from exc
    tracker: FrameTracker = RingTracker(rig)
    return tracker


@dataclass(frozen=True)
class CampaignSource:
    """The campaign record and step records a recording is re-processed against."""

    header: dict[str, Any]
    records: dict[int, dict[str, Any]]  # step index -> journal step record
    where: str  # "the recording" or the journal's path
    rests: list[dict[str, Any]] = field(default_factory=list)  # the run's rest checks, first first


def campaign_source(opened: OpenedRecording) -> CampaignSource:
    """From the recording itself, else from the journal beside it (same recording id)."""
    path = opened.path
    header = campaign_record(path)
    if header is not None:
        where = f"{opened.source} (its campaign record)"
        # Recordings keep the header as the journal's first line has it, older ones without
        # its type and format.
        checked = check_header({"type": "campaign", "format": FORMAT_VERSION, **header}, where)
        rests = rest_checks(path)
        if not rests:  # recorded before the recording kept them: the journal beside it may
            rests = _journal_rests(opened)
        return CampaignSource(checked, step_records(path), where, rests)
    journal = opened.source.parent / JOURNAL_NAME
    if journal.is_file():
        contents = read_journal(journal)
        rec_id = store_info(path).recording_id
        if contents.header.get("recording_id") == rec_id:
            return CampaignSource(contents.header, {int(s["index"]): s for s in contents.steps},
                                  str(journal), session.rest_checks(contents))
        raise RecordingError(f"{opened.source}: keeps no campaign record, and {journal} belongs to "
                             f"another recording ({contents.header.get('recording_id')!r}, not {rec_id!r})")
    raise RecordingError(f"{opened.source}: keeps no campaign record (it was recorded by an older "
                         f"ruanvision) and no {JOURNAL_NAME} lies beside it: cannot re-process it")


def _journal_rests(opened: OpenedRecording) -> list[dict[str, Any]]:
    """The rest checks of the journal beside the recording, if it is the same recording's."""
    journal = opened.source.parent / JOURNAL_NAME
    if not journal.is_file():
        return []
    try:
        contents = read_journal(journal)
    except (RuanvisionError, OSError):  # damaged: the recording's own records serve without it
        return []
    if contents.header.get("recording_id") != store_info(opened.path).recording_id:
        return []
    return session.rest_checks(contents)


def measure_as_recorded(tracker: FrameTracker, rests: Sequence[Mapping[str, Any]],
                        rig: Rig, fit_radii: bool = False) -> dict[str, Any]:
    """Hold the ring radii the run's first rest check measured (unless ``fit_radii``),
    and take each camera's frames for JPEG or lossless as the run's tracker did, where
    the tracker can be told (:class:`ruanvision.tracking.Tracker` can). Returns what was
    applied, journal-ready: ``held_radii_mm`` (band, body[, sigma]) and ``jpeg_frames``."""
    applied: dict[str, Any] = {}
    radii = None if fit_radii else session.held_radii_in(rests)
    hold = getattr(tracker, "hold_radii", None)
    if radii and hold is not None:
        radii = {k: v for k, v in radii.items() if k in rig.marker_names}
        if radii:
            hold(radii)
            applied["held_radii_mm"] = {k: [float(x) for x in v] for k, v in radii.items()}
    flags = session.jpeg_frames_in(rests)
    assume = getattr(tracker, "assume_jpeg", None)
    if flags and assume is not None:
        flags = {k: v for k, v in flags.items() if k in rig.camera_names}
        if flags:
            assume(flags)
            applied["jpeg_frames"] = flags
    return applied


# -- comparison -------------------------------------------------------------------

@dataclass(frozen=True)
class MarkerChange:
    """One marker of one configuration: mean of the steps' medians, before and after."""

    marker: str
    found_before: int  # steps in which it was found
    found_after: int
    before_mm: tuple[float, float, float] | None
    after_mm: tuple[float, float, float] | None
    tilt_before_deg: float | None
    tilt_after_deg: float | None

    @property
    def moved_mm(self) -> float | None:
        if self.before_mm is None or self.after_mm is None:
            return None
        return float(np.linalg.norm(np.subtract(self.after_mm, self.before_mm)))

    @property
    def tilt_change_deg(self) -> float | None:
        if self.tilt_before_deg is None or self.tilt_after_deg is None:
            return None
        return self.tilt_after_deg - self.tilt_before_deg

    def to_dict(self) -> dict[str, Any]:
        delta = (None if self.before_mm is None or self.after_mm is None
                 else np.subtract(self.after_mm, self.before_mm).tolist())
        return {"marker": self.marker, "found_before": self.found_before, "found_after": self.found_after,
                "before_mm": _list(self.before_mm), "after_mm": _list(self.after_mm), "delta_mm": delta,
                "moved_mm": self.moved_mm, "tilt_before_deg": self.tilt_before_deg,
                "tilt_after_deg": self.tilt_after_deg, "tilt_change_deg": self.tilt_change_deg}


@dataclass(frozen=True)
class ConfigChange:
    config: str
    steps: int
    status_before: str  # "ok", "partial" (some steps failed) or "failed"
    status_after: str
    markers: tuple[MarkerChange, ...]

    def to_dict(self) -> dict[str, Any]:
        return {"config": self.config, "steps": self.steps, "status_before": self.status_before,
                "status_after": self.status_after, "markers": [m.to_dict() for m in self.markers]}


def _list(v: Sequence[float] | None) -> list[float] | None:
    return None if v is None else [float(x) for x in v]


def _status(records: Sequence[Mapping[str, Any]]) -> str:
    good = sum(1 for r in records if r.get("status") == "ok")
    return "ok" if good == len(records) else ("failed" if good == 0 else "partial")


def _marker_mean(records: Sequence[Mapping[str, Any]], name: str) -> tuple[int, Any, float | None]:
    found = [r["summary"][name] for r in records if r.get("summary", {}).get(name, {}).get("n")]
    if not found:
        return 0, None, None
    pos = tuple(float(v) for v in np.mean([f["position_mm"] for f in found], axis=0))
    tilt = float(np.mean([f["tilt_deg"] for f in found]))
    return len(found), pos, tilt


def compare(before: Sequence[Mapping[str, Any]], after: Sequence[Mapping[str, Any]],
            markers: Sequence[str]) -> list[ConfigChange]:
    """Per configuration (in step order), how re-processing changed each marker and the status.

    ``before`` and ``after`` are journal step records of the same steps.
    """
    old = {int(r["index"]): r for r in before}
    new = {int(r["index"]): r for r in after}
    configs: dict[str, list[int]] = {}
    for index in sorted(set(old) & set(new)):
        configs.setdefault(str(new[index]["config"]), []).append(index)
    out = []
    for code, indices in configs.items():
        b = [old[i] for i in indices]
        a = [new[i] for i in indices]
        changes = []
        for name in markers:
            nb, pb, tb = _marker_mean(b, name)
            na, pa, ta = _marker_mean(a, name)
            changes.append(MarkerChange(name, nb, na, pb, pa, tb, ta))
        out.append(ConfigChange(code, len(indices), _status(b), _status(a), tuple(changes)))
    return out


# -- re-processing -----------------------------------------------------------------

@dataclass(frozen=True)
class ReprocessResult:
    source: str  # the recording re-processed
    campaign_from: str  # where the campaign record came from
    folder: Path
    tracker: str
    steps: int  # steps re-processed
    skipped: tuple[tuple[int, str], ...]  # (step, why) not re-processed
    changes: tuple[ConfigChange, ...]
    files: tuple[Path, ...]
    status_before: Mapping[str, int] = field(default_factory=dict)
    status_after: Mapping[str, int] = field(default_factory=dict)
    # as the run measured: held_radii_mm, jpeg_frames (what the tracker was told)
    as_recorded: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"recording": self.source, "campaign_from": self.campaign_from, "folder": str(self.folder),
                "tracker": self.tracker, "steps": self.steps, "as_recorded": dict(self.as_recorded),
                "skipped": [{"step": s, "reason": r} for s, r in self.skipped],
                "status_before": dict(self.status_before), "status_after": dict(self.status_after),
                "files": [str(f) for f in self.files], "changes": [c.to_dict() for c in self.changes]}


def _check_rig(rig: Rig, recorded: Rig) -> None:
    if set(rig.camera_names) != set(recorded.camera_names):
        raise RecordingError(f"{rig.source}: cameras {', '.join(rig.camera_names)} are not the "
                             f"recording's ({', '.join(recorded.camera_names)})")
    if rig.marker_names != recorded.marker_names:
        raise RecordingError(f"{rig.source}: markers {', '.join(rig.marker_names)} are not the "
                             f"recording's ({', '.join(recorded.marker_names)})")


def _count(records: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in records:
        out[str(r.get("status"))] = out.get(str(r.get("status")), 0) + 1
    return out


def reprocess(opened: OpenedRecording, out: Path, *, tracker_factory: TrackerFactory | None = None,
              rig: Rig | None = None, progress: Progress | None = None,
              fit_radii: bool = False) -> ReprocessResult:
    """Track every kept frame again and write the campaign folder ``out`` (which must not hold one).
    ``fit_radii``: fit the ring radii per frame rather than hold the run's (see the module)."""
    source = campaign_source(opened)
    recorded_rig, plan = session.from_header(source.header, source.where)
    if rig is not None:
        _check_rig(rig, recorded_rig)
    rig = rig or recorded_rig
    cams = list(rig.camera_names)
    kept = camera_names(opened.path)
    missing = [c for c in cams if c not in kept]
    if missing:
        raise RecordingError(f"{opened.source}: keeps no camera frames" if not kept else
                             f"{opened.source}: keeps no frames of camera {missing[0]!r}")
    session.check_new_folder(out)  # before the tracker loads: a mistake should cost nothing
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise folder.not_writable(out, exc, "reprocess") from exc
    with folder.lock(out, "reprocess"):
        return _reprocess(opened, out, source, rig, plan, cams, tracker_factory, progress, fit_radii)


def _reprocess(opened: OpenedRecording, out: Path, source: CampaignSource, rig: Rig, plan: Plan,
               cams: list[str], tracker_factory: TrackerFactory | None,
               progress: Progress | None, fit_radii: bool) -> ReprocessResult:
    session.check_new_folder(out)  # again, under the lock
    tracker = (tracker_factory or default_tracker)(rig)
    tracker_name = f"{type(tracker).__module__}.{type(tracker).__qualname__}"
    limit = plan.settings.max_reprojection_px
    applied = measure_as_recorded(tracker, source.rests, rig, fit_radii=fit_radii)
    origin = {"recording": str(opened.source), "recording_id": store_info(opened.path).recording_id,
              "name": source.header.get("name"), "campaign_from": source.where,
              "repaired": opened.repaired, "tracker": tracker_name, "time": now_iso(), **applied}
    campaign = session.create(out, rig, plan, {"replay": "recording", "recording": str(opened.source),
                                                "tracker": tracker_name},
                              extra={"reprocessed_from": origin})
    journal = JournalWriter(out)
    bus = Dispatcher(journal, session.outputs(campaign))
    skipped: list[tuple[int, str]] = []
    before: list[dict[str, Any]] = []
    after: list[dict[str, Any]] = []
    seen: set[int] = set()
    try:
        bus(PlanDoc(campaign.header))
        bus(Event("start", f"re-processing {opened.source} with {tracker_name}",
                  {"hardware": {"replay": "recording"}},
                  text=f"re-processing {opened.source} with {tracker_name}"))
        for check in source.rests:  # the run's, as it measured them (held here, see above)
            bus(Event("rest_check", f"{check.get('status', '?')} (the recorded run's)", {"check": check},
                      level="WARN" if check.get("status") != "ok" else "INFO"))
        total = len(source.records)
        for index, jpegs in iter_step_frames(opened.path, cams):
            seen.add(index)
            original = source.records.get(index)
            if original is None:
                skipped.append((index, "cut short: frames but no step record"))
                continue
            damaged = check_step(original, source.header)
            if damaged is not None:
                skipped.append((index, f"its record is damaged: {damaged}"))
                continue
            kept_frames = original.get("frames", [])
            if len(jpegs) != len(kept_frames):
                skipped.append((index, f"{len(jpegs)} frame(s) kept of the {len(kept_frames)} recorded"))
                continue
            bad = _frame_problem(original, jpegs)
            if bad is not None:
                skipped.append((index, bad))
                continue
            record, backbone = _retrack(rig, tracker, original, jpegs, limit, str(opened.source))
            for frame, images in zip(record.frames, jpegs, strict=True):
                bus(CapturedFrame(record.index, frame, images))
            bus(Measurement(record, backbone))
            before.append(original)
            after.append(record.to_dict())
            if progress is not None:
                progress(index, len(after), total)
        for index in sorted(set(source.records) - seen):
            skipped.append((index, "no frames kept in the recording"))
        detail = (f"{len(after)} step(s) re-processed from {opened.source}, {len(skipped)} skipped, "
                  f"{sum(1 for r in after if r['status'] != 'ok')} failed")
        bus(Event("end", detail))
    except BaseException as exc:
        reason = ("interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt)
                  else f"{type(exc).__name__}: {exc}")
        with contextlib.suppress(Exception):
            journal(Event("interrupted", reason))
        raise
    finally:
        bus.close()
    files = [out / JOURNAL_NAME, out / RECORDING_NAME]
    if after:
        files.append(out / MEASUREMENTS_NAME)
        contents = read_journal(out / JOURNAL_NAME)
        files += dataset.write(dataset.build(contents, str(out / JOURNAL_NAME)), out)
    return ReprocessResult(str(opened.source), source.where, out, tracker_name, len(after),
                           tuple(sorted(skipped)), tuple(compare(before, after, rig.marker_names)),
                           tuple(files), _count(before), _count(after), applied)


def _frame_problem(original: Mapping[str, Any], jpegs: Sequence[Mapping[str, bytes]]) -> str | None:
    """Why the recording's copy of a step's frames is not what its record committed: a size or
    SHA-256 that differs (records from before frame hashes: a JPEG that is not whole)."""
    digests = original.get("frame_digests")
    for k, images in enumerate(jpegs):
        for cam, data in images.items():
            expected = digests.get(frame_file(cam, k)) if isinstance(digests, dict) else None
            why = frame_problem(data, expected)
            if why is not None:
                return f"camera {cam} frame {k} in the recording: {why}"
    return None


def _retrack(rig: Rig, tracker: FrameTracker, original: Mapping[str, Any],
             jpegs: Sequence[Mapping[str, bytes]],
             max_reprojection_px: float, source: str) -> tuple[StepRecord, np.ndarray | None]:
    """A step record like the runner's, from ``tracker`` on the step's kept JPEGs."""
    frames = []
    for k, (images, kept) in enumerate(zip(jpegs, original["frames"], strict=True)):
        decoded = {cam: _decode(data, rig, cam, f"{source}: step {original['index']}, camera {cam}, "
                                                f"frame {k}") for cam, data in images.items()}
        shot = Frames(decoded, float(kept.get("t_s", math.nan)), float(kept.get("wall_time", 0.0)))
        try:
            result = tracker.track(decoded)
        except TrackingError as exc:
            raise TrackingError(f"step {original['index']} frame {k}: {exc}") from exc
        frames.append(FrameRecord.from_tracking(result, shot, k))
    problems = sorted({p for f in frames for p in measure.frame_problems(f.markers, max_reprojection_px)})
    summary = measure.summarize(rig.marker_names, [f.markers for f in frames])
    arcs, backbone = measure.fit_step(rig, summary)
    record = with_digests(StepRecord(
        index=int(original["index"]), config=str(original["config"]), repeat=int(original.get("repeat", 1)),
        status="ok" if not problems else "failed", reason="; ".join(problems),
        # What happened on the robot (settling, retries) is history: kept as it was.
        attempts=tuple(Attempt.from_dict(a) for a in original.get("attempts", [])), time=now_iso(),
        frames=tuple(frames), summary=summary, arcs=arcs,
        frame_files=frame_files([images.keys() for images in jpegs]),
        truth=original.get("truth"),
        reprocessed={"status": original.get("status"), "reason": original.get("reason", ""),
                     "time": original.get("time")}),
        [CapturedFrame(int(original["index"]), f, images) for f, images in zip(frames, jpegs, strict=True)])
    return record, backbone


def _decode(data: bytes, rig: Rig, camera: str, where: str) -> np.ndarray:
    """A kept frame, its header checked before decoding; RecordingError naming the step and camera."""
    try:
        return decode_image(data, where, expected_px=rig.camera(camera).size_px)
    except InputError as exc:
        raise RecordingError(f"{exc}: the recording's copy of this frame is damaged") from None
