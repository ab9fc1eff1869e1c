"""What the simulated cameras see: the hanging robot rendered into each calibrated view.

The body is a tube swept along the simulated backbone (:class:`~ruanvision.sim.robot.Shape`),
cut into facets whose boundaries fall exactly on the ring bands' and discs'
edges. Facets facing the camera are projected through the camera's full model
(lens distortion included: each facet spans a few pixels, so projecting its
corners is exact to well under 0.01 px), shaded (ambient, Lambert, a little
specular), painted far to near into a supersampled window around the robot,
then box-filtered down: edges carry sub-pixel information as a real sensor's
do. Lens blur, the robot's sway during the exposure, exposure and sensor noise
follow, and the frame is delivered as a USB webcam delivers it: JPEG with 4:2:0
chroma. Light mixes as it does in a camera: the box filter, the lens blur and
the sway average linear light, and the sRGB encoding comes after (so where a
bright surface meets a dark one, the encoded edge lies toward the dark side,
by a few tenths of a pixel with a pixel of blur, as in a real camera's frames).
Images are BGR uint8, as OpenCV reads and writes them.

A real rig is not the rig file: the ring bands (tape) stand a little proud of
the body, the cast body is a few tenths of a millimetre off its nominal
diameter, and the lab's backdrop has things on it in the rings' colours.
``[sim.render]`` draws all of these at realistic defaults
(``ring_proud_mm``, ``body_diameter_offset_mm``, ``clutter``, ``sway_blur_px``,
``jpeg_quality``), so that the default campaign meets what a real one does.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from .._types import F64
from ..geometry.camera import Camera, CameraGroup
from ..rig import Rig
from ..settings import SimRenderSettings
from .robot import Shape

_SHIFT = 8  # fillConvexPoly sub-pixel bits: vertices at 1/256 of a supersampled pixel
_STEP_MM = 2.0  # facet length along the body
_NEAR_MM = 1.0
_FRONT_FACETS = 28  # regular facets across the visible half of each ring
_SIDE_FACET_RAD = math.radians(10.0)  # the facet next to each silhouette point


def _to_linear(srgb: np.ndarray) -> np.ndarray:
    """sRGB levels (0-255, float32) -> linear light (0-1): where light mixes."""
    c = np.maximum(srgb, 0.0) * np.float32(1.0 / 255.0)
    return np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92).astype(np.float32)


def _to_srgb(lin: np.ndarray) -> np.ndarray:
    """Linear light (0-1) -> sRGB levels (0-255, float32)."""
    c = np.maximum(lin, 0.0)
    return (255.0 * np.where(c > 0.0031308, 1.055 * c ** (1.0 / 2.4) - 0.055, 12.92 * c)).astype(np.float32)


_LINEAR_LUT = _to_linear(np.arange(256, dtype=np.float32))  # uint8 sRGB -> linear


@dataclass(frozen=True)
class _Band:
    start_mm: float  # material coordinate
    end_mm: float
    bgr: tuple[int, int, int]
    radius_mm: float


class SceneModel:
    """The rig's fixed appearance: body radius, ring bands, joint discs, base mount.

    ``radius_mm`` is the cast body's (the rig's diameter plus
    ``body_diameter_offset_mm``), ``ring_radii_mm`` each marker's band's (the
    body's plus ``ring_proud_mm``): the truth that the tracker estimates.
    """

    def __init__(self, rig: Rig, settings: SimRenderSettings | None = None) -> None:
        s = settings if settings is not None else rig.sim.render
        self.settings = s
        robot = rig.robot
        self.radius_mm = (robot.diameter_mm + s.body_diameter_offset_mm) / 2.0
        if self.radius_mm <= 0:
            raise ValueError(f"[sim.render] body_diameter_offset_mm {s.body_diameter_offset_mm:g} "
                             f"leaves no body of diameter_mm {robot.diameter_mm:g}")
        self.ring_radii_mm = tuple(self.radius_mm + s.ring_proud_mm for _ in rig.markers)
        self.ring_bgrs = tuple(_bgr(m.color_rgb) for m in rig.markers)
        self.length_mm = robot.length_mm
        ends = np.cumsum(robot.segment_lengths_mm)
        t = s.disc_thickness_mm
        # The printed discs are made to the rig's nominal diameter, not the cast body's.
        disc_r = robot.diameter_mm / 2.0 + s.disc_overhang_mm
        bands = [
            _Band(robot.segment_base_mm(m.segment) + m.at_mm - m.width_mm / 2,
                  robot.segment_base_mm(m.segment) + m.at_mm + m.width_mm / 2,
                  _bgr(m.color_rgb), r)
            for m, r in zip(rig.markers, self.ring_radii_mm, strict=True)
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
                r = max(r, b.radius_mm)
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
        if s.clutter:
            _draw_clutter(self.background, self._clutter_zone(), scene, s.clutter, self._rng)
        self._noise_pool = self._rng.standard_normal((h + 61, w + 67, 3)).astype(np.float32)
        self.base_quads, self.base_colours, self.base_polys = self._base_mount()

    # -- fixed parts --------------------------------------------------------
    def _background(self, w: int, h: int) -> np.ndarray:
        """A backdrop with a soft vertical gradient and vignetting, float32 BGR."""
        bg = np.asarray(self.scene.settings.background_rgb[::-1], dtype=np.float32)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        grad = 1.08 - 0.16 * yy / h
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        vignette = 1.0 - 0.12 * r2
        return (bg[None, None, :] * (grad * vignette)[:, :, None]).astype(np.float32)

    def _clutter_zone(self) -> tuple[F64, float]:
        """Where the backdrop is kept clear: the image of the robot's axis (K, 2)
        and a half-width (px) that covers where the robot can swing."""
        length = self.scene.length_mm
        axis = np.column_stack([np.zeros(25), np.zeros(25), np.linspace(-20.0, length + 10.0, 25)])
        px = self.camera.project(axis)
        depth = float(np.median(self.camera.to_camera(axis)[:, 2]))
        f = float(self.camera.K[0, 0])
        reach_mm = 0.5 * length + self.scene.radius_mm + 15.0
        return px[np.isfinite(px).all(axis=1)], reach_mm * f / max(depth, 1.0)

    def _base_mount(self) -> tuple[F64, F64, list[tuple[F64, F64]]]:
        """The fixed base, a wide dark cylinder above the robot (z < 0), as seen by this camera:
        side quads (Q, 4, 3) with their colours (Q, 3), and its lower face as a polygon."""
        r = self.scene.radius_mm * 2.0
        n = 48
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
        top = np.column_stack([ring, np.full(n, -25.0)])
        bottom = np.column_stack([ring, np.zeros(n)])
        j = (np.arange(n) + 1) % n
        quads = np.stack([top, top[j], bottom[j], bottom], axis=1)
        mid = ang + np.pi / n
        normals = np.column_stack([np.cos(mid), np.sin(mid), np.zeros(n)])
        view = quads.mean(axis=1) - self.eye
        front = np.einsum("ij,ij->i", normals, view) < 0
        base = np.asarray(self.scene.base_bgr, dtype=np.float64)
        colours = self._lit(np.broadcast_to(base, (int(front.sum()), 3)), normals[front], view[front])
        polys: list[tuple[F64, F64]] = []
        face_n = np.array([0.0, 0.0, 1.0])
        if np.dot(face_n, -self.eye) < 0:  # the camera is below the base: it sees the lower face
            polys.append((bottom, self._lit(base[None], face_n[None], (-self.eye)[None])[0]))
        return quads[front], colours, polys

    def _lit(self, colours: F64, normals: F64, view: F64) -> F64:
        """Colours (N, 3) BGR of facets with unit normals (N, 3) seen along
        eye-to-surface vectors (N, 3), lit: each colour times its ambient and
        Lambert light, plus the specular highlight, which is the light's colour
        (white) added to it, as a dielectric's (tape, silicone, PLA) is."""
        s = self.scene.settings
        lam = np.clip(normals @ self.light, 0.0, None)
        v = -view / np.linalg.norm(view, axis=1, keepdims=True)
        half = self.light[None, :] + v
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        spec = np.clip(np.einsum("ij,ij->i", normals, half), 0.0, None) ** 24
        return colours * (s.ambient + s.diffuse * lam)[:, None] + (s.specular * 255.0 * spec)[:, None]

    # -- one frame ------------------------------------------------------------
    def _tube(self, centres: F64, rots: F64) -> tuple[F64, F64, F64]:
        """The visible facets of the body: quads (Q, 4, 3) world mm, normals (Q, 3), albedo (Q, 3).

        Each ring's vertices start and end exactly at the points where the camera's
        rays graze the tube, so the silhouette has no facet error; facets 10 degrees
        wide flank them (narrower ones would project to slivers thinner than a pixel),
        and the rest of the visible half-ring is cut into regular facets.
        """
        scene = self.scene
        radius = scene.piece_radius  # (P,)
        ends = np.stack([np.arange(len(radius)), np.arange(1, len(radius) + 1)], axis=1)  # (P, 2)
        c = centres[ends]  # (P, 2, 3)
        u = rots[ends][..., 0]
        v = rots[ends][..., 1]
        rel = c - self.eye
        a_ = np.einsum("pki,pki->pk", rel, u)
        b_ = np.einsum("pki,pki->pk", rel, v)
        dist = np.hypot(a_, b_)
        # The normal n(a) faces the eye where rel.n(a) + r < 0: an arc centred away from it.
        gamma = np.arccos(np.clip(-radius[:, None] / np.maximum(dist, 1e-9), -1.0, 1.0))
        start = np.arctan2(b_, a_) + gamma
        span = 2 * np.pi - 2 * gamma  # < pi: the visible part of each ring
        m = _FRONT_FACETS
        side = np.minimum(_SIDE_FACET_RAD, span / 4)
        frac = np.arange(m + 1) / m
        offsets = np.concatenate([
            np.zeros((*span.shape, 1)),
            side[..., None] + (span - 2 * side)[..., None] * frac,
            span[..., None]], axis=-1)  # (P, 2, m + 3)
        ang = start[..., None] + offsets
        cos, sin = np.cos(ang)[..., None], np.sin(ang)[..., None]
        verts = c[:, :, None, :] + radius[:, None, None, None] * (cos * u[:, :, None, :]
                                                                   + sin * v[:, :, None, :])
        a0, a1 = verts[:, 0], verts[:, 1]  # (P, m + 3, 3)
        quads = np.stack([a0[:, :-1], a0[:, 1:], a1[:, 1:], a1[:, :-1]], axis=2)  # (P, m+2, 4, 3)
        mid = 0.5 * (ang[..., :-1] + ang[..., 1:]).mean(axis=1)  # (P, m + 2)
        um, vm = u.mean(axis=1), v.mean(axis=1)
        normals = np.cos(mid)[..., None] * um[:, None, :] + np.sin(mid)[..., None] * vm[:, None, :]
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
        albedo = np.broadcast_to(scene.piece_bgr[:, None, :], normals.shape)
        return quads.reshape(-1, 4, 3), normals.reshape(-1, 3), albedo.reshape(-1, 3)

    def _faces(self, centres: F64, rots: F64) -> tuple[F64, F64, F64, list[tuple[F64, F64]]]:
        """Disc faces where the radius steps (annulus quads) and the tip's end cap (polygon)."""
        scene = self.scene
        cs = scene.cos_sin
        n_f = len(cs)
        j = (np.arange(n_f) + 1) % n_f
        radius = scene.piece_radius
        quads, normals, albedo = [], [], []
        caps: list[tuple[F64, F64]] = []
        for k in range(1, len(scene.knots_mm)):
            r_prev = radius[k - 1]
            r_next = radius[k] if k < len(radius) else 0.0
            if abs(r_next - r_prev) < 1e-9:
                continue
            facing = rots[k, :, 2] if r_next < r_prev else -rots[k, :, 2]
            if np.dot(facing, centres[k] - self.eye) >= 0:
                continue  # seen from behind
            dirs = cs[:, :1] * rots[k, :, 0] + cs[:, 1:] * rots[k, :, 1]
            colour = scene.piece_bgr[k - 1] if r_next < r_prev else scene.piece_bgr[k]
            r_in, r_out = sorted((r_prev, r_next))
            outer = centres[k] + dirs * (r_out * scene.facet_scale)
            if r_in == 0.0:
                caps.append((outer, self._lit(np.asarray(colour, np.float64)[None], facing[None],
                                              (centres[k] - self.eye)[None])[0]))
                continue
            inner = centres[k] + dirs * (r_in * scene.facet_scale)
            quads.append(np.stack([outer, outer[j], inner[j], inner], axis=1))
            normals.append(np.repeat(facing[None], n_f, axis=0))
            albedo.append(np.repeat(colour[None], n_f, axis=0))
        if not quads:
            return np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros((0, 3)), caps
        return np.concatenate(quads), np.concatenate(normals), np.concatenate(albedo), caps

    def render(self, shape: Shape, *, exposure: float | None = None,
               noise_std: float | None = None) -> np.ndarray:
        """(H, W, 3) BGR uint8 image of ``shape``."""
        s = self.scene.settings
        cam = self.camera
        w, h = cam.size_px
        ss = s.supersample
        centres, rots = shape.at_material(self.scene.knots_mm)
        tq, tn, ta = self._tube(centres, rots)
        fq, fn, fa, caps = self._faces(centres, rots)
        quads = np.concatenate([tq, fq, self.base_quads])
        normals = np.concatenate([tn, fn])
        lit = self._lit(np.concatenate([ta, fa]), normals, quads[: len(normals)].mean(axis=1) - self.eye)
        colours = np.concatenate([lit, self.base_colours])
        polys = [*caps, *self.base_polys]
        n_q = len(quads)
        pts3 = np.concatenate([quads.reshape(-1, 3), *[p for p, _ in polys]])
        depth = cam.to_camera(pts3)[:, 2]
        px = cam.project(pts3)
        ok = np.isfinite(px).all(axis=1) & (depth > _NEAR_MM)
        img = self.background.copy()
        if not ok.any():
            return self._finish(img, None, exposure, noise_std)
        lo = np.floor(px[ok].min(axis=0)) - 4
        hi = np.ceil(px[ok].max(axis=0)) + 5
        x0, y0 = int(max(0, lo[0])), int(max(0, lo[1]))
        x1, y1 = int(min(w, hi[0])), int(min(h, hi[1]))
        if x1 <= x0 or y1 <= y0:
            return self._finish(img, None, exposure, noise_std)
        # Pixel (u, v) covers [u - 0.5, u + 0.5]; supersampled pixel i's centre sits at
        # x0 - 0.5 + (i + 0.5) / ss in image pixels.
        sub = (px - [x0, y0] + 0.5) * ss - 0.5
        canvas = np.empty(((y1 - y0) * ss, (x1 - x0) * ss, 4), np.uint8)
        canvas[:, :, :3] = cv2.resize(np.round(img[y0:y1, x0:x1]).astype(np.uint8),
                                      ((x1 - x0) * ss, (y1 - y0) * ss),
                                      interpolation=cv2.INTER_NEAREST)
        canvas[:, :, 3] = 0  # painted or not, for closing pinholes
        q_ok = ok[: 4 * n_q].reshape(n_q, 4).all(axis=1)
        q_depth = depth[: 4 * n_q].reshape(n_q, 4).mean(axis=1)
        idx = np.flatnonzero(q_ok)
        q_fix, q_area = _for_canvas(sub[: 4 * n_q].reshape(n_q, 4, 2)[idx])
        items = [(q_depth[i], q_fix[k], (*colours[i], 255.0), float(q_area[k])) for k, i in enumerate(idx)]
        off = 4 * n_q
        for poly, colour in polys:
            sl = slice(off, off + len(poly))
            if ok[sl].all():
                fixed, area = _for_canvas(sub[sl][None])
                items.append((float(depth[sl].mean()), fixed[0], (*colour, 255.0), float(area[0])))
            off += len(poly)
        items.sort(key=lambda it: -it[0])
        for _, fixed_poly, paint, thin_area in items:
            if thin_area > 0.0:
                _paint_thin(canvas, fixed_poly, paint[:3], thin_area)
            else:
                cv2.fillConvexPoly(canvas, fixed_poly, paint, cv2.LINE_8, _SHIFT)
        _close_pinholes(canvas)
        # A pixel sums the light that falls on it: the box filter averages linear
        # light, not the sRGB levels (averaged in sRGB, an edge between a bright
        # and a dark surface would sit where a real sensor does not put it).
        img[y0:y1, x0:x1] = _to_srgb(cv2.resize(_LINEAR_LUT[canvas[:, :, :3]], (x1 - x0, y1 - y0),
                                                interpolation=cv2.INTER_AREA))
        return self._finish(img, (x0, y0, x1, y1), exposure, noise_std)

    def _finish(self, img: np.ndarray, roi: tuple[int, int, int, int] | None,
                exposure: float | None, noise_std: float | None) -> np.ndarray:
        s = self.scene.settings
        h, w = img.shape[:2]
        sway = self._rng.uniform(0.0, s.sway_blur_px) if s.sway_blur_px > 0 else 0.0
        if roi is not None and (s.blur_px > 0 or sway > 0.3):
            m = math.ceil(4 * s.blur_px + sway) + 1
            x0, y0, x1, y1 = max(0, roi[0] - m), max(0, roi[1] - m), min(w, roi[2] + m), min(h, roi[3] + m)
            patch = _to_linear(img[y0:y1, x0:x1])  # the optics and the motion blur light
            if sway > 0.3:
                # The hanging robot sways mostly sideways: a short line blur, mostly horizontal.
                patch = cv2.filter2D(patch, -1, _line_kernel(sway, self._rng.normal(0.0, 0.35)),
                                     borderType=cv2.BORDER_REPLICATE)
            if s.blur_px > 0:
                patch = cv2.GaussianBlur(patch, (0, 0), s.blur_px)
            img[y0:y1, x0:x1] = _to_srgb(patch)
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
        out = cv2.convertScaleAbs(cv2.max(img, 0.0), alpha=float(gain))
        if s.jpeg_quality > 0:
            out = webcam_jpeg(out, s.jpeg_quality, s.jpeg_chroma)
        return out


_SAMPLING = {"4:2:0": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420, "4:2:2": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
             "4:4:4": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444}


def webcam_jpeg(image: np.ndarray, quality: int, chroma: str = "4:2:0") -> np.ndarray:
    """``image`` (BGR uint8) as a USB webcam's MJPEG delivers it: JPEG with 4:2:0
    chroma (colour at half resolution each way; ``chroma`` "4:2:2": half across
    only, as some UVC webcams send it; "4:4:4": full), decoded again."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality),
                                           cv2.IMWRITE_JPEG_SAMPLING_FACTOR, _SAMPLING[chroma]])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
        raise RuntimeError("cv2.imencode failed on a rendered frame")
    return np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR), dtype=np.uint8)


def _line_kernel(length_px: float, angle_rad: float) -> np.ndarray:
    """A normalised float32 kernel: a line ``length_px`` long at ``angle_rad``
    from the image's +x, its samples splatted bilinearly (so that sub-pixel
    lengths and any angle blur as they should)."""
    half = math.ceil(0.5 * length_px) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float64)
    n = max(8, int(8 * length_px))
    t = (np.arange(n) + 0.5) / n - 0.5
    xs = half + t * length_px * math.cos(angle_rad)
    ys = half + t * length_px * math.sin(angle_rad)
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                        (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (y0 + dy, x0 + dx), wgt)
    return (k / k.sum()).astype(np.float32)


def _draw_clutter(background: np.ndarray, zone: tuple[F64, float], scene: SceneModel, count: int,
                  rng: np.random.Generator) -> None:
    """Paint ``count`` objects on a float32 BGR backdrop, in place: tape rolls,
    cables, labels and cloth, about half of them in the rings' own colours,
    each shaded by a gradient; none within the zone where the robot swings
    (``zone``: the image of its axis and a half-width, px)."""
    h, w = background.shape[:2]
    axis_px, half = zone
    palette = [np.asarray(c, np.float64) for c in scene.ring_bgrs]
    others = [(40, 180, 60), (30, 200, 230), (200, 60, 200), (40, 120, 240), (200, 170, 40)]
    placed = 0
    for _ in range(count * 30):
        if placed == count:
            break
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        size = rng.uniform(0.03, 0.12) * min(w, h)
        if len(axis_px):
            gap = float(np.min(np.hypot(axis_px[:, 0] - cx, axis_px[:, 1] - cy)))
            if gap < half + size:
                continue
        if palette and rng.random() < 0.55:
            colour = palette[int(rng.integers(len(palette)))] * rng.uniform(0.7, 1.1)
        else:
            colour = np.asarray(others[int(rng.integers(len(others)))], np.float64)
        mask = np.zeros((h, w), np.uint8)
        kind = int(rng.integers(4))
        centre = (round(cx * 16), round(cy * 16))
        if kind == 0:  # a roll of tape: an annulus seen at an angle
            axes = (int(size * 16), int(size * rng.uniform(0.4, 1.0) * 16))
            ang = float(rng.uniform(0, 180))
            cv2.ellipse(mask, centre, axes, ang, 0, 360, 255, -1, cv2.LINE_AA, 4)
            inner = (int(axes[0] * 0.55), int(axes[1] * 0.55))
            cv2.ellipse(mask, centre, inner, ang, 0, 360, 0, -1, cv2.LINE_AA, 4)
        elif kind == 1:  # a cable: a thick curve
            t = np.linspace(0, 1, 30)
            a = rng.uniform(0, 2 * np.pi)
            pts = np.column_stack([cx + 2.5 * size * (t - 0.5) * math.cos(a)
                                   + 0.3 * size * np.sin(6 * t + a),
                                   cy + 2.5 * size * (t - 0.5) * math.sin(a)
                                   + 0.3 * size * np.cos(5 * t)])
            cv2.polylines(mask, [np.round(pts * 16).astype(np.int32)], False, 255,
                          max(2, int(rng.uniform(0.05, 0.15) * size)), cv2.LINE_AA, 4)
        else:  # a label or a patch of cloth: a rotated quadrilateral
            a = rng.uniform(0, np.pi)
            sx, sy = size * rng.uniform(0.4, 1.2), size * rng.uniform(0.2, 0.9)
            corners = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]])
            corners += rng.normal(0, 0.1 * size, corners.shape) * (kind == 3)
            rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
            poly = corners @ rot.T + [cx, cy]
            cv2.fillPoly(mask, [np.round(poly * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
        alpha = mask.astype(np.float32) / 255.0
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        g = rng.normal(0, 1, 2)
        shade = 1.0 + 0.25 * ((xx - cx) * g[0] + (yy - cy) * g[1]) / (size * 2.0)
        paint = colour[None, None, :].astype(np.float32) * np.clip(shade, 0.6, 1.3)[:, :, None]
        background *= 1.0 - alpha[:, :, None]
        background += alpha[:, :, None] * paint
        placed += 1


def _area(polys: F64) -> F64:
    """(N,) areas of polygons (N, V, 2)."""
    nxt = np.roll(polys, -1, axis=1)
    return 0.5 * np.abs(np.sum(polys[..., 0] * nxt[..., 1] - nxt[..., 0] * polys[..., 1], axis=1))


def _paint_thin(canvas: np.ndarray, fixed_poly: np.ndarray, colour: Sequence[float], area: float) -> None:
    """Paint a polygon thinner than a pixel of the canvas (a face seen nearly
    edge-on, the step of a ring's tape) with its coverage: OpenCV fills at
    least a pixel-wide line, so its pixels take the colour mixed with what is
    beneath, in linear light, in the proportion of the polygon's area to the
    pixels filled. Painting it solid would widen it to a whole pixel."""
    h, w = canvas.shape[:2]
    x0 = max(0, int(fixed_poly[:, 0].min() >> _SHIFT) - 1)
    y0 = max(0, int(fixed_poly[:, 1].min() >> _SHIFT) - 1)
    x1 = min(w, int(fixed_poly[:, 0].max() >> _SHIFT) + 2)
    y1 = min(h, int(fixed_poly[:, 1].max() >> _SHIFT) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.fillConvexPoly(mask, fixed_poly - np.array([x0 << _SHIFT, y0 << _SHIFT], np.int32), 1,
                       cv2.LINE_8, _SHIFT)
    sel = mask.astype(bool)
    n = int(sel.sum())
    if n == 0:
        return
    alpha = min(1.0, area / n)
    region = canvas[y0:y1, x0:x1]
    below = _LINEAR_LUT[region[..., :3][sel]]
    paint = _to_linear(np.asarray(colour, np.float32))
    mixed = np.round(_to_srgb(alpha * paint + (1.0 - alpha) * below))
    region[..., :3][sel] = np.clip(mixed, 0, 255).astype(np.uint8)
    region[..., 3][sel] = 255


def _for_canvas(polys: F64) -> tuple[np.ndarray, F64]:
    """Polygons (N, V, 2) in canvas pixels -> their vertices for
    ``cv2.fillConvexPoly`` (fixed point, eroded: :func:`_erode_for_opencv`) and
    (N,) the area of each one too thin to erode, which :func:`_paint_thin`
    paints (0 for the others, filled solid)."""
    eroded, thin = _erode_for_opencv(polys)
    return _to_fixed(eroded), np.where(thin, _area(polys), 0.0)


def _erode_for_opencv(polys: F64) -> tuple[F64, np.ndarray]:
    """Shrink convex polygons (N, V, 2), in pixels, by what OpenCV's filling adds.

    ``cv2.fillConvexPoly`` also draws the outline, rounding it to whole pixels:
    a polygon comes out half a pixel too big along each edge's minor axis. Moving
    every edge inward by that much makes the fill the set of pixel centres
    inside the true polygon (measured on random quads: 0.03 px of residual
    outward bias instead of 0.5), so that silhouettes and band edges land where
    the geometry puts them. Polygons too thin to survive are left as they are;
    which they are (N,) is returned with the polygons.
    """
    v = polys.shape[1]
    nxt_i = (np.arange(v) + 1) % v
    prv_i = (np.arange(v) - 1) % v
    nxt = polys[:, nxt_i]
    e = nxt - polys
    area = np.sum(polys[..., 0] * nxt[..., 1] - nxt[..., 0] * polys[..., 1], axis=1)
    n = np.stack([-e[..., 1], e[..., 0]], axis=-1) * np.sign(area)[:, None, None]
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.where(length > 1e-12, length, 1.0)
    c = np.sum(n * polys, axis=-1) + 0.5 * np.maximum(np.abs(n[..., 0]), np.abs(n[..., 1]))
    n0, c0 = n[:, prv_i], c[:, prv_i]
    det = n0[..., 0] * n[..., 1] - n0[..., 1] * n[..., 0]
    safe = np.abs(det) > 1e-9
    det = np.where(safe, det, 1.0)
    out = np.stack([(c0 * n[..., 1] - c * n0[..., 1]) / det,
                    (n0[..., 0] * c - n[..., 0] * c0) / det], axis=-1)
    # Degenerate corners (collinear or zero-length edges) keep their vertex.
    out = np.where(safe[..., None], out, polys)
    o_nxt = out[:, nxt_i]
    shrunk = np.sum(out[..., 0] * o_nxt[..., 1] - o_nxt[..., 0] * out[..., 1], axis=1)
    keep = (np.sign(shrunk) != np.sign(area)) | (np.abs(shrunk) > np.abs(area))
    out[keep] = polys[keep]
    return out, keep


def _to_fixed(polys: F64) -> np.ndarray:
    return np.round(polys * (1 << _SHIFT)).astype(np.int32)


def _close_pinholes(canvas: np.ndarray) -> None:
    """Fill the odd unpainted pixel left between two adjacent facets (both shrunk).

    Channel 3 marks painted pixels; a pixel unpainted but closed in by painted
    ones takes the mean colour of its painted neighbours.
    """
    painted = (canvas[:, :, 3] > 0).astype(np.uint8)
    closed = cv2.morphologyEx(painted, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    holes = (closed > 0) & (painted == 0)
    if holes.any():
        ys, xs = np.nonzero(holes)
        h, w = painted.shape
        total = np.zeros((len(ys), 3))
        count = np.zeros(len(ys))
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            yy, xx = np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)
            ok = painted[yy, xx] > 0
            total[ok] += canvas[yy[ok], xx[ok], :3]
            count += ok
        canvas[ys, xs, :3] = np.round(total / np.maximum(count, 1)[:, None]).astype(np.uint8)


class SimCameras:
    """Every camera of a rig, rendering the same shape."""

    def __init__(self, rig: Rig, settings: SimRenderSettings | None = None, seed: int | None = None,
                 cameras: CameraGroup | None = None) -> None:
        self.scene = SceneModel(rig, settings)
        base_seed = rig.sim.seed if seed is None else seed
        cams = cameras if cameras is not None else CameraGroup.from_rig(rig)
        self.renderers = {c.name: CameraRenderer(c, self.scene, seed=base_seed * 7919 + i + 1)
                          for i, c in enumerate(cams)}

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.renderers)

    def render(self, shape: Shape, **kwargs: float) -> dict[str, np.ndarray]:
        return {name: r.render(shape, **kwargs) for name, r in self.renderers.items()}
