"""ruanvision: computer-vision measurement of the Ruǎn soft continuum robot."""

__version__ = "0.1.0"
