"""Rendered scenes with known truth, varied at random: for tracker tests and benchmarks.

A scene is a pure-PCC pose of the robot (any bend, any tilt; no gravity sag so
that the pose is exactly what was asked for), a rig whose cameras may be moved
off their ideal placement and given another lens, render settings (lighting,
noise, exposure, blur), and the images the simulated cameras take of it. The
rig used to render is the rig to track with: it knows the true placement.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from .._types import F64
from ..geometry.pcc import tilt_deg
from ..rig import Rig
from ..settings import SimRenderSettings
from .render import SimCameras
from .robot import Shape, solve_shape


@dataclass(frozen=True, eq=False)
class Scene:
    rig: Rig
    shape: Shape
    images: dict[str, np.ndarray]
    half_widths_mm: F64  # (M,) each band's true half-width (its segment shortens)
    render: SimRenderSettings
    radii_mm: F64  # (M,) each band's true radius (the cast body's, plus the tape's thickness)
    body_radius_mm: float  # the cast body's true radius (the rig's, plus body_diameter_offset_mm / 2)

    @property
    def positions_mm(self) -> F64:
        return self.shape.marker_positions_mm

    @property
    def axes(self) -> F64:
        return self.shape.marker_axes


def marker_material_mm(rig: Rig) -> F64:
    """(M,) rest arc length from the base to each band's centre."""
    return np.array([rig.robot.segment_base_mm(m.segment) + m.at_mm for m in rig.markers])


def pcc_shape(rig: Rig, bend_deg: object, phi_deg: object, lengths_mm: object) -> Shape:
    """A pure-PCC shape: per segment its bend angle and plane (degrees, in the
    segment's base frame) and its actual length (mm)."""
    theta = np.radians(np.asarray(bend_deg, dtype=np.float64).reshape(-1))
    phi = np.radians(np.asarray(phi_deg, dtype=np.float64).reshape(-1))
    s = np.asarray(lengths_mm, dtype=np.float64).reshape(-1)
    bend = (theta / s)[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])
    settings = dataclasses.replace(rig.sim, weight_n_per_mm=0.0, tip_load_n=0.0)
    rest = np.asarray(rig.robot.segment_lengths_mm, dtype=np.float64)
    return solve_shape(bend, s, rest, settings, marker_material_mm(rig))


def random_shape(rig: Rig, rng: np.random.Generator, max_tilt_deg: float = 50.0,
                 max_shortening: float = 0.12) -> Shape:
    """A random PCC pose with every marker's tilt at most ``max_tilt_deg``,
    tilts spread over the whole range; segments shortened by up to ``max_shortening``."""
    n = rig.robot.n_segments
    rest = np.asarray(rig.robot.segment_lengths_mm, dtype=np.float64)
    target = rng.uniform(0.0, max_tilt_deg)  # tilt of the last marker
    for _ in range(200):
        lengths = rest * (1.0 - rng.uniform(0.0, max_shortening, n))
        # Spread the bend over the segments, the base one usually bending less.
        share = rng.dirichlet(np.ones(n) * 1.5)
        bend = target * share * rng.uniform(0.8, 1.6, n)
        phi = rng.uniform(-180.0, 180.0, n)
        shape = pcc_shape(rig, bend, phi, lengths)
        tilts = tilt_deg(shape.marker_axes)
        if tilts.max() <= max_tilt_deg:
            return shape
    return pcc_shape(rig, np.zeros(n), np.zeros(n), rest)


def true_half_widths(rig: Rig, shape: Shape) -> F64:
    """(M,) half-width of each band: the segment compresses uniformly."""
    rest = np.asarray(rig.robot.segment_lengths_mm, dtype=np.float64)
    return np.array([0.5 * m.width_mm * shape.segment_lengths_mm[m.segment - 1]
                     / rest[m.segment - 1] for m in rig.markers])


def scale_resolution(rig: Rig, size_px: tuple[int, int]) -> Rig:
    """The rig with every camera's sensor resampled to ``size_px`` (K scaled)."""
    cams = []
    for c in rig.cameras:
        sx, sy = size_px[0] / c.size_px[0], size_px[1] / c.size_px[1]
        K = np.asarray(c.K, dtype=np.float64)
        K2 = K.copy()
        K2[0] *= sx
        K2[1] *= sy
        # Pixel centres: (u + 0.5) scales, not u.
        K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        cams.append(dataclasses.replace(c, size_px=size_px, K=_tuple2(K2)))
    return dataclasses.replace(rig, cameras=tuple(cams))


def perturb_cameras(rig: Rig, rng: np.random.Generator, rot_deg: float = 3.0,
                    shift_mm: float = 30.0, distortion: bool = True) -> Rig:
    """Cameras moved off their placement (a rotation of up to ``rot_deg`` about
    a random axis through the camera, a shift of up to ``shift_mm`` per axis)
    and, with ``distortion``, given another lens (k1, k2, p1, p2, k3)."""
    cams = []
    for c in rig.cameras:
        R = cv2.Rodrigues(np.asarray(c.rvec, dtype=np.float64))[0]
        centre = -R.T @ np.asarray(c.tvec_mm, dtype=np.float64)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        dR = cv2.Rodrigues(axis * math.radians(rng.uniform(0.0, rot_deg)))[0]
        R2 = dR @ R
        centre2 = centre + rng.uniform(-shift_mm, shift_mm, 3)
        rvec = cv2.Rodrigues(R2)[0].ravel()
        tvec = -R2 @ centre2
        dist = c.dist
        if distortion:
            dist = (rng.uniform(-0.15, 0.05), rng.uniform(-0.05, 0.12),
                    rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3), rng.uniform(-0.02, 0.02))
        cams.append(dataclasses.replace(
            c, rvec=_tuple3(rvec), tvec_mm=_tuple3(tvec), dist=tuple(float(v) for v in dist)))
    return dataclasses.replace(rig, cameras=tuple(cams))


def ideal_render(base: SimRenderSettings) -> SimRenderSettings:
    """``base`` without what a real rig adds: rings flush with a body of the
    rig's exact diameter, lossless frames, no sway, a plain backdrop."""
    return dataclasses.replace(base, ring_proud_mm=0.0, body_diameter_offset_mm=0.0, jpeg_quality=0,
                               sway_blur_px=0.0, clutter=0)


def random_deviations(base: SimRenderSettings, rng: np.random.Generator) -> SimRenderSettings:
    """``base`` with what a real rig adds, drawn over the ranges a lab meets:
    rings 0.1-0.3 mm proud (tape), the body up to 0.6 mm off its nominal
    diameter either way, a webcam's JPEG at quality 70-85 with 4:2:0 chroma,
    up to 3 px of sway blur, and 3-8 objects on the backdrop, about half in
    the rings' colours."""
    return dataclasses.replace(
        base, ring_proud_mm=rng.uniform(0.1, 0.3), body_diameter_offset_mm=rng.uniform(-0.6, 0.6),
        jpeg_quality=int(rng.integers(70, 86)), sway_blur_px=rng.uniform(0.0, 3.0),
        clutter=int(rng.integers(3, 9)))


def random_render(base: SimRenderSettings, rng: np.random.Generator) -> SimRenderSettings:
    """Lighting from anywhere in front and above, more or less ambient light,
    sensor noise, exposure from dim to clipping, lens blur."""
    az = rng.uniform(-180.0, 180.0)
    el = rng.uniform(-10.0, 70.0)  # above the horizon: -z is up
    light = (math.cos(math.radians(el)) * math.cos(math.radians(az)),
             math.cos(math.radians(el)) * math.sin(math.radians(az)), -math.sin(math.radians(el)))
    return dataclasses.replace(
        base, light_dir=light, ambient=rng.uniform(0.25, 0.5), diffuse=rng.uniform(0.4, 0.8),
        specular=rng.uniform(0.0, 0.25), noise_std=rng.uniform(0.5, 4.0),
        exposure=rng.uniform(0.6, 1.5), blur_px=rng.uniform(0.3, 1.2))


def make_scene(rig: Rig, shape: Shape, render: SimRenderSettings | None = None,
               seed: int = 0) -> Scene:
    """Render ``shape`` with the rig's cameras."""
    settings = render if render is not None else rig.sim.render
    cams = SimCameras(rig, settings, seed=seed)
    images = cams.render(shape)
    return Scene(rig, shape, images, true_half_widths(rig, shape), settings,
                 np.asarray(cams.scene.ring_radii_mm, dtype=np.float64), float(cams.scene.radius_mm))


def random_scene(rig: Rig, rng: np.random.Generator, *, max_tilt_deg: float = 50.0,
                 perturb: bool = True, vary_render: bool = True,
                 supersample: int | None = None) -> Scene:
    """A scene varied in every way the tracker must not care about."""
    r = perturb_cameras(rig, rng) if perturb else rig
    render = random_render(rig.sim.render, rng) if vary_render else rig.sim.render
    if supersample is not None:
        render = dataclasses.replace(render, supersample=supersample)
    shape = random_shape(r, rng, max_tilt_deg)
    return make_scene(r, shape, render, seed=int(rng.integers(0, 2**31 - 1)))


def _tuple3(a: F64) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def _tuple2(a: F64) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in a)

