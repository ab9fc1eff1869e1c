"""The ``rerun`` executable, started as ruanvision needs it: analytics off, loopback only, bounded.

The rerun CLI sends usage analytics and prints a first-run banner unless ``CI``
is set in its environment (or ``rerun analytics disable`` was run): every
process started here gets ``CI=1``, so that nobody reviewing a campaign is
surprised by telemetry, and nobody's analytics settings are changed either.
Every server binds 127.0.0.1 (rerun binds every interface by default).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO

from ..errors import ViewerError

LOOPBACK = "127.0.0.1"
#: How long a started viewer may take to listen on its port.
START_TIMEOUT_S = 30.0
#: How long a viewer may take to exit once asked to.
STOP_TIMEOUT_S = 5.0


def rerun_executable() -> Path:
    """The rerun binary: ``RERUN_CLI_PATH`` if set, else the one rerun-sdk ships, else ``rerun`` on PATH.

    The binary itself, not the ``rerun`` Python wrapper script, so that stopping
    it stops the viewer rather than a wrapper around it.
    """
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        path = Path(override)
        if not path.is_file():
            raise ViewerError(f"RERUN_CLI_PATH={override!r} is not a file")
        return path
    try:
        import rerun_cli

        bundled = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if bundled.is_file():
            return bundled
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError("the rerun command-line tool is not installed (it comes with rerun-sdk: "
                          "pip install 'rerun-sdk>=0.41,<0.42')")
    return Path(found)


def rerun_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for a rerun process: ours, with analytics off (``CI=1``), plus ``extra``."""
    env = dict(os.environ)
    env["CI"] = "1"
    env.update(extra or {})
    return env


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def check_port_free(port: int, what: str) -> None:
    """Raise :class:`ViewerError` unless ``port`` can be bound on 127.0.0.1."""
    if not 0 < port < 65536:
        raise ViewerError(f"{what}: {port} is not a TCP port")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            raise ViewerError(f"{what}: port {port} on {LOOPBACK} is in use; choose another, or leave "
                              "it out to take a free one") from None


def port_open(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        return s.connect_ex((LOOPBACK, port)) == 0


def _die_with(parent: int) -> Callable[[], None] | None:
    """For Popen's preexec_fn: on Linux the child is sent SIGTERM when ruanvision dies,
    however it dies (SIGKILL, a CI job's timeout). Its own session keeps a Ctrl-C from
    reaching it, so without this a killed ruanvision leaves a rerun web server running,
    busy, with nobody to stop it. (Popen runs only from the main thread here: the
    signal follows the thread that started the child.)"""
    if not sys.platform.startswith("linux"):
        return None

    def preexec() -> None:
        import ctypes

        pr_set_pdeathsig = 1
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM))
        if os.getppid() != parent:  # ruanvision died before the prctl took
            os.kill(os.getpid(), signal.SIGTERM)

    return preexec


class RerunProcess:
    """A running ``rerun`` with its output kept in a temporary file; always stopped on exit.

    Use as a context manager. It runs in its own session (process group), so a
    Ctrl-C reaches ruanvision, which then stops it in order.
    """

    def __init__(self, args: Sequence[object], *, env: Mapping[str, str] | None = None,
                 what: str = "the rerun viewer") -> None:
        self.args = [str(rerun_executable()), *map(str, args)]
        self.what = what
        self._log: IO[bytes] = tempfile.TemporaryFile(prefix="ruanvision-rerun-")  # noqa: SIM115 - closed in stop()
        try:
            self.proc = subprocess.Popen(self.args, stdin=subprocess.DEVNULL, stdout=self._log,
                                         stderr=subprocess.STDOUT, env=rerun_env(env),
                                         start_new_session=True, preexec_fn=_die_with(os.getpid()))
        except OSError as exc:
            self._log.close()
            raise ViewerError(f"cannot start {self.args[0]}: {exc.strerror}") from exc

    def __enter__(self) -> RerunProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output_tail(self, lines: int = 6) -> str:
        """The last lines rerun printed (ANSI colours removed), for error messages."""
        import re

        if self._log.closed:
            return ""
        self._log.flush()
        self._log.seek(0)
        text = self._log.read().decode("utf-8", "replace")
        text = re.sub(r"\x1b\[[0-9;]*m", "", text)
        return "\n".join(text.strip().splitlines()[-lines:])

    def failure(self, doing: str) -> ViewerError:
        """An error saying that rerun stopped (or hung) while ``doing``, with its last words."""
        code = self.proc.poll()
        state = f"exited with status {code}" if code is not None else "did not answer"
        tail = self.output_tail(1)
        return ViewerError(f"{self.what} {state} while {doing}" + (f": {tail}" if tail else ""))

    def wait_for_ports(self, ports: Sequence[int], timeout_s: float = START_TIMEOUT_S) -> None:
        """Block until every port accepts connections; raise if rerun exits or the time runs out."""
        deadline = time.monotonic() + timeout_s
        pending = list(ports)
        while pending:
            if not self.alive():
                raise self.failure("starting")
            pending = [p for p in pending if not port_open(p)]
            if pending and time.monotonic() > deadline:
                raise ViewerError(f"{self.what} did not listen on port {pending[0]} within "
                                  f"{timeout_s:g} s")
            if pending:
                time.sleep(0.05)

    def wait(self) -> int:
        """Until rerun exits by itself (the window closed); Ctrl-C propagates to the caller."""
        while True:
            try:
                return self.proc.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                continue

    def stop(self) -> None:
        """Terminate (then kill) rerun and its process group; idempotent."""
        if self.proc.poll() is None:
            self._signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                self.proc.wait(timeout=STOP_TIMEOUT_S)
        if not self._log.closed:
            self._log.close()

    def _signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            # Our own child leads its session: its group is its pid.
            os.killpg(self.proc.pid, sig)


def run_rerun(args: Sequence[object], *, timeout_s: float, what: str) -> subprocess.CompletedProcess[str]:
    """Run a short rerun command (``rrd optimize``...) to completion within ``timeout_s``."""
    cmd = [str(rerun_executable()), *map(str, args)]
    try:
        return subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              errors="replace", env=rerun_env(), timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired as exc:
        raise ViewerError(f"{what}: rerun took longer than {timeout_s:g} s") from exc
    except OSError as exc:
        raise ViewerError(f"{what}: cannot run {cmd[0]}: {exc.strerror}") from exc
