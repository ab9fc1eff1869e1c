"""The campaign folder as one unit: a single writer, writes that are transactions, frames checked.

- :func:`lock`: one writer per folder. An OS lock (``fcntl.flock``) on
  ``.ruanvision-lock`` in the folder, held for the whole life of a run that
  writes there (a campaign, ``--resume``, ``dataset``, ``reprocess``). A second
  writer is refused with one line naming the holder (its PID, command and
  start time, which the holder writes into the file). The kernel releases the
  lock when its holder dies, however it dies, so a lock left by a killed run is
  simply taken over; the file's content is information only.
- :func:`staged` and :func:`write_atomically`: a derived file (``campaign.rrd``,
  ``measurements.csv``, ``dataset.csv``...) is written beside the old one and
  swapped in (fsync, ``os.replace``, fsync of the folder) only when it is whole;
  a failure leaves the old one as it was.
- :func:`digest`, :func:`check_frame`: every committed frame's size and SHA-256
  are in its step's journal record; a frame is checked against them before
  anything is rebuilt from it.
- :func:`keep_aside`: what a run must not overwrite but no longer uses (a
  recording holding steps the journal lost, the frames of a step measured
  again) is moved into ``kept/STAMP/``, never deleted.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import socket
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ..errors import CampaignError

LOCK_NAME = ".ruanvision-lock"
KEPT_DIR = "kept"
#: Every JPEG starts with SOI (FF D8) and ends with EOI (FF D9): the check left for a frame
#: that a journal written before frame hashes gives no hash for.
JPEG_SOI, JPEG_EOI = b"\xff\xd8", b"\xff\xd9"


class FolderBusy(CampaignError):
    """Another run holds the campaign folder's lock."""


# -- one writer per folder ---------------------------------------------------------------

@dataclass
class FolderLock:
    """The lock on ``folder``, held until :meth:`release` (or the process ends)."""

    folder: Path
    fd: int

    def release(self) -> None:
        if self.fd >= 0:
            # The file stays: removing it would let a newcomer lock a new file while a
            # late-comer still holds the old one.
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def not_writable(path: Path, exc: OSError, what: str) -> CampaignError:
    """The one line for a folder the system will not let us write to."""
    why = exc.strerror or str(exc)
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return CampaignError(f"{path}: not writable ({why}): {what} writes there; check its "
                             "permissions (ls -ld), or copy the folder where you may write and "
                             "use the copy")
    return CampaignError(f"{path}: cannot write there ({why})")


def lock(folder: Path, command: str) -> FolderLock:
    """Take ``folder``'s lock for ``command`` (``"campaign --resume"``, ``"dataset"``...), or
    refuse with one line naming the run that holds it. ``folder`` must exist."""
    path = folder / LOCK_NAME
    for _ in range(10):  # the lock file replaced between open and flock: take the new one
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise not_writable(folder, exc, f"ruanvision {command}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise FolderBusy(f"{folder}: in use by another ruanvision ({holder}); only one run may "
                             "write to a campaign folder: wait for it to end (or stop it), then "
                             "try again") from None
        except OSError as exc:
            os.close(fd)
            raise CampaignError(f"{path}: cannot lock the campaign folder ({exc.strerror})") from exc
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            continue
        info = {"pid": os.getpid(), "command": command, "started": now_utc(),
                "host": socket.gethostname(), "argv": sys.argv[1:]}
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        except OSError:
            pass  # information only: the lock itself is held
        return FolderLock(folder, fd)
    raise CampaignError(f"{path}: the lock file keeps being replaced; is another program removing it?")


def _holder(fd: int) -> str:
    info: Any = {}
    for _ in range(10):  # the holder writes its details just after it takes the lock
        try:
            info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        except (OSError, ValueError):
            info = {}
        if isinstance(info, dict) and "pid" in info:
            break
        time.sleep(0.02)
    if not isinstance(info, dict) or "pid" not in info:
        return "its details are not written yet"
    where = f" on {info['host']}" if info.get("host") and info["host"] != socket.gethostname() else ""
    return (f"PID {info.get('pid')}{where}, ruanvision {info.get('command', '?')}, started "
            f"{info.get('started', '?')}")


def now_utc() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


# -- transactions ------------------------------------------------------------------------

def fsync_dir(folder: Path) -> None:
    """Make a rename or a new file in ``folder`` durable."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def staging_path(path: Path) -> Path:
    """Where ``path``'s replacement is built: beside it, hidden, named for this process."""
    return path.with_name(f".{path.name}.{os.getpid()}.new")


def swap_in(new: Path, path: Path) -> None:
    """Make ``new`` durable and atomically put it in ``path``'s place."""
    fsync_file(new)
    os.replace(new, path)
    fsync_dir(path.parent)


@contextlib.contextmanager
def staged(path: Path) -> Iterator[Path]:
    """A path to write ``path``'s replacement to; swapped in if the block succeeds, removed if not."""
    new = staging_path(path)
    try:
        yield new
        swap_in(new, path)  # (a folder in the file's place, a full disk: nothing left behind)
    except BaseException:
        with contextlib.suppress(OSError):
            new.unlink()
        raise


def write_atomically(path: Path, data: bytes) -> None:
    """``path`` holds ``data`` whole, or is as it was."""
    with staged(path) as new, open(new, "wb") as fh:
        fh.write(data)


def remove_stale_staging(folder: Path) -> None:
    """Remove replacements a killed run left half-built (``.NAME.PID.new``) in ``folder`` and
    its step folders.

    Only under the folder's lock: no other run is building one then.
    """
    with contextlib.suppress(OSError):
        for p in [*folder.glob(".*.new"), *folder.glob("frames/step-*/.*.new")]:
            with contextlib.suppress(OSError):
                if p.is_file() and not p.is_symlink():
                    p.unlink()


def keep_aside(folder: Path, path: Path, stamp: str) -> Path:
    """Move ``path`` (a file or folder inside ``folder``) to ``folder/kept/STAMP/`` at the same
    relative place; returns where it went. Nothing is deleted."""
    rel = path.relative_to(folder)
    try:
        target = folder / KEPT_DIR / stamp / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        n = 1
        while target.exists() or target.is_symlink():
            n += 1
            target = folder / KEPT_DIR / f"{stamp}-{n}" / rel
            target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(path, target)
    except OSError as exc:
        raise CampaignError(f"{path}: cannot be kept aside in {folder / KEPT_DIR} "
                            f"({exc.strerror or exc}); nothing of it was changed") from exc
    fsync_dir(path.parent)
    fsync_dir(target.parent)
    return target


def kept_stamp() -> str:
    return datetime.now(UTC).strftime("%Y%m%d-%H%M%S")


# -- frames ------------------------------------------------------------------------------

def digest(data: bytes) -> dict[str, Any]:
    """What a journal keeps of a frame file: ``{"bytes": N, "sha256": HEX}``."""
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def frame_problem(data: bytes | None, expected: Mapping[str, Any] | None) -> str | None:
    """Why a frame's bytes are not the committed frame (None: they are).

    ``data`` None: the file is missing. Without ``expected`` (a journal from before
    frame hashes) only the JPEG's start and end markers can be checked.
    """
    if data is None:
        return "missing"
    if expected is None:
        if not (data.startswith(JPEG_SOI) and data.rstrip(b"\x00").endswith(JPEG_EOI)):
            return f"not a whole JPEG ({len(data)} bytes)"
        return None
    if len(data) != expected.get("bytes"):
        return f"{len(data)} bytes, not the {expected.get('bytes')} committed"
    if hashlib.sha256(data).hexdigest() != expected.get("sha256"):
        return "its SHA-256 is not the committed frame's"
    return None


#: Larger than any frame a camera gives: a file this big is not read whole to be refused.
MAX_FRAME_BYTES = 64 * 1024 ** 2


def read_frame(path: Path, size: int | None = None) -> bytes | None:
    """A frame file's bytes, or None when it is missing (or is not a regular file).

    A file whose size is not ``size`` (the committed one), or too large to be a frame,
    is read only as far as that, so that the check fails without reading all of it.
    """
    try:
        if not path.is_file():
            return None
        with open(path, "rb") as fh:
            actual = os.fstat(fh.fileno()).st_size
            limit = size if size is not None else MAX_FRAME_BYTES
            return fh.read(limit + 1) if actual > limit else fh.read()
    except OSError:
        return None
