"""Cameras read continuously, each in its own thread: what a live view needs.

A :class:`~ruanvision.hardware.cameras.CameraSource` grabs every camera at once
and waits as long as the slowest takes: right for a measurement, wrong for a
live view, where one camera that stops must be named, not waited for in
silence. Here each :class:`Stream` (a capture device, one camera's replay, or
a whole source such as the simulated cameras) is read by its own thread.
:meth:`StreamSet.next` returns one image per camera as soon as every camera
has a new one; a camera that delivers nothing for ``stall_s`` is reported
(``on_stall``, and ``on_resume`` when it comes back), and a stream that ends
(a replay run out, a device unplugged) raises :class:`~ruanvision.errors.CameraStopped`
naming its camera.

A live stream keeps only its newest frame (a camera runs at its own rate; the
view shows what it sees now). A replay or the simulation hands over every
frame in turn (nothing is skipped, and a test sees every one).
"""

from __future__ import annotations

import contextlib
import functools
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CameraError, CameraStopped
from .cameras import CameraSource, FileStream, Frames, LiveCameraSource

#: How long a stopping reader thread is waited for (a device read blocked in the driver is left).
JOIN_TIMEOUT_S = 2.0


@dataclass
class Stream:
    """What one reader thread reads.

    ``read`` gives the next image of each of ``names`` (None once the stream has
    ended by itself, ``ended()`` then says how); a :class:`CameraError` from it
    stops the stream with that message. ``live``: only the newest frame counts.
    """

    names: tuple[str, ...]
    read: Callable[[], Mapping[str, np.ndarray] | None]
    live: bool
    close: Callable[[], None] = lambda: None
    ended: Callable[[], str] = lambda: "ended"
    what: str = ""  # the device or file, for messages


def device_stream(camera: str, device: int | str, size_px: tuple[int, int] | None = None,
                  fourcc: str = "") -> Stream:
    """A capture device as camera ``camera``, exposure locked as a campaign locks it, asked for
    the pixel format ``fourcc`` (refused if it gives another) where one is given."""
    try:
        source = LiveCameraSource(device, size_px, configure=True, fourcc=fourcc)
    except CameraError:
        raise CameraError(f"camera {camera!r}: cannot open capture device {device!r} (is it plugged "
                          "in, or used by another program?)") from None
    source.require_format(camera)

    def read() -> Mapping[str, np.ndarray] | None:
        try:
            frame = source.read()
        except CameraError:
            raise CameraError(f"camera {camera!r} ({device}) stopped delivering frames (unplugged, "
                              "or taken by another program?)") from None
        return None if frame is None else {camera: frame[1]}

    return Stream((camera,), read, live=True, close=source.close,
                  ended=lambda: f"camera {camera!r} ({device}) ended", what=str(device))


def file_stream(camera: str, path: str | Path, *, loop: bool = False) -> Stream:
    """One camera's replay (a folder of images or a video), every frame in turn."""
    stream = FileStream(camera, path, loop=loop)

    def read() -> Mapping[str, np.ndarray] | None:
        img = stream.read()
        return None if img is None else {camera: img}

    return Stream((camera,), read, live=False, close=stream.close,
                  ended=lambda: f"replay of camera {camera!r} {stream.ended}", what=str(path))


def source_stream(source: CameraSource, what: str) -> Stream:
    """Every camera of a source grabbed together (the simulated cameras render one shape)."""
    return Stream(tuple(source.names), lambda: source.grab().images, live=False, close=source.close,
                  what=what)


@dataclass
class _Reader:
    stream: Stream
    slot: tuple[Mapping[str, np.ndarray], float] | None = None  # images, wall time
    stopped: CameraStopped | None = None
    last_s: float = field(default_factory=time.monotonic)  # when it last delivered
    stalled: bool = False
    count: int = 0
    thread: threading.Thread | None = None


class StreamSet:
    """Every camera of a rig from its streams, one thread each; a context manager.

    ``on_stall(cameras, seconds)`` is called once when cameras have delivered
    nothing for ``stall_s``, ``on_resume(cameras)`` when they deliver again.
    """

    def __init__(self, streams: Sequence[Stream], *, stall_s: float = 5.0,
                 on_stall: Callable[[tuple[str, ...], float], None] | None = None,
                 on_resume: Callable[[tuple[str, ...]], None] | None = None) -> None:
        names = [n for s in streams for n in s.names]
        if len(set(names)) != len(names):
            raise CameraError(f"cameras given twice among the streams: {', '.join(names)}")
        if not stall_s > 0:
            raise ValueError(f"stall_s must be positive, got {stall_s!r}")
        self.names = tuple(names)
        self.stall_s = stall_s
        self.on_stall = on_stall
        self.on_resume = on_resume
        self._readers = [_Reader(s) for s in streams]
        self._cond = threading.Condition()
        self._stop = False
        self._started = False

    def __enter__(self) -> StreamSet:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        if self._started:
            return
        self._started = True
        now = time.monotonic()
        for r in self._readers:
            r.last_s = now
            r.thread = threading.Thread(target=self._read, args=(r,), daemon=True,
                                        name=f"ruanvision-camera-{'+'.join(r.stream.names)}")
            r.thread.start()

    def _read(self, r: _Reader) -> None:
        s = r.stream
        try:
            while not self._stop:
                images = s.read()
                if images is None:
                    self._end(r, CameraStopped(s.ended(), s.names[0], finished=True))
                    return
                with self._cond:
                    while not s.live and r.slot is not None and not self._stop:
                        self._cond.wait(0.5)
                    r.slot = (images, time.time())
                    r.count += 1
                    self._cond.notify_all()
        except CameraError as exc:
            self._end(r, CameraStopped(str(exc), s.names[0]))
        except Exception as exc:  # a library error in a reader must reach the caller, named
            self._end(r, CameraStopped(f"camera {s.names[0]!r} ({s.what}): {type(exc).__name__}: {exc}",
                                       s.names[0]))

    def _end(self, r: _Reader, why: CameraStopped) -> None:
        with self._cond:
            r.stopped = why
            self._cond.notify_all()

    def next(self) -> Frames:
        """One new image per camera (``t_s`` the monotonic clock, ``wall_time`` the newest
        image's); raises :class:`CameraStopped` when a camera's stream has ended."""
        self.start()
        while True:
            frames, notices = self._wait()
            for notice in notices:  # outside the lock: they print
                notice()
            if frames is not None:
                return frames

    def _wait(self) -> tuple[Frames | None, list[Callable[[], None]]]:
        """A complete set of new images, or (None and) what to say about cameras that stalled
        or came back."""
        with self._cond:
            while True:
                now = time.monotonic()
                notices: list[Callable[[], None]] = []
                for r in self._readers:
                    names = r.stream.names
                    if r.slot is not None:
                        if r.stalled:
                            r.stalled = False
                            if self.on_resume is not None:
                                notices.append(functools.partial(self.on_resume, names))
                    elif r.stopped is not None:
                        raise r.stopped
                    elif not r.stalled and now - r.last_s > self.stall_s:
                        r.stalled = True
                        if self.on_stall is not None:
                            notices.append(functools.partial(self.on_stall, names, now - r.last_s))
                if all(r.slot is not None for r in self._readers):
                    images: dict[str, np.ndarray] = {}
                    wall = 0.0
                    for r in self._readers:
                        assert r.slot is not None
                        got, t = r.slot
                        images.update(got)
                        wall = max(wall, t)
                        r.slot = None
                        r.last_s = now
                    self._cond.notify_all()
                    return Frames(images, now, wall), notices
                if notices:
                    return None, notices
                self._cond.wait(0.25)

    def counts(self) -> dict[str, int]:
        """Frames each camera has delivered so far."""
        with self._cond:
            return {n: r.count for r in self._readers for n in r.stream.names}

    def close(self) -> None:
        """Stop the readers; close each stream whose thread has stopped (a device read stuck
        in its driver is left to the process's end rather than released under it)."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        for r in self._readers:
            if r.thread is not None:
                r.thread.join(JOIN_TIMEOUT_S)
            if r.thread is None or not r.thread.is_alive():
                with contextlib.suppress(Exception):  # closing must not mask why the view stopped
                    r.stream.close()
