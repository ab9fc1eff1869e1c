"""Clocks: the wall clock for hardware, and a faster-than-real-time one for the simulated rig.

Everything that times the robot's physics (heating, settling, cooling, a
spring's on-time limit and cool-down) reads one clock, so the simulated rig can
run ``speed`` times faster than real time and behave the same. Link-level
timeouts (a serial reply, the host watchdog) stay in wall time: they are about
the host and the cable, not the springs.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """Seconds of robot time."""

    speed: float

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class WallClock:
    """Real time (``time.monotonic``), for the real rig."""

    speed = 1.0

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class SimClock:
    """Robot time that runs ``speed`` times faster than the wall clock, from 0 at creation."""

    def __init__(self, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"clock speed must be positive, got {speed!r}")
        self.speed = float(speed)
        self._t0 = time.monotonic()
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return (time.monotonic() - self._t0) * self.speed

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.speed)
