"""Opening a campaign recording and reading it back, repairing one that a crash cut short.

A recording that was closed properly ends with a footer (a manifest of its
chunks). A campaign killed mid-run leaves none, and maybe half a message at the
end: ``rerun rrd optimize`` rewrites every complete message into a new file with
a footer, and that copy, in a temporary folder, is what gets reviewed.

Rows are read with :class:`rerun.chunk.RrdReader` ``.stream()`` (which needs no
footer), one entity at a time, as plain Python values.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..campaign.recording import CAMPAIGN_ENTITY, REST_ENTITY, STEPS_ENTITY
from ..errors import RecordingError
from .rerun_tool import run_rerun

#: Every .rrd stream starts with a "RRF" FourCC (RRF2 today) and its version.
RRD_MAGIC = b"RRF"
REPAIR_TIMEOUT_S = 300.0
#: ``rerun rrd verify`` exits 0 (sound) or 1 (errors it reports); a panic is 101 or more.
_VERIFY_REPORTED = (0, 1)
IMAGE_ENTITY = "/world/cameras/{camera}/image"

if TYPE_CHECKING:
    import pyarrow as pa


@dataclass(frozen=True)
class OpenedRecording:
    """A recording ready to read: ``path`` is the file itself or its repaired copy."""

    source: Path  # the file the user named
    path: Path  # what to read (equal to ``source`` unless repaired)
    repaired: bool

    @property
    def note(self) -> str | None:
        if not self.repaired:
            return None
        return (f"{self.source} has no footer (the campaign was cut short, by a crash or a kill): "
                "reviewing a repaired copy made with rerun rrd optimize; the last step may be "
                f"incomplete. To keep a repaired file: rerun rrd optimize {self.source} -o FIXED.rrd")


def check_rrd(path: Path) -> None:
    """Raise :class:`RecordingError` unless ``path`` is an existing Rerun recording file."""
    if not path.exists():
        raise RecordingError(f"{path}: no such recording")
    if not path.is_file():
        raise RecordingError(f"{path}: not a file (give the campaign's .rrd, e.g. {path}/campaign.rrd)")
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror}") from exc
    if not head.startswith(RRD_MAGIC):
        raise RecordingError(f"{path}: not a Rerun recording (.rrd)")


def check_readable(path: Path, *, timeout_s: float = REPAIR_TIMEOUT_S) -> None:
    """Raise :class:`RecordingError` if Rerun's reader crashes on the file.

    On some damaged files (a flipped bit in a chunk's schema) the Rerun SDK's reader
    panics in a worker thread, which aborts the whole process: no exception to catch.
    ``rerun rrd verify`` reads every message with the same decoder in a child process
    (0.15 s for a 1 MB recording); if that child crashes, the file is not read here.
    """
    done = run_rerun(["rrd", "verify", path], timeout_s=timeout_s, what=f"checking {path}")
    if done.returncode in _VERIFY_REPORTED:
        return
    panic = next((ln.strip() for ln in done.stderr.splitlines() if "panicked" in ln), "")
    raise RecordingError(f"{path}: damaged: Rerun's reader crashes on it (rerun rrd verify exited "
                         f"{done.returncode}{': ' + _plain(panic) if panic else ''}); the campaign "
                         "folder's journal.jsonl and frames/ keep the measurements and images")


def has_footer(path: Path) -> bool:
    """Whether the recording is complete: it reads through its footer without complaint."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings(record=True) as caught:
        # The SDK warns (RerunWarning) about a file without a footer: that is the answer asked for.
        warnings.simplefilter("always")
        try:
            RrdReader(path).recordings()
        except (RuntimeError, ValueError, OSError):
            return False
    return not any("footer" in str(w.message).lower() for w in caught)


@contextlib.contextmanager
def open_recording(path: Path | str, *,
                   repair_timeout_s: float = REPAIR_TIMEOUT_S) -> Iterator[OpenedRecording]:
    """The recording at ``path``, repaired into a temporary copy if it has no footer.

    The copy is removed when the ``with`` block ends; the original is never written.
    """
    path = Path(path)
    check_rrd(path)
    check_readable(path, timeout_s=repair_timeout_s)
    if has_footer(path):
        yield OpenedRecording(path, path, repaired=False)
        return
    with tempfile.TemporaryDirectory(prefix="ruanvision-repair-") as tmp:
        fixed = Path(tmp) / path.name
        done = run_rerun(["rrd", "optimize", "--profile", "live", path, "-o", fixed],
                         timeout_s=repair_timeout_s, what=f"repairing {path}")
        if done.returncode != 0 or not fixed.is_file() or not has_footer(fixed):
            last = (done.stderr.strip().splitlines() or ["no output"])[-1]
            raise RecordingError(f"{path}: cut short and cannot be repaired ({_plain(last)})")
        try:
            yield OpenedRecording(path, fixed, repaired=True)
        except RecordingError as exc:
            # The readers name the file they read: the user knows theirs, not the repaired copy.
            text = str(exc)
            if str(fixed) not in text:
                raise
            raise RecordingError(text.replace(str(fixed), f"{path} (cut short; read through a "
                                                          "repaired copy)")) from exc


def _plain(text: str) -> str:
    import re

    return re.sub(r"\x1b\[[0-9;]*m", "", text).strip()


# -- reading rows ---------------------------------------------------------------

@dataclass(frozen=True)
class StoreInfo:
    application_id: str
    recording_id: str


def store_info(path: Path) -> StoreInfo:
    """The application and recording ids of the (first) recording in the file."""
    from rerun.chunk import RrdReader

    try:
        entries = RrdReader(path).recordings()
    except (RuntimeError, ValueError, OSError) as exc:
        raise RecordingError(f"{path}: cannot read the recording: {exc}") from exc
    if not entries:
        raise RecordingError(f"{path}: holds no recording data (cut short before its first message, "
                             "or a blueprint only)")
    return StoreInfo(entries[0].application_id, entries[0].recording_id)


def iter_rows(path: Path, content: str | Sequence[str],
              components: str | Sequence[str] | None = None) -> Iterator[tuple[str, dict[str, Any]]]:
    """(entity path, row) for every row of the matching entities, in file order.

    A row holds the ``step`` and ``frame`` timelines (absent: not logged on it,
    or static) and each component's list of values; blob components stay Arrow
    scalars, to be turned into bytes only when needed (:func:`blob_bytes`).
    """
    from rerun.chunk import RrdReader

    try:
        for chunk in RrdReader(path).stream().filter(content=content, components=components):
            entity = str(chunk.entity_path)
            yield from ((entity, row) for row in _rows(chunk.to_record_batch()))
    except (RuntimeError, ValueError, OSError) as exc:
        raise RecordingError(f"{path}: cannot read the recording: {exc}") from exc


_TIMELINES = ("step", "frame")


def _rows(batch: pa.RecordBatch) -> Iterator[dict[str, Any]]:
    columns: dict[str, list[Any]] = {}
    for field in batch.schema:
        kind = (field.metadata or {}).get(b"rerun:kind", b"").decode()
        if kind == "index" and field.name not in _TIMELINES:
            continue
        if kind == "control":
            continue
        col = batch.column(field.name)
        if field.name.endswith(":blob"):
            columns[field.name] = [col[i] for i in range(batch.num_rows)]
        else:
            columns[field.name] = col.to_pylist()
    for i in range(batch.num_rows):
        yield {name: values[i] for name, values in columns.items() if values[i] is not None}


def blob_bytes(cell: Any) -> bytes:
    """The bytes of the (first) blob in an ``...:blob`` cell of :func:`iter_rows`."""
    blobs = cell.values  # list<uint8> per instance
    if blobs is None or len(blobs) == 0:
        return b""
    arr = blobs[0].values
    return arr.to_numpy(zero_copy_only=False).tobytes()


def campaign_record(path: Path) -> dict[str, Any] | None:
    """The campaign record (journal header) kept in the recording, or None in older recordings."""
    for _, row in iter_rows(path, f"/{CAMPAIGN_ENTITY}"):
        if "header" in row:
            try:
                header = json.loads(row["header"][0])
            except (json.JSONDecodeError, TypeError, ValueError) as exc:
                raise RecordingError(f"{path}: its campaign record is not valid JSON ({exc})") from exc
            if not isinstance(header, dict):
                raise RecordingError(f"{path}: its campaign record is not a JSON object: the "
                                     "recording is damaged")
            for key in ("cameras", "markers"):
                names = header.get(key, [])
                if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                    raise RecordingError(f"{path}: its campaign record's {key} is {names!r}, not a "
                                         "list of names: the recording is damaged")
            for key in ("name", "rig_name"):
                if header.get(key) is not None and not isinstance(header[key], str):
                    raise RecordingError(f"{path}: its campaign record's {key} is {header[key]!r}, "
                                         "not a string: the recording is damaged")
            return header
    return None


def step_records(path: Path) -> dict[int, dict[str, Any]]:
    """The journal step records kept in the recording, by step index (empty in older recordings)."""
    out: dict[int, dict[str, Any]] = {}
    for _, row in iter_rows(path, f"/{STEPS_ENTITY}"):
        if "record" in row:
            record = parse_step_record(row["record"][0], path, row.get("step"))
            out[record["index"]] = record
    return out


def rest_checks(path: Path) -> list[dict[str, Any]]:
    """The rest checks kept in the recording (the journal's, first first; empty in older
    recordings). A damaged one is left out: what it held is then fitted again."""
    found: list[tuple[int, dict[str, Any]]] = []
    for _, row in iter_rows(path, f"/{REST_ENTITY}"):
        if "check" in row:
            try:
                check = json.loads(row["check"][0])
                n = int(row["n"][0]) if "n" in row else len(found)
            except (json.JSONDecodeError, TypeError, ValueError, IndexError):
                continue
            if isinstance(check, dict):
                found.append((n, check))
    return [c for _, c in sorted(found, key=lambda nc: nc[0])]


_STEP_FIELDS: tuple[tuple[str, type | tuple[type, ...]], ...] = (
    ("config", str), ("repeat", int), ("status", str), ("reason", str), ("frames", list),
    ("summary", dict))


def parse_step_record(text: object, path: Path, step: object) -> dict[str, Any]:
    """A journal step record kept in the recording, its shape checked; RecordingError naming
    the file and step when it is not one (damaged: valid JSON of another shape counts)."""
    where = f"{path}: the record of step {step}"
    try:
        record = json.loads(text)  # type: ignore[arg-type]
    except (json.JSONDecodeError, TypeError, ValueError) as exc:
        raise RecordingError(f"{where} is not valid JSON ({exc}): the recording is damaged") from None
    index = record.get("index") if isinstance(record, dict) else None
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise RecordingError(f"{where} is not a step record (no step index): the recording is damaged")
    for key, kind in _STEP_FIELDS:
        value = record.get(key)
        if key in record and (not isinstance(value, kind) or isinstance(value, bool)):
            raise RecordingError(f"{where} has {key} = {value!r}, not a {getattr(kind, '__name__', kind)}: "
                                 "the recording is damaged")
    if "config" not in record:
        raise RecordingError(f"{where} has no configuration: the recording is damaged")
    if not all(isinstance(v, dict) for v in (record.get("summary") or {}).values()):
        raise RecordingError(f"{where} has a malformed marker summary: the recording is damaged")
    return dict(record)


def camera_names(path: Path) -> list[str]:
    """Cameras whose frames the recording holds, in the order they first appear."""
    names: list[str] = []
    for entity, _ in iter_rows(path, "/world/cameras/**", components="EncodedImage:media_type"):
        parts = entity.strip("/").split("/")
        if len(parts) == 4 and parts[3] == "image" and parts[2] not in names:
            names.append(parts[2])
    return names


def iter_step_frames(path: Path, cameras: Sequence[str]) -> Iterator[tuple[int, list[dict[str, bytes]]]]:
    """(step index, frames) in step order: each frame a dict camera -> JPEG bytes, in ``frame`` order.

    Frames are grouped by the ``frame`` timeline; a frame missing one of the
    cameras (cut short) is dropped. Reads every image once.
    """
    by_step: dict[int, dict[int, dict[str, bytes]]] = {}
    content = [IMAGE_ENTITY.format(camera=c) for c in cameras]
    for entity, row in iter_rows(path, content, components="EncodedImage:blob"):
        if "step" not in row or "frame" not in row or "EncodedImage:blob" not in row:
            continue
        cam = entity.strip("/").split("/")[2]
        frames = by_step.setdefault(int(row["step"]), {})
        frames.setdefault(int(row["frame"]), {})[cam] = blob_bytes(row["EncodedImage:blob"])
    for step in sorted(by_step):
        frames = by_step[step]
        yield step, [frames[f] for f in sorted(frames) if all(c in frames[f] for c in cameras)]
