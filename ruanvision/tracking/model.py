"""The ring band as a 3-D object, and what a camera sees of it.

A band is a slice of the body's tube: radius ``radius_mm`` (the body's, and
the ring's thickness if it stands proud), centre ``c`` (the
backbone point at the band's centre, world mm), axis ``u`` (unit, away from
the base) and half-width ``h`` along the backbone. Its two edges are circles of
radius ``radius_mm`` centred on the backbone ``h`` before and after ``c`` (the
*top* edge toward the base, the *bottom* edge away from it), each normal to
the backbone there: on a bent segment the two are tilted against each other,
which the fit (:mod:`~ruanvision.tracking.fuse`) models with a local bend; the
helpers here draw the straight slice.

From a camera only the near half of the slice is visible: the surface whose
outward normal faces the camera. Its image is bounded by the near arcs of the
two edge circles and by the two silhouette generators (the lines of the
cylinder where the viewing rays graze it). That is why a band's image centroid
is not the image of ``c`` once the band tilts toward or away from a camera.

The joint discs (PLA, a little wider than the body) sit next to some bands; a
disc's face toward the band is a circle of radius ``disc radius`` that, seen
from the disc's side, hides the adjacent band edge (:class:`MarkerModel`
lists them as *occluders*).

Positions in mm (world frame unless a name says ``_cam``), images in pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .._types import F64
from ..geometry.camera import Camera
from ..rig import Rig
from ..settings import TrackerSettings

#: Edge point kinds, as BandDetection.edge_kind stores them: the band's top
#: (toward the base) and bottom edges, its silhouettes, and the body's
#: silhouettes just beyond its top and its bottom edge.
TOP, BOTTOM, SIDE, BODY_TOP, BODY_BOTTOM = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class Occluder:
    """A joint disc's face next to a band: the circle ``axial_ratio * h`` along the
    band's axis from its centre (``h`` the band's half-width: the disc's offset
    shrinks with the segment), of radius ``radius_mm``."""

    axial_ratio: float  # > 1: on the tip side of the band; < -1: on the base side
    radius_mm: float


@dataclass(frozen=True)
class MarkerModel:
    """What the tracker knows of one ring marker before it sees it."""

    name: str
    index: int  # position in the rig's marker list
    color_rgb: tuple[int, int, int]
    radius_mm: float  # the band's expected radius: the body's, plus the ring's thickness
    half_width_mm: float  # width_mm / 2 at rest
    material_mm: float  # rest arc length from the robot's base to the band centre
    occluders: tuple[Occluder, ...]
    radius_sigma_mm: float = 0.5  # how far either radius may be off its expected value (1 sigma)
    body_radius_mm: float = math.nan  # the body's expected radius beside the band
    step_sigma_mm: float = 0.2  # how far the band may stand out of the body otherwise (1 sigma)

    @property
    def expected_body_radius_mm(self) -> float:
        """The body's radius beside the band: body_radius_mm, or the band's where unset."""
        return self.body_radius_mm if math.isfinite(self.body_radius_mm) else self.radius_mm


def marker_models(rig: Rig, settings: TrackerSettings | None = None) -> tuple[MarkerModel, ...]:
    """One :class:`MarkerModel` per rig marker, in rig order, with the joint discs
    within reach of each band (a disc farther than four overhangs away can hide
    nothing short of grazing views)."""
    s = settings if settings is not None else rig.tracker
    robot = rig.robot
    radius = robot.diameter_mm / 2.0
    ends = np.cumsum(robot.segment_lengths_mm)
    t = s.disc_thickness_mm
    discs: list[tuple[float, float]] = []  # material [start, end] of every disc
    if s.disc_overhang_mm > 0 and t > 0:
        for k, e in enumerate(ends):
            last = k == len(ends) - 1
            discs.append((e - t, e) if last else (e - t / 2, e + t / 2))
    out = []
    for i, m in enumerate(rig.markers):
        centre = robot.segment_base_mm(m.segment) + m.at_mm
        h = m.width_mm / 2.0
        reach = 4.0 * s.disc_overhang_mm
        occ = []
        tip_side = [d0 for d0, _ in discs if d0 >= centre + h - 1e-9 and d0 - (centre + h) <= reach]
        if tip_side:
            occ.append(Occluder(float(min(tip_side) - centre) / h, radius + s.disc_overhang_mm))
        base_side = [d1 for _, d1 in discs if d1 <= centre - h + 1e-9 and (centre - h) - d1 <= reach]
        if base_side:
            occ.append(Occluder(float(max(base_side) - centre) / h, radius + s.disc_overhang_mm))
        out.append(MarkerModel(m.name, i, m.color_rgb, radius + s.ring_thickness_mm, h, centre,
                               tuple(occ), 0.5 * s.diameter_tolerance_mm, radius,
                               s.ring_thickness_tolerance_mm))
    return tuple(out)


def near_arc_frame(centre_cam: F64, axis_cam: F64, radius_mm: F64) -> tuple[F64, F64, F64]:
    """The visible half of circles, in the camera frame.

    centre_cam, axis_cam: (N, 3) circle centres (camera frame, mm) and unit
    normals; radius_mm: (N,). Returns n0, n1 (N, 3) and beta (N,) rad: the
    circle's points ``centre + r (cos a n0 + sin a n1)`` with ``|a| < beta``
    face the camera (n0 points from the axis toward the camera centre) and
    ``a = +-beta`` are the silhouette generators of the cylinder through it.
    """
    to_eye = -np.asarray(centre_cam, dtype=np.float64)
    u = np.asarray(axis_cam, dtype=np.float64)
    perp = to_eye - np.einsum("ij,ij->i", to_eye, u)[:, None] * u
    d = np.linalg.norm(perp, axis=1)
    n0 = perp / np.maximum(d, 1e-12)[:, None]
    n1 = cross(u, n0)
    # A camera inside the cylinder (d < r) sees no silhouette: clip to a half circle.
    beta = np.arccos(np.clip(np.asarray(radius_mm) / np.maximum(d, 1e-12), 0.0, 1.0))
    return n0, n1, beta


def band_curves_mm(camera: Camera, centre_mm: object, axis: object, radius_mm: float,
                   half_width_mm: float, n_arc: int = 121) -> dict[str, F64]:
    """3-D points of the visible outline of one band seen by ``camera``.

    Returns world-frame (K, 3) arrays: ``top`` and ``bottom`` (the near arcs of
    the edge circles, from one silhouette to the other) and ``side_a``,
    ``side_b`` (the two silhouette generators, top to bottom). Occluders are
    not considered.
    """
    c = np.asarray(centre_mm, dtype=np.float64).reshape(3)
    u = np.asarray(axis, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    R = camera.R
    out: dict[str, F64] = {}
    ends = {}
    for name, a in (("top", -half_width_mm), ("bottom", half_width_mm)):
        cc = R @ (c + a * u) + camera.tvec_mm
        n0, n1, beta = near_arc_frame(cc[None], (R @ u)[None], np.array([radius_mm]))
        ang = np.linspace(-beta[0], beta[0], n_arc)
        pts_cam = cc + radius_mm * (np.cos(ang)[:, None] * n0 + np.sin(ang)[:, None] * n1)
        out[name] = (pts_cam - camera.tvec_mm) @ R  # back to world: R^T (X - t)
        ends[name] = out[name][[0, -1]]
    s = np.linspace(0.0, 1.0, 25)[:, None]
    out["side_a"] = ends["top"][0] + s * (ends["bottom"][0] - ends["top"][0])
    out["side_b"] = ends["top"][1] + s * (ends["bottom"][1] - ends["top"][1])
    return out


def band_outline_px(camera: Camera, centre_mm: object, axis: object, radius_mm: float,
                    half_width_mm: float, n_arc: int = 121) -> F64:
    """(K, 2) distorted pixels: the closed outline of the band's visible part
    (top arc, one silhouette, bottom arc reversed, the other silhouette)."""
    cur = band_curves_mm(camera, centre_mm, axis, radius_mm, half_width_mm, n_arc)
    loop = np.vstack([cur["top"], cur["side_b"], cur["bottom"][::-1], cur["side_a"][::-1]])
    return camera.project(loop)


def band_box_px(camera: Camera, centre_mm: object, axis: object, radius_mm: float,
                half_width_mm: float) -> F64:
    """(4,) [x0, y0, x1, y1] pixel bounds of a band's whole slice (both edge
    circles, far halves included) in ``camera``; NaN if any of it is behind."""
    c = np.asarray(centre_mm, dtype=np.float64).reshape(1, 3)
    u = np.asarray(axis, dtype=np.float64).reshape(1, 3)
    boxes, _ = band_boxes_px(camera, c, u, [radius_mm], [half_width_mm])
    return boxes[0]


def cross(a: F64, b: F64) -> F64:
    """Cross product over the last axis (np.cross is slow on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    c0 = a1 * b2 - a2 * b1
    out = np.empty((*c0.shape, 3))
    out[..., 0] = c0
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def band_boxes_px(camera: Camera, centres_mm: F64, axes: F64, radii_mm: object,
                  half_widths_mm: object) -> tuple[F64, F64]:
    """Pixel bounds (M, 4) [x0, y0, x1, y1] of M bands' whole slices, and their
    centres' images (M, 2), in one projection; NaN rows for bands partly behind
    the camera."""
    c = np.asarray(centres_mm, dtype=np.float64).reshape(-1, 3)
    u = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    M = len(c)
    r = np.asarray(radii_mm, dtype=np.float64).reshape(M, 1, 1)
    h = np.asarray(half_widths_mm, dtype=np.float64).reshape(M, 1, 1)
    helper = np.where(np.abs(u[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    e1 = cross(u, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = cross(u, e1)
    ring = r * (_COS16[None, :, None] * e1[:, None] + _SIN16[None, :, None] * e2[:, None])
    pts = np.concatenate([c[:, None] - h * u[:, None] + ring, c[:, None] + h * u[:, None] + ring,
                          c[:, None]], axis=1)  # (M, 33, 3)
    cam_z = (pts - camera.center_mm) @ camera.optical_axis
    ahead: np.ndarray = np.asarray((cam_z > 1e-6).all(axis=1))
    px, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), camera.rvec, camera.tvec_mm, camera.K,
                              camera.dist)
    px = px.reshape(M, -1, 2)
    lo, hi = px[:, :-1].min(axis=1), px[:, :-1].max(axis=1)
    # The 16-gon's sides cut inside the circle by r (1 - cos(pi/16)): under 2 %.
    pad = 0.01 * ((hi - lo).sum(axis=1, keepdims=True))
    boxes = np.concatenate([lo - pad, hi + pad], axis=1)
    boxes[~ahead] = np.nan
    centre_px = np.where(ahead[:, None], px[:, -1], np.nan)
    return boxes, centre_px


@dataclass(frozen=True)
class Reach:
    """Where a colour group's bands can be in one image, and how big."""

    polygon_px: F64  # (K, 2) the image of the markers' reach, widened by the body's radius
    min_length_px: float  # the body's apparent diameter at the farthest reachable depth
    max_length_px: float  # ... at the nearest


def reach_regions(camera: Camera, groups: Sequence[object], slack_mm: float = 10.0) -> dict[int, Reach]:
    """Per colour group (index), where its markers can be in the image: the
    convex hull of the projected ball of each marker's reach (its arc length
    from the base, ``slack_mm`` more), below the base's lower face, widened by
    the body's radius; and the range of the band's length there (the body's
    apparent diameter over the depths of that ball). Groups whose reach the
    camera does not see whole (a point behind it) get none (no filtering)."""
    # Directions from the base over the lower hemisphere and a little above it.
    polar = np.radians(np.linspace(0.0, 100.0, 11))
    az = np.radians(np.arange(0.0, 360.0, 15.0))
    dirs = np.stack([np.outer(np.sin(polar), np.cos(az)), np.outer(np.sin(polar), np.sin(az)),
                     np.outer(np.cos(polar), np.ones_like(az))], axis=-1).reshape(-1, 3)
    out: dict[int, Reach] = {}
    for g, group in enumerate(groups):
        markers = getattr(group, "markers", ())
        if not markers:
            continue
        reach = max(m.material_mm for m in markers) + slack_mm
        r = max(m.radius_mm for m in markers)
        pts = np.vstack([np.zeros((1, 3)), (dirs * reach), dirs * (0.5 * reach)])
        depth = camera.to_camera(pts)[:, 2]
        if not (depth > 1.0).all():
            continue
        px = camera.project(pts)
        if not np.isfinite(px).all():
            continue
        hull = cv2.convexHull(px.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        # Widen by the body's apparent radius at the nearest depth (a band's blob
        # reaches that far past its centre).
        f = float(camera.K[0, 0])
        pad = r * f / float(depth.min())
        c = hull.mean(axis=0)
        d = hull - c
        n = np.linalg.norm(d, axis=1, keepdims=True)
        out[g] = Reach(c + d * (1.0 + pad / np.maximum(n, 1e-9)), 2.0 * r * f / float(depth.max()),
                       2.0 * r * f / float(depth.min()))
    return out


_ANG16 = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
_COS16, _SIN16 = np.cos(_ANG16), np.sin(_ANG16)
