"""The live view as a Rerun stream: an output of :func:`ruanvision.preview.live.run`, computing nothing.

The entity tree is the campaign recording's (:mod:`ruanvision.campaign.recording`),
on a ``frame`` timeline (and ``capture_time``)::

    world/cameras/NAME/image            the frame (JPEG)
    world/cameras/NAME/image/rings      the detected band rectangles, by marker colour
    world/cameras/NAME/image/outlines   the fitted bands' outlines
    world/markers, world/markers/axes   the rings' 3-D positions and axes
    world/rest                          (static) where the rig puts them at rest
    rest_check                          the rest-pose check: a table per frame (mm, deg)
    plots/rest_error_mm/MARKER, plots/rest_axis_deg/MARKER
    advice                              why markers are not found (the detector's reasons)
    log                                 what changed, as the terminal says it
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..calibrate.check import rest_pose
from ..campaign.recording import log_scene
from ..errors import InputError
from ..rig import Rig
from .live import PreviewFrame, rest_text

APP_ID = "ruanvision-preview"
#: JPEG quality of the streamed frames: a view to aim by, not a measurement.
JPEG_QUALITY = 85
FLUSH_TIMEOUT_S = 10.0


def blueprint(rig: Rig) -> rrb.Blueprint:
    """The cameras with their rings, the 3-D markers, the rest check and the advice; following
    the newest frame."""
    cams = [rrb.Spatial2DView(origin=f"world/cameras/{c.name}/image", name=c.name) for c in rig.cameras]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*cams),
            rrb.Spatial3DView(origin="world", name="rings (3-D)"),
            rrb.Vertical(
                rrb.TextDocumentView(origin="rest_check", name="rest pose"),
                rrb.TextDocumentView(origin="advice", name="not found"),
                rrb.TimeSeriesView(origin="plots/rest_error_mm", name="off rest (mm)"),
                rrb.TextLogView(origin="log", name="log"),
            ),
            column_shares=[2, 2, 1],
        ),
        rrb.TimePanel(timeline="frame", play_state="following"),
        collapse_panels=True,
    )


def open_stream(rig: Rig, *, save: Path | None = None, grpc_url: str | None = None,
                recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream to a file (``save``) or to a viewer listening at ``grpc_url``."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    if save is not None:
        if not save.parent.is_dir():
            raise InputError(f"{save}: no folder {save.parent} to write the recording in")
        rec.save(str(save), default_blueprint=blueprint(rig))
    elif grpc_url is not None:
        rec.connect_grpc(grpc_url, default_blueprint=blueprint(rig))
    else:
        raise ValueError("a preview stream goes to a file or a viewer")
    rec.send_recording_name(f"{rig.name} cameras")
    return rec


class PreviewRecording:
    """Logs every :class:`PreviewFrame` it is given; the rig's scene and rest pose once."""

    def __init__(self, rec: rr.RecordingStream, rig: Rig) -> None:
        self.rec = rec
        self.rig = rig
        self._colours = {m.name: m.color_rgb for m in rig.markers}
        log_scene(rec, rig)
        pos, _ = rest_pose(rig)
        rec.log("world/rest", rr.Points3D(pos, colors=[(170, 170, 170)], radii=1.5,
                                          labels=[f"{n} at rest" for n in rig.marker_names]), static=True)
        for m in rig.markers:
            for plot in ("rest_error_mm", "rest_axis_deg"):
                rec.log(f"plots/{plot}/{m.name}", rr.SeriesLines(colors=[m.color_rgb], names=[m.name]),
                        static=True)
        self._closed = False

    def log_text(self, text: str, level: str = "INFO") -> None:
        self.rec.log("log", rr.TextLog(text, level=level))

    def __call__(self, frame: PreviewFrame) -> None:
        rec = self.rec
        rec.set_time("frame", sequence=frame.index)
        rec.set_time("capture_time", timestamp=frame.frames.wall_time)
        white = (255, 255, 255)
        for name, image in frame.frames.images.items():
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if ok:
                rec.log(f"world/cameras/{name}/image",
                        rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg"))
            bands = frame.result.detections.get(name, ())
            rec.log(f"world/cameras/{name}/image/rings",
                    rr.LineStrips2D([np.vstack([b.corners_px, b.corners_px[:1]]) for b in bands],
                                    colors=[self._colours.get(b.marker, white) for b in bands],
                                    labels=[b.marker for b in bands], radii=1.0))
            drawn = frame.outlines.get(name, ())
            rec.log(f"world/cameras/{name}/image/outlines",
                    rr.LineStrips2D([np.vstack([px, px[:1]]) for _, px in drawn],
                                    colors=[_lighter(self._colours.get(m, white)) for m, _ in drawn],
                                    radii=0.6))
        found = [m for m in frame.result.markers if m.found]
        if found:
            pos = np.array([m.position_mm for m in found])
            cols = [self._colours[m.name] for m in found]
            rec.log("world/markers", rr.Points3D(pos, colors=cols, labels=[m.name for m in found], radii=2.5))
            rec.log("world/markers/axes", rr.Arrows3D(origins=pos, vectors=np.array([m.axis for m in found])
                                                      * 25.0, colors=cols))
        else:
            rec.log("world/markers", rr.Clear(recursive=True))
        rest = frame.rest
        for m in rest.markers:
            if m.seen:
                rec.log(f"plots/rest_error_mm/{m.name}", rr.Scalars([m.error_mm]))
            if math.isfinite(m.axis_error_deg):
                rec.log(f"plots/rest_axis_deg/{m.name}", rr.Scalars([m.axis_error_deg]))
        rec.log("rest_check", rr.TextDocument(_rest_table(frame), media_type="text/markdown"))
        missing = frame.missing
        advice = ("\n".join(f"- **{n}**: {why}" for n, why in missing.items()) if missing
                  else "every marker found")
        rec.log("advice", rr.TextDocument(advice, media_type="text/markdown"))

    def close(self) -> None:
        """Flush, and (for a file) write the footer."""
        if self._closed:
            return
        self._closed = True
        # Bounded: a viewer that went away must not hold the preview's end.
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        self.rec.disconnect()


def _lighter(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    r, g, b = rgb
    return (r + 255) // 2, (g + 255) // 2, (b + 255) // 2


def _rest_table(frame: PreviewFrame) -> str:
    rest = frame.rest
    lines = [f"**{rest.status}** (tolerance {rest.tolerance_mm:g} mm, {rest.tolerance_deg:g} deg): "
             f"{rest_text(rest)}", "",
             "| marker | expected (mm) | measured (mm) | off (mm) | axis off (deg) |",
             "|:---|---:|---:|---:|---:|"]
    for m in rest.markers:
        exp = ", ".join(_mm(v) for v in m.expected_mm)
        got = ", ".join(_mm(v) for v in m.measured_mm) if m.seen else "not found"
        err = f"{m.error_mm:.2f}" if m.seen else "-"
        ang = f"{m.axis_error_deg:.2f}" if math.isfinite(m.axis_error_deg) else "-"
        lines.append(f"| {m.name} | {exp} | {got} | {err} | {ang} |")
    return "\n".join(lines)


def _mm(v: float) -> str:
    text = f"{v:.1f}"
    return "0.0" if text == "-0.0" else text
