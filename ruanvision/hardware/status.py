"""Records the driver reports: its limits (from the handshake) and its status."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from ..configs import Configuration, spring_names


@dataclass(frozen=True)
class DriverLimits:
    """What the board told the host in the handshake.

    Times are seconds on the springs' clock (robot time for the simulated
    device), except ``watchdog_s``, which is wall time (host silence).
    """

    protocol: int
    firmware: str  # "name/version"
    n_springs: int  # springs the board drives (3 per segment)
    pwm_mask: int  # springs whose pin can take a duty between 0 and 1
    max_on_s: float  # a spring on this long is switched off
    cooldown_s: float  # a spring switched off may not heat again before this
    watchdog_s: float  # no host line this long -> everything off

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class DriverStatus:
    """The board's state as STATUS reports it; per-spring tuples are in bitmask
    order (``1A, 1B, 1C, 2A, ...``) over the robot's ``3 * n_segments`` springs."""

    n_segments: int
    on_mask: int  # springs heating now
    cut_mask: int  # springs the on-time limit switched off since the last set/off
    watchdog_tripped: bool  # the watchdog switched everything off since the last set/off
    on_time_s: tuple[float, ...]  # how long each spring has been on (0 when off)
    cooldown_s: tuple[float, ...]  # cool-down left before each spring may heat again
    duty: tuple[float, ...]  # heating power of each spring, 0-1
    limits: DriverLimits

    @property
    def configuration(self) -> Configuration:
        """The springs on, as a configuration (``A/0``)."""
        return Configuration.from_mask(self.on_mask, self.n_segments)

    @property
    def springs_on(self) -> tuple[str, ...]:
        return tuple(n for i, n in enumerate(spring_names(self.n_segments)) if self.on_mask >> i & 1)

    @property
    def springs_cut(self) -> tuple[str, ...]:
        return tuple(n for i, n in enumerate(spring_names(self.n_segments)) if self.cut_mask >> i & 1)

    def to_dict(self) -> dict[str, Any]:
        names = spring_names(self.n_segments)
        return {
            "configuration": self.configuration.code, "on_mask": self.on_mask,
            "springs_on": list(self.springs_on), "springs_cut": list(self.springs_cut),
            "watchdog_tripped": self.watchdog_tripped,
            "springs": {n: {"on_time_s": t, "cooldown_s": c, "duty": d}
                        for n, t, c, d in zip(names, self.on_time_s, self.cooldown_s, self.duty,
                                              strict=True)},
            "limits": self.limits.to_dict(),
        }
