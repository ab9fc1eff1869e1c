"""The capture devices of this machine, as V4L2 and OpenCV report them.

On Linux every video device has a folder in ``/sys/class/video4linux`` (its
name as the driver gives it, and which of a camera's nodes it is: a USB camera
usually shows two, the frames and their metadata). Each is then opened with
OpenCV to read its current resolution, pixel format and rate, and asked for a
few common resolutions and formats: what it accepts is what OpenCV can get
from it. Elsewhere the first few OpenCV indices are tried.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2

from .cameras import fourcc_text, open_capture

SYSFS = Path("/sys/class/video4linux")
DEV = Path("/dev")
#: Resolutions asked for: the usual webcam and machine-vision sizes.
COMMON_SIZES_PX = ((320, 240), (640, 480), (800, 600), (1024, 768), (1280, 720), (1280, 960),
                   (1600, 1200), (1920, 1080), (2560, 1440), (3840, 2160))
#: Pixel formats asked for (V4L2 FOURCCs): compressed, and the usual raw ones.
COMMON_FORMATS = ("MJPG", "YUYV", "H264", "GREY", "NV12")
#: Indices tried where there is no V4L2 to list the devices.
MAX_INDEX = 8


@dataclass(frozen=True)
class CaptureDevice:
    """One capture device: where it is, what its driver calls it, and what OpenCV gets from it."""

    device: str  # what --camera-device takes: /dev/video0, or an index elsewhere
    name: str  # the driver's name for it ("HD Pro Webcam C920"), or "" where unknown
    opened: bool
    note: str = ""  # why it could not be opened, or what it is
    bus: str = ""  # where it is plugged (a sysfs device path), where known
    backend: str = ""  # OpenCV's backend (V4L2, ...)
    size_px: tuple[int, int] | None = None  # as opened
    fourcc: str = ""
    fps: float | None = None
    sizes_px: tuple[tuple[int, int], ...] = field(default=())  # accepted of COMMON_SIZES_PX
    formats: tuple[str, ...] = ()  # accepted of COMMON_FORMATS

    def to_dict(self) -> dict[str, Any]:
        return {"device": self.device, "name": self.name, "opened": self.opened, "note": self.note,
                "bus": self.bus, "backend": self.backend,
                "size_px": list(self.size_px) if self.size_px else None, "fourcc": self.fourcc,
                "fps": self.fps, "sizes_px": [list(s) for s in self.sizes_px],
                "formats": list(self.formats)}


@contextlib.contextmanager
def _opened(device: int | str) -> Iterator[cv2.VideoCapture | None]:
    cap = open_capture(device)
    try:
        yield cap
    finally:
        if cap is not None:
            cap.release()


def query_device(device: int | str, *, name: str = "", bus: str = "", probe: bool = True) -> CaptureDevice:
    """Open ``device`` and read what OpenCV reports; ``probe`` asks for every common size and
    format too (it takes a moment: each change reconfigures the device)."""
    shown = str(device)
    with _opened(device) as cap:
        if cap is None:
            return CaptureDevice(shown, name, False, "cannot be opened (in use by another program, a "
                                 "metadata node, or no permission)", bus)
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fourcc = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
        fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
        backend = cap.getBackendName()
        sizes: list[tuple[int, int]] = [(w, h)] if w and h else []
        formats: list[str] = [fourcc] if fourcc else []
        if probe:
            for fw, fh in COMMON_SIZES_PX:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, fw)
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, fh)
                got = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
                if got == (fw, fh) and got not in sizes:
                    sizes.append(got)
            for fmt in COMMON_FORMATS:
                cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*fmt))
                got_fmt = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
                if got_fmt == fmt and fmt not in formats:
                    formats.append(fmt)
    return CaptureDevice(shown, name, True, "", bus, backend, (w, h) if w and h else None, fourcc, fps,
                         tuple(sorted(sizes)), tuple(formats))


def _read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return ""


def _node_number(name: str) -> int:
    digits = name.removeprefix("video")
    return int(digits) if digits.isdigit() else 1 << 30


def list_devices(*, sysfs: Path | None = None, dev: Path | None = None,
                 probe: bool = True) -> tuple[list[CaptureDevice], str]:
    """Every capture device, and why there is none when there is none (where they were looked
    for). ``sysfs`` and ``dev`` default to :data:`SYSFS` and :data:`DEV`."""
    sysfs = SYSFS if sysfs is None else sysfs
    dev = DEV if dev is None else dev
    if sys.platform.startswith("linux"):
        if not sysfs.is_dir():
            return [], f"{sysfs} does not exist (no video driver loaded: no camera plugged in?)"
        out = []
        for entry in sorted(sysfs.iterdir(), key=lambda p: _node_number(p.name)):
            if not entry.name.startswith("video"):
                continue  # v4l-subdev, radio, vbi nodes are not cameras
            node = dev / entry.name
            name = _read(entry / "name")
            bus = os.path.realpath(entry / "device") if (entry / "device").exists() else ""
            index = _read(entry / "index")
            if not node.exists():
                out.append(CaptureDevice(str(node), name, False, f"{node} does not exist", bus))
                continue
            found = query_device(str(node), name=name, bus=bus, probe=probe)
            if not found.opened and index not in ("", "0"):
                found = CaptureDevice(found.device, name, False, f"not a capture node (the camera's "
                                      f"node {index}: metadata, most likely)", bus)
            out.append(found)
        return out, f"{sysfs} lists no video device"
    found = [query_device(i, name=f"camera {i}", probe=probe) for i in range(MAX_INDEX)]
    return [d for d in found if d.opened], f"no OpenCV camera index 0-{MAX_INDEX - 1} opens"
