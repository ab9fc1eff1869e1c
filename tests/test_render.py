from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from ruanvision.geometry.camera import Camera, look_at
from ruanvision.sim.render import SimCameras, _line_kernel, webcam_jpeg
from ruanvision.sim.robot import SimRobot
from ruanvision.sim.scenes import ideal_render


def ring_mask(image: np.ndarray, rgb) -> np.ndarray:
    """Pixels whose hue is the ring's and that are saturated: a test-side detector."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    target = cv2.cvtColor(np.uint8([[rgb[::-1]]]), cv2.COLOR_BGR2HSV)[0, 0]
    dh = np.abs(hsv[:, :, 0].astype(int) - int(target[0]))
    dh = np.minimum(dh, 180 - dh)
    return (dh < 10) & (hsv[:, :, 1] > 120) & (hsv[:, :, 2] > 40)


@pytest.fixture(scope="module")
def scene(sim_rig):
    """The geometry alone: rings flush with a body of the rig's diameter, a plain backdrop."""
    robot = SimRobot(sim_rig)
    cams = SimCameras(sim_rig, ideal_render(sim_rig.sim.render))
    shape = robot.settled_shape("A/BC")
    return sim_rig, cams, shape, cams.render(shape)


def test_images_have_the_rig_size_and_type(scene):
    rig, _, _, images = scene
    assert set(images) == set(rig.camera_names)
    for cam in rig.cameras:
        img = images[cam.name]
        assert img.shape == (cam.size_px[1], cam.size_px[0], 3) and img.dtype == np.uint8


def test_rings_land_where_the_geometry_says(scene):
    """Bent: every ring's projected centre lies within its band's pixels, and the band
    spans the body's projected width at the ring."""
    rig, cams, shape, images = scene
    for name, renderer in cams.renderers.items():
        cam = renderer.camera
        for i, marker in enumerate(rig.markers):
            mask = ring_mask(images[name], marker.color_rgb)
            ys, xs = np.nonzero(mask)
            assert len(xs) > 300, (name, marker.name)
            u, v = cam.project(shape.marker_positions_mm[i])[0]
            assert xs.min() - 1 <= u <= xs.max() + 1 and ys.min() - 1 <= v <= ys.max() + 1
            f = cam.K[0, 0] / cam.to_camera(shape.marker_positions_mm[i])[0, 2]
            extent = np.ptp(xs) if abs(shape.marker_axes[i] @ cam.R[0]) < 0.5 else np.ptp(ys)
            assert extent == pytest.approx(30.0 * f, rel=0.12), (name, marker.name)


def test_rest_rings_are_centred_and_as_wide_as_the_band(sim_rig):
    shape = SimRobot(sim_rig).settled_shape("0/0")
    cams = SimCameras(sim_rig, ideal_render(sim_rig.sim.render))
    images = cams.render(shape)
    for name, renderer in cams.renderers.items():
        cam = renderer.camera
        for i, marker in enumerate(sim_rig.markers):
            mask = ring_mask(images[name], marker.color_rgb)
            u, v = cam.project(shape.marker_positions_mm[i])[0]
            xs = np.nonzero(mask)[1]
            # Within a pixel (a ring 1 mm off its place is 2 px off): the hue mask
            # loses part of the shaded end, whose blurred pixels, mixed in linear
            # light as a camera mixes them, take the backdrop's hue.
            assert np.mean(xs) == pytest.approx(u, abs=1.0)
            # Seen from the side, the band's image height is its width in mm.
            col = mask[:, round(u)]
            rows = np.nonzero(col)[0]
            f = cam.K[1, 1] / cam.to_camera(shape.marker_positions_mm[i])[0, 2]
            assert len(rows) == pytest.approx(marker.width_mm * f, abs=2.5)
            assert rows.min() < v < rows.max()


def test_body_silhouette_is_where_rays_graze_the_body(sim_rig):
    """Edges carry sub-pixel truth: over sub-pixel shifts of the image, the body's
    rendered width (summed coverage) is the projected distance between the points
    where rays graze the cylinder, without bias."""
    shape = SimRobot(sim_rig).settled_shape("0/0")
    flat = dataclasses.replace(ideal_render(sim_rig.sim.render), noise_std=0.0, blur_px=0.0,
                               ambient=1.0, diffuse=0.0, specular=0.0)
    body_g = float(flat.body_rgb[1])
    base = Camera.from_spec(sim_rig.camera("front"))
    errors = []
    for shift in np.linspace(0.0, 1.0, 5, endpoint=False):
        K = base.K.copy()
        K[0, 2] += shift
        K[1, 2] += 0.7 * shift
        cam = Camera.create("f", base.size_px, K, base.dist, base.rvec, base.tvec_mm)
        renderer = SimCameras(sim_rig, settings=flat, cameras=[cam]).renderers["f"]
        image = renderer.render(shape)
        d = np.linalg.norm(cam.center_mm[:2])
        a, b = 15.0**2 / d, 15.0 * np.sqrt(1 - (15.0 / d) ** 2)
        for z in np.linspace(5.0, 68.0, 8):  # along segment 1, away from rings and discs
            left, right = cam.project([[-b, a, z], [b, a, z]])[:, 0]
            row_index = round(cam.project([[0, 0, z]])[0, 1])
            bg = renderer.background[row_index, :, 1].astype(float)
            # Coverage is linear in light (pixels sum it; sRGB encodes it after).
            cov = np.clip((_linear(image[row_index, :, 1]) - _linear(bg)) / (_linear(body_g) - _linear(bg)),
                          0.0, 1.0)
            lo, hi = int(np.floor(left)), int(np.ceil(right))
            width = cov[lo - 2:lo + 3].sum() + (hi - 2 - (lo + 3)) + cov[hi - 2:hi + 3].sum()
            errors.append(width - (right - left))
    errors = np.asarray(errors)
    assert abs(errors.mean()) < 0.08
    assert np.abs(errors).max() < 0.45


def _linear(levels):
    """sRGB levels (0-255) -> linear light (0-1), the standard's curve."""
    c = np.asarray(levels, dtype=np.float64) / 255.0
    return np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)


def _widths_px(sim_rig, settings, z_mm: float) -> float:
    """The body's (or a band's) rendered width on the row through z on the axis, front camera:
    its summed coverage between backdrop and body, flat light, no noise or blur."""
    flat = dataclasses.replace(settings, noise_std=0.0, blur_px=0.0, ambient=1.0, diffuse=0.0,
                               specular=0.0, sway_blur_px=0.0, jpeg_quality=0, clutter=0)
    renderer = SimCameras(sim_rig, settings=flat).renderers["front"]
    image = renderer.render(SimRobot(sim_rig).settled_shape("0/0"))
    cam = renderer.camera
    row = round(cam.project([[0.0, 0.0, z_mm]])[0, 1])
    bg = _linear(renderer.background[row, :, :])
    line = _linear(image[row])
    x = round(cam.project([[0.0, 0.0, z_mm]])[0, 0])
    cov = np.clip(np.abs(line - bg).sum(axis=1) / np.abs(line[x] - bg[x]).sum(), 0.0, 1.0)
    return float(cov.sum())


def test_tape_rings_stand_proud_of_a_body_off_its_diameter(sim_rig):
    """What a real rig has: the rendered body is diameter_mm + body_diameter_offset_mm wide,
    a band that and twice ring_proud_mm more."""
    cam = Camera.from_spec(sim_rig.camera("front"))
    f = cam.K[0, 0] / 460.0  # the robot's axis is 460 mm in front of the camera
    base = ideal_render(sim_rig.sim.render)
    real = dataclasses.replace(base, ring_proud_mm=0.3, body_diameter_offset_mm=-0.6)
    body_z, band_z = 40.0, 75.0  # mid segment 1, and seg1's band
    body = _widths_px(sim_rig, real, body_z) - _widths_px(sim_rig, base, body_z)
    band = _widths_px(sim_rig, real, band_z) - _widths_px(sim_rig, base, band_z)
    assert body == pytest.approx(-0.6 * f, abs=0.25)
    assert band == pytest.approx((-0.6 + 0.6) * f, abs=0.25)


def test_frames_come_as_a_webcams_jpeg(sim_rig):
    """4:2:0 chroma: colour keeps only half the detail brightness does."""
    shape = SimRobot(sim_rig).settled_shape("A/0")
    quiet = dataclasses.replace(ideal_render(sim_rig.sim.render), noise_std=0.0)
    lossless = SimCameras(sim_rig, quiet, seed=3).render(shape)["front"]
    jpeg = webcam_jpeg(lossless, 80)
    assert jpeg.shape == lossless.shape and jpeg.dtype == np.uint8

    cam = Camera.from_spec(sim_rig.camera("front"))
    u, v = (int(c) for c in cam.project(shape.marker_positions_mm[:1])[0])

    def ycc(img: np.ndarray) -> np.ndarray:
        return cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb).astype(float)[v - 32:v + 32, u - 64:u + 64]

    raw, got = ycc(lossless), ycc(jpeg)
    half = cv2.resize(cv2.resize(raw, (64, 32), interpolation=cv2.INTER_AREA), (128, 64),
                      interpolation=cv2.INTER_LINEAR)
    to_full = np.abs(got - raw).mean(axis=(0, 1))
    to_half = np.abs(got - half).mean(axis=(0, 1))
    assert to_full[0] < 0.7 * to_half[0]  # brightness keeps its full resolution (Y)
    assert to_half[1] < to_full[1] and to_half[2] < to_full[2]  # colour has half (Cr, Cb)
    settings = dataclasses.replace(quiet, jpeg_quality=80)
    again = SimCameras(sim_rig, settings, seed=3).render(shape)["front"]
    assert np.abs(again.astype(int) - lossless.astype(int)).mean() < 3.0

    # 4:2:2 (some UVC webcams' MJPEG): the colour at half resolution across only, nearer
    # the frame halved across than halved both ways; 4:2:0's the other way round (the
    # red chroma, Cr: the band here is red).
    j422 = webcam_jpeg(lossless, 80, "4:2:2")
    half_x = cv2.resize(cv2.resize(raw, (64, 64), interpolation=cv2.INTER_AREA), (128, 64),
                        interpolation=cv2.INTER_LINEAR)
    for img, nearer, farther in ((j422, half_x, half), (jpeg, half, half_x)):
        got = ycc(img)
        near, far = np.abs(got - nearer).mean(axis=(0, 1)), np.abs(got - farther).mean(axis=(0, 1))
        assert near[1] < 0.97 * far[1], (near, far)
    chroma = dataclasses.replace(settings, jpeg_chroma="4:2:2")
    np.testing.assert_array_equal(SimCameras(sim_rig, chroma, seed=3).render(shape)["front"], j422)


def test_sway_blur_kernel_is_a_centred_line_of_its_length():
    for length, angle in ((0.6, 0.0), (2.0, 0.4), (3.0, 1.2)):
        k = _line_kernel(length, angle).astype(float)
        assert k.sum() == pytest.approx(1.0, abs=1e-6)
        ys, xs = np.mgrid[0:k.shape[0], 0:k.shape[1]]
        c = (k.shape[0] - 1) / 2
        mx, my = (k * (xs - c)).sum(), (k * (ys - c)).sum()
        assert abs(mx) < 1e-6 and abs(my) < 1e-6
        along = (xs - c) * np.cos(angle) + (ys - c) * np.sin(angle)
        # A uniform line of length L has variance L^2/12; splatting each sample
        # bilinearly onto the pixel grid adds up to half a square pixel.
        var = (k * along**2).sum()
        assert length**2 / 12 - 0.02 < var < length**2 / 12 + 0.5


def test_clutter_is_on_the_backdrop_beside_the_robot(sim_rig):
    settings = dataclasses.replace(ideal_render(sim_rig.sim.render), clutter=8)
    cams = SimCameras(sim_rig, settings, seed=4)
    images = cams.render(SimRobot(sim_rig).settled_shape("0/0"))
    for name, renderer in cams.renderers.items():
        axis_px, half = renderer._clutter_zone()
        red = ring_mask(images[name], sim_rig.markers[0].color_rgb)
        blue = ring_mask(images[name], sim_rig.markers[1].color_rgb)
        ys, xs = np.nonzero(red | blue)
        gap = np.min(np.hypot(xs[:, None] - axis_px[None, :, 0], ys[:, None] - axis_px[None, :, 1]), axis=1)
        # The rings themselves, and clutter in their colours well clear of where the robot swings.
        assert (gap < 0.5 * half).sum() > 300
        assert (gap > half).sum() > 300, name
        assert not ((gap > 0.5 * half) & (gap < half * 0.9)).any(), name
    plain = SimCameras(sim_rig, ideal_render(sim_rig.sim.render), seed=4).renderers["front"]
    assert not (ring_mask(plain.background.astype(np.uint8), sim_rig.markers[0].color_rgb)).any()


def test_noise_exposure_and_seed(sim_rig):
    robot = SimRobot(sim_rig)
    shape = robot.settled_shape("0/0")
    # Lossless frames: the sensor's noise as the renderer makes it (a webcam's JPEG smooths it).
    settings = ideal_render(sim_rig.sim.render)
    a = SimCameras(sim_rig, settings, seed=1).render(shape)["front"]
    b = SimCameras(sim_rig, settings, seed=1).render(shape)["front"]
    c = SimCameras(sim_rig, settings, seed=2).render(shape)["front"]
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    patch = a[650:710, 1000:1200].astype(float)
    smooth = cv2.GaussianBlur(patch, (0, 0), 6)
    assert np.std((patch - smooth)[10:-10, 10:-10]) == pytest.approx(2.0, rel=0.3)
    bright = SimCameras(sim_rig, settings, seed=1).render(shape, exposure=3.0)["front"]
    assert bright.mean() > 2.0 * a.mean()
    assert (bright == 255).mean() > 0.01  # over-exposed parts clip


def test_a_camera_looking_away_sees_only_background(sim_rig):
    rvec, tvec = look_at((0, 460, 85), (0, 900, 85))
    away = Camera.create("away", (640, 480), [[800, 0, 320], [0, 800, 240], [0, 0, 1]], [0] * 5, rvec, tvec)
    cams = SimCameras(sim_rig, ideal_render(sim_rig.sim.render), cameras=[away])
    img = cams.render(SimRobot(sim_rig).settled_shape("0/0"))["away"]
    assert img.std() < 10 and img.max() < 120


def test_a_face_thinner_than_a_pixel_adds_its_area_of_light_not_a_pixels():
    """A ring's tape step seen nearly edge-on is a sliver a few tenths of a canvas pixel
    wide. OpenCV fills at least a pixel-wide line; painted solid it would be a whole pixel
    wide. Painted with its coverage, the light it adds is its area's, whatever its width."""
    from ruanvision.sim.render import _SHIFT, _erode_for_opencv, _paint_thin, _to_fixed

    for width in (0.1, 0.3, 0.6):
        quad = np.array([[[5.3, 10.0], [45.7, 10.0 + 0.0], [45.7, 10.0 + width], [5.3, 10.0 + width]]])
        quad[0, :, 1] += np.array([0.0, 0.4, 0.4, 0.0])  # a little slanted across the rows
        eroded, thin = _erode_for_opencv(quad)
        assert thin[0]  # too thin for the erosion that compensates OpenCV's outline
        canvas = np.zeros((30, 60, 4), np.uint8)
        _paint_thin(canvas, _to_fixed(eroded)[0], (255.0, 255.0, 255.0), float(40.4 * width))
        light = _linear(canvas[..., :3]).sum(axis=2) / 3.0  # white on black: coverage
        assert light.sum() == pytest.approx(40.4 * width, rel=0.05), width
        solid = np.zeros((30, 60, 4), np.uint8)
        cv2.fillConvexPoly(solid, _to_fixed(eroded)[0], (255, 255, 255, 255), cv2.LINE_8, _SHIFT)
        assert (solid[..., 0] > 0).sum() > 1.5 * 40.4 * width  # what solid painting would add
