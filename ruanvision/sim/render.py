"""What the simulated cameras see: the hanging robot rendered into each calibrated view.

The body is a tube swept along the simulated backbone (:class:`~ruanvision.sim.robot.Shape`),
cut into facets whose boundaries fall exactly on the ring bands' and discs'
edges. Facets facing the camera are projected through the camera's full model
(lens distortion included: each facet spans a few pixels, so projecting its
corners is exact to well under 0.01 px), shaded (ambient, Lambert, a little
specular), painted far to near into a supersampled window around the robot,
then box-filtered down: edges carry sub-pixel information as a real sensor's
do. Lens blur, exposure and sensor noise follow. Images are BGR uint8, as
OpenCV reads and writes them.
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
from ..settings import SimRenderSettings
from .robot import Shape

_SHIFT = 6  # fillConvexPoly sub-pixel bits: vertices at 1/64 of a supersampled pixel
_STEP_MM = 2.0  # facet length along the body
_NEAR_MM = 1.0


@dataclass(frozen=True)
class _Band:
    start_mm: float  # material coordinate
    end_mm: float
    bgr: tuple[int, int, int]
    radius_mm: float


class SceneModel:
    """The rig's fixed appearance: body radius, ring bands, joint discs, base mount."""

    def __init__(self, rig: Rig, settings: SimRenderSettings | None = None) -> None:
        s = settings if settings is not None else rig.sim.render
        self.settings = s
        robot = rig.robot
        self.radius_mm = robot.diameter_mm / 2.0
        self.length_mm = robot.length_mm
        ends = np.cumsum(robot.segment_lengths_mm)
        t = s.disc_thickness_mm
        disc_r = self.radius_mm + s.disc_overhang_mm
        bands = [
            _Band(robot.segment_base_mm(m.segment) + m.at_mm - m.width_mm / 2,
                  robot.segment_base_mm(m.segment) + m.at_mm + m.width_mm / 2,
                  (m.color_rgb[2], m.color_rgb[1], m.color_rgb[0]), self.radius_mm)
            for m in rig.markers
        ]
        disc_bgr = _bgr(s.disc_rgb)
        if t > 0:
            for k, e in enumerate(ends):
                last = k == len(ends) - 1
                bands.append(_Band(e - (t if last else t / 2), e if last else e + t / 2, disc_bgr,
                                   disc_r))
        self.bands = tuple(sorted(bands, key=lambda b: b.start_mm))
        self.body_bgr = _bgr(s.body_rgb)
        self.disc_bgr = disc_bgr
        self.base_bgr = _bgr(s.base_rgb)
        # Breakpoints along the body: regular steps plus every band edge.
        edges = [0.0, self.length_mm]
        for b in self.bands:
            edges += [max(0.0, b.start_mm), min(self.length_mm, b.end_mm)]
        regular = np.linspace(0.0, self.length_mm, max(2, math.ceil(self.length_mm / _STEP_MM)) + 1)
        knots = np.unique(np.round(np.concatenate([regular, edges]), 9))
        # Drop regular knots too close to a band edge (slivers add facets, not accuracy).
        keep = [knots[0]]
        edge_set = np.asarray(edges)
        for k in knots[1:]:
            is_edge = np.min(np.abs(edge_set - k)) < 1e-9
            if is_edge or k - keep[-1] > 0.3:
                if not is_edge and np.min(np.abs(edge_set - k)) < 0.3:
                    continue
                keep.append(k)
        self.knots_mm = np.asarray(keep)
        mids = 0.5 * (self.knots_mm[1:] + self.knots_mm[:-1])
        self.piece_bgr = np.array([self._colour_at(m) for m in mids], dtype=np.float64)
        self.piece_radius = np.array([self._radius_at(m) for m in mids])
        n = s.facets
        ang = (np.arange(n) + 0.5) * (2 * np.pi / n)
        self.cos_sin = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # facet edge directions
        # Inscribed polygon would shrink the silhouette; use the radius whose facets
        # enclose the same area as the circle.
        self.facet_scale = math.sqrt((2 * np.pi / n) / math.sin(2 * np.pi / n))

    def _colour_at(self, m: float) -> tuple[int, int, int]:
        colour = self.body_bgr
        for b in self.bands:
            if b.start_mm <= m <= b.end_mm:
                colour = b.bgr
        return colour

    def _radius_at(self, m: float) -> float:
        r = self.radius_mm
        for b in self.bands:
            if b.start_mm <= m <= b.end_mm:
                r = max(r, b.radius_mm) if b.bgr == self.disc_bgr else r
        return r


def _bgr(rgb: Sequence[int]) -> tuple[int, int, int]:
    return (int(rgb[2]), int(rgb[1]), int(rgb[0]))


class CameraRenderer:
    """Renders one camera's view of the robot."""

    def __init__(self, camera: Camera, scene: SceneModel, seed: int = 0) -> None:
        self.camera = camera
        self.scene = scene
        s = scene.settings
        w, h = camera.size_px
        self._rng = np.random.default_rng(seed)
        light = np.asarray(s.light_dir, dtype=np.float64)
        self.light = light / np.linalg.norm(light)
        self.eye = camera.center_mm
        self.background = self._background(w, h)
        self._noise_pool = self._rng.standard_normal((h + 61, w + 67, 3)).astype(np.float32)
        self.base = self._base_mount()

    # -- fixed parts --------------------------------------------------------
    def _background(self, w: int, h: int) -> np.ndarray:
        """A backdrop with a soft vertical gradient and vignetting, float32 BGR."""
        bg = np.asarray(self.scene.settings.background_rgb[::-1], dtype=np.float32)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        grad = 1.08 - 0.16 * yy / h
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        vignette = 1.0 - 0.12 * r2
        return (bg[None, None, :] * (grad * vignette)[:, :, None]).astype(np.float32)

    def _base_mount(self) -> list[tuple[np.ndarray, tuple[float, float, float], float]]:
        """Polygons of the fixed base: a wide dark cylinder above the robot (z < 0)."""
        r = self.scene.radius_mm * 2.0
        n = 48
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
        top = np.column_stack([ring, np.full(n, -25.0)])
        bottom = np.column_stack([ring, np.zeros(n)])
        polys = []
        for i in range(n):
            j = (i + 1) % n
            quad = np.array([top[i], top[j], bottom[j], bottom[i]])
            normal = np.array([math.cos(ang[i] + np.pi / n), math.sin(ang[i] + np.pi / n), 0.0])
            polys.append((quad, normal))
        polys.append((bottom, np.array([0.0, 0.0, 1.0])))  # its lower face
        out = []
        for quad, normal in polys:
            centre = quad.mean(axis=0)
            if np.dot(normal, centre - self.eye) >= 0:
                continue
            shade = self._shade(normal[None], (centre - self.eye)[None])[0]
            out.append((quad, tuple(np.asarray(self.scene.base_bgr) * shade), 0.0))
        return out

    def _shade(self, normals: F64, view: F64) -> F64:
        """Per-facet light (N,), from unit normals and eye-to-surface vectors."""
        s = self.scene.settings
        lam = np.clip(normals @ self.light, 0.0, None)
        v = -view / np.linalg.norm(view, axis=1, keepdims=True)
        half = self.light[None, :] + v
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        spec = np.clip(np.einsum("ij,ij->i", normals, half), 0.0, None) ** 24
        return s.ambient + s.diffuse * lam + s.specular * spec * 255.0 / 200.0

    # -- one frame ------------------------------------------------------------
    def render(self, shape: Shape, *, exposure: float | None = None,
               noise_std: float | None = None) -> np.ndarray:
        """(H, W, 3) BGR uint8 image of ``shape``."""
        s = self.scene.settings
        scene = self.scene
        cam = self.camera
        w, h = cam.size_px
        ss = s.supersample
        centres, rots = shape.at_material(scene.knots_mm)
        n_f = len(scene.cos_sin)
        # Ring vertices: (K, F, 3), each ring at the radius of the piece it bounds.
        dirs = (rots[:, :, 0][:, None, :] * scene.cos_sin[None, :, 0:1]
                + rots[:, :, 1][:, None, :] * scene.cos_sin[None, :, 1:2])
        polys: list[tuple[np.ndarray, np.ndarray, float]] = []
        # Tube facets piece by piece (discs are wider pieces of the same tube).
        r_lo = np.concatenate([scene.piece_radius, scene.piece_radius[-1:]])
        verts_a = centres[:-1, None, :] + dirs[:-1] * (scene.piece_radius[:, None, None]
                                                       * scene.facet_scale)
        verts_b = centres[1:, None, :] + dirs[1:] * (scene.piece_radius[:, None, None]
                                                     * scene.facet_scale)
        j = (np.arange(n_f) + 1) % n_f
        quads = np.stack([verts_a, verts_a[:, j], verts_b[:, j], verts_b], axis=2)  # (P, F, 4, 3)
        mid_dir = dirs[:-1] + dirs[:-1][:, j] + dirs[1:] + dirs[1:][:, j]
        normals = mid_dir / np.linalg.norm(mid_dir, axis=2, keepdims=True)
        colours = np.broadcast_to(scene.piece_bgr[:, None, :], normals.shape)
        quads = quads.reshape(-1, 4, 3)
        normals = normals.reshape(-1, 3)
        colours = colours.reshape(-1, 3)
        # Annular faces where the radius steps (disc faces) and the tip's end cap.
        caps_q, caps_n, caps_c = [], [], []
        for k in range(1, len(scene.knots_mm)):
            r_prev = r_lo[k - 1]
            r_next = scene.piece_radius[k] if k < len(scene.piece_radius) else 0.0
            if abs(r_next - r_prev) < 1e-9:
                continue
            r_in, r_out = sorted((r_prev, r_next))
            facing = rots[k, :, 2] if r_next < r_prev else -rots[k, :, 2]
            inner = centres[k] + dirs[k] * (r_in * scene.facet_scale)
            outer = centres[k] + dirs[k] * (r_out * scene.facet_scale)
            colour = scene.piece_bgr[k - 1] if r_next < r_prev else scene.piece_bgr[k]
            if r_in == 0.0:
                caps_q.append(outer[None, :, :])
                caps_n.append(facing[None])
                caps_c.append(np.asarray(colour)[None])
                continue
            ann = np.stack([outer, outer[j], inner[j], inner], axis=1)
            caps_q.append(ann)
            caps_n.append(np.repeat(facing[None], n_f, axis=0))
            caps_c.append(np.repeat(np.asarray(colour)[None], n_f, axis=0))
        # Back-face culling and shading of the tube's facets.
        cen = quads.mean(axis=1)
        view = cen - self.eye
        front = np.einsum("ij,ij->i", normals, view) < 0
        quads, normals, colours, view = quads[front], normals[front], colours[front], view[front]
        shade = self._shade(normals, view)
        col = colours * shade[:, None]
        for q, nrm, c in zip(caps_q, caps_n, caps_c, strict=True):
            vv = q.mean(axis=1) - self.eye
            f = np.einsum("ij,ij->i", nrm, vv) < 0
            if f.any():
                sh = self._shade(nrm[f], vv[f])
                for poly, cc in zip(q[f], c[f] * sh[:, None], strict=True):
                    polys.append((poly, cc, 0.0))
        # Project everything in one call, then paint far to near.
        all_polys = [p for p, _, _ in self.base] + [p for p, _, _ in polys]
        all_cols = [c for _, c, _ in self.base] + [c for _, c, _ in polys]
        sizes = [len(p) for p in all_polys]
        pts3 = np.vstack([quads.reshape(-1, 3)] + ([np.vstack(all_polys)] if all_polys else []))
        depth = cam.to_camera(pts3)[:, 2]
        px = cam.project(pts3)
        img = self.background.copy()
        ok = np.isfinite(px).all(axis=1) & (depth > _NEAR_MM)
        if not ok.any():
            return self._finish(img, None, exposure, noise_std)
        lo = np.floor(px[ok].min(axis=0)) - 4
        hi = np.ceil(px[ok].max(axis=0)) + 5
        x0, y0 = int(max(0, lo[0])), int(max(0, lo[1]))
        x1, y1 = int(min(w, hi[0])), int(min(h, hi[1]))
        if x1 <= x0 or y1 <= y0:
            return self._finish(img, None, exposure, noise_std)
        roi_bg = img[y0:y1, x0:x1]
        canvas = cv2.resize(roi_bg, ((x1 - x0) * ss, (y1 - y0) * ss), interpolation=cv2.INTER_NEAREST)
        # Pixel (u, v) covers [u - 0.5, u + 0.5]; supersampled pixel centres sit at
        # (i + 0.5) / ss - 0.5 in image pixels.
        scale = ss * (1 << _SHIFT)
        fix = np.round(((px - [x0, y0]) + 0.5) * scale - 0.5 * (1 << _SHIFT)).astype(np.int64)
        n_q = len(quads)
        q_fix = fix[: 4 * n_q].reshape(n_q, 4, 2)
        q_ok = ok[: 4 * n_q].reshape(n_q, 4).all(axis=1)
        items: list[tuple[float, np.ndarray, tuple[float, ...]]] = []
        q_depth = depth[: 4 * n_q].reshape(n_q, 4).mean(axis=1)
        for i in np.flatnonzero(q_ok):
            items.append((q_depth[i], q_fix[i], tuple(col[i])))
        off = 4 * n_q
        for size, colour in zip(sizes, all_cols, strict=True):
            sl = slice(off, off + size)
            if ok[sl].all():
                items.append((float(depth[sl].mean()), fix[sl], tuple(colour)))
            off += size
        items.sort(key=lambda it: -it[0])
        for _, poly, colour in items:
            cv2.fillConvexPoly(canvas, poly.astype(np.int32), colour, cv2.LINE_8, _SHIFT)
        img[y0:y1, x0:x1] = cv2.resize(canvas, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        return self._finish(img, (x0, y0, x1, y1), exposure, noise_std)

    def _finish(self, img: np.ndarray, roi: tuple[int, int, int, int] | None,
                exposure: float | None, noise_std: float | None) -> np.ndarray:
        s = self.scene.settings
        h, w = img.shape[:2]
        if s.blur_px > 0 and roi is not None:
            m = math.ceil(4 * s.blur_px) + 1
            x0, y0, x1, y1 = max(0, roi[0] - m), max(0, roi[1] - m), min(w, roi[2] + m), min(h, roi[3] + m)
            img[y0:y1, x0:x1] = cv2.GaussianBlur(img[y0:y1, x0:x1], (0, 0), s.blur_px)
        gain = s.exposure if exposure is None else exposure
        std = s.noise_std if noise_std is None else noise_std
        if std > 0:
            dy = int(self._rng.integers(0, 61))
            dx = int(self._rng.integers(0, 67))
            noise = self._noise_pool[dy:dy + h, dx:dx + w]
            if self._rng.random() < 0.5:
                noise = noise[::-1, ::-1]
            img = cv2.scaleAdd(noise, float(std) / gain, img)
        # convertScaleAbs saturates at 255 but mirrors negatives: clamp those first.
        return cv2.convertScaleAbs(cv2.max(img, 0.0), alpha=float(gain))


class SimCameras:
    """Every camera of a rig, rendering the same shape."""

    def __init__(self, rig: Rig, settings: SimRenderSettings | None = None, seed: int | None = None,
                 cameras: Sequence[Camera] | None = None) -> None:
        self.scene = SceneModel(rig, settings)
        base_seed = rig.sim.seed if seed is None else seed
        cams = cameras if cameras is not None else [Camera.from_spec(c) for c in rig.cameras]
        self.renderers = {c.name: CameraRenderer(c, self.scene, seed=base_seed * 7919 + i + 1)
                          for i, c in enumerate(cams)}

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.renderers)

    def render(self, shape: Shape, **kwargs: float) -> dict[str, np.ndarray]:
        return {name: r.render(shape, **kwargs) for name, r in self.renderers.items()}
