"""Hardware behind protocols: camera sources and the SMA spring driver."""
