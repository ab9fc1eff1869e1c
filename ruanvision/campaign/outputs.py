"""What a campaign writes into its folder, each as a subscriber to its documents.

- :class:`JournalWriter`, the critical one: a step's JPEGs go to
  ``frames/step-NNNN/CAMERA-K.jpg``, then its record to ``journal.jsonl``, each
  written and synced before anything else sees the step. The record is the
  commit point: a step is done when, and only when, its line is in the journal.
- :class:`MeasurementsTable`: ``measurements.csv``, a row per step, frame and
  marker, rebuilt from the journal at the start of every run.

The Rerun recording is :class:`ruanvision.campaign.recording.RerunRecording`.
"""

from __future__ import annotations

import csv
import dataclasses
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import CampaignError
from .documents import CapturedFrame, Document, Event, Measurement, Plan
from .folder import digest, frame_problem, fsync_dir, read_frame, staging_path
from .journal import JOURNAL_NAME, Journal
from .records import StepRecord

FRAMES_DIR = "frames"
MEASUREMENTS_NAME = "measurements.csv"

MEASUREMENT_COLUMNS = [
    "step", "config", "repeat", "status", "frame", "marker", "found", "x_mm", "y_mm", "z_mm",
    "axis_x", "axis_y", "axis_z", "tilt_deg", "direction_deg", "reprojection_px", "reason", "t_s",
]


def step_dir(folder: Path, index: int) -> Path:
    """Where step ``index`` keeps its JPEGs."""
    return folder / FRAMES_DIR / f"step-{index:04d}"


def frame_file(camera: str, k: int) -> str:
    """The JPEG of captured frame ``k`` of ``camera``, in its step's folder."""
    return f"{camera}-{k}.jpg"


def frame_files(cameras: Sequence[Iterable[str]]) -> tuple[str, ...]:
    """The file names of a step's kept frames (the cameras of each frame, in order)."""
    return tuple(frame_file(cam, k) for k, names in enumerate(cameras) for cam in names)


@dataclass(frozen=True)
class FrameProblem:
    """A committed frame that is not on disk as the journal recorded it."""

    step: int
    config: str
    camera: str
    frame: int
    path: Path
    problem: str  # "missing", "its SHA-256 is not the committed frame's", ...

    def __str__(self) -> str:
        return f"step {self.step} ({self.config}) camera {self.camera} frame {self.frame}: {self.problem}"


def check_frames(folder: Path, record: StepRecord, cameras: Sequence[str]) -> tuple[
        list[dict[str, bytes]], list[FrameProblem]]:
    """The JPEGs a committed step kept (one dict per captured frame) and what is wrong with
    them: each is checked against its size and SHA-256 in the record (journals from before
    frame hashes: that it is a whole JPEG)."""
    where = step_dir(folder, record.index)
    out, problems = [], []
    for k in range(len(record.frames)):
        images = {}
        for cam in cameras:
            name = frame_file(cam, k)
            expected = record.frame_digests.get(name) if record.frame_digests is not None else None
            data = read_frame(where / name, expected.get("bytes") if expected else None)
            why = frame_problem(data, expected)
            if why is not None or data is None:
                problems.append(FrameProblem(record.index, record.config, cam, k, where / name,
                                             why or "missing"))
            else:
                images[cam] = data
        out.append(images)
    return out, problems


def load_jpegs(folder: Path, record: StepRecord, cameras: Sequence[str]) -> list[dict[str, bytes]]:
    """The JPEGs a committed step kept, one dict per captured frame, each checked."""
    frames, problems = check_frames(folder, record, cameras)
    if problems:
        raise CampaignError(f"{problems[0].path}: {problems[0]}")
    return frames


def write_durably(path: Path, data: bytes) -> None:
    """``path`` holds ``data``, synced; written beside and renamed in, so that whatever lay
    there (a frame of a step that was never committed, even a FIFO) is replaced whole."""
    new = staging_path(path)
    with open(new, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(new, path)


class JournalWriter:
    """The critical subscriber: frames, then the step record, then events, into ``folder``.

    The campaign's journal must already exist (:func:`ruanvision.campaign.session.create`
    writes its header); a partial last line left by a crash is cut when it opens.
    A step is a transaction: its JPEGs are written and synced (files and folder),
    then its journal line, the commit point, carrying each JPEG's size and SHA-256.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.journal, self.contents = Journal.open_existing(folder / JOURNAL_NAME)
        self._written: dict[int, dict[str, dict[str, object]]] = {}

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, CapturedFrame):
            where = step_dir(self.folder, doc.index)
            if not where.is_dir():
                where.mkdir(parents=True, exist_ok=True)
                fsync_dir(where.parent)
            written = self._written.setdefault(doc.index, {})
            for cam, data in doc.jpegs.items():
                name = frame_file(cam, doc.record.frame)
                write_durably(where / name, data)
                written[name] = digest(data)
        elif isinstance(doc, Measurement):
            record = doc.record
            written = self._written.pop(record.index, {})
            if written:
                fsync_dir(step_dir(self.folder, record.index))
            if record.frame_digests is None:
                record = dataclasses.replace(record, frame_digests=written)
            elif {k: dict(v) for k, v in record.frame_digests.items()} != written:
                raise CampaignError(f"step {record.index}: the frames written are not the frames "
                                    "its record describes; the step is not committed")
            self.journal.append(record.to_dict())
        elif isinstance(doc, Event):
            self.journal.append(doc.to_dict())
        elif isinstance(doc, Plan):
            pass  # the header is the journal's first line already

    def close(self) -> None:
        self.journal.close()


def measurement_rows(record: StepRecord) -> Iterator[dict[str, Any]]:
    """The rows of ``measurements.csv`` for one step: a row per frame and marker."""
    for frame in record.frames:
        for m in frame.markers:
            p = m.position_mm or (None, None, None)
            a = m.axis or (None, None, None)
            yield {
                "step": record.index, "config": record.config, "repeat": record.repeat,
                "status": record.status, "frame": frame.frame, "marker": m.name,
                "found": int(m.found), "x_mm": p[0], "y_mm": p[1], "z_mm": p[2],
                "axis_x": a[0], "axis_y": a[1], "axis_z": a[2],
                "tilt_deg": m.tilt_deg if m.found else None,
                "direction_deg": m.direction_deg if m.found else None,
                "reprojection_px": m.reprojection_px, "reason": m.reason, "t_s": frame.t_s,
            }


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return "" if v != v else f"{v:.4f}"  # NaN: an empty cell, as null was
    return v


class MeasurementsTable:
    """``measurements.csv``: started afresh by the :class:`Plan` document (the journal's steps
    are replayed into it), a step's rows appended and synced when its measurement arrives.

    The campaign session rebuilds it beside the old table (``path`` a staging file) and
    points ``path`` at the real one once the rebuild is swapped in."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __call__(self, doc: Document) -> None:
        if isinstance(doc, Plan):
            with open(self.path, "w", newline="", encoding="utf-8") as fh:
                csv.DictWriter(fh, fieldnames=MEASUREMENT_COLUMNS).writeheader()
        elif isinstance(doc, Measurement):
            with open(self.path, "a", newline="", encoding="utf-8") as fh:
                w = csv.DictWriter(fh, fieldnames=MEASUREMENT_COLUMNS)
                for row in measurement_rows(doc.record):
                    w.writerow({k: _cell(v) for k, v in row.items()})
                fh.flush()
                os.fsync(fh.fileno())

    def close(self) -> None:
        pass
