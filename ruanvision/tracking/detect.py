"""Ring bands in one camera image: colour segmentation, rectangles, sub-pixel edges.

Per colour of the rig's markers:

1. Segment by hue and saturation (HSV), which shading and exposure leave
   mostly alone, on a subsampled copy of the frame (or at full resolution in a
   region predicted from the previous frame).
2. Each blob large enough is cut out at full resolution. A *chroma signal*
   (each pixel's colour projected on the band colour's direction away from
   grey) is linear in the mixture of colours a pixel straddling an edge sees,
   and the body, discs and backdrop are near grey: its half-way crossing
   between the local levels either side is the edge, to a small fraction of a
   pixel, whatever the shading.
3. Profiles across the band (top and bottom edges) and along it near its ends
   (the silhouettes) give sub-pixel edge points; the blob must be band-shaped
   (an even thickness, thin for its length, both edges with a pale body
   beyond them) or it is rejected with a reason.
4. Every band-shaped blob is a candidate: which is which marker, and which
   are clutter of a ring's colour, is for the views together to decide
   (:mod:`~ruanvision.tracking.associate`).

Pixels are distorted image coordinates, (0, 0) the centre of the top-left pixel.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from .._types import F64
from ..errors import TrackingError
from ..geometry.camera import Camera
from ..settings import TrackerSettings
from .model import BODY_BOTTOM, BODY_TOP, BOTTOM, SIDE, TOP, MarkerModel, Reach

_SAMPLE_PX = 0.5  # step along a profile
_LEVEL_PX = 2.0  # where a profile's inside and outside levels are read, from the edge
_SIDE_STEP_PX = 1.5  # spacing of the silhouette profiles (a silhouette is short)
# The most saturated (HSV, 0-1) the body's silhouette may be just inside it: the
# band colours' least (tracker.min_saturation's default); body, discs and backdrop are greyer.
_MAX_GREY_SATURATION = 0.35
_MIN_COLOUR_LEVELS = 30.0  # and by at least this many levels (0-255) between its channels
_HIGHLIGHT_VALUE = 190  # HSV value (0-255) from which a pixel may be a highlight on a band
_PIECE_OF_BLOB = 0.9  # a blob opened at its necks: its pieces under this share of its area
# sRGB levels -> linear light (0-255): a camera's optics and pixels mix light
# linearly and the sRGB encoding comes after, so an edge's blurred step is
# symmetric in linear light and not in the levels.
_SRGB_TO_LINEAR = (255.0 * np.where(np.arange(256) / 255.0 > 0.04045,
                                    ((np.arange(256) / 255.0 + 0.055) / 1.055) ** 2.4,
                                    np.arange(256) / 255.0 / 12.92)).astype(np.float32)


@dataclass(frozen=True, eq=False)
class BandDetection:
    """One band in one view (distorted pixels).

    ``axis_dir`` is the image direction of the band's axis (across the band),
    pointing away from the robot's base; ``angle_deg`` its inclination, from
    the image's +y (down) toward +x. ``length_px`` is along the band (the
    body's apparent diameter), ``width_px`` across it. ``edge_points_px`` are
    the sub-pixel edge points, ``edge_kind`` says which edge each is on
    (:data:`~ruanvision.tracking.model.TOP` toward the base, ``BOTTOM``, ``SIDE``).
    """

    marker: str
    camera: str
    centre_px: F64  # (2,)
    axis_dir: F64  # (2,) unit
    length_px: float
    width_px: float
    angle_deg: float
    corners_px: F64  # (4, 2)
    area_px: float  # of the colour blob
    centroid_px: F64  # (2,) the colour blob's centroid (what the paper's method triangulates)
    edge_points_px: F64 = field(repr=False)  # (N, 2)
    edge_kind: np.ndarray = field(repr=False)  # (N,) int8
    # (N,) int8: which run of points along one edge each is on (a silhouette's
    # two ends are two runs): the fit weighs each run by its own scatter.
    edge_group: np.ndarray | None = field(default=None, repr=False)
    # (N,) 0-1: how sharply each point's edge steps against the band's typical
    # step (1 where as sharp or sharper): the fit weighs points by its square.
    edge_step: np.ndarray | None = field(default=None, repr=False)
    # Cut out along the body from a blob it made with clutter of its colour:
    # its ends (and so its centre and length) are less sure than a free band's.
    cut_out: bool = False
    # Whether its frame was JPEG-compressed (:func:`jpeg_blocks`).
    jpeg: bool = True
    # The colour blob's own length (its least-area rectangle's, px): where
    # ``length_px`` is an ellipse's, fitted to the short arc a tilted band
    # shows, the blob's extent may say the band's size better (NaN: unknown).
    blob_length_px: float = math.nan

    def with_marker(self, marker: str) -> BandDetection:
        return dataclasses.replace(self, marker=marker)

    def to_dict(self) -> dict[str, object]:
        return {"marker": self.marker, "camera": self.camera,
                "centre_px": [float(v) for v in self.centre_px],
                "axis_dir": [float(v) for v in self.axis_dir],
                "length_px": self.length_px, "width_px": self.width_px,
                "angle_deg": self.angle_deg,
                "corners_px": [[float(v) for v in p] for p in self.corners_px]}


@dataclass(frozen=True)
class ColourGroup:
    """Markers sharing one colour, in their order along the robot, and how to find it."""

    color_rgb: tuple[int, int, int]
    markers: tuple[MarkerModel, ...]
    hue_ranges: tuple[tuple[int, int], ...]  # OpenCV hue units (0-179), inclusive
    chroma_bgr: F64  # (3,) unit: the colour's direction away from grey, BGR order
    thickness_ratio: float  # expected thickness / length at most (width / diameter)


@dataclass(frozen=True)
class ViewDetections:
    """What one view gave: per colour group (in the groups' order) its
    candidate bands, and why there are none ("" where there are)."""

    camera: str
    candidates: tuple[tuple[BandDetection, ...], ...]
    reasons: tuple[str, ...]


def colour_groups(models: Sequence[MarkerModel], settings: TrackerSettings) -> tuple[ColourGroup, ...]:
    """Group markers by colour; order each group along the robot.

    Hue windows of different colours are narrowed so that they never overlap.
    Raises TrackingError for a colour too grey to be told from the body by hue.
    """
    by_colour: dict[tuple[int, int, int], list[MarkerModel]] = {}
    for m in models:
        by_colour.setdefault(tuple(m.color_rgb), []).append(m)  # type: ignore[arg-type]
    hues = {}
    for rgb in by_colour:
        hsv = cv2.cvtColor(np.array([[rgb[::-1]]], dtype=np.uint8), cv2.COLOR_BGR2HSV)[0, 0]
        sat = hsv[1] / 255.0
        if sat < settings.min_saturation + 0.15 or hsv[2] / 255.0 < settings.min_value + 0.15:
            names = ", ".join(m.name for m in by_colour[rgb])
            raise TrackingError(
                f"marker {names}: color_rgb {list(rgb)!r} is too grey or too dark to be found by "
                f"hue (saturation {sat:.2f}; tracker.min_saturation is {settings.min_saturation:g})")
        hues[rgb] = float(hsv[0]) * 2.0  # degrees
    groups = []
    for rgb, members in by_colour.items():
        tol = settings.hue_tolerance_deg
        for other, h in hues.items():
            if other != rgb:
                gap = abs((hues[rgb] - h + 180.0) % 360.0 - 180.0)
                tol = min(tol, 0.5 * gap)
        if tol < 3.0:
            raise TrackingError(
                f"marker colours {list(rgb)!r} and others are within {2 * tol:.1f} degrees of hue: "
                "they cannot be told apart")
        lo = (hues[rgb] - tol) / 2.0
        hi = (hues[rgb] + tol) / 2.0
        ranges: list[tuple[int, int]] = []
        if lo < 0:
            ranges += [(0, math.floor(hi)), (math.ceil(lo + 180.0), 179)]
        elif hi >= 180:
            ranges += [(math.ceil(lo), 179), (0, math.floor(hi - 180.0))]
        else:
            ranges.append((math.ceil(lo), math.floor(hi)))
        bgr = np.asarray(rgb[::-1], dtype=np.float64)
        chroma = bgr - bgr.mean()
        ordered = tuple(sorted(members, key=lambda m: m.material_mm))
        ratio = max(2.0 * m.half_width_mm / (2.0 * m.radius_mm) for m in members)
        groups.append(ColourGroup(tuple(rgb), ordered, tuple(ranges),  # type: ignore[arg-type]
                                  chroma / np.linalg.norm(chroma), ratio))
    return tuple(groups)


# -- segmentation -----------------------------------------------------------

def _pale(hsv: np.ndarray) -> np.ndarray:
    """uint8 mask of the pale pixels of an HSV image: unsaturated and not dark, the body's."""
    return cv2.inRange(hsv, (0, 0, 60), (255, 70, 255))


def _band_closing_px(band_px: float) -> int:
    """The (odd) size of the disc that closes the body over a band lying across it:
    about 1.5 ``band_px`` (a band's largest width, px)."""
    return max(3, 2 * round(0.75 * band_px) + 1)


def _closed(mask: np.ndarray, k: int) -> np.ndarray:
    """``mask`` closed with a disc ``k`` px across."""
    return cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))


class _Colours:
    """The hue and the saturation-and-brightness mask of one (sub)image, computed once."""

    def __init__(self, bgr: np.ndarray, settings: TrackerSettings) -> None:
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        smin = math.ceil(settings.min_saturation * 255)
        vmin = math.ceil(settings.min_value * 255)
        self.hsv = hsv
        # A specular highlight on glossy tape is the light's colour added to the band's:
        # its hue, bright, paler. It counts at half the saturation, or it splits the
        # band's blob in two (each then too short for the band, or cut short by clutter).
        self.sv = cv2.bitwise_or(cv2.inRange(hsv, (0, smin, vmin), (255, 255, 255)),
                                 cv2.inRange(hsv, (0, smin // 2, _HIGHLIGHT_VALUE), (255, 255, 255)))
        self.hue = cv2.extractChannel(hsv, 0)
        self._value: np.ndarray | None = None
        self._body: dict[int, np.ndarray] = {}

    @property
    def value(self) -> np.ndarray:
        """The HSV value channel (0-255), extracted once."""
        if self._value is None:
            self._value = cv2.extractChannel(self.hsv, 2)
        return self._value

    def around_body(self, band_px: float) -> np.ndarray:
        """uint8 mask of where the pale body is on both sides within about a band's
        width: the pale (unsaturated, not dark) pixels closed over 1.5 band widths,
        which fills a band lying across the body but not what lies beyond its
        silhouettes. band_px: a band's largest width in this image's pixels."""
        k = _band_closing_px(band_px)
        if k not in self._body:
            self._body[k] = _closed(_pale(self.hsv), k)
        return self._body[k]

    def around_bright_body(self, box: tuple[int, int, int, int], band_px: float) -> np.ndarray | None:
        """:meth:`around_body` in ``box`` (x0, y0, x1, y1 exclusive, this image's
        pixels) for a backdrop as unsaturated as the body (a grey wall, a grey-green
        cloth): there the body is the brighter of the two (:meth:`_brighter`).
        None where the box's pale pixels are all dark or nearly one level."""
        bright = self._brighter(box)
        return None if bright is None else _closed(bright, _band_closing_px(band_px))

    def _brighter(self, box: tuple[int, int, int, int]) -> np.ndarray | None:
        """uint8 mask in ``box`` of the pale pixels brighter than Otsu's level between
        the box's pale pixels (in a 5-pixel mean that noise does not speckle), or None
        where those are all dark or nearly one level."""
        x0, y0, x1, y1 = box
        hsv = cv2.blur(self.hsv[y0:y1, x0:x1], (5, 5))
        unsat = _pale(hsv)
        values = cv2.extractChannel(hsv, 2)[unsat > 0]
        if values.size < 64:
            return None
        level, _ = cv2.threshold(values.reshape(-1, 1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        lo, hi = values[values < level], values[values >= level]
        if level <= 80 or not lo.size or not hi.size or float(hi.mean()) - float(lo.mean()) < 30.0:
            return None
        return cv2.inRange(hsv, (0, 0, int(level)), (255, 70, 255))

    def body_near(self, box: tuple[int, int, int, int]) -> list[np.ndarray]:
        """The body's pixels in ``box`` (x0, y0, x1, y1 exclusive, this image's
        pixels), bool masks to try in turn: the pale ones, then, against a backdrop
        as unsaturated as the body, the brighter of those (:meth:`_brighter`)."""
        x0, y0, x1, y1 = box
        pale = _pale(self.hsv[y0:y1, x0:x1]) > 0
        bright = self._brighter(box)
        return [pale] if bright is None else [pale, bright > 0]

    def mask(self, group: ColourGroup) -> np.ndarray:
        """uint8 mask of the pixels of ``group``'s colour."""
        mask = None
        for lo, hi in group.hue_ranges:
            m = cv2.inRange(self.hue, lo, hi)
            mask = m if mask is None else cv2.bitwise_or(mask, m)
        assert mask is not None  # colour_groups gives every group at least one range
        return cv2.bitwise_and(mask, self.sv)


@dataclass
class _Candidate:
    points_px: F64  # (K, 2) the blob's outline, full-resolution pixels
    box: tuple[int, int, int, int]  # full-resolution x0, y0, x1, y1 (inclusive) of the blob
    area_px: float
    step: int  # the resolution it was found at


def _blobs(mask: np.ndarray, step: int, offset: tuple[int, int], min_area_px: float
           ) -> tuple[list[_Candidate], int]:
    """Blobs of a (possibly subsampled) mask, largest first, in full-resolution
    coordinates; also the number of mask pixels."""
    count = cv2.countNonZero(mask)
    if count == 0:
        return [], 0
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    min_cells = min_area_px / (step * step)
    for c in contours:
        x, y, w, h = cv2.boundingRect(c)
        if w * h < min_cells:  # speckle: most of the contours of a noisy image
            continue
        # Contour area misses the boundary pixels' outer halves: add half the perimeter.
        cells = cv2.contourArea(c) + 0.5 * cv2.arcLength(c, True) + 1.0
        if cells < min_cells:
            continue
        pts = c.reshape(-1, 2).astype(np.float64) * step + offset
        out.append(_Candidate(pts, (offset[0] + x * step, offset[1] + y * step,
                                    offset[0] + (x + w - 1) * step, offset[1] + (y + h - 1) * step),
                              cells * step * step, step))
    out.sort(key=lambda c: -c.area_px)
    return out, count


# -- sub-pixel edges ----------------------------------------------------------

def _sample(signal: np.ndarray, pts: F64) -> F64:
    """Bilinear samples of an image at (..., 2) pixel positions: (...) or (..., channels)."""
    return _samples((signal,), pts)[0]


def _remap_grid(pts: F64) -> tuple[np.ndarray, int]:
    """(rows, cols, 2) float32 map of (..., 2) pixel positions for cv2.remap, and how
    many of its entries are the points (the rest pad the last row)."""
    flat = pts.reshape(-1, 2).astype(np.float32)
    n = len(flat)
    # cv2.remap takes maps under 32767 wide: fold long point lists into rows.
    cols = min(max(n, 1), 16384)
    rows = -(-n // cols)
    if rows * cols == n:
        return flat.reshape(rows, cols, 2), n
    grid = np.zeros((rows * cols, 2), np.float32)
    grid[:n] = flat
    return grid.reshape(rows, cols, 2), n


def _samples(signals: Sequence[np.ndarray], pts: F64) -> list[F64]:
    """:func:`_sample` of each image at the same points."""
    shp = pts.shape[:-1]
    grid, n = _remap_grid(pts)
    res = []
    for signal in signals:
        out = cv2.remap(signal, grid, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        extra = out.shape[2:] if out.ndim == 3 else ()
        res.append(out.reshape((-1, *extra))[:n].reshape(shp + extra).astype(np.float64))
    return res


def _sample2(field: np.ndarray, pts: F64) -> tuple[F64, F64]:
    """:func:`_sample` of a two-channel float32 image, as two contiguous planes (...).
    (OpenCV interpolates a two-channel image as it does each pair of a
    six-channel one: the values are the same; the profiles' arithmetic then
    runs on contiguous arrays.)"""
    shp = pts.shape[:-1]
    grid, n = _remap_grid(pts)
    out = cv2.remap(field, grid, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1, 2)[:n]
    return out[:, 0].astype(np.float64).reshape(shp), out[:, 1].astype(np.float64).reshape(shp)


def _sample_grid(image: np.ndarray, grid: tuple[F64, F64, F64, tuple[int, int]]) -> F64:
    """Bilinear samples of a float32 image on a regular grid ``(first, row_step,
    col_step, (rows, columns))``: sample (i, j) at ``first + i * row_step + j *
    col_step`` (pixel positions in the image); (rows, columns[, channels]).
    One affine warp: no map of the points to build."""
    first, row_step, col_step, shape = grid
    M = np.column_stack([col_step, row_step, first])
    out = cv2.warpAffine(image, M, (shape[1], shape[0]), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                         borderMode=cv2.BORDER_REPLICATE)
    return out.astype(np.float64)


def _clip(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """np.clip without its Python-level checks (the same values)."""
    return np.minimum(np.maximum(x, lo), hi)


def _nan_to_zero(x: F64) -> F64:
    return np.where(np.isnan(x), 0.0, x)


_EDGE_WINDOW = np.arange(-round(_LEVEL_PX / _SAMPLE_PX) - 1, round(_LEVEL_PX / _SAMPLE_PX) + 1)[None, :]


def _edge(prof: F64, at: np.ndarray, inward: int) -> tuple[F64, F64, F64]:
    """Sub-pixel crossing of one edge on each profile.

    prof: (P, S) profiles; at: (P,) the coarse sample index of the band sample
    next to the edge; inward: +1 when the band is at larger indices (a rising
    edge), -1 otherwise. The threshold is half-way between the levels read
    ``_LEVEL_PX`` inside and outside the edge: the crossing of a chroma signal
    that is linear in the colours' mixture sits on the edge whatever the
    shading. Returns the position (samples; NaN where not found), and the
    inside and outside levels.
    """
    P, S = prof.shape
    k = round(_LEVEL_PX / _SAMPLE_PX)
    # Samples by flat index (one index array reads faster than two).
    flat = prof.reshape(-1)
    base = np.arange(P) * S
    inside = flat[base + np.minimum(np.maximum(at + inward * k, 0), S - 1)]
    outside = flat[base + np.minimum(np.maximum(at - inward * (k + 1), 0), S - 1)]
    thr = 0.5 * (inside + outside)
    idx = np.minimum(np.maximum(at[:, None] + _EDGE_WINDOW, 0), S - 2)
    fi = base[:, None] + idx
    a = flat[fi]
    b = flat[fi + 1]
    t = thr[:, None]
    hit = ((a < t) & (b >= t)) if inward > 0 else ((a >= t) & (b < t))
    # The bracketing pair nearest the coarse crossing (between at-1 and at when rising).
    target = (at - 1 if inward > 0 else at)[:, None]
    dist = np.where(hit, np.abs(idx - target), S + 1)
    j = np.argmin(dist, axis=1)
    ok = dist.min(axis=1) <= S
    pick = np.arange(P) * idx.shape[1] + j
    aj, bj = a.reshape(-1)[pick], b.reshape(-1)[pick]
    # Where a pair brackets the level, b != a (no division by zero there).
    pos = np.where(ok, idx.reshape(-1)[pick] + (thr - aj) / np.where(ok, bj - aj, 1.0), np.nan)
    return pos, inside, outside


def _edge_peak(grad: F64, prof: F64, at: np.ndarray) -> tuple[F64, F64, F64]:
    """Sub-pixel position of the steepest fall near sample ``at`` of each profile.

    For silhouettes: a band darkens (or brightens) toward its limb, where its
    surface turns away from the camera, roughly as the square root of the
    distance to the limb, so no level read inside stands for the level at the
    edge and a half-way crossing lands up to a pixel inside. The steepest
    gradient of the blurred step moves far less. ``grad`` (P, S) is the
    derivative along each profile sampled from a smooth gradient image (the
    derivative of a bilinearly sampled profile is piecewise constant and has no
    sub-pixel peak); a parabola through the three samples around the steepest
    one places it. Returns positions (samples; NaN where none), and the
    profile's levels ``_LEVEL_PX`` inside and outside.
    """
    P, S = prof.shape
    k = round(_LEVEL_PX / _SAMPLE_PX)
    rows = np.arange(P)
    win = np.minimum(np.maximum(at[:, None] + np.arange(-k, k + 2)[None, :], 1), S - 2)
    j = np.argmin(grad[rows[:, None], win], axis=1)
    c = win[rows, j]
    a, b, d = grad[rows, c - 1], grad[rows, c], grad[rows, c + 1]
    den = a - 2.0 * b + d
    peak = (den > 0) & (b < 0)
    off = np.where(peak, 0.5 * (a - d) / np.where(peak, den, 1.0), np.nan)
    pos = np.where(np.abs(off) <= 1.0, c + off, np.nan)
    ci = _nan_to_zero(pos).astype(np.int64)
    inside = prof[rows, np.minimum(np.maximum(ci - k, 0), S - 1)]
    outside = prof[rows, np.minimum(np.maximum(ci + k, 0), S - 1)]
    return pos, inside, outside


def _colour_blurred(luma: F64, prof: F64, r_pos: F64, f_pos: F64, use: np.ndarray) -> bool:
    """Whether the frame's colour is blurrier than its brightness at this
    band's edges, as a webcam's 4:2:0 JPEG makes it (colour at half
    resolution): the steepest slope of each edge over its step, chroma
    against luma, compared by their medians over the band's top and bottom
    edges. Where colour is as sharp, its edges are the better ones (a pale
    body's and a disc's brightness vary more than their colour)."""
    rows = np.flatnonzero(use)
    if len(rows) < 3:
        return False
    k = round(_LEVEL_PX / _SAMPLE_PX)
    S = prof.shape[1]
    ratios = []
    for pos in (r_pos, f_pos):
        c = _clip(np.round(pos[rows]).astype(np.int64), k + 1, S - k - 2)
        win = c[:, None] + np.arange(-k - 1, k + 2)[None, :]
        sharp = []
        for sig in (prof, luma):
            seg = sig[rows[:, None], win]
            step = np.abs(seg[:, -1] - seg[:, 0])
            slope = np.abs(seg[:, 1:] - seg[:, :-1]).max(axis=1)  # np.diff's arithmetic
            sharp.append(slope / np.maximum(step, 1e-6))
        ok = np.abs(luma[rows, _clip(c + k + 1, 0, S - 1)] - luma[rows, _clip(c - k - 1, 0, S - 1)]) > 25
        if ok.sum() >= 3:
            ratios.append(_median(sharp[1][ok]) / max(_median(sharp[0][ok]), 1e-6))
    return bool(ratios) and max(ratios) > 1.25


def _luma_edges(luma: F64, prof: F64, r_pos: F64, f_pos: F64, s: F64,
                top: F64, bot: F64, use: np.ndarray) -> tuple[F64, F64]:
    """The top and bottom edges again, from brightness where it contrasts.

    A webcam's JPEG keeps brightness (luma) at full resolution but colour at
    half (4:2:0) and quantises it harder: the chroma signal's edges are
    blurred and shifted by its blocks. Where the band is clearly darker or
    brighter than the body beyond it, the luma profile's half-way crossing,
    searched near the chroma edge, places the edge better. Profiles where luma
    does not contrast, or disagrees with chroma by more than a pixel, keep the
    chroma edge (``top``, ``bot``). luma: (P, S) brightness along the same
    profiles as ``prof``.
    """
    rows = np.flatnonzero(use)
    if len(rows) == 0:
        return top, bot
    mid = _clip(np.round(0.5 * (r_pos[rows] + f_pos[rows])).astype(np.int64), 0, prof.shape[1] - 1)
    k = round(_LEVEL_PX / _SAMPLE_PX)
    before = _clip(np.floor(r_pos[rows]).astype(np.int64) - k - 1, 0, prof.shape[1] - 1)
    inside = luma[rows, mid]
    outside = luma[rows, before]
    sign = 1.0 if _median(inside - outside) >= 0 else -1.0
    lp = sign * luma[rows]  # the profiles in use only
    rr = np.arange(len(rows))[:, None]
    out_t, out_b = top.copy(), bot.copy()
    for pos, inward, target in ((r_pos, +1, out_t), (f_pos, -1, out_b)):
        at = (np.floor(pos[rows]) + (1 if inward > 0 else 0)).astype(np.int64)
        at = _clip(at, 0, prof.shape[1] - 1)
        lpos, lin, lout = _edge(lp, at, inward)
        # Both sides must be plateaus from the blurred step out to twice the
        # level's distance: a second step just beyond (a disc's rim or shaded
        # face, a shadow, a highlight) moves the half-way crossing.
        S = lp.shape[1]
        c = _clip(np.round(_nan_to_zero(lpos)).astype(np.int64), 0, S - 1)
        span = np.arange(k - 1, 2 * k + 2)
        outs = lp[rr, _clip(c[:, None] - inward * span[None, :], 0, S - 1)]
        ins = lp[rr, _clip(c[:, None] + inward * span[None, :], 0, S - 1)]
        contrast = lin - lout
        flat = ((outs.max(axis=1) - outs.min(axis=1) < 0.12 * contrast)
                & (ins.max(axis=1) - ins.min(axis=1) < 0.12 * contrast))
        # (Comparisons with NaN are quiet: no np.errstate needed.)
        ok = (np.isfinite(lpos) & (contrast > 25.0) & (np.abs(lpos - pos[rows]) * _SAMPLE_PX < 1.0)
              & flat)
        target[rows[ok]] = lpos[ok] * _SAMPLE_PX + s[0]
    return out_t, out_b


def _norm3(x: F64) -> F64:
    """Euclidean norm over the last axis (three colour channels)."""
    return np.sqrt(np.einsum("...c,...c->...", x, x))


# Sobel's 3x3 x and y derivatives (correlation kernels), per pixel: smooth (a
# bilinear profile's derivative has no sub-pixel peak).
_SOBEL_X = np.array([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]], np.float32) * np.float32(0.125)
_SOBEL_Y = np.ascontiguousarray(_SOBEL_X.T)


class _Rates:
    """How the colour changes along profiles that run along one line (a band's
    silhouettes' and the body's, along the band), per BGR channel, as a 3x3
    Sobel derivative gives it: in the frame's levels and in linear light, from
    the crop (uint8 BGR), differentiated only around the samples that need it (a
    few pixels at each end of a band, a small part of its crop), each pixel once."""

    def __init__(self, crop: np.ndarray, direction: F64) -> None:
        self.crop = crop
        self.u = direction
        # The Sobel derivative along the direction, in one 3x3 kernel.
        self.kernel = float(direction[0]) * _SOBEL_X + float(direction[1]) * _SOBEL_Y
        h, w = crop.shape[:2]
        self.levels = np.zeros((h, w, 3), np.float32)
        self.linear = np.zeros((h, w, 3), np.float32)
        self.done: list[tuple[int, int, int, int]] = []  # pixels (x0, y0, x1, y1) computed

    def _cover(self, pts: np.ndarray, grow: int) -> None:
        """Compute the derivatives where bilinear samples at ``pts`` (float32,
        (N, 2)) read them, and ``grow`` pixels around, unless already done."""
        h, w = self.crop.shape[:2]
        bx, by, bw, bh = cv2.boundingRect(pts)
        need = (max(0, bx), max(0, by), min(w, bx + bw + 1), min(h, by + bh + 1))
        if any(d[0] <= need[0] and d[1] <= need[1] and d[2] >= need[2] and d[3] >= need[3]
               for d in self.done):
            return
        # A pixel's margin for the 3x3 derivative; only the box's inside is kept (its
        # edge saw the box's border, not the crop's pixels beyond), where the crop's
        # own edge is not the box's.
        x0, y0 = min(max(0, need[0] - grow - 1), w - 3), min(max(0, need[1] - grow - 1), h - 3)
        x1, y1 = max(min(w, need[2] + grow + 1), x0 + 3), max(min(h, need[3] + grow + 1), y0 + 3)
        box = self.crop[y0:y1, x0:x1]
        a, b = int(x0 > 0), int(y0 > 0)
        c, e = (x1 - x0) - int(x1 < w), (y1 - y0) - int(y1 < h)
        self.levels[y0 + b:y0 + e, x0 + a:x0 + c] = cv2.filter2D(box, cv2.CV_32F, self.kernel)[b:e, a:c]
        self.linear[y0 + b:y0 + e, x0 + a:x0 + c] = cv2.filter2D(
            cv2.LUT(box, _SRGB_TO_LINEAR), -1, self.kernel)[b:e, a:c]
        self.done.append((x0 + a, y0 + b, x0 + c, y0 + e))

    def along(self, rel: F64, dr: F64, at: np.ndarray, lo: int, hi: int,
              groups: Sequence[np.ndarray], grow: int = 0) -> tuple[F64, F64]:
        """(P, S, 3) the derivative along each profile in the levels, and (P, S)
        its magnitude in linear light, from sample ``at + lo`` to ``at + hi`` of
        each (clipped to the profile), zero elsewhere. ``rel`` (P, S, 2): the
        profiles' samples in the crop, running along ``dr`` (P, 2), each +-the
        direction; ``groups``: the rows of the profiles that need it, in clusters
        (a band's two ends), each covered by its own box, ``grow`` pixels wider
        (for another call's samples nearby); zero on the others."""
        P, S = rel.shape[:2]
        levels, linear = np.zeros((P, S, 3)), np.zeros((P, S))
        groups = [g for g in groups if len(g)]
        if not groups:
            return levels, linear
        rows = np.concatenate(groups)
        gi = _clip(at[rows][:, None] + np.arange(lo, hi + 1)[None, :], 0, S - 1)
        pts = rel[rows[:, None], gi].astype(np.float32)
        start = 0
        for g in groups:
            self._cover(pts[start:start + len(g)].reshape(-1, 2), grow)
            start += len(g)
        sign = np.where(dr[rows] @ self.u >= 0.0, 1.0, -1.0)
        at_lv, at_li = _samples((self.levels, self.linear), pts)
        levels[rows[:, None], gi] = at_lv * sign[:, None, None]
        linear[rows[:, None], gi] = _norm3(at_li)
        return levels, linear


def _colour_steps(G: F64, at: np.ndarray, inward: int, reach: int, G_lin: F64 | None,
                  lin_reach: int = 2) -> F64:
    """Sub-pixel position of the innermost sharp change of colour on each profile,
    from ``inward`` samples inside sample ``at`` to ``reach`` samples beyond it.

    For silhouettes. An occlusion is the sharpest change of colour across a
    profile, of any channel, whatever the shading does: where a band's or the
    body's end is shaded, its colour fades toward the limb (from the light's
    terminator on), and the chroma's or brightness's steepest fall lies inside
    the limb, up to a few pixels, while the step onto the backdrop, brighter or
    darker, stays sharp. ``G`` (P, S) is the magnitude of the colour gradient
    along the profiles (BGR, from :meth:`_Rates.along`, which must cover the
    window and a sample either side of it); its innermost local
    peak of at least half the window's largest there is the step, placed by a
    parabola through its neighbours. A peak under 6 levels per pixel is noise.
    With ``G_lin``, the peak found in the sRGB levels is
    placed in linear light: G_lin, the same magnitude from the crop in linear
    light (over the window and two samples either side of it), has its own
    peak within ``lin_reach`` samples of the levels' (a blurred step between a
    bright and a dark surface is steepest in linear light at its middle, in the
    levels toward the dark side, by a few tenths of a pixel with a pixel of
    blur), and the parabola goes through that one. ``lin_reach`` 2 is a pixel;
    a webcam's JPEG takes 1, half a pixel: its blocky colour, in linear light,
    may peak at the next step beyond. Returns positions (samples; NaN where
    none).
    """
    P, S = G.shape
    win = _clip(at[:, None] + np.arange(-inward, reach + 1)[None, :], 1, S - 2)
    rows = np.arange(P)
    g, g_in, g_out = G[rows[:, None], win], G[rows[:, None], win - 1], G[rows[:, None], win + 1]
    peak = (g >= g_in) & (g > g_out) & (g >= 0.5 * g.max(axis=1, keepdims=True)) & (g > 6.0)
    c = win[rows, np.argmax(peak, axis=1)]
    a, b, e = G[rows, c - 1], G[rows, c], G[rows, c + 1]
    if G_lin is not None:
        near = _clip(c[:, None] + np.arange(-lin_reach, lin_reach + 1)[None, :], 1, S - 2)
        c_lin = near[rows, np.argmax(G_lin[rows[:, None], near], axis=1)]
        a_l, b_l, e_l = G_lin[rows, c_lin - 1], G_lin[rows, c_lin], G_lin[rows, c_lin + 1]
        lin = (b_l >= a_l) & (b_l >= e_l) & (b_l > 0)
        c = np.where(lin, c_lin, c)
        a, b, e = np.where(lin, a_l, a), np.where(lin, b_l, b), np.where(lin, e_l, e)
    den = a - 2.0 * b + e
    off = np.where(den < 0, 0.5 * (a - e) / np.where(den < 0, den, -1.0), np.nan)
    return np.where(peak.any(axis=1) & (np.abs(off) <= 1.0), c + off, np.nan)


def _body_silhouettes(field: np.ndarray, origin: F64, centre0: F64,
                      long_dir: F64, across: F64, midline: object, length: float, thick: float,
                      band_level: float, crop_f: np.ndarray, rates: _Rates, lin_reach: int = 2
                      ) -> tuple[F64, np.ndarray, np.ndarray, F64]:
    """Points (K, 2) of the body's silhouettes just beyond the band's top and
    bottom edges, their kinds (BODY_TOP, BODY_BOTTOM), groups (two per kind:
    the band's two ends) and steps relative to their median.

    The pale body against the backdrop is the strongest edge near a band, in
    brightness, which a webcam's JPEG keeps sharp: where a band's own
    silhouettes are short and their colour edges blurred, the body's beside
    it pin the band's place across the image. Profiles along the band, a
    little beyond each edge, through both ends; a point is kept where the
    profile starts on the pale body (no band colour) and its colour steps to
    the backdrop's at its outermost sample that is not the backdrop's (lit
    or shaded, brighter or darker: the shading's terminator on the body lies
    further in; see :func:`_colour_steps`), by at least 10 levels and 40 % of
    the body's mean difference from the backdrop (a shaded body's
    silhouette, barely above a dark backdrop's noise, is left out), near the
    band's ends. ``crop_f``: the crop (float BGR); ``rates``: its colour's
    derivatives, the steps placed in linear light within ``lin_reach`` samples
    of the levels' (:func:`_colour_steps`).
    """
    mid = typing.cast("typing.Callable[[float], float]", midline)
    back = min(0.25 * length, 1.5 * thick + 3.0)
    sl = np.arange(-back, 3 * _LEVEL_PX + 6.0 + 1e-9, _SAMPLE_PX)
    gaps = 0.5 * thick + _linspace4(0.35 * thick + 1.5, 0.9 * thick + 2.0)
    starts = []
    for side in (-1.0, 1.0):  # BODY_TOP, BODY_BOTTOM
        for sign in (-1.0, 1.0):
            te = sign * 0.5 * length
            starts.append(centre0 + te * long_dir + (mid(te) + side * gaps)[:, None] * across)
    st0, dr, kind_all = np.vstack(starts), _BODY_SIGNS * long_dir, _BODY_KINDS
    spts = st0[:, None, :] + sl[None, :, None] * dr[:, None, :]
    h, w = field.shape[:2]
    rel = spts - origin
    inside_crop = ((rel[..., 0] >= 0) & (rel[..., 0] <= w - 1) & (rel[..., 1] >= 0)
                   & (rel[..., 1] <= h - 1)).all(axis=1)
    chroma, _ = _sample2(field, rel)
    bgr = _sample(crop_f, rel)  # (P, S, 3)
    k = round(_LEVEL_PX / _SAMPLE_PX)
    S = bgr.shape[1]
    j0 = round(back / _SAMPLE_PX)  # the sample at the band's end
    beyond = bgr[:, -k:].mean(axis=1)
    lit_step = _norm3(bgr[:, : max(2, j0 - 2 * k)].mean(axis=1) - beyond)
    # From the backdrop inward, the first sample whose colour is clearly not the
    # backdrop's: the body's outermost, lit or shaded, brighter or darker than the
    # backdrop (a shadow's edge on the body lies further in); then the sharpest
    # change of colour there.
    near = _norm3(bgr - beyond[:, None]) > np.maximum(10.0, 0.2 * lit_step)[:, None]
    idx = np.arange(S)[None, :]
    at = _clip(np.where(near & (idx > 2), idx, 0).max(axis=1), 1, S - 2)
    # (2 px wider: the band's silhouettes, measured next, read a little further out.)
    rate, rate_l = rates.along(rel, dr, at, -k - 3, k + 3,
                               [r[inside_crop[r] & (at[r] > 2)] for r in _BODY_END_ROWS], grow=3)
    pos = _colour_steps(_norm3(rate), at, k, k, rate_l, lin_reach)
    pi = _clip(np.round(_nan_to_zero(pos)).astype(np.int64), k, S - 1 - k)
    rr = np.arange(len(pos))
    inner = bgr[rr, pi - k]  # (P, 3) the colour 2 px inside the step
    contrast = _norm3(inner - bgr[rr, pi + k])
    pale = np.abs(chroma[:, : max(2, j0 - 2 * k)]).max(axis=1) < 0.35 * abs(band_level)
    # The step is the body's only where the body is what lies inside it: grey
    # (lit or shaded), not a coloured object standing just beyond the body's
    # silhouette (a cable or tape behind it), whose own outer edge would read
    # as the body's, several pixels out.
    # (A dark limb's few levels of noise and JPEG tint are no colour.)
    top_level = inner.max(axis=1)
    grey = (top_level - inner.min(axis=1)) < np.maximum(_MAX_GREY_SATURATION * top_level, _MIN_COLOUR_LEVELS)
    ok = (inside_crop & pale & grey & np.isfinite(pos) & (contrast > np.maximum(10.0, 0.4 * lit_step))
          & (np.abs(pos - j0) * _SAMPLE_PX < 0.15 * length + 3.0))
    dist = pos * _SAMPLE_PX + sl[0]
    pts = st0[ok] + dist[ok, None] * dr[ok]
    end = _BODY_ENDS
    step = contrast[ok]
    rel = step / max(_median(step), 1e-6) if ok.any() else np.zeros(0)
    return pts, kind_all[ok], (2 * kind_all + end)[ok].astype(np.int8), rel


# The body's silhouette profiles: four per (kind, end), kinds BODY_TOP then
# BODY_BOTTOM, each from the band's end toward -long_dir then +long_dir.
_BODY_KINDS = np.repeat(np.array([BODY_TOP, BODY_BOTTOM], np.int8), 8)
_BODY_ENDS = np.tile(np.repeat(np.array([0, 1], np.int8), 4), 2)
_BODY_SIGNS = np.tile(np.repeat([-1.0, 1.0], 4), 2)[:, None]
_BODY_END_ROWS = (np.flatnonzero(_BODY_ENDS == 0), np.flatnonzero(_BODY_ENDS == 1))
_ARANGE4 = np.arange(4.0)


def _linspace4(lo: float, hi: float) -> F64:
    """np.linspace(lo, hi, 4), computed as it computes it (its Python-level checks cost more)."""
    step = (hi - lo) / 3
    if step == 0:
        return np.linspace(lo, hi, 4)
    y = _ARANGE4 * step
    y += lo
    y[-1] = hi
    return y


def _runs(prof: F64, near: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per profile: first and last sample of the run above half-height that
    holds the profile's peak (its peak between samples ``near`` [lo, hi), where
    the band is: beyond its edges, clutter of a colour yet closer to the band's
    direction than the band's own, such as a cyan box behind a blue band, may
    peak higher); -1 where the run reaches the profile's end (the edge is not on
    the profile). Half-height is between the peak and the profile's lowest
    level; where that leaves the run open at an end, between the peak and the
    higher of the two sides' lowest levels: a backdrop of the opposite colour
    beyond one edge (a blue band on a red cloth) lies far below the body beyond
    the other, and puts the body above half-height."""
    S = prof.shape[1]
    lo, hi = (0, S) if near is None else (max(0, near[0]), min(S, near[1]))
    peak_i = lo + np.argmax(prof[:, lo:hi], axis=1)
    idx = np.arange(S)[None, :]
    first, last = _run_ends(prof, peak_i, prof.min(axis=1))
    open_ = (first < 0) | (last < 0)
    if open_.any():
        p, k = prof[open_], peak_i[open_, None]
        sides = np.maximum(np.where(idx <= k, p, np.inf).min(axis=1),
                           np.where(idx >= k, p, np.inf).min(axis=1))
        f2, l2 = _run_ends(p, peak_i[open_], sides)
        first[open_], last[open_] = f2, l2
    return first, last


def _run_ends(prof: F64, peak_i: np.ndarray, base: F64) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_runs` for given peaks (P,) and base levels (P,)."""
    P, S = prof.shape
    below = prof < (0.5 * (prof[np.arange(P), peak_i] + base))[:, None]
    # Below-half samples before the peak, scanned backwards from it: the first one.
    before = below & (np.arange(S)[None, :] < peak_i[:, None])
    after = below & (np.arange(S)[None, :] > peak_i[:, None])
    first = S - np.argmax(before[:, ::-1], axis=1)  # one past the last True before the peak
    last = np.argmax(after, axis=1) - 1
    first = np.where(before.any(axis=1), first, -1)
    last = np.where(after.any(axis=1), last, -1)
    return np.where(first <= 0, -1, first), np.where(last >= S - 1, -1, last)


class _Rejected(Exception):
    """A blob that is not a band; the message says why."""


def _measure(image: np.ndarray, cand: _Candidate, group: ColourGroup, settings: TrackerSettings,
             base_px: F64, camera: str, frame: dict[str, bool] | None = None) -> BandDetection:
    """Sub-pixel rectangle and edges of one candidate blob, or raise _Rejected.
    ``frame`` keeps what holds for the whole image between its blobs (whether
    its colour is blurrier than its brightness)."""
    h_img, w_img = image.shape[:2]
    bx0, by0, bx1, by1 = cand.box
    st = cand.step
    if bx0 <= st - 1 or by0 <= st - 1 or bx1 >= w_img - st or by1 >= h_img - st:
        raise _Rejected("band cut by the image border")
    centre0, long_dir, length, thick = _blob_rect(cand)
    if length < 4.0 or thick < 2.0:
        raise _Rejected("blob too small to be a band")
    across = np.array([-long_dir[1], long_dir[0]])
    if np.isfinite(base_px).all() and np.dot(across, centre0 - base_px) < 0:
        across = -across
    long_dir = np.array([across[1], -across[0]])  # keep (long, across) right-handed
    # Room for the band's profiles, and for the body's silhouettes beyond it.
    reach = (1.5 if settings.body_silhouettes else 0.5) * thick + 3 * _LEVEL_PX + 4.0
    half = 0.5 * length + 3 * _LEVEL_PX + 8.0
    ext = np.abs(long_dir) * half + np.abs(across) * reach + 2.0
    cx0, cy0 = int(max(0, math.floor(centre0[0] - ext[0]))), int(max(0, math.floor(centre0[1] - ext[1])))
    cx1 = int(min(w_img, math.ceil(centre0[0] + ext[0]) + 1))
    cy1 = int(min(h_img, math.ceil(centre0[1] + ext[1]) + 1))
    crop = image[cy0:cy1, cx0:cx1]
    crop_f = crop.astype(np.float32)
    chroma_m = group.chroma_bgr.reshape(1, 3).astype(np.float32)
    signal = cv2.transform(crop_f, chroma_m)
    origin = np.array([cx0, cy0], dtype=np.float64)
    # Everything the profiles across the band read: the chroma signal and
    # brightness, sampled together.
    luma = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY).astype(np.float32)
    field = cv2.merge([signal, luma])

    # Profiles across the band: its top and bottom edges.
    step = settings.profile_step_px
    n_prof = max(5, int(0.86 * length / step))
    t = (np.arange(n_prof) - (n_prof - 1) / 2) * (0.86 * length / max(n_prof - 1, 1))
    s = np.arange(-reach, reach + 1e-9, _SAMPLE_PX)
    line = centre0 + t[:, None] * long_dir  # (P, 2) the profiles' points on the centre line
    grid = (line[0] + s[0] * across - origin, line[1] - line[0], _SAMPLE_PX * across, (n_prof, len(s)))
    sampled = _sample_grid(field, grid)
    prof, across_luma = np.ascontiguousarray(sampled[..., 0]), np.ascontiguousarray(sampled[..., 1])
    mid = round(reach / _SAMPLE_PX)  # the sample on the blob's centre line
    half = max(2, round(0.5 * thick / _SAMPLE_PX))
    first, last = _runs(prof, (mid - half, mid + half + 1))
    valid = (first > 0) & (last > 0)
    if valid.sum() < 3:
        raise _Rejected("no band edges across the blob")
    r_pos, r_in, r_out = _edge(prof, np.maximum(first, 0), +1)
    f_pos, f_in, f_out = _edge(prof, np.maximum(last, 0), -1)
    top = r_pos * _SAMPLE_PX + s[0]  # offsets from the centre line, px
    bot = f_pos * _SAMPLE_PX + s[0]
    thick_k = bot - top
    valid &= np.isfinite(thick_k) & (r_in - r_out > 0.25 * np.abs(r_in)) & (
        f_in - f_out > 0.25 * np.abs(f_in))
    if valid.sum() < 3:
        raise _Rejected("no band edges across the blob")
    med = _median(thick_k[valid])
    even = valid & (np.abs(thick_k - med) <= 0.2 * med + 1.0)
    if even.sum() < 0.5 * n_prof:
        raise _Rejected("not band-shaped: uneven thickness")
    if med > settings.max_thickness_ratio * group.thickness_ratio * length + 2.0:
        raise _Rejected(f"not band-shaped: {med:.0f} px thick for {length:.0f} px long")
    # A JPEG frame (its 8x8 blocks show) is measured as one whatever its chroma
    # sampling: 4:2:2, some UVC webcams' MJPEG, keeps the colour at full resolution
    # down the columns, across a band's top and bottom edges, where the test below
    # looks, and passed for lossless in 72 % of the simulator's frames encoded so.
    # Measured as JPEG, those frames give 0.118 mm and 0.232 deg at 1280x720, against
    # 0.126 mm and 0.269 deg (scratch runs of 30 scenes); 4:2:0 frames and Mitsuba's
    # hardly change (those the test missed: 13 % of the simulator's).
    jpeg = frame is None or frame["jpeg"]  # (told nothing of the frame: taken for a JPEG)
    if frame is not None and "blurred" in frame:
        blurred = frame["blurred"]
    else:
        blurred = settings.luma_edges and (jpeg or _colour_blurred(across_luma, prof, r_pos, f_pos, even))
        if frame is not None:
            frame["blurred"] = blurred
    # The edge points the fit gets; the band's shape and rectangle keep the
    # colour edges, which follow the band whatever its brightness does.
    # A lossless frame's edges are placed in linear light, where the optics and
    # the pixels mixed it (an edge between a dark band and the pale body is
    # half-way at its middle in linear light, in the sRGB levels a few tenths
    # of a pixel into the band): the chroma signal's half-way crossing near the
    # levels', and the silhouettes' steps (:func:`_colour_steps`). A webcam's
    # JPEG blurs the colour in the levels (4:2:0), after the optics: there the
    # edges across the band stay in the levels, which keeps them consistent
    # with each other (their common shift is the band's radius and width,
    # fitted; measured on both benchmark sources, linear light there gave no
    # better positions and worse axes). The silhouettes are placed in linear
    # light in both (see below).
    top_l, bot_l = top, bot
    if not blurred:
        prof_l = _sample_grid(cv2.transform(cv2.LUT(crop, _SRGB_TO_LINEAR), chroma_m), grid)
        top_l = _edge(prof_l, np.maximum(first, 0), +1)[0] * _SAMPLE_PX + s[0]
        bot_l = _edge(prof_l, np.maximum(last, 0), -1)[0] * _SAMPLE_PX + s[0]
        # (NaN compares False: the levels' crossing stays.)
        top_l = np.where(np.abs(top_l - top) < 2.0, top_l, top)
        bot_l = np.where(np.abs(bot_l - bot) < 2.0, bot_l, bot)
    top_fit, bot_fit = (_luma_edges(across_luma, prof, r_pos, f_pos, s, top_l, bot_l, even)
                        if blurred else (top_l, bot_l))
    # A band's edges are smooth curves (arcs of ellipses); a blob of noise is ragged.
    def raggedness(a: F64, b: F64) -> float:
        return max(_median(np.abs(_diff2(a[even]))), _median(np.abs(_diff2(b[even]))))

    # (A webcam's blocky colour edges are ragged where its brightness edges are not.)
    ragged = min(raggedness(top, bot), raggedness(top_fit, bot_fit)) if even.sum() >= 5 else math.inf
    if ragged > 0.6 * step:
        raise _Rejected("not band-shaped: ragged edges")
    # A band lies on the pale body: beyond its top edge and beyond its bottom edge
    # the image is bright. Black there means the image is cut (truncated, blanked).
    d = 2.0 * _LEVEL_PX + 1.0
    few = np.flatnonzero(even)[:: max(1, int(even.sum()) // 8)]
    beyond = np.vstack([line[few] + (top[few] - d)[:, None] * across,
                        line[few] + (bot[few] + d)[:, None] * across]) - origin
    level = _sample(crop, beyond).max(axis=1)
    if min(_median(level[: len(few)]), _median(level[len(few):])) < settings.min_value * 255:
        raise _Rejected("band cut off: nothing bright beyond its edges")

    # A band, by its shape: the colour and its gradient, all three channels, and
    # in a lossless frame the same in linear light, where the silhouettes are.
    # The chroma signal's and brightness's gradients are the colour gradient's
    # projections (both are linear in the colour), taken at the samples that
    # need them.
    # The silhouettes, the band's and the body's, are placed in linear light in
    # every frame, a webcam's JPEG too: a band's or the body's end is brighter
    # than the backdrop on its lit side and darker on its shaded one, so in the
    # levels both lie toward the light (by 0.2-0.4 px in a JPEG frame, measured
    # on both benchmark sources), and the centre with them. In a JPEG frame the
    # linear step is looked for within half a pixel of the levels' (lin_reach).
    rates = _Rates(crop, long_dir)
    lin_reach = 1 if blurred else 2

    # The band's midline (across offset as a function of t), to find its ends.
    tg = t[even] / length
    V = np.column_stack([tg * tg, tg, np.ones_like(tg)])
    coef = np.linalg.solve(V.T @ V + 1e-9 * np.eye(3), V.T @ (0.5 * (top + bot)[even]))

    def midline(tt: float) -> float:
        x = tt / length
        return float(coef[0] * x * x + coef[1] * x + coef[2])

    # Profiles along the band through both ends: the silhouettes. Seen far from
    # edge-on, a band is a crescent whose ends are slivers with no silhouette to
    # speak of; its arcs then pin it down alone.
    sagitta = 0.25 * abs(float(coef[0]))
    n_side = 0 if sagitta > 0.5 * med else max(3, int(0.6 * med / _SIDE_STEP_PX) + 1)
    offs = (np.arange(n_side) - (n_side - 1) / 2) * (0.6 * med / max(n_side - 1, 1))
    inside_ref = _median(np.concatenate([r_in[even], f_in[even]]))
    # (The body's first: its profiles' boxes take in the band's ends.)
    body_pts, body_kind, body_group, body_step = (
        _body_silhouettes(field, origin, centre0, long_dir, across, midline, length, med, inside_ref, crop_f,
                          rates, lin_reach)
        if settings.body_silhouettes
        else (np.zeros((0, 2)), np.zeros(0, np.int8), np.zeros(0, np.int8), np.zeros(0)))
    side_pts = np.zeros((0, 2))
    side_step = np.zeros(0)
    end_t = np.zeros(0)
    good = np.zeros(0, dtype=bool)
    if n_side:
        back = min(0.25 * length, 1.5 * med + 3.0)
        sl = np.arange(-back, 3 * _LEVEL_PX + 4.0 + 1e-9, _SAMPLE_PX)
        starts, t_end = [], []
        for sign in (-1.0, 1.0):
            te = sign * 0.5 * length
            starts.append(centre0 + te * long_dir + (midline(te) + offs)[:, None] * across)
            t_end.append(np.full(n_side, te))
        st0 = np.vstack(starts)
        dr = np.repeat([-1.0, 1.0], n_side)[:, None] * long_dir
        spts = st0[:, None, :] + sl[None, :, None] * dr[:, None, :]
        srel = spts - origin
        sprof, sluma = _sample2(field, srel)
        # The outermost band sample of each profile: the last of the band's colour.
        # Colour over brightness keeps a band's shaded end (its limb turning from
        # the light, a shadow across it) as much the band's as its lit middle,
        # where the colour's own level would stop at the shadow's edge.
        sat = sprof / np.maximum(sluma, 8.0)
        sat_band = _median((prof / np.maximum(across_luma, 8.0))[even, prof.shape[1] // 2])
        above = (sat >= 0.5 * sat_band) & (sprof >= 0.1 * inside_ref)
        idx = np.arange(sprof.shape[1])[None, :]
        lastin = np.where(above, idx, -1).max(axis=1)
        S_side = sprof.shape[1]
        okp = (lastin > int(_LEVEL_PX / _SAMPLE_PX) + 1) & (lastin < S_side - 1)
        # The colour's rate along each profile (P, S, 3), where the searches
        # below read it: from k + 2 samples inside the outermost band sample
        # (the steepest fall's window and its neighbour) to 2 k + 3 beyond
        # (the colour step's window, the pixel around it where linear light
        # places it, and a neighbour).
        k_lv = round(_LEVEL_PX / _SAMPLE_PX)
        ends = [np.flatnonzero(okp[:n_side]), n_side + np.flatnonzero(okp[n_side:])]
        sdir, sdir_l = rates.along(srel, dr, np.maximum(lastin, 0), -k_lv - 2, 2 * k_lv + 3, ends)
        sgrad = sdir @ group.chroma_bgr
        fp, fin, fout = _edge_peak(sgrad, sprof, np.maximum(lastin, 0))
        # Where the band's end is dark (shaded), its colour's steepest step is the
        # shadow's edge, not the band's: there the colour-over-brightness crossing
        # places it (weighed by its small step, see edge_step below).
        rows_s = np.arange(len(lastin))
        li = _clip(lastin, 0, S_side - 2)
        dark = sprof[rows_s, _clip(li - 2, 0, S_side - 1)] < 0.5 * inside_ref
        a, b = sat[rows_s, li], sat[rows_s, li + 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            cross = li + _clip((a - 0.5 * sat_band) / (a - b), 0.0, 1.0)
        fp = np.where(dark, cross, fp)
        fin = np.where(dark, sprof[rows_s, _clip(li - 2, 0, S_side - 1)], fin)
        fout = np.where(dark, sprof[rows_s, _clip(li + 4, 0, S_side - 1)], fout)
        good = okp & np.isfinite(fp) & (dark | (fin > 0.5 * inside_ref)) & (fin - fout > 0.3 * fin)
        # The band's end is where its colour changes most sharply, from half a
        # pixel inside the outermost band sample (further in, a glossy band's
        # highlight or its shading's terminator may change as sharply) to 2 px
        # beyond it (a shaded end's faded colour still is the band's): the
        # chroma's steepest fall or crossing above stands where no such step is
        # found. A shaded end with one is kept.
        at_step = _colour_steps(_norm3(sdir), np.maximum(lastin, 0), 1, 2 * k_lv, sdir_l, lin_reach)
        stepped = np.isfinite(at_step)
        fp = np.where(stepped, at_step, fp)
        good |= okp & stepped & dark
        dist = fp * _SAMPLE_PX + sl[0]
        side_pts = st0[good] + dist[good, None] * dr[good]
        side_step = (fin - fout)[good]
        te_all = np.concatenate(t_end)
        end_t = te_all + np.sign(te_all) * dist
    lo_sel, hi_sel = good[:n_side], good[n_side:]

    top_pts = line[even] + top_fit[even][:, None] * across
    bot_pts = line[even] + bot_fit[even][:, None] * across
    edge_pts = np.vstack([top_pts, bot_pts, side_pts, body_pts])
    edge_kind = np.concatenate([np.full(len(top_pts), TOP, np.int8),
                                np.full(len(bot_pts), BOTTOM, np.int8),
                                np.full(len(side_pts), SIDE, np.int8), body_kind])
    side_end = np.concatenate([np.zeros(int(lo_sel.sum()), np.int8), np.ones(int(hi_sel.sum()), np.int8)])
    # How sharply each point's edge steps, against the band's typical colour
    # step across its top and bottom edges: a silhouette fading into a dark
    # backdrop on the band's shaded side locates poorly, and the fit weighs
    # each point by the square of this (at most 1).
    band_step = _median(np.concatenate([(r_in - r_out)[even], (f_in - f_out)[even]]))
    edge_step = np.concatenate([(r_in - r_out)[even], (f_in - f_out)[even], side_step]) / max(band_step, 1e-6)
    edge_step = np.concatenate([edge_step, body_step])
    edge_group = np.concatenate([np.full(len(top_pts), 2 * TOP, np.int8),
                                 np.full(len(bot_pts), 2 * BOTTOM, np.int8),
                                 (2 * SIDE + side_end).astype(np.int8), body_group])

    # The rectangle: its ends at the silhouettes where measured; the silhouettes'
    # midpoints are the images of points beside the ring's centre whatever the
    # tilt (the midline's bulge between them is not).
    # A curved band: its midline is an arc of the ellipse that the ring's middle
    # circle projects to, centred near the ring's image. Nearly straight (seen
    # edge-on) the ellipse is ill-defined; its silhouettes then give the ends.
    ellipse = None if sagitta < 0.15 * med else _fit_ellipse(
        line[even] + (0.5 * (top_l + bot_l))[even][:, None] * across)
    # A slightly curved midline is a short arc of a large, ill-determined
    # ellipse: trust its axis only where it spans about what the blob does.
    if ellipse is not None and not 0.8 * length <= ellipse[2] <= 1.25 * length + 4.0:
        ellipse = None
    if ellipse is not None:
        centre, long_dir, length_px = ellipse
        if np.dot(np.array([-long_dir[1], long_dir[0]]), across) < 0:
            long_dir = -long_dir
        across = np.array([-long_dir[1], long_dir[0]])
    else:
        t_lo = float(np.mean(end_t[:n_side][lo_sel])) if lo_sel.any() else -0.5 * length
        t_hi = float(np.mean(end_t[n_side:][hi_sel])) if hi_sel.any() else 0.5 * length
        end_lo = centre0 + t_lo * long_dir + midline(t_lo) * across
        end_hi = centre0 + t_hi * long_dir + midline(t_hi) * across
        chord = end_hi - end_lo
        length_px = float(np.linalg.norm(chord))
        if length_px > 1e-6:
            long_dir = chord / length_px
            across = np.array([-long_dir[1], long_dir[0]])
        else:
            length_px = length
        centre = 0.5 * (end_lo + end_hi)
    hl, hw = 0.5 * length_px, 0.5 * med
    corners = np.array([centre - hl * long_dir - hw * across, centre + hl * long_dir - hw * across,
                        centre + hl * long_dir + hw * across, centre - hl * long_dir + hw * across])
    angle = math.degrees(math.atan2(across[0], across[1]))
    centroid, area = _polygon_centroid(np.vstack([top_pts, bot_pts[::-1]]))
    return BandDetection("", camera, centre, across, length_px, med, angle, corners,
                         area, centroid, edge_pts, edge_kind, edge_group,
                         np.clip(edge_step, 0.0, 1.0).astype(np.float32), jpeg=jpeg,
                         blob_length_px=length)


def _fit_ellipse(pts: F64) -> tuple[F64, F64, float] | None:
    """Centre, unit major-axis direction and major-axis length of the ellipse
    through points (K, 2) (algebraic least squares); None when they do not
    make a well-defined ellipse."""
    if len(pts) < 6:
        return None
    mean = pts.mean(axis=0)
    scale = float(np.abs(pts - mean).max()) or 1.0
    x, y = ((pts - mean) / scale).T
    D = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    a, b, c, d, e, f = (float(v) for v in np.linalg.eigh(D.T @ D)[1][:, 0])
    det = 4.0 * a * c - b * b
    if det <= 1e-9 * max(a * a + c * c, 1e-300):
        return None
    x0, y0 = (b * e - 2.0 * c * d) / det, (b * d - 2.0 * a * e) / det
    # At the centre the conic is a x^2 + b x y + c y^2 = k; its quadratic form's
    # eigenvalues are the curvatures of the two axes.
    k = -(a * x0 * x0 + b * x0 * y0 + c * y0 * y0 + d * x0 + e * y0 + f)
    mean_ac, half_diff = 0.5 * (a + c), math.hypot(0.5 * (a - c), 0.5 * b)
    vals = (mean_ac - half_diff, mean_ac + half_diff)
    if k == 0 or not (vals[0] / k > 0 and vals[1] / k > 0):
        return None
    lam = vals[0] if vals[0] / k < vals[1] / k else vals[1]  # the major axis: least curved
    # The eigenvector of [[a, b/2], [b/2, c]] for lam.
    vec = np.array([b / 2, lam - a]) if abs(lam - a) + abs(b) > 1e-12 else np.array([1.0, 0.0])
    if abs(lam - a) < abs(lam - c):
        vec = np.array([lam - c, b / 2])
    semi = math.sqrt(k / lam) * scale
    return mean + scale * np.array([x0, y0]), vec / np.linalg.norm(vec), 2.0 * semi


def _diff2(x: F64) -> F64:
    """np.diff(x, 2) of a 1-D array (the same differences, without its checks)."""
    d = x[1:] - x[:-1]
    return d[1:] - d[:-1]


def _median(x: F64) -> float:
    """Median of a non-empty 1-D array (np.median's checks cost more than the work here)."""
    n = len(x)
    part = np.partition(x, [(n - 1) // 2, n // 2])
    return 0.5 * float(part[(n - 1) // 2] + part[n // 2])


def _polygon_centroid(poly: F64) -> tuple[F64, float]:
    """Centroid and area of a simple polygon (K, 2)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.concatenate([x[1:], x[:1]]), np.concatenate([y[1:], y[:1]])
    cross = x * yn - xn * y
    a = 0.5 * cross.sum()
    if abs(a) < 1e-9:
        return poly.mean(axis=0), 0.0
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * a), abs(a)


# -- one view -------------------------------------------------------------------

def detect_view(image: np.ndarray, camera: Camera, groups: Sequence[ColourGroup],
                settings: TrackerSettings, *, rois: Mapping[int, tuple[int, int, int, int]] | None = None,
                regions: Mapping[int, Reach] | None = None,
                on_body: frozenset[int] = frozenset(), strips: frozenset[int] = frozenset(),
                jpeg: bool | None = None) -> ViewDetections:
    """Every band-shaped blob of each colour group in one BGR uint8 image:
    candidates, not yet markers (which is which is for the views together to
    say, :mod:`~ruanvision.tracking.associate`).

    rois: optional full-resolution search boxes [x0, y0, x1, y1) per group
    index (predicted from the previous frame); a group with fewer candidates
    in its box than markers, or one cut by the box, is searched again in the
    whole frame. regions: optional per group where its markers can be and how
    big they look there (the image of their reach, :func:`~.model.reach_regions`):
    blobs whose centre is outside, or too big or too small to be a band there,
    are not measured (clutter of a ring's colour makes many such blobs).
    on_body: groups whose candidates are looked for on the body too, however
    many the frame gave (the band cut out of a blob it makes with clutter of
    its colour behind it: for when the views did not agree on the others);
    where that cuts out nothing new, the blobs of their colour opened at their
    necks (clutter that only touches the band).
    strips: groups (of ``on_body``) whose blobs are also cut between the body's
    silhouettes (a band in front of clutter of its colour, :func:`_strips`), the
    pieces added to what the other attempts gave: for when those did not let the
    views agree either.
    jpeg: whether the image is a JPEG frame (the bands say so, for their
    uncertainty), else measured from it (:func:`jpeg_blocks`).
    """
    check_image(image, camera)
    base_px = camera.project(np.zeros((1, 3)))[0]
    # What the whole image says of its compression, and one band of its colour's.
    frame: dict[str, bool] = {"jpeg": jpeg_blocks(image) > JPEG_BLOCK_RATIO if jpeg is None else jpeg}
    cands_out: list[tuple[BandDetection, ...]] = []
    reasons: list[str] = []
    full: _Colours | None = None
    step = settings.search_step_px
    h_img, w_img = image.shape[:2]
    for gi, group in enumerate(groups):
        region = None if regions is None else regions.get(gi)
        attempts: list[tuple[int, int, int, int] | str] = []
        if rois is not None and gi in rois:
            attempts.append(rois[gi])
        attempts.append("full")
        if region is not None:
            attempts.append("on the body")
            if gi in on_body:
                attempts += ["opened", "strips"] if gi in strips else ["opened"]
        found: list[BandDetection] = []
        rejected: list[str] = []
        n_pixels = 0
        kept: list[BandDetection] = []  # what the whole frame gave, kept for the next attempt
        full_rejected: list[str] = []
        for roi in attempts:
            # Where the blobs were found, for joining a band split by a highlight.
            split_in: tuple[_Colours, tuple[int, int]] | None = None
            if isinstance(roi, str):
                if full is None:
                    small = image if step == 1 else cv2.resize(
                        image, (w_img // step, h_img // step), interpolation=cv2.INTER_NEAREST)
                    full = _Colours(small, settings)
                mask = full.mask(group)
                if roi == "opened" and region is not None:
                    # Cut out along the body gave nothing new: every blob opened.
                    cands = _pieces(mask, region, group, step, settings)
                elif roi == "strips" and region is not None:
                    # Nor did opening: the blobs cut between the body's silhouettes.
                    cands = _strips(mask, full, region, group, step, settings)
                elif roi == "on the body" and region is not None:
                    # A band touching clutter of its colour makes one blob with it;
                    # the band is the part of it with the pale body either side.
                    band_px = _band_thickness_px(region, group, step)
                    cands, n_pixels = _blobs(cv2.bitwise_and(mask, full.around_body(band_px)), step,
                                             (0, 0), settings.min_area_px)
                    # Against an unsaturated backdrop the blob runs on along the clutter:
                    # cut each out again where the body is the brighter.
                    more: list[_Candidate] = []
                    for c in cands[: len(group.markers) + settings.max_extra_blobs]:
                        m = round(2 * band_px) + 2
                        bx0, by0 = max(0, c.box[0] // step - m), max(0, c.box[1] // step - m)
                        bx1 = min(mask.shape[1], c.box[2] // step + m + 1)
                        by1 = min(mask.shape[0], c.box[3] // step + m + 1)
                        bright = full.around_bright_body((bx0, by0, bx1, by1), band_px)
                        if bright is not None:
                            more += _blobs(cv2.bitwise_and(mask[by0:by1, bx0:bx1], bright), step,
                                           (bx0 * step, by0 * step), settings.min_area_px)[0]
                    boxes = {c.box for c in cands}  # the same blob both ways: once
                    cands = sorted(cands + [c for c in more if c.box not in boxes], key=lambda c: -c.area_px)
                else:
                    cands, n_pixels = _blobs(mask, step, (0, 0), settings.min_area_px)
                    split_in = (full, (0, 0))
            else:
                x0, y0, x1, y1 = roi
                in_roi = _Colours(image[y0:y1, x0:x1], settings)
                cands, n_pixels = _blobs(in_roi.mask(group), 1, (x0, y0), settings.min_area_px)
                split_in = (in_roi, (x0, y0))
                # A blob on the box's edge may be a band cut by the box: search the frame.
                if any((c.box[0] <= x0 and x0 > 0) or (c.box[1] <= y0 and y0 > 0)
                       or (c.box[2] >= x1 - 1 and x1 < w_img) or (c.box[3] >= y1 - 1 and y1 < h_img)
                       for c in cands[: len(group.markers)]):
                    continue
            found, rejected = [], []
            if region is not None:
                inside = [c for c in cands if _within(region.polygon_px, c)]
                if cands and not inside:
                    rejected.append("its colour only where the markers cannot be")
                if split_in is not None:
                    inside = _join_split_bands(inside, *split_in, region)
                sized = [c for c in inside if _band_sized(region, c)]
                if inside and not sized:
                    rejected.append("its colour only in blobs too big or too small to be a band")
                cands = sized
            # Clutter of the rings' colours makes more blobs than markers: measure
            # a few more, largest first.
            cut = roi in ("on the body", "opened", "strips")
            n_measured = (len(group.markers) + settings.max_extra_blobs) * (2 if cut else 1)
            for cand in cands[:n_measured]:
                try:
                    d = _measure(image, cand, group, settings, base_px, camera.name, frame)
                    found.append(_cut_out(d) if cut else d)
                except _Rejected as why:
                    rejected.append(str(why))
            if cut:
                # What the whole frame gave stays a candidate; a band cut out along the
                # body ends the search, else its blob is opened at its necks.
                merged = _drop_duplicates(found + kept)
                gained, found = len(merged) > len(kept), merged
                if gained and not (gi in strips and roi != "strips"):
                    break
                kept = merged
                continue
            found = _drop_duplicates(found)
            if len(found) >= len(group.markers) and not (roi == "full" and gi in on_body):
                break
            if roi == "full":
                kept, full_rejected = found, rejected
        if not found and full_rejected:
            rejected = full_rejected  # the whole frame's reasons say more than the body's
        cands_out.append(tuple(found))
        if found:
            reasons.append("")
        elif rejected:
            reasons.append(rejected[0] if len(set(rejected)) == 1 else (
                f"{rejected[0]} (and {len(rejected) - 1} other blob(s) rejected)"))
        elif n_pixels:
            reasons.append("no blob of its colour large enough")
        else:
            reasons.append("no pixels of its colour")
    if any(r and not r.startswith("band cut") for r in reasons):
        hint = _exposure_hint(image, step, settings)
        if hint:
            reasons = [r if not r or r.startswith("band cut") else f"{r}; {hint}" for r in reasons]
    return ViewDetections(camera.name, tuple(cands_out), tuple(reasons))


# A frame whose brightness steps across its 8x8 block boundaries by this much
# more than elsewhere is a JPEG. Measured (jpeg_blocks): webcam JPEG at quality
# 70-90 from the simulator and Mitsuba, 1.09-5.05; the same frames lossless,
# 0.94-1.04; quality 95, 1.10 and over, 96-98 down to 0.94. Nearer the lossless
# frames' than the JPEGs': a lossless frame taken for a JPEG only gets the more
# generous sigmas, and a JPEG under it is nearly lossless.
JPEG_BLOCK_RATIO = 1.06
_BLOCK_ROWS = 32  # every so many rows and columns of the image are read


def jpeg_blocks(image: np.ndarray) -> float:
    """How much more a BGR uint8 image's brightness steps across the boundaries of
    JPEG's 8x8 blocks than between its other pixels (mean absolute difference of
    neighbours, across rows and down columns): about 1 in a lossless frame, over
    1.09 in a webcam's JPEG (the blocks are quantised apart); infinite in a flat one.
    Reads every 32nd row and column only."""
    rows = cv2.cvtColor(np.ascontiguousarray(image[::_BLOCK_ROWS]), cv2.COLOR_BGR2GRAY)
    cols = cv2.cvtColor(np.ascontiguousarray(image[:, ::_BLOCK_ROWS]), cv2.COLOR_BGR2GRAY)
    dx = cv2.absdiff(rows[:, 1:], rows[:, :-1])  # dx[:, j]: between columns j and j + 1
    dy = cv2.absdiff(cols[1:], cols[:-1])
    on_x, on_y = dx[:, 7::8], dy[7::8]  # between pixels 8k - 1 and 8k
    across = int(on_x.sum(dtype=np.int64)) + int(on_y.sum(dtype=np.int64))
    n_across = on_x.size + on_y.size
    within = int(dx.sum(dtype=np.int64)) + int(dy.sum(dtype=np.int64)) - across
    n_within = dx.size + dy.size - n_across
    if within <= 0 or n_across == 0:
        return math.inf  # nothing to tell by: taken for a JPEG
    return (across / n_across) / (within / n_within)


def _blob_rect(cand: _Candidate) -> tuple[F64, F64, float, float]:
    """A blob's least-area rectangle: its centre, unit long direction, length and
    thickness (full-resolution pixels). The outline runs through the blob's outer
    pixels' centres (of the search resolution): the blob reaches about half a
    step further each way."""
    rect = cv2.minAreaRect(cand.points_px.astype(np.float32))
    box = cv2.boxPoints(rect).astype(np.float64)
    e1, e2 = box[1] - box[0], box[2] - box[1]
    if np.linalg.norm(e1) < np.linalg.norm(e2):
        e1, e2 = e2, e1
    long_dir = e1 / max(float(np.linalg.norm(e1)), 1e-9)
    return (np.asarray(rect[0], dtype=np.float64), long_dir, float(np.linalg.norm(e1)) + cand.step,
            float(np.linalg.norm(e2)) + cand.step)


def _join_split_bands(cands: list[_Candidate], colours: _Colours, offset: tuple[int, int],
                      reach: Reach) -> list[_Candidate]:
    """A glossy band's blob split in two by a highlight, joined again.

    Where a band mirrors a light its colour turns nearly white, with too
    little of its hue left to tell from a pale body, and the band's blob falls
    in two, each too short for the band (or the shorter one not measured at
    all). Two blobs are one band when the smaller lies on the larger's centre
    line (as far as a band's arc bends off it), about as thick as it is (no
    sliver a highlight has eaten into), end to end with it across a bright gap
    (HSV value from _HIGHLIGHT_VALUE: a highlight, not a shadow or the backdrop)
    of at most a fifth of the shortest band there, and the two together are no
    longer than the longest band there. colours: the (sub)image the blobs were
    found in (subsampled by the blobs' step), ``offset`` its origin
    (full-resolution pixels). Largest first, as :func:`_blobs` gives them; the
    largest eight are paired (the markers and a few more are measured)."""
    if len(cands) < 2:
        return cands
    cands = list(cands)
    value = colours.value
    gap_max = 0.2 * reach.min_length_px
    joined = False
    i = 0
    while i < min(len(cands), 8):
        big = cands[i]
        step = big.step
        c, d, _, thick = _blob_rect(big)
        n = np.array([-d[1], d[0]])
        a = (big.points_px - c) @ d
        for j in range(i + 1, min(len(cands), 8)):
            small = cands[j]
            rel = small.points_px - c
            across, along = rel @ n, rel @ d
            # (A band's image is an arc: away from the larger piece its centre line
            # bends off, and the smaller piece lies across it at an angle.)
            off = abs(float(np.mean(across))) - 0.3 * abs(float(np.mean(along)))
            small_thick = _blob_rect(small)[3]
            if not (off <= 0.35 * thick and 0.5 * thick <= small_thick <= 1.4 * thick):
                continue
            if along.min() > a.max():
                g0, g1 = float(a.max()), float(along.min())
            elif along.max() < a.min():
                g0, g1 = float(along.max()), float(a.min())
            else:
                continue
            total = max(float(a.max()), float(along.max())) - min(float(a.min()), float(along.min())) + step
            if g1 - g0 > gap_max or total > 1.15 * reach.max_length_px + 4:
                continue
            # The gap's brightness along the centre line, in the (sub)image.
            t = np.linspace(g0, g1, max(3, int((g1 - g0) / step) + 2))[1:-1]
            pts = (c + t[:, None] * d - np.asarray(offset, dtype=np.float64)) / step
            ij = np.round(pts).astype(np.int64)
            inside = ((ij[:, 0] >= 0) & (ij[:, 0] < value.shape[1]) & (ij[:, 1] >= 0)
                      & (ij[:, 1] < value.shape[0]))
            if not inside.all() or float(np.median(value[ij[:, 1], ij[:, 0]])) < _HIGHLIGHT_VALUE:
                continue
            x0 = min(big.box[0], small.box[0])
            y0 = min(big.box[1], small.box[1])
            x1 = max(big.box[2], small.box[2])
            y1 = max(big.box[3], small.box[3])
            cands[i] = _Candidate(np.vstack([big.points_px, small.points_px]), (x0, y0, x1, y1),
                                  big.area_px + small.area_px, big.step)
            del cands[j]
            joined = True
            break
        else:
            i += 1
    if joined:
        cands.sort(key=lambda cand: -cand.area_px)
    return cands


def _band_sized(reach: Reach, cand: _Candidate) -> bool:
    """Whether a blob's box could hold a band: its longer side at most the
    longest band there (a box side is at least a band's length over sqrt(2)),
    its diagonal at least about the shortest one's length."""
    x0, y0, x1, y1 = cand.box
    w, h = x1 - x0 + 1, y1 - y0 + 1
    return max(w, h) <= 1.3 * reach.max_length_px + 4 and math.hypot(w, h) >= 0.6 * reach.min_length_px


def _band_thickness_px(region: Reach, group: ColourGroup, step: int) -> float:
    """A band's largest thickness where ``region`` is, in a mask subsampled by ``step``."""
    return region.max_length_px * group.thickness_ratio / step


def _pieces(mask: np.ndarray, region: Reach, group: ColourGroup, step: int,
            settings: TrackerSettings) -> list[_Candidate]:
    """Clutter of a band's colour that meets it only at a neck (a cable, a wire, a
    disc's rim just touching it) makes one blob with it whatever the body's shade:
    opened with a disc of under half the band's thickness, the blob comes apart
    there. The pieces that came off a blob (under ``_PIECE_OF_BLOB`` of its area),
    in ``region``, largest first."""
    k_open = max(3, 2 * round(0.2 * _band_thickness_px(region, group, step)) + 1)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k_open, k_open))
    opened = cv2.morphologyEx(mask, cv2.MORPH_OPEN, disc)
    n, piece_of, piece_stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    if n <= 1:
        return []
    _, blob_of, blob_stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    _, first = np.unique(piece_of, return_index=True)  # a pixel of each piece (0: the background)
    blob = blob_of.reshape(-1)[first]
    area = cv2.CC_STAT_AREA
    keep = [k for k in range(1, n) if piece_stats[k, area] < _PIECE_OF_BLOB * blob_stats[blob[k], area]]
    if not keep:
        return []
    pieces = _blobs(np.isin(piece_of, keep).astype(np.uint8) * 255, step, (0, 0), settings.min_area_px)[0]
    return [c for c in pieces if _within(region.polygon_px, c)]


def _strips(mask: np.ndarray, colours: _Colours, region: Reach, group: ColourGroup, step: int,
            settings: TrackerSettings) -> list[_Candidate]:
    """A band in front of clutter of its colour (a disc or a card behind the robot's
    tip) makes one blob with it, and nothing in the blob's outline, opened or not,
    says where the band ends: the body's silhouettes do. Per blob of the colour (the
    largest few): the body's pieces touching it (pale, or, against a backdrop as
    pale, brighter than it: :meth:`_Colours.body_near`), the largest first, each
    taken for the body if its end is a band's length wide in ``region``
    (:func:`_strip_of`); the blob's pixels between its silhouettes, out to 1.3 band
    thicknesses beyond its end, are the band. Those in ``region`` and band-sized,
    largest first."""
    longest, shortest = region.max_length_px / step, region.min_length_px / step
    thick = _band_thickness_px(region, group, step)
    n, label, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return []
    h_img, w_img = mask.shape
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA])[: len(group.markers) + settings.max_extra_blobs] + 1
    margin = round(1.5 * longest) + 2
    out: list[_Candidate] = []
    for k in order:
        x, y, w, h = (int(v) for v in stats[k, :4])
        if stats[k, cv2.CC_STAT_AREA] * step * step < settings.min_area_px:
            break
        x0, y0 = max(0, x - margin), max(0, y - margin)
        x1, y1 = min(w_img, x + w + margin), min(h_img, y + h + margin)
        blob = (label[y0:y1, x0:x1] == k).astype(np.uint8)
        dist = cv2.distanceTransform(1 - blob, cv2.DIST_L2, 3)  # from the blob, outside it
        touch = dist <= 3.0
        piece = None
        for body in colours.body_near((x0, y0, x1, y1)):
            body &= blob == 0
            _, parts, pstats, _ = cv2.connectedComponentsWithStats(body.astype(np.uint8), connectivity=8)
            ids = np.unique(parts[touch & body])
            ids = ids[ids > 0]
            for j in ids[np.argsort(-pstats[ids, cv2.CC_STAT_AREA])]:
                piece = _strip_of(parts == j, blob, dist, longest, shortest, thick)
                if piece is not None:
                    break
            if piece is not None:
                break
        if piece is None:
            continue
        cands = _blobs(piece, step, (x0 * step, y0 * step), settings.min_area_px)[0][:1]
        out += [c for c in cands if _within(region.polygon_px, c) and _band_sized(region, c)]
    out.sort(key=lambda c: -c.area_px)
    return out


def _strip_of(stub: np.ndarray, blob: np.ndarray, dist: np.ndarray, longest: float, shortest: float,
              thick: float) -> np.ndarray | None:
    """The part of ``blob`` (uint8 0/1) a band would be if ``stub`` (bool, the
    same window) is the body beside it: the stub within 1.5 body widths of the
    blob (``dist``: each pixel's distance from the blob), its principal axis for
    the body's direction, its end's width for the body's (between ``shortest``
    and ``longest``, a band's lengths here, or None), and per column across it
    (1 px bins) where it ends; the blob's pixels between the silhouettes from
    there out to 1.3 ``thick`` (uint8 0/255), or None."""
    ys, xs = np.nonzero(stub & (dist <= 1.5 * longest))
    if len(xs) < 0.5 * shortest * shortest:
        return None
    pts = np.column_stack([xs, ys]).astype(np.float64)
    c0 = pts.mean(axis=0)
    along = np.linalg.eigh(np.cov((pts - c0).T))[1][:, 1]
    by, bx = np.nonzero(blob)
    bpts = np.column_stack([bx, by]).astype(np.float64) - c0
    if float(bpts.mean(axis=0) @ along) < 0:
        along = -along  # toward the blob
    across = np.array([-along[1], along[0]])
    s, t = (pts - c0) @ along, (pts - c0) @ across
    end = s >= np.percentile(s, 99) - 0.5 * shortest
    lo, hi = np.percentile(t[end], [1, 99])
    if not 0.8 * shortest <= hi - lo <= 1.2 * longest + 2:
        return None  # not the body's width: the backdrop, a disc's rim, the body cut
    first = math.floor(lo)
    end_s = np.full(math.ceil(hi) - first + 1, -np.inf)
    np.maximum.at(end_s, np.clip(np.round(t[end]).astype(np.int64) - first, 0, len(end_s) - 1), s[end])
    filled = np.isfinite(end_s)
    if filled.sum() < 0.5 * len(end_s):
        return None
    end_s = np.interp(np.arange(len(end_s)), np.flatnonzero(filled), end_s[filled])
    bs, bt = bpts @ along, bpts @ across
    rel = bs - end_s[np.clip(np.round(bt).astype(np.int64) - first, 0, len(end_s) - 1)]
    keep = (bt >= lo - 1.0) & (bt <= hi + 1.0) & (rel >= -1.0) & (rel <= 1.3 * thick + 1.0)
    if not keep.any():
        return None
    piece = np.zeros_like(blob)
    piece[by[keep], bx[keep]] = 255
    return piece


def _cut_out(d: BandDetection) -> BandDetection:
    """A band cut out of the blob it made with clutter of its colour behind it:
    its silhouettes lie against that clutter (no edge to see), so only its
    edges across the body and the body's silhouettes are kept."""
    keep = d.edge_kind != SIDE
    return dataclasses.replace(
        d, cut_out=True, edge_points_px=d.edge_points_px[keep], edge_kind=d.edge_kind[keep],
        edge_group=None if d.edge_group is None else d.edge_group[keep],
        edge_step=None if d.edge_step is None else d.edge_step[keep])


def _within(region: F64, cand: _Candidate) -> bool:
    """Whether a blob's centre is inside a region polygon, or within the blob's size of it."""
    x0, y0, x1, y1 = cand.box
    centre = (0.5 * (x0 + x1), 0.5 * (y0 + y1))
    d = cv2.pointPolygonTest(region.astype(np.float32).reshape(-1, 1, 2), centre, True)
    return bool(d >= -0.5 * max(x1 - x0, y1 - y0))


def _exposure_hint(image: np.ndarray, step: int, settings: TrackerSettings) -> str:
    """Why a whole image may hide its bands: too dark, or washed out ("" if neither)."""
    small = image[::4 * step, ::4 * step]
    brightest = small.max(axis=2)
    if int(brightest.max()) < 2.0 * settings.min_value * 255:
        return f"the image is nearly black (brightest {int(brightest.max())} of 255)"
    if float((brightest >= 250).mean()) > 0.5:
        return "the image is over-exposed (most of it at full white)"
    return ""


def _drop_duplicates(found: list[BandDetection]) -> list[BandDetection]:
    """The same band measured twice (by the whole frame and on the body) counts once.
    A band cut out of a blob it made with clutter is not the same as that blob when
    their lengths differ: which of them is the band's size is for the views
    together to say."""
    out: list[BandDetection] = []
    for d in sorted(found, key=lambda d: -d.area_px):
        if all(np.linalg.norm(d.centre_px - o.centre_px) > 0.5 * max(o.width_px, 1.0)
               or abs(d.length_px - o.length_px) > 0.15 * o.length_px for o in out):
            out.append(d)
    return out


def check_image(image: object, camera: Camera) -> None:
    """Raise TrackingError unless ``image`` is an (H, W, 3) uint8 image of the camera's size."""
    if not isinstance(image, np.ndarray):
        raise TrackingError(f"camera {camera.name}: expected an image array, got {type(image).__name__}")
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise TrackingError(
            f"camera {camera.name}: expected a BGR uint8 colour image (H, W, 3), got "
            f"{image.dtype} {image.shape}")
    w, h = camera.size_px
    if image.shape[:2] != (h, w):
        raise TrackingError(
            f"camera {camera.name}: image is {image.shape[1]}x{image.shape[0]}, "
            f"the rig says {w}x{h}")
