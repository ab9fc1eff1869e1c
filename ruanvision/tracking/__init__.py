"""Ring tracking: bands found in each view, fused into 3-D markers.

- :mod:`.model`: the band as a 3-D object and what a camera sees of it.
- :mod:`.detect`: per view, colour segmentation, rectangles and sub-pixel edges.
- :mod:`.fuse`: triangulation, axis from planes, the band model fitted to all views.
- :mod:`.tracker`: :class:`Tracker`, one result per marker per frame.
"""

from .detect import BandDetection
from .tracker import FrameResult, MarkerResult, Tracker

__all__ = ["BandDetection", "FrameResult", "MarkerResult", "Tracker"]
