"""Stereo scenes of the Ruǎn robot rendered by Mitsuba 3, with exact truth: an image source
that shares no code with ruanvision (this file imports nothing from it).

    python benchmarks/mitsuba_scenes.py render --rig calibration/ruan-sim.toml --scenes 30 \\
        --seed 1 --size 1280x720 --preset realistic --out /tmp/mitsuba [--spp 12] \\
        [--set KEY=LO[:HI] ...] [--max-depth 2] [--threads 1]

Writes OUT/scene-000/, ... each with ``rig.toml`` (the source rig, every table kept, with the
cameras as they really stood: moved off their placement and resampled to --size; the
calibration to track with), one image per camera (``NAME.jpg``, or ``NAME.png`` when the
settings say lossless) and ``truth.json``. A scene already on disk with the same key (a hash
of the arguments, the rig file and this file) is reused, so a benchmark re-run costs nothing.
Scene i of a seed is the same whatever --scenes says.

The robot is a tube swept along a backbone of chained constant-curvature arcs (Webster &
Jones 2010), optionally with curvature varying linearly along a segment; ring bands of
tape, PLA joint discs and the tip's end disc as the rig's ``[tracker]`` table describes
them (colours from ``[sim.render]``). The cameras are the rig's: Mitsuba ``perspective``
(or ``thinlens`` for depth of field) with K's focal length and principal point, rendered a
little larger than the frame, then OpenCV's lens distortion applied by resampling that
render at each distorted pixel's undistorted position. Box pixel filter; linear radiance
auto-exposed, given a soft highlight shoulder and the sRGB curve, 8-bit BGR.

Deviations of a real rig (``Settings``, each a range drawn per scene; ``--set`` overrides
one, e.g. ``--preset ideal --set proud_mm=0.2``). The realistic preset: bands 0.1-0.3 mm
proud of the body (their edges small steps), the body's diameter up to +-0.6 mm off
nominal, band widths up to +-0.3 mm off, curvature varying along each segment, webcam JPEG
(4:2:0 chroma, quality 70-90; ``--set jpeg_chroma=4:2:2`` as some UVC webcams send),
motion blur up to 3 px (the robot really moves during the exposure; the truth is the
mid-exposure pose), mild depth of field, sensor noise, glossy silicone, tape and PLA, 1-3
area lights from random places (soft shadows), a backdrop of random shade and 5-12 objects
per camera behind the robot (tape rolls, cables, tori, boxes, labels and cloth on the
backdrop; half in the rings' own colours). The ideal preset turns every deviation off
(PNG, pinhole, diffuse, a fixed light beside each camera, plain backdrop). Both presets
move every camera by up to 3 degrees and 30 mm and draw random poses with marker tilts up
to 50 degrees and segments shortened by up to 12 % (the silicone between the rigid discs
shortens, and the bands on it with it); each part of a scene draws from its own random
stream, so the presets share poses and cameras.

truth.json: ``{"source": "mitsuba", "preset", "settings", "seed", "index", "size_px", "pose":
{"segments": [{"bend_deg", "phi_deg", "length_mm", "curvature_slope"}]}, "deviations":
{...every value drawn...}, "markers": [{"name", "position_mm", "axis", "tilt_deg",
"direction_deg", "radius_mm", "width_mm", "visible_in", "center_px"}], "key", "spp",
"max_depth", "rig": "rig.toml", "images": {camera: file}}``. A marker's position is the
backbone point at the band's centre, its axis the tangent there (away from the base),
``radius_mm`` the band's true outer radius, ``width_mm`` its true width (shortened with the
silicone under it; a band never runs into a disc). ``visible_in`` lists the cameras in which
the whole band is inside the image 3 px from its border and no part of its side facing the
camera is hidden (by another segment, or anything else but the joint discs, which a tracker
models); ``center_px`` is the projection of the position (null behind a camera).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import itertools
import json
import math
import os
import shutil
import sys
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tomlkit

VARIANT = "scalar_rgb"  # the llvm variants abort on this machine's LLVM; no GPU for cuda
N_AROUND = 128          # facets around the body and the bands
STEP_MM = 1.0           # ring spacing along the backbone of the swept tube
PIECES_PER_SEGMENT = 64  # constant-curvature pieces that make up one segment's backbone
DEFAULT_SPP = 12        # noise of 2-5 levels on the lit body, as a webcam's (8: 5-12, heavy-tailed)
DEFAULT_MAX_DEPTH = 2   # direct light only: 30 scenes at 1280x720 in ~10 min on one core (3: +25 %)
MARGIN_PX = 3.0         # a visible band stays this far inside the image's pixel centres
SILICONE_IOR = 1.41
TAPE_IOR = 1.50


class SceneError(Exception):
    """Bad input (a rig file, an argument): one line for the user, exit 2."""


# ---------------------------------------------------------------------------------------------
# The rig file (its own parser: the contract of /work/shared/spec, only the keys used here)


@dataclass(frozen=True)
class Marker:
    name: str
    segment: int  # 1-based
    at_mm: float  # band centre, arc length from the segment's base (rest length)
    width_mm: float
    color_rgb: tuple[int, int, int]


@dataclass(frozen=True, eq=False)
class Camera:
    """An OpenCV camera: X_cam = R(rvec) @ X_world + tvec_mm."""

    name: str
    size_px: tuple[int, int]  # width, height
    K: np.ndarray             # (3, 3)
    dist: np.ndarray          # (n,) k1 k2 p1 p2 k3 ...
    rvec: np.ndarray          # (3,)
    tvec_mm: np.ndarray       # (3,)

    @property
    def R(self) -> np.ndarray:
        return cv2.Rodrigues(self.rvec.reshape(3, 1))[0]

    @property
    def centre_mm(self) -> np.ndarray:
        return -self.R.T @ self.tvec_mm

    def depth_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) world -> (N,) distance in front of the camera along its optical axis."""
        return (np.asarray(points_mm, dtype=np.float64).reshape(-1, 3) @ self.R.T + self.tvec_mm)[:, 2]

    def project(self, points_mm: np.ndarray) -> np.ndarray:
        """(N, 3) world -> (N, 2) distorted pixels (OpenCV: pixel centres at integers);
        NaN for points not in front of the camera."""
        pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
        uv = cv2.projectPoints(pts, self.rvec, self.tvec_mm, self.K, self.dist)[0].reshape(-1, 2)
        uv[self.depth_mm(pts) <= 1.0] = np.nan
        return uv

    def inside(self, uv: np.ndarray, margin_px: float = MARGIN_PX) -> np.ndarray:
        w, h = self.size_px
        with np.errstate(invalid="ignore"):
            return ((uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px)
                    & (uv[:, 1] >= margin_px) & (uv[:, 1] <= h - 1 - margin_px))

    def scaled(self, size_px: tuple[int, int]) -> Camera:
        """The same lens on a sensor resampled to ``size_px``: pixel centres, not corners, scale."""
        sx, sy = size_px[0] / self.size_px[0], size_px[1] / self.size_px[1]
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        return dataclasses.replace(self, size_px=size_px, K=K)

    def moved(self, rotation: np.ndarray, shift_mm: np.ndarray) -> Camera:
        """Turned by ``rotation`` (3x3, in the camera's frame, about its centre), then shifted."""
        R2 = rotation @ self.R
        c2 = self.centre_mm + shift_mm
        return dataclasses.replace(self, rvec=cv2.Rodrigues(R2)[0].ravel(), tvec_mm=-R2 @ c2)


@dataclass(frozen=True, eq=False)
class Rig:
    path: Path
    text: str  # the file as read, for rig.toml and the cache key
    segment_lengths_mm: tuple[float, ...]
    diameter_mm: float
    markers: tuple[Marker, ...]
    cameras: tuple[Camera, ...]
    disc_thickness_mm: float
    disc_overhang_mm: float
    body_rgb: tuple[int, int, int]
    disc_rgb: tuple[int, int, int]
    base_rgb: tuple[int, int, int]
    background_rgb: tuple[int, int, int]

    @property
    def n_segments(self) -> int:
        return len(self.segment_lengths_mm)


def _get(table: dict, key: str, where: str, file: str) -> Any:
    if not isinstance(table, dict):
        raise SceneError(f"{file}: {where}: expected a table")
    if key not in table:
        raise SceneError(f"{file}: {where + '.' if where else ''}{key}: missing")
    return table[key]


def _number(value: Any, where: str, file: str, *, positive: bool = False, minimum: float | None = None
            ) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SceneError(f"{file}: {where}: expected a number, got {value!r}")
    if positive and value <= 0:
        raise SceneError(f"{file}: {where}: must be positive, got {value!r}")
    if minimum is not None and value < minimum:
        raise SceneError(f"{file}: {where}: must be at least {minimum}, got {value!r}")
    return float(value)


def _numbers(value: Any, n: int | None, where: str, file: str) -> np.ndarray:
    if not isinstance(value, list) or (n is not None and len(value) != n) or not value:
        raise SceneError(f"{file}: {where}: expected {n if n else 'some'} numbers")
    return np.array([_number(v, where, file) for v in value], dtype=np.float64)


def _rgb(value: Any, where: str, file: str) -> tuple[int, int, int]:
    v = _numbers(value, 3, where, file)
    if (v < 0).any() or (v > 255).any() or (v != np.round(v)).any():
        raise SceneError(f"{file}: {where}: expected three integers 0-255, got {value!r}")
    return (int(v[0]), int(v[1]), int(v[2]))


def load_rig(path: str | Path) -> Rig:
    """Read a rig file (TOML, /work/shared/spec): the robot, markers, cameras, disc settings."""
    path = Path(path)
    file = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SceneError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{file}: not valid TOML: {exc}") from None
    robot = _get(data, "robot", "", file)
    lengths = _numbers(_get(robot, "segment_lengths_mm", "robot", file), None, "robot.segment_lengths_mm",
                       file)
    if (lengths <= 0).any():
        raise SceneError(f"{file}: robot.segment_lengths_mm: lengths must be positive")
    diameter = _number(_get(robot, "diameter_mm", "robot", file), "robot.diameter_mm", file, positive=True)
    markers_raw = _get(data, "markers", "", file)
    if not isinstance(markers_raw, list) or not markers_raw:
        raise SceneError(f"{file}: markers: expected one or more [[markers]] tables")
    markers = []
    for i, m in enumerate(markers_raw):
        w = f"markers[{i}]"
        name = _get(m, "name", w, file)
        if not isinstance(name, str) or not name:
            raise SceneError(f"{file}: {w}.name: expected a name")
        seg = _get(m, "segment", w, file)
        if isinstance(seg, bool) or not isinstance(seg, int) or not 1 <= seg <= len(lengths):
            raise SceneError(f"{file}: {w}.segment: expected 1..{len(lengths)}, got {seg!r}")
        at = _number(_get(m, "at_mm", w, file), f"{w}.at_mm", file, minimum=0.0)
        width = _number(_get(m, "width_mm", w, file), f"{w}.width_mm", file, positive=True)
        if at - width / 2 < 0 or at + width / 2 > lengths[seg - 1]:
            raise SceneError(f"{file}: {w}.at_mm: the band {at - width / 2:g}-{at + width / 2:g} mm "
                             f"leaves segment {seg}")
        colour = _rgb(_get(m, "color_rgb", w, file), f"{w}.color_rgb", file)
        markers.append(Marker(name, seg, at, width, colour))
    cams_raw = _get(data, "cameras", "", file)
    if not isinstance(cams_raw, dict) or len(cams_raw) < 2:
        raise SceneError(f"{file}: cameras: expected two or more [cameras.NAME] tables")
    cameras = []
    for name, c in cams_raw.items():
        w = f"cameras.{name}"
        size = _numbers(_get(c, "size_px", w, file), 2, f"{w}.size_px", file)
        if (size < 8).any() or (size != np.round(size)).any():
            raise SceneError(f"{file}: {w}.size_px: expected [width, height] in whole pixels")
        K_raw = _get(c, "K", w, file)
        if not isinstance(K_raw, list) or len(K_raw) != 3:
            raise SceneError(f"{file}: {w}.K: expected 3x3 numbers")
        K = np.stack([_numbers(row, 3, f"{w}.K", file) for row in K_raw])
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[0, 1] != 0 or (K[2] != [0, 0, 1]).any() or K[1, 0] != 0:
            raise SceneError(f"{file}: {w}.K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0")
        dist = _numbers(_get(c, "dist", w, file), None, f"{w}.dist", file)
        if len(dist) not in (4, 5, 8, 12, 14):
            raise SceneError(f"{file}: {w}.dist: expected 4, 5, 8, 12 or 14 OpenCV coefficients")
        cameras.append(Camera(str(name), (int(size[0]), int(size[1])), K, dist,
                              _numbers(_get(c, "rvec", w, file), 3, f"{w}.rvec", file),
                              _numbers(_get(c, "tvec_mm", w, file), 3, f"{w}.tvec_mm", file)))
    tracker = data.get("tracker", {})
    render = data.get("sim", {}).get("render", {}) if isinstance(data.get("sim", {}), dict) else {}

    def opt(table: dict, key: str, where: str, default: Any, kind: str) -> Any:
        if key not in table:
            return default
        if kind == "rgb":
            return _rgb(table[key], f"{where}.{key}", file)
        return _number(table[key], f"{where}.{key}", file, minimum=0.0)

    rig = Rig(path=path, text=text, segment_lengths_mm=tuple(float(v) for v in lengths),
              diameter_mm=diameter, markers=tuple(markers), cameras=tuple(cameras),
              disc_thickness_mm=opt(tracker, "disc_thickness_mm", "tracker", 2.0, "mm"),
              disc_overhang_mm=opt(tracker, "disc_overhang_mm", "tracker", 1.0, "mm"),
              body_rgb=opt(render, "body_rgb", "sim.render", (226, 220, 204), "rgb"),
              disc_rgb=opt(render, "disc_rgb", "sim.render", (244, 244, 238), "rgb"),
              base_rgb=opt(render, "base_rgb", "sim.render", (96, 98, 104), "rgb"),
              background_rgb=opt(render, "background_rgb", "sim.render", (52, 56, 62), "rgb"))
    spans = sorted((sum(rig.segment_lengths_mm[:m.segment - 1]) + m.at_mm, m) for m in markers)
    for (c0, m0), (c1, m1) in itertools.pairwise(spans):
        if c1 - m1.width_mm / 2 < c0 + m0.width_mm / 2:
            raise SceneError(f"{file}: markers {m0.name!r} and {m1.name!r}: bands overlap")
    return rig


def rig_with_cameras(rig: Rig, cameras: Sequence[Camera]) -> str:
    """The rig file's text with these cameras (size, K, pose) in place of its own; every other
    table, key and comment kept."""
    doc = tomlkit.parse(rig.text)
    for cam in cameras:
        table: Any = doc["cameras"][cam.name]
        table["size_px"] = [int(v) for v in cam.size_px]
        table["K"] = [[float(v) for v in row] for row in cam.K]
        table["dist"] = [float(v) for v in cam.dist]
        table["rvec"] = [float(v) for v in cam.rvec]
        table["tvec_mm"] = [float(v) for v in cam.tvec_mm]
    head = ("# Written by benchmarks/mitsuba_scenes.py from " + rig.path.name
            + ": the cameras as they stood for this scene (moved off the rig's placement,\n"
              "# resampled to the scene's image size). This is the calibration to track with.\n")
    return head + tomlkit.dumps(doc)


# ---------------------------------------------------------------------------------------------
# Kinematics: chained constant-curvature arcs (Webster & Jones 2010), torsion-free


def arc_transform(kappa: float, phi: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A constant-curvature arc of curvature ``kappa`` (1/mm) bending toward ``phi`` (rad,
    about the local z from x), evaluated at arc lengths ``s`` (N,) mm ->
    positions (N, 3) and rotations (N, 3, 3) of the frame there, in the arc's base frame.
    The rotation is Rz(phi) Ry(kappa s) Rz(-phi): the frame does not twist."""
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    th = kappa * s
    c, sn = math.cos(phi), math.sin(phi)
    if abs(kappa) < 1e-12:
        p = np.stack([np.zeros_like(s), np.zeros_like(s), s], axis=1)
    else:
        lateral = 2.0 * np.sin(th / 2) ** 2 / kappa  # (1 - cos th) / kappa without cancellation
        p = np.stack([c * lateral, sn * lateral, np.sin(th) / kappa], axis=1)
    ct, st = np.cos(th), np.sin(th)
    Rz = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.zeros((len(s), 3, 3))
    Ry[:, 0, 0] = ct
    Ry[:, 0, 2] = st
    Ry[:, 1, 1] = 1.0
    Ry[:, 2, 0] = -st
    Ry[:, 2, 2] = ct
    return p, Rz @ Ry @ Rz.T


@dataclass(frozen=True)
class SegmentShape:
    """One segment's shape: its bend (deg) toward ``phi_deg`` (in the segment's base frame,
    about its axis from its x), its actual length (mm), and the curvature's linear variation
    along it: kappa(s) = kappa0 (1 + slope (2 s / L - 1)), same total bend (0 = pure PCC)."""

    bend_deg: float
    phi_deg: float
    length_mm: float
    curvature_slope: float = 0.0

    @classmethod
    def from_bend_vector(cls, b_deg: np.ndarray, length_mm: float, slope: float) -> SegmentShape:
        return cls(float(np.hypot(*b_deg)), float(math.degrees(math.atan2(b_deg[1], b_deg[0]))),
                   length_mm, slope)

    @property
    def bend_vector_deg(self) -> np.ndarray:
        p = math.radians(self.phi_deg)
        return np.array([self.bend_deg * math.cos(p), self.bend_deg * math.sin(p)])


class Backbone:
    """The robot's centre line in the world frame: per segment ``pieces`` constant-curvature
    arcs chained base to tip (one arc per segment for pure PCC, exactly). World frame:
    origin at the base disc's lower face, +z down along the rest axis."""

    def __init__(self, shape: Sequence[SegmentShape], pieces: int = PIECES_PER_SEGMENT) -> None:
        starts, kappas, phis, seg_start = [], [], [], []
        s0 = 0.0
        for seg in shape:
            if seg.length_mm <= 0:
                raise ValueError(f"segment length must be positive, got {seg.length_mm}")
            kappa0 = math.radians(seg.bend_deg) / seg.length_mm
            n = pieces if seg.curvature_slope else 1
            ds = seg.length_mm / n
            seg_start.append(s0)
            for j in range(n):
                mid = (j + 0.5) / n
                starts.append(s0 + j * ds)
                kappas.append(kappa0 * (1.0 + seg.curvature_slope * (2.0 * mid - 1.0)))
                phis.append(math.radians(seg.phi_deg))
            s0 += seg.length_mm
        self.length_mm = s0
        self.segment_start_mm = np.array(seg_start)
        self._starts = np.array(starts)
        self._ends = np.append(self._starts[1:], s0)
        self._kappa = np.array(kappas)
        self._phi = np.array(phis)
        # Frame at the start of each piece: chain the pieces.
        P = np.zeros((len(starts), 3))
        Rs = np.zeros((len(starts), 3, 3))
        p, R = np.zeros(3), np.eye(3)
        for i in range(len(starts)):
            P[i], Rs[i] = p, R
            dp, dR = arc_transform(self._kappa[i], self._phi[i], np.array([self._ends[i] - self._starts[i]]))
            p, R = p + R @ dp[0], R @ dR[0]
        self._P, self._R = P, Rs

    def frames(self, s_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc lengths (N,) mm from the base -> points (N, 3) mm and frames (N, 3, 3) whose
        third column is the unit tangent (away from the base)."""
        s = np.clip(np.asarray(s_mm, dtype=np.float64).reshape(-1), 0.0, self.length_mm)
        idx = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self._starts) - 1)
        P = np.zeros((len(s), 3))
        R = np.zeros((len(s), 3, 3))
        for i in np.unique(idx):
            sel = idx == i
            dp, dR = arc_transform(self._kappa[i], self._phi[i], s[sel] - self._starts[i])
            P[sel] = self._P[i] + dp @ self._R[i].T
            R[sel] = self._R[i] @ dR
        return P, R


def backbone(shape: Sequence[SegmentShape]) -> Backbone:
    return Backbone(shape)


# ---------------------------------------------------------------------------------------------
# Triangle meshes (numpy): vertices (V, 3), normals (V, 3), faces (F, 3)

Mesh = tuple[np.ndarray, np.ndarray, np.ndarray]


def _polygon_radius(r: float, n: int) -> float:
    """Vertex radius of a regular n-gon whose mean width equals a circle's of radius r."""
    return r * (math.pi / n) / math.sin(math.pi / n)


def _grid_faces(rows: int, n: int, closed: bool = True) -> np.ndarray:
    """Faces of a (rows, n) vertex grid, rows along the axis, n around it (counter-clockwise
    about the axis): outward normals."""
    i = np.arange(rows - 1)[:, None]
    j = np.arange(n if closed else n - 1)[None, :]
    a = i * n + j
    b = i * n + (j + 1) % n
    c = (i + 1) * n + j
    d = (i + 1) * n + (j + 1) % n
    f = np.stack([np.stack([a, b, c], -1), np.stack([b, d, c], -1)], axis=2)
    return f.reshape(-1, 3).astype(np.uint32)


def swept_tube(P: np.ndarray, R: np.ndarray, radius: float, n: int = N_AROUND) -> Mesh:
    """A tube of ``radius`` around points P (N, 3) with frames R (N, 3, 3) (tangent third)."""
    ang = 2 * np.pi * np.arange(n) / n
    rho = _polygon_radius(radius, n)
    radial = (np.cos(ang)[None, :, None] * R[:, None, :, 0] + np.sin(ang)[None, :, None] * R[:, None, :, 1])
    V = P[:, None, :] + rho * radial
    return V.reshape(-1, 3), radial.reshape(-1, 3), _grid_faces(len(P), n)


def annulus(p: np.ndarray, R: np.ndarray, r_in: float, r_out: float, facing: float, n: int = N_AROUND
            ) -> Mesh:
    """A flat ring at p, perpendicular to R's third column, its normal along ``facing`` x tangent."""
    ang = 2 * np.pi * np.arange(n) / n
    radial = np.cos(ang)[:, None] * R[:, 0] + np.sin(ang)[:, None] * R[:, 1]
    inner = p + _polygon_radius(r_in, n) * radial
    outer = p + _polygon_radius(r_out, n) * radial
    V = np.concatenate([inner, outer])
    N = np.tile(np.sign(facing) * R[:, 2], (2 * n, 1))
    j = np.arange(n)
    jn = (j + 1) % n
    f = np.concatenate([np.stack([j, n + j, n + jn], 1), np.stack([j, n + jn, jn], 1)])
    if facing < 0:
        f = f[:, ::-1]
    return V, N, f.astype(np.uint32)


def closed_cylinder(p: np.ndarray, R: np.ndarray, radius: float, z0: float, z1: float,
                    n: int = N_AROUND) -> Mesh:
    """A rigid disc: the cylinder z0..z1 (mm along R's third column from p) with both faces."""
    zs = np.array([z0, z1])
    P = p + zs[:, None] * R[:, 2]
    side = swept_tube(P, np.stack([R, R]), radius, n)
    return merge([side, annulus(P[0], R, 0.0, radius, -1.0, n), annulus(P[1], R, 0.0, radius, 1.0, n)])


def merge(meshes: Sequence[Mesh]) -> Mesh:
    if not meshes:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint32)
    Vs, Ns, Fs, off = [], [], [], 0
    for V, N, F in meshes:
        Vs.append(V)
        Ns.append(N)
        Fs.append(F + off)
        off += len(V)
    return np.concatenate(Vs), np.concatenate(Ns), np.concatenate(Fs).astype(np.uint32)


def _stations(s0: float, s1: float, step: float = STEP_MM) -> np.ndarray:
    return np.linspace(s0, s1, max(2, math.ceil((s1 - s0) / step) + 1))


def torus_mesh(centre: np.ndarray, R: np.ndarray, major: float, minor: float, n_major: int = 64,
               n_minor: int = 24) -> Mesh:
    a = 2 * np.pi * np.arange(n_major + 1) / n_major
    P = centre + major * (np.cos(a)[:, None] * R[:, 0] + np.sin(a)[:, None] * R[:, 1])
    T = -np.sin(a)[:, None] * R[:, 0] + np.cos(a)[:, None] * R[:, 1]
    frames = np.stack([np.cos(a)[:, None] * R[:, 0] + np.sin(a)[:, None] * R[:, 1],
                       np.tile(R[:, 2], (len(a), 1)), T], axis=2)
    return swept_tube(P, frames, minor, n_minor)


def curve_tube(points: np.ndarray, radius: float, n: int = 16) -> Mesh:
    """A cable: a tube along a polyline, frames carried along by parallel transport."""
    T = np.gradient(points, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    e1 = np.cross(T[0], [0.0, 0.0, 1.0] if abs(T[0, 2]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    frames = []
    for t in T:
        e1 = e1 - np.dot(e1, t) * t
        e1 /= np.linalg.norm(e1)
        frames.append(np.stack([e1, np.cross(t, e1), t], axis=1))
    return swept_tube(points, np.array(frames), radius, n)


def tape_roll_mesh(centre: np.ndarray, R: np.ndarray, r_out: float, r_in: float, width: float) -> Mesh:
    zs = np.array([-width / 2, width / 2])
    P = centre + zs[:, None] * R[:, 2]
    Rs = np.stack([R, R])
    outer = swept_tube(P, Rs, r_out, 64)
    Vi, Ni, Fi = swept_tube(P, Rs, r_in, 64)
    inner = (Vi, -Ni, Fi[:, ::-1].copy())
    return merge([outer, inner, annulus(P[0], R, r_in, r_out, -1.0, 64),
                  annulus(P[1], R, r_in, r_out, 1.0, 64)])


# ---------------------------------------------------------------------------------------------
# The robot's geometry and its truth


@dataclass(frozen=True)
class Build:
    """What the robot is made of in one scene (every length true, not nominal)."""

    body_radius_mm: float            # cast body
    band_radius_mm: tuple[float, ...]  # per marker: body radius + proud
    band_width_mm: tuple[float, ...]   # per marker at rest length (the silicone's shortening scales it)
    disc_radius_mm: float            # printed PLA: nominal body radius + overhang
    disc_thickness_mm: float


def disc_spans(shape: Sequence[SegmentShape], build: Build) -> list[tuple[float, float]]:
    """Per disc, (start, end) arc length (mm from the base) on the (possibly shortened)
    segments: the joint discs straddle the segment ends, the tip disc lies inside the last
    segment's. Empty where the build has no discs (thickness 0, or no wider than the body)."""
    t = build.disc_thickness_mm
    if not (t > 0 and build.disc_radius_mm > build.body_radius_mm):
        return []
    ends = np.cumsum([s.length_mm for s in shape])
    return [(float(e - t), float(e)) if k == len(ends) - 1 else (float(e - t / 2), float(e + t / 2))
            for k, e in enumerate(ends)]


def band_spans(rig: Rig, shape: Sequence[SegmentShape], build: Build) -> list[tuple[float, float, float]]:
    """Per marker: (centre, start, end) arc length (mm from the base) of its band on the
    (possibly shortened) segments.

    The discs are rigid PLA: a segment's shortening compresses its silicone between them (the
    joint discs straddle the segment ends, the tip disc lies inside the last one), and the bands
    on it move and shrink with the silicone. A band never runs into a disc: one that would
    (wider than nominal next to a disc) lies against the disc's face instead."""
    t = build.disc_thickness_mm
    discs = disc_spans(shape, build)
    has_discs = bool(discs)
    n_seg = len(shape)
    starts = np.concatenate([[0.0], np.cumsum([s.length_mm for s in shape])])
    out = []
    for i, m in enumerate(rig.markers):
        k = m.segment - 1
        lo = t / 2 if has_discs and k > 0 else 0.0  # the silicone's ends on the segment
        hi_off = (t if k == n_seg - 1 else t / 2) if has_discs else 0.0
        rest, now = rig.segment_lengths_mm[k], shape[k].length_mm
        scale = (now - lo - hi_off) / (rest - lo - hi_off)
        c = starts[k] + lo + (m.at_mm - lo) * scale
        half = 0.5 * build.band_width_mm[i] * scale
        for d0, d1 in discs:
            if c < d0 < c + half:
                c = d0 - half
            elif c - half < d1 < c:
                c = d1 + half
        out.append((c, c - half, c + half))
    return out


def robot_meshes(rig: Rig, shape: Sequence[SegmentShape], build: Build) -> dict[str, Mesh]:
    """Meshes by material: ``body``, ``band_<i>`` per marker, ``discs`` (joints, tip, base)."""
    bb = Backbone(shape)
    spans = band_spans(rig, shape, build)
    meshes: dict[str, Mesh] = {}
    # The body between the bands (under a band it is hidden).
    cuts = [0.0] + [v for _, a, b in sorted(spans) for v in (a, b)] + [bb.length_mm]
    body = []
    for a, b in zip(cuts[::2], cuts[1::2], strict=True):
        if b - a > 1e-6:
            P, R = bb.frames(_stations(a, b))
            body.append(swept_tube(P, R, build.body_radius_mm))
    spans_d = disc_spans(shape, build)
    if not spans_d:  # else the tip disc closes it (a cap in its face would z-fight with it)
        P, R = bb.frames(np.array([bb.length_mm]))
        body.append(annulus(P[0], R[0], 0.0, build.body_radius_mm, 1.0))
    meshes["body"] = merge(body)
    for i, (_, a, b) in enumerate(spans):
        P, R = bb.frames(_stations(a, b))
        r = build.band_radius_mm[i]
        parts = [swept_tube(P, R, r)]
        if r > build.body_radius_mm + 1e-6:  # the tape's edges: small steps
            parts += [annulus(P[0], R[0], build.body_radius_mm, r, -1.0),
                      annulus(P[-1], R[-1], build.body_radius_mm, r, 1.0)]
        meshes[f"band_{i}"] = merge(parts)
    discs = []
    for d0, d1 in spans_d:
        P, R = bb.frames(np.array([0.5 * (d0 + d1)]))
        discs.append(closed_cylinder(P[0], R[0], build.disc_radius_mm, -0.5 * (d1 - d0), 0.5 * (d1 - d0)))
    meshes["discs"] = merge(discs)
    return meshes


def marker_truth(rig: Rig, shape: Sequence[SegmentShape], build: Build) -> list[dict[str, Any]]:
    """Per marker: the backbone point at the band's centre, the tangent there, the band's
    true outer radius and width."""
    bb = Backbone(shape)
    out = []
    for i, (m, (c, a, b)) in enumerate(zip(rig.markers, band_spans(rig, shape, build), strict=True)):
        P, R = bb.frames(np.array([c]))
        axis = R[0, :, 2] / np.linalg.norm(R[0, :, 2])
        out.append({
            "name": m.name,
            "position_mm": [float(v) for v in P[0]],
            "axis": [float(v) for v in axis],
            "tilt_deg": math.degrees(math.acos(max(-1.0, min(1.0, float(axis[2]))))),
            "direction_deg": math.degrees(math.atan2(axis[1], axis[0])),
            "radius_mm": build.band_radius_mm[i],
            "width_mm": float(b - a),
        })
    return out


def robot_samples(rig: Rig, shape: Sequence[SegmentShape], build: Build, step_mm: float = 3.0,
                  around: int = 12) -> np.ndarray:
    """(N, 3) points on the robot's outer surface (discs' radius), for clearance checks."""
    bb = Backbone(shape)
    P, R = bb.frames(_stations(0.0, bb.length_mm, step_mm))
    r = max(build.disc_radius_mm, max(build.band_radius_mm), build.body_radius_mm)
    ang = 2 * np.pi * np.arange(around) / around
    pts = P[:, None] + r * (np.cos(ang)[None, :, None] * R[:, None, :, 0]
                            + np.sin(ang)[None, :, None] * R[:, None, :, 1])
    return np.concatenate([pts.reshape(-1, 3), P])


def band_outline(rig: Rig, shape: Sequence[SegmentShape], build: Build, i: int, around: int = 72,
                 rows: Sequence[float] = (-0.5, 0.0, 0.5)) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) on marker i's band at fractions ``rows`` of its width, and their normals."""
    bb = Backbone(shape)
    c, a, b = band_spans(rig, shape, build)[i]
    P, R = bb.frames(np.array([c + f * (b - a) for f in rows]))
    ang = 2 * np.pi * np.arange(around) / around
    radial = (np.cos(ang)[None, :, None] * R[:, None, :, 0] + np.sin(ang)[None, :, None] * R[:, None, :, 1])
    pts = P[:, None] + build.band_radius_mm[i] * radial
    return pts.reshape(-1, 3), radial.reshape(-1, 3)


Range = tuple[float, float]


def draw(rng: np.random.Generator, r: Range, n: int | None = None) -> Any:
    """Uniform in r = (lo, hi); always one random number per value, so that a fixed or zero
    range leaves every later draw of the stream as it was."""
    u = rng.uniform(size=n)
    return r[0] + u * (r[1] - r[0])


@dataclass(frozen=True)
class Settings:
    """How a scene deviates from the rig's nominal description. Each range (lo, hi) is drawn
    uniformly per scene (per marker or per segment where it says); (v, v) fixes a value; a
    zero range turns the deviation off."""

    proud_mm: Range = (0.1, 0.3)            # tape of each band standing out of the body
    diameter_error_mm: Range = (-0.6, 0.6)  # cast body's diameter minus the rig's diameter_mm
    width_error_mm: Range = (-0.3, 0.3)     # each band's width minus its width_mm
    curvature_slope: Range = (-0.3, 0.3)    # per segment: kappa(s) = kappa0 (1 + slope (2 s / L - 1))
    motion_blur_px: Range = (0.0, 3.0)      # travel of the fastest ring during the exposure
    focus_blur_px: Range = (0.3, 1.2)       # circle of confusion at the robot's extremes (0: pinhole)
    noise_std: Range = (0.5, 2.0)           # sensor noise added, 8-bit levels at mid-grey
    jpeg_quality: Range = (70.0, 90.0)      # webcam JPEG (0: lossless PNG)
    jpeg_chroma: str = "4:2:0"              # its chroma sampling: 4:2:0, or 4:2:2 (some UVC webcams'), 4:4:4
    clutter: Range = (5.0, 12.0)            # objects behind the robot, per camera
    glossy: bool = True                     # rough-plastic silicone, tape, PLA (false: diffuse)
    lighting: str = "random"                # 1-3 area lights from anywhere above, or "fixed"
    backdrop: str = "random"                # a shade near background_rgb, tilted, or "plain"
    # The scene's randomisation (not deviations: the same in both presets).
    max_tilt_deg: float = 50.0
    max_shortening: float = 0.12            # segments shortened by up to this fraction
    camera_rotation_deg: float = 3.0        # each camera turned off its placement by up to this
    camera_shift_mm: float = 30.0           # and moved by up to this

    def override(self, assignments: Sequence[str]) -> Settings:
        """This with ``KEY=VALUE`` assignments applied: a range as LO:HI or one value."""
        changes: dict[str, Any] = {}
        fields = {f.name: f for f in dataclasses.fields(self)}
        for text in assignments:
            key, sep, value = text.partition("=")
            key = key.strip()
            if not sep or key not in fields:
                raise SceneError(f"--set {text!r}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
            current = getattr(self, key)
            try:
                if isinstance(current, bool):
                    if value.lower() not in ("true", "false"):
                        raise ValueError
                    changes[key] = value.lower() == "true"
                elif isinstance(current, str):
                    if value not in _WORDS.get(key, ("random", "fixed" if key == "lighting" else "plain")):
                        raise ValueError
                    changes[key] = value
                elif isinstance(current, tuple):
                    lo, _, hi = value.partition(":")
                    changes[key] = (float(lo), float(hi or lo))
                else:
                    changes[key] = float(value)
            except ValueError:
                raise SceneError(f"--set {text!r}: not a valid value for {key} (now {current!r})") from None
        out = dataclasses.replace(self, **changes)
        out.check()
        return out

    def check(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple) and not (math.isfinite(v[0]) and math.isfinite(v[1]) and v[0] <= v[1]):
                raise SceneError(f"--set {f.name}: expected LO <= HI, got {v[0]:g}:{v[1]:g}")
        nonneg = ("proud_mm", "motion_blur_px", "focus_blur_px", "noise_std", "jpeg_quality", "clutter")
        for name in nonneg:
            if getattr(self, name)[0] < 0:
                raise SceneError(f"--set {name}: must not be negative")
        q = self.jpeg_quality
        if q != (0.0, 0.0) and not (q[0] >= 1 and q[1] <= 100):
            raise SceneError(f"--set jpeg_quality: expected 1..100 (or 0 for PNG), got {q[0]:g}:{q[1]:g}")
        if not 0 < self.max_tilt_deg < 90 or not 0 <= self.max_shortening < 0.5:
            raise SceneError("--set: max_tilt_deg must be in (0, 90), max_shortening in [0, 0.5)")


# A setting given as a word: the words it takes, where not "random" and "fixed" (or "plain").
_WORDS = {"jpeg_chroma": ("4:2:0", "4:2:2", "4:4:4")}
# OpenCV's sampling factor for each chroma sampling.
_SAMPLING = {"4:2:0": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420, "4:2:2": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
             "4:4:4": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444}

PRESETS = {
    "realistic": Settings(),
    "ideal": Settings(proud_mm=(0.0, 0.0), diameter_error_mm=(0.0, 0.0), width_error_mm=(0.0, 0.0),
                      curvature_slope=(0.0, 0.0), motion_blur_px=(0.0, 0.0), focus_blur_px=(0.0, 0.0),
                      noise_std=(0.0, 0.0), jpeg_quality=(0.0, 0.0), clutter=(0.0, 0.0), glossy=False,
                      lighting="fixed", backdrop="plain"),
}


def random_shape(rig: Rig, rng: np.random.Generator, max_tilt_deg: float, slope: Range = (0.0, 0.0),
                 max_shortening: float = 0.12) -> tuple[SegmentShape, ...]:
    """A random pose: every marker's tilt at most ``max_tilt_deg``, the last one's spread over
    the whole range; segments shortened by up to ``max_shortening`` (a fraction); curvature
    slopes drawn from ``slope``. The random numbers drawn do not depend on ``slope``."""
    n = rig.n_segments
    rest = np.array(rig.segment_lengths_mm)
    build = Build(rig.diameter_mm / 2, tuple(rig.diameter_mm / 2 for _ in rig.markers),
                  tuple(m.width_mm for m in rig.markers), rig.diameter_mm / 2, 0.0)
    target = rng.uniform(0.0, max_tilt_deg)
    for _ in range(500):
        lengths = rest * (1.0 - rng.uniform(0.0, max_shortening, n))
        share = rng.dirichlet(np.ones(n) * 1.5)
        bend = target * share * rng.uniform(0.8, 1.6, n)
        phi = rng.uniform(-180.0, 180.0, n)
        slopes = draw(rng, slope, n)
        shape = tuple(SegmentShape(float(bend[k]), float(phi[k]), float(lengths[k]), float(slopes[k]))
                      for k in range(n))
        tilts = [t["tilt_deg"] for t in marker_truth(rig, shape, build)]
        if max(tilts) <= max_tilt_deg:
            return shape
    return tuple(SegmentShape(0.0, 0.0, float(v)) for v in rest)


# ---------------------------------------------------------------------------------------------
# Mitsuba


_MI: Any = None


def mitsuba() -> Any:
    """The mitsuba module, variant set (imported on first use: the rest of this file works
    without it)."""
    global _MI
    if _MI is None:
        try:
            import mitsuba as mi
        except ImportError:
            raise SceneError("mitsuba is not installed (pip install 'mitsuba>=3.9,<4')") from None
        mi.set_variant(VARIANT)
        mi.set_log_level(mi.LogLevel.Error)
        _MI = mi
    return _MI


def set_threads(n: int) -> None:
    import drjit as dr
    mitsuba()
    dr.set_thread_count(max(1, int(n)))


def srgb_to_linear(rgb: Sequence[float]) -> list[float]:
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    return [float(v) for v in np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)]


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def material(rgb: Sequence[int], alpha: float | None, ior: float = 1.5, twosided: bool = False
             ) -> dict[str, Any]:
    """A diffuse (alpha None) or glossy rough-plastic BSDF of sRGB colour ``rgb`` (0-255)."""
    refl = {"type": "rgb", "value": srgb_to_linear(rgb)}
    if alpha is None:
        bsdf: dict[str, Any] = {"type": "diffuse", "reflectance": refl}
    else:
        bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": float(alpha),
                "int_ior": float(ior), "diffuse_reflectance": refl}
    return {"type": "twosided", "material": bsdf} if twosided else bsdf


def mi_mesh(name: str, mesh: Mesh, bsdf: dict[str, Any]) -> Any:
    import drjit as dr
    mi = mitsuba()
    V, N, F = mesh
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    m = mi.Mesh(name, len(V), len(F), props=props, has_vertex_normals=True)
    p = mi.traverse(m)
    p["vertex_positions"] = dr.scalar.ArrayXf(np.ascontiguousarray(V, dtype=np.float32).ravel())
    p["vertex_normals"] = dr.scalar.ArrayXf(np.ascontiguousarray(N, dtype=np.float32).ravel())
    p["faces"] = dr.scalar.ArrayXu(np.ascontiguousarray(F, dtype=np.uint32).ravel())
    p.update()
    return m


def transform(M: np.ndarray) -> Any:
    return mitsuba().ScalarTransform4f(np.asarray(M, dtype=np.float64).tolist())


def frame_matrix(centre: np.ndarray, R: np.ndarray, scale: Sequence[float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R * np.asarray(scale)[None, :]
    M[:3, 3] = centre
    return M


def camera_to_world(cam: Camera) -> np.ndarray:
    """Mitsuba's camera frame (x left, y up, z forward) from OpenCV's (x right, y down)."""
    M = np.eye(4)
    M[:3, :3] = cam.R.T @ np.diag([-1.0, -1.0, 1.0])
    M[:3, 3] = cam.centre_mm
    return M


@dataclass(frozen=True, eq=False)
class Pinhole:
    """The undistorted render behind one camera: a pinhole image (square pixels of focal
    ``f_px``, OpenCV principal point ``cx``, ``cy``) large enough that every pixel of the
    distorted frame samples inside it; ``map_x``, ``map_y`` (H, W) are where."""

    width: int
    height: int
    f_px: float
    cx: float
    cy: float
    map_x: np.ndarray
    map_y: np.ndarray


_PINHOLES: dict[tuple, Pinhole] = {}


def pinhole_for(cam: Camera, centred: bool, pad_px: float = 3.0) -> Pinhole:
    """Plan the pinhole render of ``cam``; ``centred`` puts its principal point at the image's
    centre (Mitsuba's thin lens has no principal-point offset)."""
    key = (cam.size_px, cam.K.tobytes(), cam.dist.tobytes(), centred)
    if key in _PINHOLES:
        return _PINHOLES[key]
    w, h = cam.size_px
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)  # px; checked below
    xn = cv2.undistortPoints(pix, cam.K, cam.dist, criteria=crit).reshape(-1, 2)
    # The inverse must be exact: check it (on every border pixel and a sample inside).
    check = np.flatnonzero((uu.ravel() % 7 == 0) | (vv.ravel() % 7 == 0) | (uu.ravel() == w - 1)
                           | (vv.ravel() == h - 1) | (uu.ravel() == 0) | (vv.ravel() == 0))
    back = cv2.projectPoints(np.column_stack([xn[check], np.ones(len(check))]), np.zeros(3), np.zeros(3),
                             cam.K, cam.dist)[0].reshape(-1, 2)
    err = float(np.abs(back - pix.reshape(-1, 2)[check]).max())
    if err > 1e-3:
        raise SceneError(f"camera {cam.name}: lens distortion cannot be inverted over the image "
                         f"({err:.3g} px off)")
    f = float(cam.K[1, 1])
    lo = f * xn.min(axis=0) - pad_px
    hi = f * xn.max(axis=0) + pad_px
    if centred:
        half = np.maximum(-lo, hi)
        size = np.ceil(2 * half).astype(int)
        cx, cy = size[0] / 2 - 0.5, size[1] / 2 - 0.5
    else:
        size = np.ceil(hi - lo).astype(int) + 1
        cx, cy = -lo[0], -lo[1]
    plan = Pinhole(int(size[0]), int(size[1]), f, float(cx), float(cy),
                   (f * xn[:, 0] + cx).reshape(h, w), (f * xn[:, 1] + cy).reshape(h, w))
    _PINHOLES[key] = plan
    return plan


@dataclass(frozen=True)
class Lens:
    """A thin lens (depth of field) for one camera; None = pinhole."""

    aperture_radius_mm: float
    focus_distance_mm: float


def sensor_dict(cam: Camera, lens: Lens | None) -> tuple[dict[str, Any], Pinhole]:
    plan = pinhole_for(cam, centred=lens is not None)
    d: dict[str, Any] = {
        "type": "perspective" if lens is None else "thinlens",
        "fov_axis": "y",
        "fov": math.degrees(2.0 * math.atan(plan.height / 2.0 / plan.f_px)),
        "to_world": transform(camera_to_world(cam)),
        "near_clip": 1.0,
        "far_clip": 100000.0,
        # Stratified over the pixel: a third of the independent sampler's noise at equal cost.
        "sampler": {"type": "multijitter", "sample_count": 4},
        "film": {"type": "hdrfilm", "width": plan.width, "height": plan.height,
                 "rfilter": {"type": "box"}, "pixel_format": "rgb", "component_format": "float32"},
    }
    if lens is None:
        # Measured: a positive offset moves the principal point left / up, by offset x film size.
        d["principal_point_offset_x"] = (plan.width / 2.0 - 0.5 - plan.cx) / plan.width
        d["principal_point_offset_y"] = (plan.height / 2.0 - 0.5 - plan.cy) / plan.height
    else:
        d["aperture_radius"] = lens.aperture_radius_mm
        d["focus_distance"] = lens.focus_distance_mm
    return d, plan


def bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sample img (h, w, C) at float pixel coordinates x, y (H, W), OpenCV convention; exact
    weights (cv2.remap rounds them to 1/32 px)."""
    h, w = img.shape[:2]
    x = np.clip(x, 0.0, w - 1.000001)
    y = np.clip(y, 0.0, h - 1.000001)
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    top = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    bot = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float32)


def load_scene(shapes: dict[str, Any], max_depth: int = DEFAULT_MAX_DEPTH) -> Any:
    """A Mitsuba scene of ``shapes`` (a dict of shapes and emitters), path traced to
    ``max_depth`` (2: direct light from the area lights and the ambient; 3: and one bounce
    off the other surfaces)."""
    # optimize=False: the merging of identical objects orders the emitters differently from
    # one load to the next, and with them the random numbers (same seed, another image).
    return mitsuba().load_dict({"type": "scene", "integrator": {"type": "path", "max_depth": max_depth},
                                **shapes}, optimize=False)


def render_pinhole(scene: Any, cam: Camera, lens: Lens | None, spp: int, seed: int) -> np.ndarray:
    """The undistorted render behind ``cam`` (see ``Pinhole``): linear RGB, float32."""
    mi = mitsuba()
    d, _plan = sensor_dict(cam, lens)
    img = mi.render(scene, sensor=mi.load_dict(d), spp=int(spp), seed=int(seed))
    return np.asarray(img, dtype=np.float32)[..., :3]


def distort(pinhole_img: np.ndarray, cam: Camera, lens: Lens | None) -> np.ndarray:
    """The camera's image from its pinhole render: OpenCV's lens distortion, by resampling."""
    plan = pinhole_for(cam, centred=lens is not None)
    return bilinear(pinhole_img, plan.map_x, plan.map_y)


def render_views(shapes: dict[str, Any] | Any, cameras: Sequence[Camera], lenses: Sequence[Lens | None],
                 spp: int, seeds: Sequence[int]) -> list[np.ndarray]:
    """Render the scene (``shapes``, or a scene from ``load_scene``) from each camera: linear
    RGB (H, W, 3) float32 with the camera's lens distortion, pixel centres as OpenCV's."""
    scene = load_scene(shapes) if isinstance(shapes, dict) else shapes
    return [distort(render_pinhole(scene, cam, lens, spp, seed), cam, lens)
            for cam, lens, seed in zip(cameras, lenses, seeds, strict=True)]


# ---------------------------------------------------------------------------------------------
# Scenes


@dataclass(frozen=True)
class Light:
    centre_mm: tuple[float, ...]  # (3,)
    normal: tuple[float, ...]  # (3,) toward the robot
    size_mm: tuple[float, ...]  # (2,)
    radiance_rgb: tuple[float, ...]  # (3,)


@dataclass(frozen=True)
class Prop:
    """A thing in the scene that is not the robot: a backdrop, or clutter."""

    kind: str  # wall, box, tape_roll, torus, cable, label, cloth
    centre_mm: tuple[float, ...]  # (3,)
    radius_mm: float  # bounding sphere (walls, labels, cloth: 0, they are checked as planes)
    color_rgb: tuple[int, ...]  # (3,)
    glossy: float | None
    params: dict[str, Any]  # frame, sizes, curve points: what the shape needs
    camera: str  # the view it was placed in


@dataclass(frozen=True, eq=False)
class Scene:
    """One scene, fully drawn (rendering adds nothing random but Mitsuba's and the sensor's
    seeded noise)."""

    rig: Rig
    preset: str  # "realistic", "ideal" or "custom"
    settings: Settings
    seed: int
    index: int
    cameras: tuple[Camera, ...]   # as they stood: perturbed, resampled
    shape: tuple[SegmentShape, ...]  # mid-exposure pose
    sway_deg: tuple[tuple[float, float], ...]  # per segment bend-vector change over the exposure
    build: Build
    lenses: tuple[Lens | None, ...]
    lights: tuple[Light, ...]
    ambient: float
    props: tuple[Prop, ...]
    deviations: dict[str, Any]
    render_seeds: tuple[int, ...]
    noise_seed: int

    def shape_at(self, t: float) -> tuple[SegmentShape, ...]:
        """The pose at time t of the exposure (-0.5 .. 0.5; 0 = mid-exposure, the truth)."""
        return tuple(SegmentShape.from_bend_vector(s.bend_vector_deg + t * np.asarray(d), s.length_mm,
                                                   s.curvature_slope)
                     for s, d in zip(self.shape, self.sway_deg, strict=True))


def _rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    return cv2.Rodrigues((axis / np.linalg.norm(axis) * angle_rad).reshape(3, 1))[0]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _frame_with_z(z: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    z = _unit(np.asarray(z, dtype=np.float64))
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = _unit(np.cross(helper, z))
    if rng is not None:
        a = rng.uniform(0, 2 * np.pi)
        x = math.cos(a) * x + math.sin(a) * np.cross(z, x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _segments_hit_sphere(origins: np.ndarray, targets: np.ndarray, c: np.ndarray, r: float) -> bool:
    """Does any segment origin->target (N, 3) pass within r of c?"""
    d = targets - origins
    t = np.clip(np.einsum("ij,ij->i", c - origins, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    closest = origins + t[:, None] * d
    return bool((np.linalg.norm(closest - c, axis=1) < r).any())


def _segments_hit_rect(origins: np.ndarray, targets: np.ndarray, centre: np.ndarray, R: np.ndarray,
                       half: Sequence[float] | np.ndarray) -> bool:
    """Does any segment cross the rectangle (centre, frame R with normal third, half sizes)?"""
    n = R[:, 2]
    a = (origins - centre) @ n
    b = (targets - centre) @ n
    cross = (a * b) < 0
    if not cross.any():
        return False
    t = a[cross] / (a[cross] - b[cross])
    p = origins[cross] + t[:, None] * (targets[cross] - origins[cross]) - centre
    return bool(((np.abs(p @ R[:, 0]) < half[0]) & (np.abs(p @ R[:, 1]) < half[1])).any())


def make_scene(rig: Rig, seed: int, index: int, size_px: tuple[int, int],
               settings: Settings | str = "realistic", label: str | None = None) -> Scene:
    """Draw scene ``index`` of the benchmark with ``seed``: pose, cameras, deviations, lights,
    backdrop, clutter. Deterministic in (rig, seed, index, size, settings). Each part draws
    from its own random stream, so that the two presets (or a changed setting) share the
    poses and camera placements of the same seed and index. ``label`` names the settings in
    the truth (default: the preset's name, or "custom")."""
    preset = label or (settings if isinstance(settings, str) else "custom")
    if isinstance(settings, str):
        if settings not in PRESETS:
            raise SceneError(f"preset: expected one of {', '.join(PRESETS)}, got {settings!r}")
        settings = PRESETS[settings]
    st = settings
    root = np.random.SeedSequence([int(seed), int(index), 7331])
    streams = [np.random.default_rng(s) for s in root.spawn(10)]
    r_cam, r_pose, r_build, r_blur, r_lens, r_walls, r_lights, r_clutter, r_look, r_seeds = streams
    n_m = len(rig.markers)
    # Cameras as they stood: moved off the rig's placement, on the benchmark's sensor size.
    cams, cam_dev = [], {}
    for cam in rig.cameras:
        axis = _unit(r_cam.normal(size=3))
        angle = float(draw(r_cam, (0.0, st.camera_rotation_deg)))
        shift = _unit(r_cam.normal(size=3)) * float(draw(r_cam, (0.0, st.camera_shift_mm)))
        cams.append(cam.scaled(size_px).moved(_rotation_about(axis, math.radians(angle)), shift))
        cam_dev[cam.name] = {"rotation_deg": angle, "rotation_axis": axis.tolist(),
                             "shift_mm": shift.tolist()}
    shape = random_shape(rig, r_pose, st.max_tilt_deg, st.curvature_slope, st.max_shortening)
    r_nom = rig.diameter_mm / 2
    dia_err = float(draw(r_build, st.diameter_error_mm))
    proud = draw(r_build, st.proud_mm, n_m)
    width_err = draw(r_build, st.width_error_mm, n_m)
    r_body = r_nom + dia_err / 2
    overhang = rig.disc_overhang_mm
    # The discs are printed: nominal body radius plus the overhang, whatever the cast body.
    build = Build(r_body, tuple(float(r_body + p) for p in proud),
                  tuple(float(m.width_mm + e) for m, e in zip(rig.markers, width_err, strict=True)),
                  r_nom + overhang if overhang > 0 else 0.0, rig.disc_thickness_mm)

    # Sway: the bend vectors move linearly over the exposure, scaled so that the fastest
    # marker travels blur_px in the view where it moves most. The truth is mid-exposure.
    blur_px = float(draw(r_blur, st.motion_blur_px))
    direction = r_blur.normal(size=(rig.n_segments, 2)) * r_blur.uniform(0.3, 1.0, (rig.n_segments, 1))
    sway = _scale_sway(rig, cams, shape, build, direction, blur_px) if blur_px > 0 \
        else np.zeros((rig.n_segments, 2))
    shapes_t = [tuple(SegmentShape.from_bend_vector(s.bend_vector_deg + t * d, s.length_mm, s.curvature_slope)
                      for s, d in zip(shape, sway, strict=True)) for t in (-0.5, 0.0, 0.5)]
    samples = np.concatenate([robot_samples(rig, s, build) for s in shapes_t])
    robot_centre = samples.mean(axis=0)

    # Depth of field: focused near the robot (within 15 mm), the aperture giving a circle of
    # confusion of focus_blur_px at the robot's point farthest from focus.
    lenses: list[Lens | None] = []
    lens_dev = {}
    for cam in cams:
        focus_error = float(draw(r_lens, (-15.0, 15.0)))
        coc_px = float(draw(r_lens, st.focus_blur_px))
        if coc_px <= 0:
            lenses.append(None)
            continue
        z = cam.depth_mm(samples)
        zf = float(cam.depth_mm(robot_centre[None])[0] + focus_error)
        far = z[np.argmax(np.abs(z - zf))]
        aperture = coc_px * far * zf / (2.0 * cam.K[1, 1] * max(abs(far - zf), 1.0))
        lenses.append(Lens(float(aperture), zf))
        lens_dev[cam.name] = {"aperture_radius_mm": float(aperture), "focus_distance_mm": zf,
                              "coc_px_at_robot_extreme": coc_px}

    origins = np.concatenate([np.tile(c.centre_mm, (len(samples), 1)) for c in cams])
    targets = np.tile(samples, (len(cams), 1))
    walls = _walls(rig, cams, samples, origins, targets, r_walls, st.backdrop == "random")
    lights, ambient = _lights(cams, robot_centre, walls, origins, targets, r_lights, st.lighting == "random")
    counts = [round(float(draw(r_clutter, st.clutter))) for _ in cams]
    clutter = _clutter(rig, cams, shape, build, samples, walls, origins, targets, r_clutter, counts)

    alphas = draw(r_look, (0.0, 1.0), 3)
    glossy = {"silicone_alpha": 0.15 + 0.25 * alphas[0], "tape_alpha": 0.08 + 0.17 * alphas[1],
              "pla_alpha": 0.2 + 0.3 * alphas[2]} if st.glossy else None
    quality = round(float(draw(r_look, st.jpeg_quality)))
    fmt = ({"format": "jpeg", "quality": quality, "chroma": st.jpeg_chroma} if quality > 0
           else {"format": "png"})
    # On top of the path tracer's own noise (2-5 levels on the lit body at 12 spp).
    noise_std = float(draw(r_look, st.noise_std))
    white = draw(r_look, (0.82, 1.0), len(cams))
    exposure = [float(w) if st.lighting == "random" else 0.92 for w in white]
    deviations = {
        "proud_mm": [float(v) for v in proud],
        "body_diameter_mm": 2 * r_body,
        "body_diameter_error_mm": dia_err,
        "band_width_error_mm": [float(v) for v in width_err],
        "curvature_slope": [s.curvature_slope for s in shape],
        "image": fmt,
        "motion_blur_px": blur_px,
        "sway_bend_deg": sway.tolist(),
        "depth_of_field": lens_dev or None,
        "noise_std": noise_std,
        "exposure_white": exposure,
        "glossy": glossy,
        "lights": [dataclasses.asdict(lt) for lt in lights],
        "ambient": ambient,
        "backdrop": [{"camera": w.camera, "color_rgb": list(w.color_rgb), "centre_mm": list(w.centre_mm)}
                     for w in walls],
        "clutter": [{"kind": p.kind, "camera": p.camera, "centre_mm": list(p.centre_mm),
                     "radius_mm": p.radius_mm, "color_rgb": list(p.color_rgb)} for p in clutter],
        "cameras": cam_dev,
        "disc_radius_mm": build.disc_radius_mm,
        "disc_thickness_mm": build.disc_thickness_mm,
    }
    seeds = tuple(int(v) for v in r_seeds.integers(0, 2**31 - 1, 64))
    return Scene(rig, preset, st, seed, index, tuple(cams), shape,
                 tuple((float(a), float(b)) for a, b in sway), build, tuple(lenses), tuple(lights), ambient,
                 tuple(walls) + tuple(clutter), deviations, seeds, int(r_seeds.integers(0, 2**31 - 1)))


def _marker_px(rig: Rig, cams: Sequence[Camera], shape: Sequence[SegmentShape], build: Build) -> np.ndarray:
    pts = np.array([t["position_mm"] for t in marker_truth(rig, shape, build)])
    return np.stack([c.project(pts) for c in cams])  # (C, M, 2)


def _scale_sway(rig: Rig, cams: Sequence[Camera], shape: Sequence[SegmentShape], build: Build,
                direction: np.ndarray, blur_px: float) -> np.ndarray:
    def travel(d: np.ndarray) -> float:
        a = _marker_px(rig, cams, [SegmentShape.from_bend_vector(s.bend_vector_deg - 0.5 * v, s.length_mm,
                                                                 s.curvature_slope)
                                   for s, v in zip(shape, d, strict=True)], build)
        b = _marker_px(rig, cams, [SegmentShape.from_bend_vector(s.bend_vector_deg + 0.5 * v, s.length_mm,
                                                                 s.curvature_slope)
                                   for s, v in zip(shape, d, strict=True)], build)
        return float(np.nanmax(np.linalg.norm(a - b, axis=2)))

    d = direction / np.abs(direction).max() * 0.2
    for _ in range(3):  # nearly linear: a few rescalings reach the target
        m = travel(d)
        if not m > 0:
            return np.zeros_like(d)
        d = d * (blur_px / m)
    return d


def _walls(rig: Rig, cams: Sequence[Camera], samples: np.ndarray, origins: np.ndarray, targets: np.ndarray,
           rng: np.random.Generator, varied: bool) -> list[Prop]:
    """One backdrop per camera: a plane behind the robot that fills the camera's view, in no
    camera's way to the robot. ``varied``: at a random distance, tilted, in a random shade near
    the rig's background_rgb; else 400 mm behind, square to the camera, background_rgb."""
    walls = []
    for cam in cams:
        gap, tilt = float(draw(rng, (250.0, 600.0))), float(draw(rng, (0.0, 12.0)))
        tilt_axis = _unit(rng.normal(size=3))
        shade, jitter = float(draw(rng, (0.6, 2.2))), rng.normal(0, 8, 3)
        R_cw = cam.R.T  # camera axes in the world
        n = -R_cw[:, 2]  # facing the camera
        if varied:
            n = _rotation_about(tilt_axis, math.radians(tilt)) @ n
        frame = _frame_with_z(n)
        depth = float(cam.depth_mm(samples).max() + (gap if varied else 400.0))
        w, h = cam.size_px
        for _ in range(10):  # farther back until no camera sees the robot through it
            centre = cam.centre_mm + R_cw[:, 2] * depth
            half = 1.4 * depth * max(w, h) / cam.K[1, 1] / 2 * np.ones(2) + 200.0
            if not _segments_hit_rect(origins, targets, centre, frame, half):
                break
            depth += 150.0
        colour = np.array(rig.background_rgb, dtype=np.float64)
        if varied:
            colour = np.clip(colour * shade + jitter, 0, 255)
        walls.append(Prop("wall", tuple(float(v) for v in centre), 0.0,
                          tuple(int(v) for v in np.round(colour)), None,
                          {"frame": frame.tolist(), "half_mm": half.tolist()}, cam.name))
    return walls


def _in_front_of_walls(p: np.ndarray, walls: Sequence[Prop], clearance: float) -> bool:
    for w in walls:
        n = np.asarray(w.params["frame"])[:, 2]
        if np.dot(p - np.asarray(w.centre_mm), n) < clearance:
            return False
    return True


def _lights(cams: Sequence[Camera], centre: np.ndarray, walls: Sequence[Prop], origins: np.ndarray,
            targets: np.ndarray, rng: np.random.Generator, varied: bool) -> tuple[list[Light], float]:
    """Area lights (soft shadows) out of every view, hiding nothing, and an ambient level.
    ``varied``: 1-3 lights of random size and strength from anywhere above the horizon; else
    one beside each camera, above it and a little behind."""
    lights: list[Light] = []
    if varied:
        wanted = int(rng.integers(1, 4))
        tries = 0
        while len(lights) < wanted and tries < 400:
            tries += 1
            az = rng.uniform(-np.pi, np.pi)
            el = math.radians(rng.uniform(10.0, 70.0))  # above the horizon: -z is up
            d = rng.uniform(350.0, 900.0)
            pos = centre + d * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                                         -math.sin(el)])
            size = rng.uniform(60.0, 350.0, 2)
            power = 1.0 if not lights else rng.uniform(0.25, 0.9)
            tint = 1.0 + rng.uniform(-0.06, 0.06) * np.array([1.0, 0.0, -1.0])
            lt = _light(pos, centre, size, power * tint)
            if _light_ok(lt, cams, walls, origins, targets):
                lights.append(lt)
        ambient = float(rng.uniform(0.03, 0.15))
    else:
        for cam in cams:  # key lights beside each camera, above it and a little behind
            up = np.array([0.0, 0.0, -1.0])
            pos = cam.centre_mm + 150.0 * up - 100.0 * _unit(centre - cam.centre_mm)
            lt = _light(pos, centre, np.array([200.0, 200.0]), np.ones(3) * 0.7)
            if _light_ok(lt, cams, walls, origins, targets):
                lights.append(lt)
        ambient = 0.08
    if not lights:  # cannot happen with the rigs' layouts; a scene must be lit
        lights.append(_light(centre + np.array([0.0, 0.0, -600.0]), centre, np.array([300.0, 300.0]),
                             np.ones(3)))
    return lights, ambient


def _light(pos: np.ndarray, target: np.ndarray, size: np.ndarray, irradiance: np.ndarray) -> Light:
    n = _unit(target - pos)
    d2 = float(np.sum((target - pos) ** 2))
    radiance = irradiance * math.pi * d2 / float(size[0] * size[1])  # irradiance at the robot ~ pi * E
    return Light(tuple(float(v) for v in pos), tuple(float(v) for v in n), (float(size[0]), float(size[1])),
                 tuple(float(v) for v in radiance))


def _light_ok(lt: Light, cams: Sequence[Camera], walls: Sequence[Prop], origins: np.ndarray,
              targets: np.ndarray) -> bool:
    c = np.asarray(lt.centre_mm)
    R = _frame_with_z(np.asarray(lt.normal))
    half = np.asarray(lt.size_mm) / 2
    if not _in_front_of_walls(c, walls, 50.0):
        return False
    if _segments_hit_rect(origins, targets, c, R, half):
        return False
    corners = np.array([c + sx * half[0] * R[:, 0] + sy * half[1] * R[:, 1]
                        for sx in (-1, 0, 1) for sy in (-1, 0, 1)])
    return all(not cam.inside(cam.project(corners), -40.0).any() for cam in cams)


PALETTE = ((245, 245, 240), (25, 25, 28), (235, 200, 40), (240, 130, 30), (120, 60, 160), (150, 150, 150),
           (120, 80, 50), (40, 180, 200), (230, 120, 170), (90, 140, 60), (200, 40, 120), (60, 60, 160))
KINDS = ("box", "tape_roll", "torus", "cable", "label", "cloth")


def _clutter(rig: Rig, cams: Sequence[Camera], shape: Sequence[SegmentShape], build: Build,
             samples: np.ndarray, walls: Sequence[Prop], origins: np.ndarray, targets: np.ndarray,
             rng: np.random.Generator, counts: Sequence[int]) -> list[Prop]:
    """Objects behind the robot in each camera's view, half of them in the rings' colours,
    some on the image rows and columns of the rings; none hides any part of the robot from
    any camera."""
    props: list[Prop] = []
    ring_px = _marker_px(rig, cams, shape, build)
    for ci, cam in enumerate(cams):
        w, h = cam.size_px
        scale = w / 1280.0
        d_robot = float(cam.depth_mm(samples).max())
        wall_depth = float(cam.depth_mm(np.asarray(walls[ci].centre_mm)[None])[0])
        wanted = counts[ci]
        placed = tries = 0
        while placed < wanted and tries < 60 * wanted:
            tries += 1
            kind = KINDS[int(rng.integers(len(KINDS)))]
            if rng.uniform() < 0.5:
                m = rig.markers[int(rng.integers(len(rig.markers)))]
                colour = tuple(int(v) for v in np.clip(np.array(m.color_rgb) + rng.normal(0, 8, 3), 0, 255))
            else:
                base = np.array(PALETTE[int(rng.integers(len(PALETTE)))], dtype=np.float64)
                colour = tuple(int(v) for v in np.clip(base + rng.normal(0, 10, 3), 0, 255))
            mode = rng.uniform()
            ring = ring_px[ci, int(rng.integers(len(rig.markers)))]
            u, v = rng.uniform(0, w), rng.uniform(0, h)
            if mode < 0.3 and np.isfinite(ring).all():
                v = ring[1] + rng.normal(0, 25 * scale)  # on the ring's row
            elif mode < 0.6 and np.isfinite(ring).all():
                u = ring[0] + rng.normal(0, 25 * scale)  # on the ring's column
            xn = cv2.undistortPoints(np.array([[[u, v]]], dtype=np.float64), cam.K, cam.dist, criteria=
                                         (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)).ravel()
            prop = _make_prop(kind, colour, rng, cam.name)
            ray = cam.R.T @ np.array([xn[0], xn[1], 1.0])
            if kind in ("label", "cloth"):  # pinned to the backdrop, 1 mm in front of it
                wall = walls[ci]
                wR = np.asarray(wall.params["frame"])
                n = wR[:, 2]
                depth_along = float(np.dot(np.asarray(wall.centre_mm) - cam.centre_mm, n) / np.dot(ray, n)) \
                    - 1.0 / abs(float(np.dot(ray, n)))
                frame = wR @ _rotation_about(np.array([0.0, 0.0, 1.0]), rng.uniform(-0.4, 0.4))
                prop = dataclasses.replace(prop, params={**prop.params, "frame": frame.tolist()},
                                           radius_mm=0.0)
                centre = cam.centre_mm + ray * depth_along
            else:
                depth = d_robot + prop.radius_mm + rng.uniform(15.0, 300.0)
                if depth > wall_depth - prop.radius_mm - 5.0:
                    continue
                centre = cam.centre_mm + ray * depth
            prop = dataclasses.replace(prop, centre_mm=tuple(float(x) for x in centre))
            if _prop_ok(prop, cams, samples, walls, origins, targets):
                props.append(prop)
                placed += 1
    return props


def _make_prop(kind: str, colour: tuple[int, ...], rng: np.random.Generator, camera: str) -> Prop:
    R = _random_rotation(rng)
    glossy = float(rng.uniform(0.1, 0.4)) if rng.uniform() < 0.5 else None
    params: dict[str, Any] = {"frame": R.tolist()}
    if kind == "box":
        half = rng.uniform(6.0, 45.0, 3)
        params["half_mm"] = half.tolist()
        radius = float(np.linalg.norm(half))
    elif kind == "tape_roll":
        r_out = rng.uniform(18.0, 45.0)
        params.update(r_out_mm=r_out, r_in_mm=r_out * rng.uniform(0.55, 0.8),
                      width_mm=rng.uniform(10.0, 25.0))
        radius = float(math.hypot(r_out, params["width_mm"] / 2))
    elif kind == "torus":
        major, minor = rng.uniform(15.0, 55.0), rng.uniform(1.5, 8.0)
        params.update(major_mm=major, minor_mm=minor)
        radius = major + minor
    elif kind == "cable":
        n = 40
        t = np.linspace(-1.0, 1.0, n)
        length = rng.uniform(120.0, 380.0)
        sag = rng.uniform(-0.3, 0.3) * length
        pts = np.stack([t * length / 2, sag * np.sin(np.pi * t * rng.uniform(0.5, 2)),
                        rng.uniform(-0.15, 0.15) * length * np.cos(np.pi * t)], axis=1)
        params.update(points_local_mm=pts.tolist(), radius_cable_mm=rng.uniform(1.2, 4.0))
        radius = float(np.linalg.norm(pts, axis=1).max() + params["radius_cable_mm"])
    else:  # label, cloth: flat rectangles
        half = rng.uniform(8.0, 30.0, 2) if kind == "label" else rng.uniform(40.0, 120.0, 2)
        params["half_mm"] = half.tolist()
        radius = float(np.linalg.norm(half))
    return Prop(kind, (0.0, 0.0, 0.0), radius, colour, glossy, params, camera)


def _prop_ok(prop: Prop, cams: Sequence[Camera], samples: np.ndarray, walls: Sequence[Prop],
             origins: np.ndarray, targets: np.ndarray) -> bool:
    c = np.asarray(prop.centre_mm)
    if prop.kind in ("label", "cloth"):  # flat on a wall: checked as the rectangle it is
        R = np.asarray(prop.params["frame"])
        return not _segments_hit_rect(origins, targets, c, R, prop.params["half_mm"])
    if not _in_front_of_walls(c, walls, prop.radius_mm + 2.0):
        return False
    if np.linalg.norm(samples - c, axis=1).min() < prop.radius_mm + 15.0:
        return False
    if any(np.linalg.norm(cam.centre_mm - c) < prop.radius_mm + 150.0 for cam in cams):
        return False
    return not _segments_hit_sphere(origins, targets, c, prop.radius_mm + 2.0)


def _prop_shape(name: str, prop: Prop) -> Any:
    mi_bsdf = material(prop.color_rgb, prop.glossy, twosided=prop.kind in ("wall", "label", "cloth"))
    R = np.asarray(prop.params["frame"])
    c = np.asarray(prop.centre_mm)
    if prop.kind in ("wall", "label", "cloth"):
        h = prop.params["half_mm"]
        return {"type": "rectangle", "to_world": transform(frame_matrix(c, R, (h[0], h[1], 1.0))),
                "bsdf": mi_bsdf}
    if prop.kind == "box":
        return {"type": "cube", "to_world": transform(frame_matrix(c, R, prop.params["half_mm"])),
                "bsdf": mi_bsdf}
    if prop.kind == "tape_roll":
        mesh = tape_roll_mesh(c, R, prop.params["r_out_mm"], prop.params["r_in_mm"], prop.params["width_mm"])
    elif prop.kind == "torus":
        mesh = torus_mesh(c, R, prop.params["major_mm"], prop.params["minor_mm"])
    else:
        pts = c + np.asarray(prop.params["points_local_mm"]) @ R.T
        mesh = curve_tube(pts, prop.params["radius_cable_mm"])
    return mi_mesh(name, mesh, mi_bsdf)


def scene_shapes(scene: Scene, t: float = 0.0) -> dict[str, Any]:
    """The Mitsuba dict (shapes, emitters) of the scene at exposure time t."""
    rig, b = scene.rig, scene.build
    gl = scene.deviations["glossy"]
    d: dict[str, Any] = {}
    meshes = robot_meshes(rig, scene.shape_at(t), b)
    d["body"] = mi_mesh("body", meshes["body"],
                        material(rig.body_rgb, gl and gl["silicone_alpha"], SILICONE_IOR))
    for i, m in enumerate(rig.markers):
        d[f"band_{i}"] = mi_mesh(f"band_{i}", meshes[f"band_{i}"],
                                 material(m.color_rgb, gl and gl["tape_alpha"], TAPE_IOR))
    if len(meshes["discs"][2]):
        d["discs"] = mi_mesh("discs", meshes["discs"], material(rig.disc_rgb, gl and gl["pla_alpha"]))
    # The base: a PLA disc above the origin and the grey mount it hangs from.
    r_base = max(b.disc_radius_mm, b.body_radius_mm + 1.0)
    t_base = max(b.disc_thickness_mm, 2.0)
    d["base_disc"] = mi_mesh("base_disc", closed_cylinder(np.zeros(3), np.eye(3), r_base, -t_base, 0.0),
                             material(rig.disc_rgb, gl and gl["pla_alpha"]))
    d["mount"] = mi_mesh("mount", merge([
        closed_cylinder(np.zeros(3), np.eye(3), r_base + 14.0, -t_base - 12.0, -t_base, 64),
        closed_cylinder(np.zeros(3), np.eye(3), 10.0, -t_base - 400.0, -t_base - 12.0, 32)]),
        material(rig.base_rgb, 0.3 if gl else None))
    for i, p in enumerate(scene.props):
        d[f"prop_{i}"] = _prop_shape(f"prop_{i}", p)
    for i, lt in enumerate(scene.lights):
        R = _frame_with_z(np.asarray(lt.normal))
        d[f"light_{i}"] = {
            "type": "rectangle",
            "to_world": transform(frame_matrix(np.asarray(lt.centre_mm), R,
                                               (lt.size_mm[0] / 2, lt.size_mm[1] / 2, 1.0))),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": list(lt.radiance_rgb)}},
        }
    d["ambient"] = {"type": "constant", "radiance": {"type": "rgb", "value": [scene.ambient] * 3}}
    return d


def visibility(scene: Scene) -> list[list[str]]:
    """Per marker, the cameras that see its whole band (3 px inside the image) with nothing
    but the band itself or a joint disc in front of any part of its visible side."""
    mi = mitsuba()
    shape = scene.shape
    mi_scene = load_scene({k: v for k, v in scene_shapes(scene).items() if k != "ambient"})
    out = []
    for i, _m in enumerate(scene.rig.markers):
        outline, _ = band_outline(scene.rig, shape, scene.build, i)
        inner, normals = band_outline(scene.rig, shape, scene.build, i, 48, (-0.35, 0.0, 0.35))
        seen = []
        for cam in scene.cameras:
            if not cam.inside(cam.project(outline)).all():
                continue
            c = cam.centre_mm
            to_cam = c - inner
            dist = np.linalg.norm(to_cam, axis=1)
            facing = np.einsum("ij,ij->i", normals, to_cam) / dist > 0.1
            hidden = False
            for p, dd in zip(inner[facing], dist[facing], strict=True):
                direction = (p - c) / dd
                si = mi_scene.ray_intersect(mi.Ray3f(c.tolist(), direction.tolist()))
                if si.is_valid() and si.t < dd - 0.2 and si.shape.id() not in (f"band_{i}", "discs"):
                    hidden = True
                    break
            if not hidden:
                seen.append(cam.name)
        out.append(seen)
    return out


def develop(linear: np.ndarray, white: float, noise_std: float, rng: np.random.Generator) -> np.ndarray:
    """Linear RGB (H, W, 3) -> 8-bit BGR as a webcam makes it: auto-exposure (the 99th
    percentile of luminance to ``white``), shot and read noise of ``noise_std`` 8-bit levels
    at mid-grey, a soft highlight shoulder, sRGB gamma."""
    lum = linear @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    ref = float(np.percentile(lum, 99.0))
    x = linear * (white / ref if ref > 0 else 1.0)
    if noise_std > 0:
        # sigma(x) ~ sqrt(x + read): slope of the 8-bit sRGB curve at linear 0.2 is ~287 levels.
        slope = 255 * 1.055 / 2.4 * 0.2 ** (1 / 2.4 - 1)
        k = noise_std / (slope * math.sqrt(0.2 + 0.02))
        x = x + rng.standard_normal(x.shape).astype(np.float32) * (k * np.sqrt(np.maximum(x, 0) + 0.02))
    x = np.maximum(x, 0)
    knee = 0.8
    x = np.where(x <= knee, x, knee + (1 - knee) * (1 - np.exp(-(x - knee) / (1 - knee))))
    out = np.round(255.0 * linear_to_srgb(x)).astype(np.uint8)
    return out[..., ::-1].copy()


def encode(bgr: np.ndarray, fmt: dict[str, Any]) -> tuple[str, bytes]:
    if fmt["format"] == "jpeg":
        # The sampling said explicitly (4:2:0 unless told: what a USB webcam's MJPEG
        # delivers), whatever OpenCV's default.
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(fmt["quality"]),
                                             cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                             _SAMPLING[fmt.get("chroma", "4:2:0")]])
        ext = "jpg"
    else:
        ok, buf = cv2.imencode(".png", bgr)
        ext = "png"
    if not ok:
        raise RuntimeError("image encoding failed")
    return ext, buf.tobytes()


def render_scene(scene: Scene, spp: int, max_depth: int = DEFAULT_MAX_DEPTH) -> dict[str, np.ndarray]:
    """Render every camera: 8-bit BGR images by camera name. Motion blur is real motion: the
    exposure is split into sub-frames spread over the sway, ``spp`` samples in total per pixel."""
    import drjit as dr
    mi = mitsuba()
    blur = float(scene.deviations["motion_blur_px"])
    # Sub-frames at most 1 px apart: each is integrated over its pixels' area, so the comb of
    # copies is exactly the continuous blur of a translation; few of them keep enough samples
    # each for the sampler's stratification.
    n_sub = 1 if blur <= 0 else max(2, math.ceil(blur))
    spp_sub = max(1, round(spp / n_sub))
    times = [0.0] if n_sub == 1 else [(k + 0.5) / n_sub - 0.5 for k in range(n_sub)]
    world = load_scene(scene_shapes(scene, times[0]), max_depth)
    params = mi.traverse(world)
    acc: list[np.ndarray] = []
    for k, t in enumerate(times):
        if k:  # only the robot moves: new vertices, same triangles
            for name, (V, N, _F) in robot_meshes(scene.rig, scene.shape_at(t), scene.build).items():
                if len(V):
                    params[f"{name}.vertex_positions"] = dr.scalar.ArrayXf(V.astype(np.float32).ravel())
                    params[f"{name}.vertex_normals"] = dr.scalar.ArrayXf(N.astype(np.float32).ravel())
            params.update()
        views = [render_pinhole(world, cam, lens, spp_sub,
                                scene.render_seeds[(k * len(scene.cameras) + c) % len(scene.render_seeds)])
                 for c, (cam, lens) in enumerate(zip(scene.cameras, scene.lenses, strict=True))]
        acc = views if not acc else [a + v for a, v in zip(acc, views, strict=True)]
    rng = np.random.default_rng(scene.noise_seed)
    dev = scene.deviations
    # Resampling is linear: distort the exposure's sum once rather than each sub-frame.
    return {cam.name: develop(distort(a / n_sub, cam, lens), dev["exposure_white"][i], dev["noise_std"], rng)
            for i, (cam, lens, a) in enumerate(zip(scene.cameras, scene.lenses, acc, strict=True))}


def scene_truth(scene: Scene, visible: Sequence[Sequence[str]]) -> dict[str, Any]:
    markers = marker_truth(scene.rig, scene.shape, scene.build)
    for m, vis in zip(markers, visible, strict=True):
        m["visible_in"] = list(vis)
        p = np.asarray(m["position_mm"])[None]
        # null where the centre is behind a camera (JSON has no NaN)
        m["center_px"] = {c.name: [float(v) for v in uv] if np.isfinite(uv).all() else None
                          for c in scene.cameras for uv in [c.project(p)[0]]}
    return {
        "source": "mitsuba",
        "preset": scene.preset,
        "settings": dataclasses.asdict(scene.settings),
        "seed": scene.seed,
        "index": scene.index,
        "size_px": list(scene.cameras[0].size_px),
        "pose": {"segments": [dataclasses.asdict(s) for s in scene.shape]},
        "deviations": scene.deviations,
        "markers": markers,
    }


# ---------------------------------------------------------------------------------------------
# The benchmark's scenes on disk, with a cache


def scene_key(rig: Rig, seed: int, index: int, size_px: tuple[int, int], settings: Settings, spp: int,
              max_depth: int = DEFAULT_MAX_DEPTH) -> str:
    """A hash of everything a scene is made from: the arguments, the rig file, this file."""
    code = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()
    args = {"rig": hashlib.sha256(rig.text.encode()).hexdigest(), "seed": seed,
            "index": index, "size": list(size_px), "settings": dataclasses.asdict(settings), "spp": spp,
            "max_depth": max_depth, "code": code}
    return hashlib.sha256(json.dumps(args, sort_keys=True).encode()).hexdigest()[:16]


def _log(line: str) -> None:
    print(line, flush=True)  # one line per scene as it finishes, also into a pipe


def read_scene(folder: str | Path) -> tuple[Path, dict[str, np.ndarray], dict[str, Any]]:
    """A written scene: the path of its rig.toml, its images (8-bit BGR by camera name) and
    its truth."""
    folder = Path(folder)
    truth = json.loads((folder / "truth.json").read_text(encoding="utf-8"))
    images = {}
    for name, file in truth["images"].items():
        img = cv2.imread(str(folder / file), cv2.IMREAD_COLOR)
        if img is None:
            raise SceneError(f"{folder / file}: cannot read the image")
        images[name] = img
    return folder / truth["rig"], images, truth


def _cached(folder: Path, key: str) -> bool:
    try:
        truth = json.loads((folder / "truth.json").read_text())
    except (OSError, ValueError):
        return False
    return truth.get("key") == key and all((folder / f).is_file() for f in truth.get("images", {}).values()) \
        and (folder / "rig.toml").is_file()


def write_scene(scene: Scene, spp: int, folder: Path, key: str, max_depth: int = DEFAULT_MAX_DEPTH
                ) -> dict[str, float]:
    """Render and write one scene into ``folder`` (built beside it, then renamed into place, so
    an interrupted run never leaves a half scene that looks whole). Returns timings (s)."""
    t0 = time.perf_counter()
    images = render_scene(scene, spp, max_depth)
    t1 = time.perf_counter()
    visible = visibility(scene)
    truth = scene_truth(scene, visible)
    truth["key"] = key
    truth["spp"] = spp
    truth["max_depth"] = max_depth
    truth["rig"] = "rig.toml"
    tmp = folder.with_name(folder.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    truth["images"] = {}
    for name, img in images.items():
        ext, data = encode(img, scene.deviations["image"])
        (tmp / f"{name}.{ext}").write_bytes(data)
        truth["images"][name] = f"{name}.{ext}"
    (tmp / "rig.toml").write_text(rig_with_cameras(scene.rig, scene.cameras), encoding="utf-8")
    (tmp / "truth.json").write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)
    return {"render_s": t1 - t0, "truth_s": time.perf_counter() - t1}


def render_benchmark(rig_path: str | Path, out: str | Path, scenes: int, seed: int, size_px: tuple[int, int],
                     preset: str = "realistic", spp: int = DEFAULT_SPP, overrides: Sequence[str] = (),
                     max_depth: int = DEFAULT_MAX_DEPTH, log: Any = _log) -> list[Path]:
    """Scenes 0..scenes-1 of the benchmark under ``out`` (scene-000, ...): the ``preset``'s
    settings with ``overrides`` (``KEY=LO:HI`` or ``KEY=VALUE``). Scenes on disk with the same
    key are reused. Returns their folders."""
    if preset not in PRESETS:
        raise SceneError(f"--preset: expected one of {', '.join(PRESETS)}, got {preset!r}")
    settings = PRESETS[preset].override(overrides)
    label = " ".join([preset, *overrides])
    if scenes < 1:
        raise SceneError(f"--scenes: expected at least 1, got {scenes}")
    if spp < 1:
        raise SceneError(f"--spp: expected at least 1, got {spp}")
    if max_depth < 2:
        raise SceneError(f"--max-depth: expected at least 2 (direct light), got {max_depth}")
    rig = load_rig(rig_path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    folders = []
    total = time.perf_counter()
    for i in range(scenes):
        folder = out / f"scene-{i:03d}"
        key = scene_key(rig, seed, i, size_px, settings, spp, max_depth)
        if _cached(folder, key):
            log(f"{folder.name}  cached")
        else:
            t0, c0 = time.perf_counter(), time.process_time()
            scene = make_scene(rig, seed, i, size_px, settings, label)
            t_draw = time.perf_counter() - t0
            times = write_scene(scene, spp, folder, key, max_depth)
            truth = json.loads((folder / "truth.json").read_text())
            seen = sum(len(m["visible_in"]) >= 2 for m in truth["markers"])
            cpu = time.process_time() - c0
            log(f"{folder.name}  {time.perf_counter() - t0:6.1f} s  (draw {t_draw:.1f}, render "
                f"{times['render_s']:.1f}, truth {times['truth_s']:.1f}; cpu {cpu:.1f} s)  "
                f"rings seen by 2+ cameras: {seen}/{len(truth['markers'])}")
        folders.append(folder)
    log(f"{scenes} scenes in {time.perf_counter() - total:.1f} s")
    return folders


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"expected an image of at least 16x16 pixels, got {text!r}")
    return w, h


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mitsuba_scenes.py", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render benchmark scenes into a folder",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    r.add_argument("--rig", required=True, help="rig file (TOML) to render")
    r.add_argument("--scenes", type=int, default=30, help="number of scenes")
    r.add_argument("--seed", type=int, default=1, help="seed: scene i of a seed is always the same")
    r.add_argument("--size", type=_size, default="1280x720", help="image size WIDTHxHEIGHT (K is scaled)")
    r.add_argument("--preset", choices=list(PRESETS), default="realistic",
                   help="the deviations of a real rig, or none")
    r.add_argument("--set", action="append", default=[], metavar="KEY=LO[:HI]",
                   help="override one setting of the preset, e.g. proud_mm=0.2 or motion_blur_px=0:5 "
                        "(keys: " + ", ".join(f.name for f in dataclasses.fields(Settings)) + ")")
    r.add_argument("--out", required=True, help="output folder (scene-000, scene-001, ...)")
    r.add_argument("--spp", type=int, default=DEFAULT_SPP, help="samples per pixel")
    r.add_argument("--max-depth", type=int, default=DEFAULT_MAX_DEPTH,
                   help="path length: 2 = direct light, 3 = and one bounce (25 %% slower)")
    r.add_argument("--threads", type=int, default=1,
                   help="render threads (1: a benchmark that leaves the other core to the tracker)")
    args = ap.parse_args(argv)
    try:
        set_threads(args.threads)
        render_benchmark(args.rig, args.out, args.scenes, args.seed, args.size, args.preset, args.spp,
                         args.set, args.max_depth)
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: the scenes written so far are complete and kept", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
