"""Hardware behind protocols: camera sources, and the SMA spring driver (serial client,
simulated device, the protocol they share)."""

from .driver import DriverLimits, DriverStatus, SerialDriver, SpringDriver, open_driver

__all__ = ["DriverLimits", "DriverStatus", "SerialDriver", "SpringDriver", "open_driver"]
