"""What a recording shows, step by step: configuration, markers found, positions, tilts, failures.

Read back from the entities the viewer displays (``world/markers``,
``plots/tilt_deg/M``, ``plots/reprojection_px/M``, ``plots/springs/S``, the
camera images) plus each step's record at ``steps`` (configuration, repeat,
status, reason). Recordings written before ``steps`` existed are read from the
``log`` lines instead (``step 3 A/0 (repeat 1): failed: ...``). A step with
data but no record was cut short (a crash mid-step) and reads as
``incomplete``. Positions are in mm in the rig's world frame (kept as float32
by Rerun: about 1e-5 mm), angles in degrees.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..campaign.recording import APP_ID, CAMPAIGN_ENTITY, STEPS_ENTITY
from .rrd import (
    IMAGE_ENTITY,
    OpenedRecording,
    StoreInfo,
    campaign_record,
    iter_rows,
    parse_step_record,
    store_info,
)

INCOMPLETE = "incomplete"
_LOG_STEP = re.compile(r"^step (\d+) (\S+) \(repeat (\d+)\): (\w+)(?:: (.*))?$", re.S)


@dataclass(frozen=True)
class MarkerReading:
    """One marker at one step: the step's median pose as recorded (None where not found)."""

    name: str
    found: bool
    position_mm: tuple[float, float, float] | None = None  # world frame
    tilt_deg: float | None = None  # axis from +z
    reprojection_px: float | None = None  # median RMS over the step's frames

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "found": self.found}
        if self.found:
            d.update(position_mm=list(self.position_mm or ()), tilt_deg=self.tilt_deg,
                     reprojection_px=self.reprojection_px)
        return d


@dataclass(frozen=True)
class StepReading:
    index: int
    config: str | None  # None: cut short before its record was written
    repeat: int | None
    status: str  # "ok", "failed" or "incomplete"
    reason: str
    springs_on: tuple[str, ...]  # as the springs plot shows them
    frames: int  # captured frames kept (the fewest over the cameras)
    markers: tuple[MarkerReading, ...]

    @property
    def found(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.markers if m.found)

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "config": self.config, "repeat": self.repeat,
                "status": self.status, "reason": self.reason, "springs_on": list(self.springs_on),
                "frames": self.frames, "markers": [m.to_dict() for m in self.markers]}


@dataclass(frozen=True)
class RecordingSummary:
    recording: str  # the file named by the user
    repaired: bool
    note: str | None
    application_id: str
    recording_id: str
    name: str | None
    rig_name: str | None
    markers: tuple[str, ...]
    cameras: tuple[str, ...]
    step_source: str  # "steps" (the per-step records), "log" (an older recording) or "none"
    steps: tuple[StepReading, ...]
    header: dict[str, Any] | None = field(default=None, repr=False)  # the campaign record
    kind: str = "campaign"  # "campaign", "report" (ruanvision report's clouds) or "other"
    #: A report recording: per side ("measured", "predicted") the points kept per marker.
    clouds: dict[str, dict[str, int]] = field(default_factory=dict)

    def count(self, status: str) -> int:
        return sum(1 for s in self.steps if s.status == status)

    @property
    def problems(self) -> tuple[StepReading, ...]:
        return tuple(s for s in self.steps if s.status != "ok")

    def to_dict(self) -> dict[str, Any]:
        return {
            "recording": self.recording, "repaired": self.repaired, "note": self.note,
            "application_id": self.application_id, "recording_id": self.recording_id,
            "name": self.name, "rig": self.rig_name, "markers": list(self.markers),
            "cameras": list(self.cameras), "kind": self.kind, "step_source": self.step_source,
            "counts": {"steps": len(self.steps), "ok": self.count("ok"),
                       "failed": self.count("failed"), INCOMPLETE: self.count(INCOMPLETE)},
            "steps": [s.to_dict() for s in self.steps],
            **({"clouds": self.clouds} if self.kind == "report" else {}),
        }


def summarize(opened: OpenedRecording) -> RecordingSummary:
    """Read the summary of an opened recording (see :func:`.rrd.open_recording`)."""
    path = opened.path
    info = store_info(path)
    if info.application_id != APP_ID:
        return _not_a_campaign(opened, info)
    header = campaign_record(path)
    data = _collect(path)
    cameras = tuple(header.get("cameras", ())) if header else ()
    cameras = cameras or tuple(data.cameras)
    markers = tuple(header.get("markers", ())) if header else ()
    markers = markers or tuple(dict.fromkeys([*data.marker_plots, *data.labels]))
    records = data.step_meta if data.step_meta or header is not None else data.log_meta
    source = "steps" if data.step_meta or header is not None else "log"
    steps = []
    for index in sorted(set(records) | data.step_indices):
        meta = records.get(index)
        frames = min((data.frames.get((index, c), 0) for c in cameras), default=0)
        positions = data.positions.get(index, {})
        readings = []
        for name in markers:
            pos = positions.get(name)
            readings.append(MarkerReading(
                name, pos is not None,
                tuple(float(v) for v in pos) if pos is not None else None,  # type: ignore[arg-type]
                data.scalars.get(("tilt_deg", name, index)) if pos is not None else None,
                data.scalars.get(("reprojection_px", name, index)) if pos is not None else None))
        springs = tuple(s for s in data.springs
                        if (v := data.scalars.get(("springs", s, index))) is not None and v > 0.5)
        if meta is None:
            steps.append(StepReading(index, None, None, INCOMPLETE,
                                     "cut short: the step has data but no record", springs, frames,
                                     tuple(readings)))
        elif (cut := _cut_short(meta, frames, index in data.positions)) is not None:
            # Rerun batches rows per entity, so a file cut mid-write may hold a step's record
            # without all of its frames or markers.
            steps.append(StepReading(index, meta["config"], meta["repeat"], INCOMPLETE, cut, springs,
                                     frames, tuple(readings)))
        else:
            steps.append(StepReading(index, meta["config"], meta["repeat"], meta["status"],
                                     meta["reason"], springs, frames, tuple(readings)))
    name = (header or {}).get("name") or data.name
    return RecordingSummary(str(opened.source), opened.repaired, opened.note, info.application_id,
                            info.recording_id, name, (header or {}).get("rig_name"), markers,
                            cameras, source, tuple(steps), header)


def _not_a_campaign(opened: OpenedRecording, info: StoreInfo) -> RecordingSummary:
    """A recording another program wrote: ``ruanvision report``'s clouds, or not ours at all."""
    from ..report.clouds import APP_ID as REPORT_APP_ID

    name: str | None = None
    clouds: dict[str, dict[str, int]] = {}
    kind = "report" if info.application_id == REPORT_APP_ID else "other"
    if kind == "report":
        cloud = re.compile(r"^/world/(measured|predicted)/([^/]+)$")
        for entity, row in iter_rows(opened.path, ["/__properties", "/world/measured/**",
                                                   "/world/predicted/**"]):
            if entity == "/__properties" and "RecordingInfo:name" in row:
                name = row["RecordingInfo:name"][0]
            elif (m := cloud.match(entity)) and "Points3D:positions" in row:
                side = clouds.setdefault(m[1], {})
                side[m[2]] = side.get(m[2], 0) + len(row["Points3D:positions"])
    clouds = {side: dict(sorted(clouds[side].items())) for side in sorted(clouds)}
    return RecordingSummary(str(opened.source), opened.repaired, opened.note, info.application_id,
                            info.recording_id, name, None, (), (), "none", (), None, kind, clouds)


def _cut_short(meta: dict[str, Any], frames: int, has_markers: bool) -> str | None:
    """Why a step with a record is incomplete in the file (None: it is complete)."""
    recorded = meta.get("frames")
    if recorded is not None and frames < recorded:
        return f"cut short: {frames} of its {recorded} frames kept (was {meta['status']})"
    if meta.get("found") and not has_markers:
        return f"cut short: its markers were not kept (was {meta['status']})"
    return None


@dataclass
class _Collected:
    """Everything the summary needs, gathered in one pass over the recording."""

    name: str | None = None
    step_meta: dict[int, dict[str, Any]] = field(default_factory=dict)
    log_meta: dict[int, dict[str, Any]] = field(default_factory=dict)
    positions: dict[int, dict[str, list[float]]] = field(default_factory=dict)
    labels: list[str] = field(default_factory=list)
    scalars: dict[tuple[str, str, int], float] = field(default_factory=dict)
    marker_plots: list[str] = field(default_factory=list)
    springs: list[str] = field(default_factory=list)
    frames: dict[tuple[int, str], int] = field(default_factory=dict)
    cameras: list[str] = field(default_factory=list)
    step_indices: set[int] = field(default_factory=set)


def _collect(path: Path) -> _Collected:

    out = _Collected()
    content = ["/__properties", f"/{STEPS_ENTITY}", "/log", "/world/markers", "/plots/**",
               "/world/cameras/**", f"-/{CAMPAIGN_ENTITY}"]
    image_entity = re.compile("^" + IMAGE_ENTITY.format(camera="([^/]+)") + "$")
    for entity, row in iter_rows(path, content):
        step = row.get("step")
        if entity == "/__properties":
            if "RecordingInfo:name" in row:
                out.name = row["RecordingInfo:name"][0]
        elif entity == f"/{STEPS_ENTITY}":
            if "record" in row:
                rec = parse_step_record(row["record"][0], path, step)
                out.step_meta[rec["index"]] = {
                    "config": rec["config"], "repeat": int(rec.get("repeat", 1)),
                    "status": rec.get("status", "ok"), "reason": rec.get("reason", ""),
                    "frames": len(rec.get("frames", [])),
                    "found": any(m.get("n") for m in rec.get("summary", {}).values())}
        elif entity == "/log":
            for text in row.get("TextLog:text", []):
                m = _LOG_STEP.match(text)
                if m:
                    out.log_meta[int(m[1])] = {"config": m[2], "repeat": int(m[3]), "status": m[4],
                                               "reason": m[5] or ""}
        elif entity == "/world/markers" and step is not None and "Points3D:positions" in row:
            labels = row.get("Points3D:labels", [])
            out.positions[int(step)] = dict(zip(labels, row["Points3D:positions"], strict=False))
            out.labels.extend(n for n in labels if n not in out.labels)
            out.step_indices.add(int(step))
        elif entity.startswith("/plots/"):
            parts = entity.strip("/").split("/")
            if len(parts) != 3:
                continue
            _, plot, name = parts
            if plot in ("tilt_deg", "reprojection_px") and name not in out.marker_plots:
                out.marker_plots.append(name)
            if plot == "springs" and name not in out.springs:
                out.springs.append(name)
            values = row.get("Scalars:scalars")
            if step is not None and values:
                value = float(values[0])
                out.scalars[(plot, name, int(step))] = value if math.isfinite(value) else math.nan
        elif (m := image_entity.match(entity)) and step is not None and "EncodedImage:blob" in row:
            cam = m[1]
            if cam not in out.cameras:
                out.cameras.append(cam)
            out.frames[(int(step), cam)] = out.frames.get((int(step), cam), 0) + 1
            out.step_indices.add(int(step))
    return out


# -- text -----------------------------------------------------------------------

def _num(v: float | None, width: int, digits: int) -> str:
    return f"{v:{width}.{digits}f}" if v is not None and math.isfinite(v) else " " * (width - 1) + "-"


def format_text(s: RecordingSummary) -> str:
    """The summary as a table for people: a line per step and marker, then the failures."""
    lines = [f"{s.recording}: recording {s.name or '(unnamed)'!r} (app {s.application_id}, "
             f"id {s.recording_id})" + (f", rig {s.rig_name}" if s.rig_name else "")]
    if s.kind == "report":
        lines.append("  a report recording (ruanvision report): the measured and predicted "
                     "workspaces as point clouds, with a line per configuration between them; it "
                     "has no campaign steps")
        for side in ("measured", "predicted"):
            points = ", ".join(f"{m} {n} point(s)" for m, n in s.clouds.get(side, {}).items())
            lines.append(f"  {side}: {points or 'no points'}")
        lines.append(f"  to see them: ruanvision review {s.recording}")
        return "\n".join(lines)
    if s.kind == "other":
        lines.append(f"  not a ruanvision recording (application {s.application_id!r}): "
                     "no campaign steps to summarise")
        return "\n".join(lines)
    counts = f"{len(s.steps)} step(s): {s.count('ok')} ok, {s.count('failed')} failed"
    if s.count(INCOMPLETE):
        counts += f", {s.count(INCOMPLETE)} incomplete"
    lines.append(f"  {counts}; cameras {', '.join(s.cameras) or '(none)'}; "
                 f"markers {', '.join(s.markers) or '(none)'}")
    if s.step_source == "log":
        lines.append("  (an older recording without step records: configuration and status read "
                     "from its log)")
    if s.note:
        lines.append(f"note: {s.note}")
    lines.append("")
    lines.append(f"{'step':>5}  {'config':8s} {'rep':>3}  {'status':10s} {'frames':>6}  "
                 f"{'marker':8s} {'x mm':>8} {'y mm':>8} {'z mm':>8} {'tilt deg':>8} {'reproj px':>9}")
    for st in s.steps:
        head = (f"{st.index:5d}  {st.config or '?':8s} {st.repeat if st.repeat is not None else '?':>3}"
                f"  {st.status:10s} {st.frames:6d}  ")
        pad = " " * len(head)
        for k, m in enumerate(st.markers):
            prefix = head if k == 0 else pad
            if m.found and m.position_mm is not None:
                x, y, z = m.position_mm
                lines.append(f"{prefix}{m.name:8s} {x:8.2f} {y:8.2f} {z:8.2f} "
                             f"{_num(m.tilt_deg, 8, 2)} {_num(m.reprojection_px, 9, 2)}")
            else:
                lines.append(f"{prefix}{m.name:8s} {'not found':>8}")
        if not st.markers:
            lines.append(head.rstrip())
    problems = s.problems
    if problems:
        lines.append("")
        lines.append("failures:")
        for st in problems:
            why = st.reason or "no reason given"
            lines.append(f"  step {st.index} {st.config or '?'}: {st.status}: {why}")
    return "\n".join(lines)
