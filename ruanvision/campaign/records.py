"""What the journal keeps of a step, as frozen records: loaded and saved through one
``from_dict`` / ``to_dict`` pair each, so the JSON of ``journal.jsonl`` has one writer.

A step record (``{"type": "step", ...}``, one journal line per committed step)::

    index, config, repeat       the plan's step
    status, reason              "ok", or "failed" and why (markers not found, reprojection)
    attempts                    every attempt: its problems and how the body settled
    time                        when it was measured (UTC, ISO 8601)
    frames                      the captured frames: tracked markers and band outlines
    summary                     per marker over the frames: median pose, spread
    arcs                        the PCC arc fitted per segment to the medians
    reprocessed                 (re-processed campaigns) the original status and reason
    truth                       (simulated rig) the true markers of the last frame
    duty                        (a duty sweep) the duty 0-1 of every spring heated, when one
                                is below full power; absent: every spring at full power
    frame_files                 the JPEGs kept in frames/step-NNNN/, CAMERA-K.jpg
    frame_digests               each JPEG's size and SHA-256: {"front-0.jpg": {"bytes", "sha256"}}
                                (absent in journals written before frames were verified)

Missing numbers are null in the JSON and NaN (or None) here. Positions are mm in
the rig's world frame (+z down the hanging robot), angles in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from ..geometry.pcc import SegmentArc
from ..hardware.cameras import Frames
from ..tracking import FrameResult

Vec3 = tuple[float, float, float]


def clean(value: Any) -> Any:
    """JSON-ready: NaN becomes null, numpy scalars and arrays become Python values."""
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return clean(value.tolist())
    if isinstance(value, np.generic):
        return clean(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _vec(values: Sequence[float] | None) -> Vec3 | None:
    if values is None:
        return None
    x, y, z = (float(v) for v in values)
    return (x, y, z)


def _num(value: Any) -> float:
    return math.nan if value is None else float(value)


def _opt(value: Any) -> float | None:
    return None if value is None else float(value)


@dataclass(frozen=True)
class TrackedMarker:
    """One marker in one frame, in the form ``ruanvision track --json`` prints per marker.

    Found: ``name, found, position_mm, axis`` (unit, away from the base),
    ``tilt_deg`` (axis from +z), ``direction_deg`` (atan2(uy, ux)),
    ``reprojection_px`` (RMS over the views that saw it), and where the tracker
    gives them the band's ``radius_mm`` and the 1-sigma ``position_sigma_mm``
    (per axis) and ``axis_sigma_deg``. Not found: ``name, found, reason``.
    """

    name: str
    found: bool
    position_mm: Vec3 | None = None
    axis: Vec3 | None = None
    tilt_deg: float = math.nan
    direction_deg: float = math.nan
    reprojection_px: float | None = None
    reason: str = ""
    radius_mm: float | None = None
    position_sigma_mm: Vec3 | None = None
    axis_sigma_deg: float | None = None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrackedMarker:
        if not d.get("found"):
            return cls(str(d["name"]), False, reason=str(d.get("reason", "no reason given")))
        reproj = d.get("reprojection_px")
        sigma = d.get("position_sigma_mm")
        return cls(str(d["name"]), True, _vec(d["position_mm"]), _vec(d["axis"]),
                   _num(d.get("tilt_deg")), _num(d.get("direction_deg")),
                   None if reproj is None else float(reproj), "", _opt(d.get("radius_mm")),
                   None if sigma is None or None in sigma else _vec(sigma), _opt(d.get("axis_sigma_deg")))

    def to_dict(self) -> dict[str, Any]:
        if not self.found:
            return {"name": self.name, "found": False, "reason": self.reason}
        out = {"name": self.name, "found": True, "position_mm": self.position_mm,
               "axis": self.axis, "tilt_deg": self.tilt_deg, "direction_deg": self.direction_deg,
               "reprojection_px": self.reprojection_px}
        # The tracker's additions, when it gave them (journals written before carry none).
        for key, value in (("radius_mm", self.radius_mm), ("position_sigma_mm", self.position_sigma_mm),
                           ("axis_sigma_deg", self.axis_sigma_deg)):
            if value is not None:
                out[key] = value
        return clean(out)


@dataclass(frozen=True)
class BandOutline:
    """A marker's band as one camera saw it: its rectangle's corners (4, 2), distorted pixels."""

    marker: str
    corners_px: tuple[tuple[float, float], ...]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BandOutline:
        return cls(str(d["marker"]), tuple((float(x), float(y)) for x, y in d["corners_px"]))

    def to_dict(self) -> dict[str, Any]:
        return {"marker": self.marker, "corners_px": [list(c) for c in self.corners_px]}


@dataclass(frozen=True)
class FrameRecord:
    """One grabbed and tracked frame: markers in rig order, band outlines per camera.

    ``frame`` is the capture index in the step (-1 for a settling frame), ``t_s``
    the robot clock, ``wall_time`` seconds since the epoch.
    """

    frame: int
    t_s: float
    wall_time: float
    markers: tuple[TrackedMarker, ...]
    bands: Mapping[str, tuple[BandOutline, ...]] = field(default_factory=dict)

    @classmethod
    def from_tracking(cls, result: FrameResult, frames: Frames, index: int) -> FrameRecord:
        """From a tracker's result: its markers in their ``track --json`` form, and the
        rectangles of the bands it assigned to a marker."""
        bands = {cam: tuple(BandOutline(d.marker, tuple((float(x), float(y))
                                                        for x, y in np.asarray(d.corners_px)))
                            for d in dets if d.marker)
                 for cam, dets in result.detections.items()}
        # The tracker's own track --json form: the contract, whatever else its results carry.
        spec_form = cast(list[dict[str, Any]], result.to_dict()["markers"])
        markers = tuple(TrackedMarker.from_dict(m) for m in spec_form)
        return cls(index, float(frames.t_s), float(frames.wall_time), markers, bands)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FrameRecord:
        return cls(int(d["frame"]), _num(d.get("t_s")), _num(d.get("wall_time")),
                   tuple(TrackedMarker.from_dict(m) for m in d["markers"]),
                   {cam: tuple(BandOutline.from_dict(b) for b in bands)
                    for cam, bands in d.get("bands", {}).items()})

    def to_dict(self) -> dict[str, Any]:
        return clean({"frame": self.frame, "t_s": self.t_s, "wall_time": self.wall_time,
                      "markers": [m.to_dict() for m in self.markers],
                      "bands": {cam: [b.to_dict() for b in bands] for cam, bands in self.bands.items()}})


@dataclass(frozen=True)
class SettleSample:
    """One settle check: robot seconds since the springs went on, and how far the markers moved
    over the last frames (None until there are enough frames, or a marker is missing)."""

    t_s: float
    wall_time: float
    moved_mm: float | None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SettleSample:
        moved = d.get("moved_mm")
        return cls(float(d["t_s"]), float(d["wall_time"]), None if moved is None else float(moved))

    def to_dict(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "wall_time": self.wall_time, "moved_mm": self.moved_mm}


@dataclass(frozen=True)
class Attempt:
    """One attempt at a step: what was wrong with its frames, and how the body settled."""

    attempt: int  # 1-based
    problems: tuple[str, ...]
    settled: bool
    on_s: float  # robot seconds the springs were on
    settle: tuple[SettleSample, ...]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Attempt:
        return cls(int(d["attempt"]), tuple(d["problems"]), bool(d["settled"]), float(d["on_s"]),
                   tuple(SettleSample.from_dict(s) for s in d["settle"]))

    def to_dict(self) -> dict[str, Any]:
        return {"attempt": self.attempt, "problems": list(self.problems), "settled": self.settled,
                "on_s": self.on_s, "settle": [s.to_dict() for s in self.settle]}


@dataclass(frozen=True)
class MarkerSummary:
    """One marker over a step's captured frames.

    ``n`` frames found it; then the median position and axis, the axis' tilt and
    direction, ``spread_mm`` (per-axis standard deviation over the frames, 0 for
    one frame), ``spread_max_mm`` (largest distance of a frame from the median)
    and the median reprojection (None when no frame had one).
    """

    n: int
    position_mm: Vec3 | None = None
    axis: Vec3 | None = None
    tilt_deg: float = math.nan
    direction_deg: float = math.nan
    spread_mm: Vec3 | None = None
    spread_max_mm: float = math.nan
    reprojection_px: float | None = None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MarkerSummary:
        if not d.get("n"):
            return cls(0)
        reproj = d.get("reprojection_px")
        return cls(int(d["n"]), _vec(d["position_mm"]), _vec(d["axis"]), _num(d.get("tilt_deg")),
                   _num(d.get("direction_deg")), _vec(d.get("spread_mm")), _num(d.get("spread_max_mm")),
                   None if reproj is None else float(reproj))

    def to_dict(self) -> dict[str, Any]:
        if not self.n:
            return {"n": 0}
        return clean({"n": self.n, "position_mm": self.position_mm, "axis": self.axis,
                      "tilt_deg": self.tilt_deg, "direction_deg": self.direction_deg,
                      "spread_mm": self.spread_mm, "spread_max_mm": self.spread_max_mm,
                      "reprojection_px": self.reprojection_px})


def _arc_from_dict(d: Mapping[str, Any]) -> SegmentArc:
    return SegmentArc(int(d["segment"]), _num(d["kappa_per_mm"]), _num(d["phi_deg"]), _num(d["s_mm"]),
                      _num(d["bend_deg"]), bool(d["phi_defined"]), _num(d["residual_mm"]),
                      str(d.get("note", "")))


@dataclass(frozen=True)
class StepRecord:
    """A committed step, as the journal keeps it (see the module doc)."""

    index: int
    config: str
    repeat: int
    status: str  # "ok" or "failed"
    reason: str
    attempts: tuple[Attempt, ...]
    time: str
    frames: tuple[FrameRecord, ...]
    summary: Mapping[str, MarkerSummary]  # by marker name, rig order
    arcs: tuple[SegmentArc, ...]
    frame_files: tuple[str, ...] = ()
    truth: Mapping[str, Any] | None = None
    reprocessed: Mapping[str, Any] | None = None
    duty: Mapping[str, float] | None = None  # spring -> 0-1, when one is below full power
    frame_digests: Mapping[str, Mapping[str, Any]] | None = None  # file -> {"bytes", "sha256"}

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StepRecord:
        return cls(
            index=int(d["index"]), config=str(d["config"]), repeat=int(d.get("repeat", 1)),
            status=str(d["status"]), reason=str(d.get("reason", "")),
            attempts=tuple(Attempt.from_dict(a) for a in d.get("attempts", [])),
            time=str(d.get("time", "")),
            frames=tuple(FrameRecord.from_dict(f) for f in d.get("frames", [])),
            summary={name: MarkerSummary.from_dict(s) for name, s in d.get("summary", {}).items()},
            arcs=tuple(_arc_from_dict(a) for a in d.get("arcs", [])),
            frame_files=tuple(str(f) for f in d.get("frame_files", ())), truth=d.get("truth"),
            reprocessed=d.get("reprocessed"), frame_digests=_digests(d.get("frame_digests")),
            duty={str(k): float(v) for k, v in d["duty"].items()} if d.get("duty") else None)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "type": "step", "index": self.index, "config": self.config, "repeat": self.repeat,
            "status": self.status, "reason": self.reason,
            "attempts": [a.to_dict() for a in self.attempts], "time": self.time,
            "frames": [f.to_dict() for f in self.frames],
            "summary": {name: s.to_dict() for name, s in self.summary.items()},
            "arcs": [clean(a.to_dict()) for a in self.arcs],
        }
        if self.reprocessed is not None:
            out["reprocessed"] = dict(self.reprocessed)
        if self.truth is not None:
            out["truth"] = self.truth
        if self.duty is not None:
            out["duty"] = dict(self.duty)
        out["frame_files"] = list(self.frame_files)
        if self.frame_digests is not None:
            out["frame_digests"] = {name: dict(d) for name, d in self.frame_digests.items()}
        return clean(out)


def _digests(d: Any) -> dict[str, dict[str, Any]] | None:
    """A step's frame hashes, checked: file name -> {"bytes": int, "sha256": 64 hex digits}."""
    if d is None:
        return None
    out = {}
    for name, v in dict(d).items():
        size, sha = v["bytes"], v["sha256"]
        if (not isinstance(size, int) or isinstance(size, bool) or size < 0 or not isinstance(sha, str)
                or len(sha) != 64 or any(c not in "0123456789abcdef" for c in sha)):
            raise ValueError(f"frame hash of {name!r} is not a size and a SHA-256: {v!r}")
        out[str(name)] = {"bytes": size, "sha256": sha}
    return out
