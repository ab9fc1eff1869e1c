"""The Rerun viewer on a recording, with the recording's own layout: native, web, or headless.

- :func:`open_native` starts the viewer window and waits until it is closed.
- :class:`WebViewer` serves the web viewer on 127.0.0.1 until stopped, on a recording
  or (without one) on what a program streams to it live.
- :class:`ViewerWindow` starts the viewer window empty, for a live stream.
- :func:`screenshot` renders the layout at a step without a screen (the
  headless viewer, drawn on the CPU by Mesa's lavapipe when no GPU driver is
  configured) and saves a PNG.

Every rerun process gets analytics off and loopback-only ports (free ones
unless a port is given), bounded start-up waits, and is always stopped.
"""

from __future__ import annotations

import glob
import os
import sys
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError, RecordingError, ViewerError
from .rerun_tool import LOOPBACK, RerunProcess, check_port_free, free_port
from .web_proxy import CspProxy

#: Mesa's software Vulkan driver (Debian: mesa-vulkan-drivers), for screenshots without a GPU.
LAVAPIPE_ICDS = "/usr/share/vulkan/icd.d/lvp_icd.*.json"
SCREENSHOT_SIZE = (1600, 900)
SCREENSHOT_TIMEOUT_S = 90.0
#: What a viewer of a live stream keeps (it drops the oldest data past it): minutes of frames.
LIVE_MEMORY_LIMIT = "1GiB"


def _port(port: int | None, what: str) -> int:
    if port is None:
        return free_port()
    check_port_free(port, what)
    return port


def display_problem() -> str | None:
    """Why a viewer window cannot open here (Linux without X11 or Wayland), or None."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        return "no display to open the viewer window on (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    return None


def open_native(recording: Path, *, port: int | None = None) -> int:
    """Open the viewer window on ``recording`` and wait until it is closed; returns rerun's status."""
    problem = display_problem()
    if problem:
        raise ViewerError(f"{problem}: review it in a browser (the web viewer) or as a screenshot")
    grpc = _port(port, "--port")
    args = ["--bind", LOOPBACK, "--port", grpc, "--hide-welcome-screen", recording]
    with RerunProcess(args, what="the rerun viewer") as proc:
        code = proc.wait()
        if code != 0:
            raise proc.failure("showing the recording")
        return code


def memory_limit(recording: Path) -> str:
    """The gRPC server's buffer: room for the whole recording (rerun drops the oldest data past it)."""
    mib = max(1024, 2 * (recording.stat().st_size >> 20) + 64)
    return f"{mib}MiB"


def grpc_url(port: int) -> str:
    """Where a viewer on 127.0.0.1 takes (and serves) a stream: ``rerun+http://127.0.0.1:P/proxy``."""
    return f"rerun+http://{LOOPBACK}:{port}/proxy"


class WebViewer:
    """``rerun --serve-web`` on the recording, on 127.0.0.1 only, behind :class:`.CspProxy`;
    without a recording, it serves what is streamed to :attr:`grpc_url` (a live view).

    A context manager: entering starts and waits for it (bounded), leaving stops
    it. ``url`` is the page to open.
    """

    def __init__(self, recording: Path | None, *, port: int | None = None,
                 grpc_port: int | None = None, port_flag: str = "--port") -> None:
        self.recording = recording
        self.port = _port(port, port_flag)
        self.grpc_port = _port(grpc_port, "--grpc-port")
        self._upstream = free_port()
        self._proc: RerunProcess | None = None
        self._proxy: CspProxy | None = None

    @property
    def grpc_url(self) -> str:
        return grpc_url(self.grpc_port)

    @property
    def url(self) -> str:
        source = urllib.parse.quote(self.grpc_url, safe="")
        return f"http://{LOOPBACK}:{self.port}/?url={source}"

    def alive(self) -> bool:
        return self._proc is not None and self._proc.alive()

    def __enter__(self) -> WebViewer:
        limit = LIVE_MEMORY_LIMIT if self.recording is None else memory_limit(self.recording)
        args: list[object] = ["--serve-web", "--bind", LOOPBACK, "--web-viewer-port", self._upstream,
                              "--port", self.grpc_port, "--server-memory-limit", limit]
        if self.recording is not None:
            args.append(self.recording)
        self._proc = RerunProcess(args, what="the rerun web viewer")
        try:
            self._proc.wait_for_ports([self._upstream, self.grpc_port])
            self._proxy = CspProxy(self.port, self._upstream, self.grpc_port)
        except BaseException:
            self._proc.stop()
            raise
        return self

    def wait(self) -> int:
        """Until rerun exits by itself (it should not): Ctrl-C propagates to the caller."""
        if self._proc is None:
            raise ViewerError("the web viewer is not running (use WebViewer as a context manager)")
        self._proc.wait()
        raise self._proc.failure("serving the recording")

    def __exit__(self, *exc: object) -> None:
        if self._proxy is not None:
            self._proxy.close()
        if self._proc is not None:
            self._proc.stop()


class ViewerWindow:
    """The native viewer window, started empty for a live stream to :attr:`grpc_url`.

    A context manager: entering starts it (an error without a display), leaving
    stops it; :meth:`alive` says whether the user has closed it. ``port_flag`` names
    the option that chose ``port``, in errors.
    """

    def __init__(self, *, port: int | None = None, port_flag: str = "--port") -> None:
        problem = display_problem()
        if problem:
            raise ViewerError(problem)
        self.grpc_port = _port(port, port_flag)
        self._proc: RerunProcess | None = None

    @property
    def grpc_url(self) -> str:
        return grpc_url(self.grpc_port)

    def alive(self) -> bool:
        return self._proc is not None and self._proc.alive()

    def __enter__(self) -> ViewerWindow:
        args = ["--bind", LOOPBACK, "--port", self.grpc_port, "--hide-welcome-screen",
                "--expect-data-soon", "--memory-limit", LIVE_MEMORY_LIMIT]
        self._proc = RerunProcess(args, what="the rerun viewer")
        try:
            self._proc.wait_for_ports([self.grpc_port])
        except BaseException:
            self._proc.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._proc is not None:
            self._proc.stop()


# -- headless screenshots -------------------------------------------------------

@dataclass(frozen=True)
class Screenshot:
    path: Path
    step: int
    settled: bool  # two frames in a row came out the same (everything loaded and drawn)
    seconds: float


def _vulkan_env() -> dict[str, str]:
    """Lavapipe unless the user chose a Vulkan driver; an error if there is none to be had."""
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return {}
    icds = sorted(glob.glob(LAVAPIPE_ICDS))
    if icds:
        return {"VK_ICD_FILENAMES": icds[0]}
    if not glob.glob("/usr/share/vulkan/icd.d/*.json") and sys.platform.startswith("linux"):
        raise ViewerError("headless screenshots need a Vulkan driver; on Debian install "
                          "mesa-vulkan-drivers (its lavapipe draws on the CPU)")
    return {}


def screenshot(recording: Path, out: Path, *, step: int | None = None,
               size: tuple[int, int] = SCREENSHOT_SIZE,
               timeout_s: float = SCREENSHOT_TIMEOUT_S) -> Screenshot:
    """Render the recording's layout at ``step`` (default: the last) headless and save it as PNG.

    Waits (within ``timeout_s``) until the recording is loaded and two
    screenshots in a row are identical, so images and plots are all drawn.
    """
    from rerun.experimental import ViewerClient

    out = Path(out)
    if not out.parent.is_dir():
        raise InputError(f"{out}: no folder {out.parent} to write the screenshot in")
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    grpc = free_port()
    args = ["--headless", "--bind", LOOPBACK, "--port", grpc, "--window-size", f"{size[0]}x{size[1]}",
            "--hide-welcome-screen", recording]
    with RerunProcess(args, env=_vulkan_env(), what="the headless rerun viewer") as proc:
        proc.wait_for_ports([grpc], timeout_s=min(30.0, timeout_s))
        client = ViewerClient.connect(f"rerun+http://{LOOPBACK}:{grpc}/proxy")
        timeline = None
        while timeline is None:
            if not proc.alive():
                raise proc.failure("loading the recording")
            if time.monotonic() > deadline:
                raise ViewerError(f"the headless viewer did not load {recording} within {timeout_s:g} s")
            state = client.get_state()
            active = [r for r in state.recordings if r.store_id == state.active_recording]
            if active and not state.loading:
                timeline = next((t for t in active[0].timelines if t.name == "step"), None)
                if timeline is None:
                    raise RecordingError(f"{recording}: has no step timeline (not a campaign recording)")
            else:
                time.sleep(0.1)
        if timeline.start is None or timeline.end is None:
            raise RecordingError(f"{recording}: its step timeline is empty")
        first, last = int(timeline.start), int(timeline.end)
        at = last if step is None else step
        if not first <= at <= last:
            raise RecordingError(f"{recording}: no step {at} (steps {first} to {last})")
        client.set_time(timeline="step", sequence=at, play_state="paused")
        previous: bytes | None = None
        settled = False
        png = b""
        while True:
            png = client.take_screenshot()
            if png == previous:
                settled = True
                break
            if time.monotonic() > deadline:
                break
            previous = png
            time.sleep(0.2)
        try:
            out.write_bytes(png)
        except OSError as exc:
            raise InputError(f"{out}: cannot write the screenshot: {exc.strerror}") from exc
    return Screenshot(out, at, settled, time.monotonic() - t0)
