"""How well a set of views covers the image, and where it does not.

Lens distortion grows toward the image's edges and corners, so a calibration
whose corners all sit near the centre extrapolates there. The image is cut
into a grid of roughly square cells (:data:`CELLS_ACROSS` across); a cell is
covered when any detected corner of any view falls in it. Guidance names the
parts of the image (of a 3 x 3 split: top-left ... bottom-right) that are
mostly uncovered.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .._types import F64, Mask

CELLS_ACROSS = 12
#: A part of the 3 x 3 split counts as covered from this share of its cells.
REGION_COVERED = 0.5
_REGION_NAMES = (("top-left", "top", "top-right"), ("left", "centre", "right"),
                 ("bottom-left", "bottom", "bottom-right"))


def grid_shape(size_px: tuple[int, int]) -> tuple[int, int]:
    """(cells across, cells down) for an image of (width, height) pixels."""
    w, h = size_px
    if w <= 0 or h <= 0:
        raise ValueError(f"size_px: expected positive (width, height), got {size_px!r}")
    return CELLS_ACROSS, max(3, round(CELLS_ACROSS * h / w))


def covered_cells(points_px: object, size_px: tuple[int, int]) -> Mask:
    """(rows, cols) bool: cells holding at least one of the (N, 2) pixels; NaN rows ignored."""
    pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    nx, ny = grid_shape(size_px)
    w, h = size_px
    grid = np.zeros((ny, nx), dtype=bool)
    ok = np.isfinite(pts).all(axis=1)
    p = pts[ok]
    inside = (p[:, 0] >= -0.5) & (p[:, 0] < w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] < h - 0.5)
    p = p[inside]
    cx = np.clip(((p[:, 0] + 0.5) * nx / w).astype(int), 0, nx - 1)
    cy = np.clip(((p[:, 1] + 0.5) * ny / h).astype(int), 0, ny - 1)
    grid[cy, cx] = True
    return grid


@dataclass(frozen=True, eq=False)
class Coverage:
    """The union of the views' corners over the image grid."""

    size_px: tuple[int, int]
    cells: Mask  # (rows, cols)

    @classmethod
    def of(cls, views_px: Iterable[object], size_px: tuple[int, int]) -> Coverage:
        """Coverage of several views, each (N, 2) pixels with NaN for unseen corners."""
        nx, ny = grid_shape(size_px)
        cells = np.zeros((ny, nx), dtype=bool)
        for pts in views_px:
            cells |= covered_cells(pts, size_px)
        return cls(size_px, cells)

    @property
    def fraction(self) -> float:
        """Share of the grid's cells covered, 0..1."""
        return float(self.cells.mean())

    def region_fractions(self) -> F64:
        """(3, 3) share of covered cells in each part of a 3 x 3 split of the image."""
        ny, nx = self.cells.shape
        out = np.zeros((3, 3))
        for r in range(3):
            for c in range(3):
                block = self.cells[math.floor(r * ny / 3):math.floor((r + 1) * ny / 3),
                                   math.floor(c * nx / 3):math.floor((c + 1) * nx / 3)]
                out[r, c] = block.mean() if block.size else 1.0
        return out

    def uncovered_regions(self) -> list[str]:
        """Names of the parts of the image less than half covered, corners first."""
        frac = self.region_fractions()
        order = [(0, 0), (0, 2), (2, 0), (2, 2), (0, 1), (1, 0), (1, 2), (2, 1), (1, 1)]
        return [_REGION_NAMES[r][c] for r, c in order if frac[r, c] < REGION_COVERED]

    def added_by(self, points_px: object) -> int:
        """How many new cells a view's (N, 2) pixels would cover."""
        return int((covered_cells(points_px, self.size_px) & ~self.cells).sum())

    def with_view(self, points_px: object) -> Coverage:
        return Coverage(self.size_px, self.cells | covered_cells(points_px, self.size_px))

    def guidance(self) -> str:
        """What to do next, one phrase: where to move the board."""
        missing = self.uncovered_regions()
        if not missing:
            return "the views cover the whole image"
        return "move the board toward the " + ", ".join(missing) + " of the image"
