"""Hardware behind protocols: camera sources (:mod:`.cameras`; read live, one thread a camera:
:mod:`.streams`; the machine's capture devices: :mod:`.video_devices`), and the SMA spring
driver (the serial client and the protocol it speaks; the simulated board that speaks it too
is in sim/)."""

from .driver import DriverLimits, DriverStatus, SerialDriver, SpringDriver, open_driver

__all__ = ["DriverLimits", "DriverStatus", "SerialDriver", "SpringDriver", "open_driver"]
