"""Camera sources: the rig's cameras grabbed together, and single streams for calibration.

:class:`CameraSource` delivers one image per camera of the rig at once, as BGR
uint8 arrays of the rig's size, stamped with the robot clock: OpenCV capture
devices (:class:`OpenCVCameras`), a replay of files (:class:`FileCameras`, one
:class:`FileStream` per camera), or the simulated cameras (:mod:`ruanvision.sim.cameras`).

A calibration looks at one camera at a time, frame after frame
(:class:`ruanvision.calibrate.capture.FrameSource`): :class:`VideoFileSource`
samples a video, :class:`LiveCameraSource` reads a capture device (as the live
view does, :mod:`ruanvision.hardware.streams`). All of them open devices and
list image folders through the same helpers here.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from ..clock import Clock, WallClock
from ..errors import CameraError, InputError
from ..inputs import SizeMismatch, read_image
from ..rig import Rig

#: Files an image folder is read from (by name order), by their suffix in any case.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def image_files(folder: Path) -> list[Path]:
    """The images in ``folder``, in name order (empty if there are none)."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def fourcc_text(code: float) -> str:
    """OpenCV's CAP_PROP_FOURCC (a float holding 4 bytes) -> ``"MJPG"`` ("" when none)."""
    v = int(code)
    text = "".join(chr((v >> (8 * i)) & 0xFF) for i in range(4))
    return text if v and text.isprintable() else ""


def format_refused(camera: str, device: int | str, got: str, asked: str,
                   size_px: tuple[int, int] | None) -> CameraError:
    """The one-line error for a capture device that gives another pixel format than asked."""
    at = f", at {size_px[0]}x{size_px[1]}" if size_px else ""
    return CameraError(f"camera {camera!r}: device {device!r} gives {got or 'a format it does not name'}, "
                       f"not {asked}{at} (`ruanvision cameras list` shows the formats it accepts)")


def open_capture(device: int | str, size_px: tuple[int, int] | None = None,
                 fourcc: str = "") -> cv2.VideoCapture | None:
    """An OpenCV capture of ``device`` (index, path or URL) at ``size_px``, or None if it does not open.
    ``fourcc``: the pixel format to ask for first (``"YUYV"``, ``"MJPG"``; "" for the driver's
    choice); whether the device gave it, :func:`fourcc_text` of its
    ``CAP_PROP_FOURCC`` says.

    OpenCV logs every backend it tries on stderr; the caller's one-line error says it all.
    """
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        cap = cv2.VideoCapture(device)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if not cap.isOpened():
        cap.release()
        return None
    if fourcc:  # (before the size: V4L2 picks the sizes a format offers)
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*fourcc))
    if size_px is not None:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, size_px[0])
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, size_px[1])
    return cap


def configure_capture(cap: cv2.VideoCapture, *, lock_exposure: bool = True) -> None:
    """A capture as a measurement wants it: one buffered frame (the newest), and exposure and
    white balance locked where the camera allows it (the images a campaign and a preview see
    are then alike)."""
    cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    if lock_exposure:
        # V4L2 reads 0.25 as "manual" (1 on some backends); a refusal is not an error:
        # many webcams and every file source ignore it.
        cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 0.25)
        cap.set(cv2.CAP_PROP_AUTO_WB, 0)


@dataclass(frozen=True)
class Frames:
    """One image per camera, grabbed together."""

    images: Mapping[str, np.ndarray]  # camera name -> (H, W, 3) BGR uint8
    t_s: float  # robot clock at capture
    wall_time: float  # seconds since the epoch, for the recording's capture-time timeline
    truth: dict[str, Any] | None = field(default=None)  # simulated sources: the true markers


class CameraSource(Protocol):
    names: tuple[str, ...]

    def grab(self) -> Frames: ...

    def close(self) -> None: ...


def check_frames(rig: Rig, images: Mapping[str, np.ndarray], where: str = "") -> None:
    """Every camera of the rig present, with the rig's size and 3 channels."""
    for cam in rig.cameras:
        img = images.get(cam.name)
        if img is None:
            raise CameraError(f"{where}no image from camera {cam.name!r}")
        w, h = cam.size_px
        if img.ndim != 3 or img.shape[2] != 3 or img.shape[:2] != (h, w):
            raise CameraError(f"{where}camera {cam.name!r} gave a {img.shape[1]}x{img.shape[0]} "
                              f"image; the rig says {w}x{h}")


class OpenCVCameras:
    """Capture devices (indices like ``0`` or paths like ``/dev/video2``) through OpenCV.

    Asks each device for its pixel format where ``formats`` names one (and refuses
    one that gives another), sets the rig's resolution, locks exposure and white
    balance where the camera allows it, drops buffered (stale) frames before each capture, and grabs every
    camera before retrieving any, so the views are as simultaneous as the
    hardware permits.
    """

    def __init__(self, rig: Rig, devices: Mapping[str, int | str], *, clock: Clock | None = None,
                 lock_exposure: bool = True, stale_frames: int = 2,
                 formats: Mapping[str, str] | None = None) -> None:
        missing = [c.name for c in rig.cameras if c.name not in devices]
        if missing:
            raise CameraError(f"no capture device given for camera {missing[0]!r}")
        self.rig = rig
        self.names = tuple(c.name for c in rig.cameras)
        self.clock = clock or WallClock()
        self.stale_frames = stale_frames
        self._caps: dict[str, cv2.VideoCapture] = {}
        #: Per camera, the pixel format it delivers as opened ("" where the device does not say).
        self.formats: dict[str, str] = {}
        want = dict(formats or {})
        try:
            for cam in rig.cameras:
                dev = devices[cam.name]
                cap = open_capture(dev, cam.size_px, want.get(cam.name, ""))
                if cap is None:
                    raise CameraError(f"camera {cam.name!r}: cannot open capture device {dev!r}")
                self._caps[cam.name] = cap
                configure_capture(cap, lock_exposure=lock_exposure)
                got = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
                self.formats[cam.name] = got
                asked = want.get(cam.name, "")
                if asked and got != asked:
                    raise format_refused(cam.name, dev, got, asked, cam.size_px)
        except BaseException:
            self.close()
            raise

    def grab(self) -> Frames:
        for _ in range(self.stale_frames):
            for cap in self._caps.values():
                cap.grab()
        t = self.clock.now()
        wall = time.time()
        for name, cap in self._caps.items():
            if not cap.grab():
                raise CameraError(f"camera {name!r}: no frame (device unplugged or end of stream?)")
        images = {}
        for name, cap in self._caps.items():
            ok, img = cap.retrieve()
            if not ok or img is None:
                raise CameraError(f"camera {name!r}: could not retrieve the grabbed frame")
            images[name] = img
        check_frames(self.rig, images)
        return Frames(images, t, wall)

    def close(self) -> None:
        for cap in self._caps.values():
            cap.release()
        self._caps.clear()


class FileStream:
    """One camera's replay: a folder of images (taken in name order) or a video file."""

    def __init__(self, camera: str, path: str | Path, *, loop: bool = False,
                 size_px: tuple[int, int] | None = None) -> None:
        self.camera = camera
        self.path = Path(path)
        self.loop = loop
        self.size_px = size_px  # the camera's, when known: an image file of another size is refused
        self.count = 0  # frames read
        self._files: list[Path] | None = None
        self._video: cv2.VideoCapture | None = None
        if self.path.is_dir():
            self._files = image_files(self.path)
            if not self._files:
                raise CameraError(f"{self.path}: no images in this folder for camera {camera!r}")
        elif self.path.is_file():
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                raise CameraError(f"{self.path}: not a video OpenCV can read")
            self._video = cap
        else:
            raise CameraError(f"{self.path}: no such file or folder (camera {camera!r})")

    @property
    def ended(self) -> str:
        """How the replay ran out, for messages: ``ran out after 3 images``."""
        if self._files is not None:
            return f"ran out after {len(self._files)} images"
        return f"ran out of video frames after {self.count}"

    def read(self) -> np.ndarray | None:
        """The next image (BGR), or None when the replay has run out (and does not loop)."""
        if self._files is not None:
            if self.count >= len(self._files) and not self.loop:
                return None
            path = self._files[self.count % len(self._files)]
            try:
                img = read_image(path, expected_px=self.size_px)
            except SizeMismatch as exc:
                w, h = exc.expected_px
                raise CameraError(f"replay: camera {self.camera!r} gave a {exc.got_px[0]}x{exc.got_px[1]} "
                                  f"image; the rig says {w}x{h} ({path})") from None
            except InputError as exc:
                raise CameraError(f"replay of camera {self.camera!r}: {exc}") from None
        else:
            assert self._video is not None
            ok, img = self._video.read()
            if not ok and self.loop and self.count:
                self._video.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, img = self._video.read()
            if not ok:
                return None
        self.count += 1
        return img

    def close(self) -> None:
        if self._video is not None:
            self._video.release()
            self._video = None


class FileCameras:
    """Replay: per camera a folder of images (taken in name order) or a video file."""

    def __init__(self, rig: Rig, sources: Mapping[str, str | Path], *, clock: Clock | None = None,
                 loop: bool = False) -> None:
        self.rig = rig
        self.names = tuple(c.name for c in rig.cameras)
        self.clock = clock or WallClock()
        self._streams: dict[str, FileStream] = {}
        try:
            for cam in rig.cameras:
                if cam.name not in sources:
                    raise CameraError(f"no replay source given for camera {cam.name!r}")
                self._streams[cam.name] = FileStream(cam.name, sources[cam.name], loop=loop,
                                                     size_px=cam.size_px)
        except BaseException:
            self.close()
            raise

    def grab(self) -> Frames:
        t, wall = self.clock.now(), time.time()
        images = {}
        for name, stream in self._streams.items():
            img = stream.read()
            if img is None:
                raise CameraError(f"replay of camera {name!r} {stream.ended}")
            images[name] = img
        check_frames(self.rig, images, "replay: ")
        return Frames(images, t, wall)

    def close(self) -> None:
        for stream in self._streams.values():
            stream.close()


class VideoFileSource:
    """Every ``every``-th frame of a video file (labels: ``NAME#FRAME``)."""

    def __init__(self, path: str | Path, every: int = 5) -> None:
        if every < 1:
            raise InputError(f"every {every!r}: a video is sampled every N >= 1 frames")
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such video file")
        cap = open_capture(str(self.path))
        if cap is None:
            raise InputError(f"{self.path}: cannot open the video (unknown format or codec)")
        self._cap = cap
        self.every = every
        self._index = -1

    def read(self) -> tuple[str, np.ndarray] | None:
        while True:
            # grab() skips decoding the frames that are not used.
            if not self._cap.grab():
                return None
            self._index += 1
            if self._index % self.every == 0:
                ok, frame = self._cap.retrieve()
                if not ok:
                    return None
                return f"{self.path.name}#{self._index}", frame

    def close(self) -> None:
        self._cap.release()


class LiveCameraSource:
    """A capture device (an index for ``cv2.VideoCapture``, or a path such as ``/dev/video2``)
    at the rig's resolution, read frame after frame (labels: ``cameraINDEX#N``)."""

    def __init__(self, index: int | str, size_px: tuple[int, int] | None = None, *,
                 configure: bool = False, fourcc: str = "") -> None:
        cap = open_capture(index, size_px, fourcc)
        if cap is None:
            raise CameraError(f"camera {index}: cannot open it (is it plugged in, or used by "
                              "another program?)")
        if configure:
            configure_capture(cap)
        #: The pixel format it delivers as opened ("" where the device does not say).
        self.fourcc = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
        self._asked, self._size_px = fourcc, size_px
        self._cap = cap
        self.index = index
        self._n = 0

    def require_format(self, camera: str) -> None:
        """Refuse a device that gives another pixel format than it was asked for:
        closed, and the one-line :func:`format_refused` naming ``camera``."""
        if self._asked and self.fourcc != self._asked:
            self.close()
            raise format_refused(camera, self.index, self.fourcc, self._asked, self._size_px)

    def read(self) -> tuple[str, np.ndarray] | None:
        ok, frame = self._cap.read()
        if not ok:
            raise CameraError(f"camera {self.index}: stopped delivering frames (unplugged?)")
        self._n += 1
        label = f"camera{self.index}" if isinstance(self.index, int) else Path(self.index).name
        return f"{label}#{self._n}", frame

    def close(self) -> None:
        self._cap.release()
