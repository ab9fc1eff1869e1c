from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from ruanvision.geometry.camera import Camera, look_at
from ruanvision.sim.render import SimCameras
from ruanvision.sim.robot import SimRobot


def ring_mask(image: np.ndarray, rgb) -> np.ndarray:
    """Pixels whose hue is the ring's and that are saturated: a test-side detector."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    target = cv2.cvtColor(np.uint8([[rgb[::-1]]]), cv2.COLOR_BGR2HSV)[0, 0]
    dh = np.abs(hsv[:, :, 0].astype(int) - int(target[0]))
    dh = np.minimum(dh, 180 - dh)
    return (dh < 10) & (hsv[:, :, 1] > 120) & (hsv[:, :, 2] > 40)


@pytest.fixture(scope="module")
def scene(sim_rig):
    robot = SimRobot(sim_rig)
    cams = SimCameras(sim_rig)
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
    cams = SimCameras(sim_rig)
    images = cams.render(shape)
    for name, renderer in cams.renderers.items():
        cam = renderer.camera
        for i, marker in enumerate(sim_rig.markers):
            mask = ring_mask(images[name], marker.color_rgb)
            u, v = cam.project(shape.marker_positions_mm[i])[0]
            xs = np.nonzero(mask)[1]
            assert np.mean(xs) == pytest.approx(u, abs=0.5)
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
    flat = dataclasses.replace(sim_rig.sim.render, noise_std=0.0, blur_px=0.0, ambient=1.0,
                               diffuse=0.0, specular=0.0)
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
            cov = np.clip((image[row_index, :, 1] - bg) / (body_g - bg), 0.0, 1.0)
            lo, hi = int(np.floor(left)), int(np.ceil(right))
            width = cov[lo - 2:lo + 3].sum() + (hi - 2 - (lo + 3)) + cov[hi - 2:hi + 3].sum()
            errors.append(width - (right - left))
    errors = np.asarray(errors)
    assert abs(errors.mean()) < 0.08
    assert np.abs(errors).max() < 0.45


def test_noise_exposure_and_seed(sim_rig):
    robot = SimRobot(sim_rig)
    shape = robot.settled_shape("0/0")
    a = SimCameras(sim_rig, seed=1).render(shape)["front"]
    b = SimCameras(sim_rig, seed=1).render(shape)["front"]
    c = SimCameras(sim_rig, seed=2).render(shape)["front"]
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    patch = a[650:710, 1000:1200].astype(float)
    smooth = cv2.GaussianBlur(patch, (0, 0), 6)
    assert np.std((patch - smooth)[10:-10, 10:-10]) == pytest.approx(2.0, rel=0.3)
    bright = SimCameras(sim_rig, seed=1).render(shape, exposure=3.0)["front"]
    assert bright.mean() > 2.0 * a.mean()
    assert (bright == 255).mean() > 0.01  # over-exposed parts clip


def test_a_camera_looking_away_sees_only_background(sim_rig):
    rvec, tvec = look_at((0, 460, 85), (0, 900, 85))
    away = Camera.create("away", (640, 480), [[800, 0, 320], [0, 800, 240], [0, 0, 1]], [0] * 5, rvec, tvec)
    cams = SimCameras(sim_rig, cameras=[away])
    img = cams.render(SimRobot(sim_rig).settled_shape("0/0"))["away"]
    assert img.std() < 10 and img.max() < 120
