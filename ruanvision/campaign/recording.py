"""The campaign's Rerun recording: a subscriber to its documents, computing no geometry.

Entity tree = transform tree (world frame of the rig: +z down the robot)::

    world                          ViewCoordinates (static)
    world/base                     the fixed base mount (static)
    world/cameras/NAME             Transform3D: world -> camera (static)
    world/cameras/NAME/image       Pinhole (static); per frame the JPEG
    world/cameras/NAME/image/rings the detected band rectangles
    world/markers                  3-D markers (step medians), labelled
    world/markers/axes             their axes
    world/truth                    simulated rig only: the true markers
    world/backbone                 the PCC backbone fitted to the markers
    plots/tilt_deg/MARKER, plots/reprojection_px/MARKER, plots/springs/SPRING, plots/settle_mm
    log                            a text log of the campaign
    campaign                       (static) the campaign record: plan, settings, the rig file
    steps                          per step: config, repeat, status, reason and the journal's
                                   step record (JSON), so that a lone .rrd can be summarised
                                   and re-processed without its campaign folder
    rest                           per rest check (a run's start): the journal's check (JSON):
                                   the ring radii held, whether each camera's frames were JPEG

Timelines: ``step`` (plan index), ``frame`` (every captured frame) and
``capture_time``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..configs import Configuration, spring_names
from ..errors import CampaignError
from ..geometry.camera import CameraGroup
from ..rig import Rig
from .documents import CapturedFrame, Document, Event, Measurement, Plan
from .records import FrameRecord, StepRecord

APP_ID = "ruanvision"
RECORDING_NAME = "campaign.rrd"
#: Version of what ``campaign`` and ``steps`` hold, for the readers in ruanvision.review.
RECORDING_FORMAT = 1
CAMPAIGN_ENTITY = "campaign"
STEPS_ENTITY = "steps"
REST_ENTITY = "rest"


def blueprint(rig: Rig) -> rrb.Blueprint:
    """3-D view, the camera views, the time series and the log; the time panel on the step
    timeline, at the last step.

    Rerun 0.41's blueprint has no time cursor. Paused, a viewer starts at the first step
    (the web viewer streams the data after the blueprint); following, it moves with the
    data to the last step and stays there once all has arrived.
    """
    cams = [rrb.Spatial2DView(origin=f"world/cameras/{c.name}/image", name=c.name)
            for c in rig.cameras]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="robot (3-D)"),
            rrb.Vertical(*cams),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots/tilt_deg", name="tilt (deg)"),
                rrb.TimeSeriesView(origin="plots/reprojection_px", name="reprojection (px)"),
                rrb.TimeSeriesView(origin="plots/springs", name="springs on"),
                rrb.TextLogView(origin="log", name="log"),
            ),
            column_shares=[2, 2, 1],
        ),
        rrb.TimePanel(timeline="step", play_state="following"),
        collapse_panels=True,
    )


def recording_disabled(path: Path | str) -> str:
    """The one line for ``RERUN=off`` (the Rerun SDK's own switch) where a recording is part of
    what a command writes."""
    return (f"RERUN={os.environ.get('RERUN', '')} in the environment switches the Rerun SDK off, so "
            f"{path} would not be written, and it is part of the campaign's record (its copy of "
            "every frame, what review and reprocess read): unset RERUN (or set RERUN=on) and run "
            "again")


def _rgb(rig: Rig) -> list[tuple[int, int, int]]:
    return [m.color_rgb for m in rig.markers]


def log_scene(rec: rr.RecordingStream, rig: Rig) -> None:
    """The rig's fixed scene (static): the world frame, the base, every camera's pose and lens."""
    # The rig's world frame: x, y horizontal, +z down along the hanging robot.
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
    r = rig.robot.diameter_mm
    rec.log("world/base", rr.Cylinders3D(lengths=[25.0], radii=[r], centers=[[0, 0, -12.5]],
                                         colors=[(96, 98, 104)]), static=True)
    for cam in CameraGroup.from_rig(rig):
        rec.log(f"world/cameras/{cam.name}",
                rr.Transform3D(translation=cam.tvec_mm, mat3x3=cam.R,
                               relation=rr.TransformRelation.ChildFromParent), static=True)
        rec.log(f"world/cameras/{cam.name}/image",
                rr.Pinhole(image_from_camera=cam.K, resolution=list(cam.size_px),
                           camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=150.0),
                static=True)


class RecordingWriter:
    """Writes one campaign's ``.rrd`` as the campaign goes.

    ``header`` is the campaign record of the journal (plan, settings, the rig
    file's text); it is kept in the recording so that the recording alone can be
    reviewed and re-processed. Without it a minimal record (the rig) is kept.
    """

    def __init__(self, path: Path, rig: Rig, recording_id: str, name: str,
                 header: Mapping[str, Any] | None = None) -> None:
        self.path = path
        self.rig = rig
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        if not rr.is_enabled(self.rec):
            raise CampaignError(recording_disabled(path))
        self.rec.save(str(path), default_blueprint=blueprint(rig))
        self.rec.send_recording_name(name)
        self._frame = 0
        self._rests = 0
        self._closed = False
        if header is None:
            header = {"name": name, "recording_id": recording_id, "rig_name": rig.name,
                      "rig_file": rig.source, "rig_text": rig.text,
                      "n_segments": rig.robot.n_segments, "markers": list(rig.marker_names),
                      "cameras": list(rig.camera_names)}
        self._static(header)

    def _static(self, header: Mapping[str, Any]) -> None:
        rec = self.rec
        rec.log(CAMPAIGN_ENTITY, rr.AnyValues(format=RECORDING_FORMAT, name=str(header.get("name", "")),
                                              header=json.dumps(header, separators=(",", ":"))),
                static=True)
        log_scene(rec, self.rig)
        for marker, rgb in zip(self.rig.markers, _rgb(self.rig), strict=True):
            for plot in ("tilt_deg", "reprojection_px"):
                rec.log(f"plots/{plot}/{marker.name}",
                        rr.SeriesLines(colors=[rgb], names=[marker.name]), static=True)

    def log_text(self, text: str, level: str = "INFO") -> None:
        self.rec.log("log", rr.TextLog(text, level=level))

    def log_rest(self, check: Mapping[str, Any]) -> None:
        """A rest check as the journal has it (numbered: the first is the campaign's)."""
        self._rests += 1
        self.rec.log(REST_ENTITY, rr.AnyValues(n=self._rests, check=json.dumps(check, separators=(",", ":"))))

    def log_settle(self, t_wall: float, movement_mm: float) -> None:
        if np.isfinite(t_wall):
            self.rec.set_time("capture_time", timestamp=t_wall)
        if np.isfinite(movement_mm):
            self.rec.log("plots/settle_mm", rr.Scalars([movement_mm]))

    def log_frame(self, index: int, frame: FrameRecord, jpegs: Mapping[str, bytes]) -> None:
        """One captured frame of step ``index``: every camera's JPEG and its band rectangles."""
        rec = self.rec
        colours = _rgb(self.rig)
        names = self.rig.marker_names
        rec.set_time("step", sequence=index)
        rec.set_time("frame", sequence=self._frame)
        if np.isfinite(frame.wall_time):  # unknown in a record that lost it: the frame still shows
            rec.set_time("capture_time", timestamp=frame.wall_time)
        self._frame += 1
        for cam_name, data in jpegs.items():
            rec.log(f"world/cameras/{cam_name}/image",
                    rr.EncodedImage(contents=data, media_type="image/jpeg"))
            bands = frame.bands.get(cam_name, ())
            strips = [np.vstack([b.corners_px, b.corners_px[:1]]) for b in bands]
            band_colours = [colours[names.index(b.marker)] if b.marker in names else (255, 255, 255)
                            for b in bands]
            rec.log(f"world/cameras/{cam_name}/image/rings",
                    rr.LineStrips2D(strips, colors=band_colours, labels=[b.marker for b in bands],
                                    radii=1.0))

    def log_step(self, step: StepRecord, backbone_mm: np.ndarray | None) -> None:
        """A committed step (after its frames): medians, truth, backbone, plots, its record."""
        rec = self.rec
        rig = self.rig
        index = step.index
        colours = _rgb(rig)
        names = rig.marker_names
        rec.set_time("step", sequence=index)
        summary = step.summary
        found = [n for n in names if n in summary and summary[n].n]
        pos = np.array([summary[n].position_mm for n in found]).reshape(-1, 3)
        ax = np.array([summary[n].axis for n in found]).reshape(-1, 3)
        cols = [colours[names.index(n)] for n in found]
        rec.log("world/markers", rr.Points3D(pos, colors=cols, labels=found, radii=2.5))
        rec.log("world/markers/axes", rr.Arrows3D(origins=pos, vectors=ax * 25.0, colors=cols))
        truth = step.truth
        if truth:
            tp = np.array([m["position_mm"] for m in truth["markers"]]).reshape(-1, 3)
            rec.log("world/truth", rr.Points3D(tp, colors=[(200, 200, 200)], radii=1.0))
        if backbone_mm is not None:
            rec.log("world/backbone", rr.LineStrips3D([backbone_mm], colors=[(240, 230, 200)],
                                                      radii=1.5))
        else:
            rec.log("world/backbone", rr.Clear(recursive=False))
        for n in names:
            s = summary.get(n)
            if s is not None and s.n:
                rec.log(f"plots/tilt_deg/{n}", rr.Scalars([s.tilt_deg]))
                if s.reprojection_px is not None:
                    rec.log(f"plots/reprojection_px/{n}", rr.Scalars([s.reprojection_px]))
        config = Configuration.parse(step.config, rig.robot.n_segments)
        for spring, on in zip(spring_names(rig.robot.n_segments), config.spring_vector(), strict=True):
            rec.log(f"plots/springs/{spring}", rr.Scalars([float(on)]))
        text = f"step {index} {config.code} (repeat {step.repeat}): {step.status}"
        if not step.ok:
            text += f": {step.reason}"
        rec.log("log", rr.TextLog(text, level="INFO" if step.ok else "WARN"))
        # Logged last; Rerun still batches rows per entity, so a file cut mid-write may hold this
        # record without all of the step's frames (the review summary checks the frame count).
        rec.log(STEPS_ENTITY, rr.AnyValues(config=config.code, repeat=step.repeat, status=step.status,
                                           record=json.dumps(step.to_dict(), separators=(",", ":"))))

    def close(self) -> None:
        """Flush and write the footer (a recording cut short can be repaired, see review)."""
        if self._closed:
            return
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()


class RerunRecording:
    """The campaign's ``.rrd`` as a subscriber: opened by the :class:`Plan` document, a step
    logged when its :class:`Measurement` arrives (its settling, its frames, then the step),
    every :class:`Event` as a log line. Rebuilt from the journal whenever a campaign resumes."""

    def __init__(self, path: Path, rig: Rig) -> None:
        self.path = path
        self.rig = rig
        self.writer: RecordingWriter | None = None
        self._frames: list[CapturedFrame] = []

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, Plan):
            self.close()
            h = doc.header
            self.writer = RecordingWriter(self.path, self.rig, str(h["recording_id"]), str(h["name"]),
                                          header=h)
            return
        writer = self.writer
        if writer is None:
            return
        if isinstance(doc, CapturedFrame):
            self._frames.append(doc)
        elif isinstance(doc, Measurement):
            frames = [f for f in self._frames if f.index == doc.record.index]
            self._frames.clear()
            for attempt in doc.record.attempts:
                for sample in attempt.settle:
                    if sample.moved_mm is not None:
                        writer.log_settle(sample.wall_time, sample.moved_mm)
            for f in frames:
                writer.log_frame(doc.record.index, f.record, f.jpegs)
            writer.log_step(doc.record, doc.backbone_mm)
        elif isinstance(doc, Event):
            writer.log_text(doc.log_text, level=doc.level)
            check = doc.fields.get("check")
            if doc.kind == "rest_check" and isinstance(check, Mapping):
                writer.log_rest(check)

    def flush(self) -> None:
        """Everything logged so far is in the file (before it is swapped in)."""
        if self.writer is not None:
            self.writer.rec.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
