"""The live view's loop: frames in, tracked rings, the rest-pose check and the detector's advice out.

:func:`run` takes one image per camera from a
:class:`~ruanvision.hardware.streams.StreamSet` at most ``fps`` times a second,
tracks the rings, checks them against the rig's rest pose
(:func:`~ruanvision.calibrate.check.check_rest_pose`: a robot at rest should
show its rings where the rig's geometry puts them) and hands a
:class:`PreviewFrame` to every output. What changes is said as it happens (a
line each): a marker lost or found again, with the detector's reason (and its
exposure advice: an image nearly black or washed out), the rest check's
verdict. The view never switches a spring: it only watches.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .._types import F64
from ..calibrate.check import RestPoseCheck, check_rest_pose
from ..geometry.camera import CameraGroup
from ..hardware.cameras import Frames, check_frames
from ..hardware.streams import StreamSet
from ..rig import Rig
from ..tracking import FrameResult, Tracker
from ..tracking.model import band_outline_px

#: The default pace: enough to aim a camera by, little enough to keep a viewer's memory.
DEFAULT_FPS = 10.0


@dataclass(frozen=True, eq=False)
class PreviewFrame:
    """One set of frames, tracked and checked.

    ``outlines``: per camera, each found marker's fitted band (its visible outline, as
    the band model the tracker fitted projects into that camera: (K, 2) distorted px).
    """

    index: int  # 0 for the first set of frames
    frames: Frames
    result: FrameResult
    rest: RestPoseCheck
    outlines: Mapping[str, tuple[tuple[str, F64], ...]]

    @property
    def missing(self) -> dict[str, str]:
        """Marker name -> why it was not found (the detector's reasons, exposure advice included)."""
        return {m.name: m.reason for m in self.result.markers if not m.found}


def analyse(rig: Rig, tracker: Tracker, cameras: CameraGroup, index: int, frames: Frames) -> PreviewFrame:
    """Track one set of frames (one image per camera of ``rig``), check it against the rest pose
    and project each found marker's fitted band into every camera."""
    check_frames(rig, frames.images)
    result = tracker.track(frames.images)
    rest = check_rest_pose(rig, result.positions_mm, result.axes)
    radii = {m.name: m.radius_mm for m in tracker.models}
    halves = {m.name: m.half_width_mm for m in tracker.models}
    outlines: dict[str, tuple[tuple[str, F64], ...]] = {}
    for cam in cameras:
        drawn = []
        for m in result.markers:
            if not m.found:
                continue
            half = m.width_mm / 2.0 if math.isfinite(m.width_mm) else halves[m.name]
            px = band_outline_px(cam, m.position_mm, m.axis, radii[m.name], half, n_arc=41)
            if np.isfinite(px).all():
                drawn.append((m.name, px))
        outlines[cam.name] = tuple(drawn)
    return PreviewFrame(index, frames, result, rest, outlines)


def rest_text(rest: RestPoseCheck) -> str:
    """The rest check in one line: ``rest pose ok (at most 0.01 mm, 0.03 deg off)`` or its warning."""
    if rest.status == "ok":
        return (f"rest pose ok: the rings are at most {rest.max_error_mm:.2f} mm and "
                f"{rest.max_axis_error_deg:.2f} deg from where the rig puts them")
    return rest.warning or f"rest pose {rest.status}"


@dataclass
class PreviewRun:
    """How a preview went: frames shown, wall seconds, and the last frame."""

    frames: int = 0
    seconds: float = 0.0
    last: PreviewFrame | None = None

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else math.nan


class _Changes:
    """What is worth a line: the markers lost or found, the rest check's verdict."""

    def __init__(self, say: Callable[[str], None]) -> None:
        self.say = say
        self.missing: dict[str, str] = {}
        self.rest: str | None = None

    def __call__(self, frame: PreviewFrame) -> None:
        at = f"frame {frame.index + 1}"
        missing = frame.missing
        for name, why in missing.items():
            if self.missing.get(name) != why:
                self.say(f"{at}: {name} not found: {why}")
        for name in self.missing:
            if name not in missing:
                self.say(f"{at}: {name} found")
        self.missing = missing
        rest = frame.rest.status
        if rest != self.rest:
            self.say(f"{at}: {rest_text(frame.rest)}")
            self.rest = rest


def run(rig: Rig, streams: StreamSet, outputs: Sequence[Callable[[PreviewFrame], None]], *,
        max_frames: int | None = None, fps: float = DEFAULT_FPS,
        say: Callable[[str], None] = lambda _t: None,
        keep_going: Callable[[], bool] = lambda: True, out: PreviewRun | None = None) -> PreviewRun:
    """Show the cameras until ``max_frames`` sets have been shown, ``keep_going()`` says no,
    or a camera stops (:class:`~ruanvision.errors.CameraStopped` propagates: the caller says
    which and why; Ctrl-C too). ``fps`` 0: as fast as the frames come. ``out`` (filled as
    it goes) keeps the count when an exception ends the run."""
    tracker = Tracker(rig)
    cameras = CameraGroup.from_rig(rig)
    changes = _Changes(say)
    out = out if out is not None else PreviewRun()
    t0 = time.monotonic()
    period = 1.0 / fps if fps > 0 else 0.0
    next_at = t0
    try:
        while (max_frames is None or out.frames < max_frames) and keep_going():
            delay = next_at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            next_at = max(next_at + period, time.monotonic())
            frames = streams.next()
            frame = analyse(rig, tracker, cameras, out.frames, frames)
            for output in outputs:
                output(frame)
            changes(frame)
            out.frames += 1
            out.last = frame
    finally:
        out.seconds = time.monotonic() - t0
    return out
