"""Per-view detection on rendered scenes: where the bands land, which marker is which, and why not."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ruanvision.errors import TrackingError
from ruanvision.geometry.camera import cameras_from_rig
from ruanvision.rig import parse_rig
from ruanvision.sim.scenes import make_scene, marker_material_mm, pcc_shape
from ruanvision.tracking.detect import colour_groups, detect_view
from ruanvision.tracking.model import BOTTOM, SIDE, TOP, marker_models
from tests.tracking_helpers import angle_deg, signed_distance_px, true_outline_px

# Segment 1 bent 14 deg toward +x (away from the side camera), segment 2 bent back and
# toward -y: every band seen from a few degrees to ~25 degrees off edge-on.
POSE = dict(bend_deg=[14.0, 22.0], phi_deg=[0.0, -120.0], lengths_mm=[78.5, 75.0])


@pytest.fixture(scope="module")
def scene(sim_rig):
    return make_scene(sim_rig, pcc_shape(sim_rig, **POSE), seed=7)


@pytest.fixture(scope="module")
def setup(sim_rig):
    cams = cameras_from_rig(sim_rig)
    return cams, colour_groups(marker_models(sim_rig), sim_rig.tracker)


def test_edges_land_on_the_bands_true_outline(sim_rig, scene, setup):
    cams, groups = setup
    mats = marker_material_mm(sim_rig)
    for cam in cams:
        view = detect_view(scene.images[cam.name], cam, groups, sim_rig.tracker)
        assert set(view.bands) == {"seg1", "seg2"} and not view.missing
        for i, m in enumerate(sim_rig.markers):
            det = view.bands[m.name]
            to_cam = cam.center_mm - scene.positions_mm[i]
            if np.dot(to_cam, scene.axes[i]) > 0 and i == 1:
                continue  # seen from the tip side, seg2's lower edge hides behind the tip disc
            outline = true_outline_px(cam, scene.shape, mats[i], m.width_mm, 15.0)
            d = signed_distance_px(det.edge_points_px, outline)
            for kind in (TOP, BOTTOM, SIDE):
                sel = det.edge_kind == kind
                if kind == SIDE and not sel.any():
                    # Far from edge-on a band is a crescent, its ends slivers: no
                    # silhouettes measured, by design.
                    elevation = np.degrees(np.arcsin(np.dot(to_cam, scene.axes[i])
                                                     / np.linalg.norm(to_cam)))
                    assert abs(elevation) > 10.0, (cam.name, m.name, elevation)
                    continue
                assert sel.sum() >= (8 if kind == SIDE else 25), (cam.name, m.name, kind)
                assert abs(d[sel].mean()) < 0.12, (cam.name, m.name, kind, d[sel].mean())
                assert np.abs(d[sel]).max() < 0.6, (cam.name, m.name, kind, np.abs(d[sel]).max())
            # The rectangle: centred on the ring's image (its silhouettes' midpoints), across
            # the band along the image of the axis, pointing away from the base.
            c_px = cam.project(scene.positions_mm[i][None])[0]
            a_px = cam.project((scene.positions_mm[i] + 2.0 * scene.axes[i])[None])[0] - c_px
            assert np.linalg.norm(det.centre_px - c_px) < 1.0, (cam.name, m.name)
            assert angle_deg(det.axis_dir, a_px) < 2.0
            assert det.width_px < det.length_px / 3
            assert det.corners_px.shape == (4, 2)
            np.testing.assert_allclose(det.corners_px.mean(axis=0), det.centre_px, atol=1e-9)
            assert det.angle_deg == pytest.approx(np.degrees(np.arctan2(det.axis_dir[0], det.axis_dir[1])))


def test_the_blob_centroid_is_where_tilt_biases_it(sim_rig, scene, setup):
    """What the paper's method triangulates: off the ring's image once it tilts toward a camera."""
    cams, groups = setup
    side = cams[1]
    det = detect_view(scene.images["side"], side, groups, sim_rig.tracker).bands["seg1"]
    c_px = side.project(scene.positions_mm[:1])[0]
    assert np.linalg.norm(det.centroid_px - c_px) > 3.0
    assert np.linalg.norm(det.centre_px - c_px) < 1.0


def shared_colour_rig(sim_rig_text: str, n_markers: int = 2):
    """The sim rig with both rings red, and optionally a third red ring mid-segment 2."""
    text = sim_rig_text.replace("color_rgb = [30, 80, 225]", "color_rgb = [220, 40, 35]")
    if n_markers == 3:
        text = text.replace('[[markers]]\nname = "seg2"',
                            '[[markers]]\nname = "mid2"\nsegment = 2\nat_mm = 35.0\nwidth_mm = 6.0\n'
                            'color_rgb = [220, 40, 35]\n\n[[markers]]\nname = "seg2"')
    return parse_rig(text, "shared.toml")


def test_markers_sharing_a_colour_are_told_apart_by_order(sim_rig_text):
    rig = shared_colour_rig(sim_rig_text, 3)
    assert rig.marker_names == ("seg1", "mid2", "seg2")
    groups = colour_groups(marker_models(rig), rig.tracker)
    assert len(groups) == 1 and [m.name for m in groups[0].markers] == ["seg1", "mid2", "seg2"]
    scene = make_scene(rig, pcc_shape(rig, **POSE), seed=3)
    for cam in cameras_from_rig(rig):
        view = detect_view(scene.images[cam.name], cam, groups, rig.tracker)
        assert set(view.bands) == set(rig.marker_names)
        for i, name in enumerate(rig.marker_names):
            c_px = cam.project(scene.positions_mm[i][None])[0]
            assert np.linalg.norm(view.bands[name].centre_px - c_px) < 3.0, (cam.name, name)


def test_a_missing_band_of_a_shared_colour_goes_to_the_right_marker(sim_rig_text):
    rig = shared_colour_rig(sim_rig_text)
    scene = make_scene(rig, pcc_shape(rig, **POSE), seed=3)
    cam = cameras_from_rig(rig)[0]
    groups = colour_groups(marker_models(rig), rig.tracker)
    image = scene.images[cam.name].copy()
    y = int(cam.project(scene.positions_mm[:1])[0, 1])
    image[: y + 20] = 0  # blank everything down to below seg1's band
    view = detect_view(image, cam, groups, rig.tracker)
    assert set(view.bands) == {"seg2"}
    assert "only 1 band(s) of its colour for 2 marker(s)" in view.missing["seg1"]


def test_colours_too_grey_or_too_close_are_refused(sim_rig_text):
    grey = parse_rig(sim_rig_text.replace("color_rgb = [30, 80, 225]", "color_rgb = [120, 120, 125]"),
                     "g.toml")
    with pytest.raises(TrackingError, match="too grey"):
        colour_groups(marker_models(grey), grey.tracker)
    close = parse_rig(sim_rig_text.replace("color_rgb = [30, 80, 225]", "color_rgb = [222, 44, 30]"),
                      "c.toml")
    with pytest.raises(TrackingError, match="cannot be told apart"):
        colour_groups(marker_models(close), close.tracker)


def test_bad_images_give_reasons_not_crashes(sim_rig, scene, setup):
    cams, groups = setup
    cam = cams[0]
    rng = np.random.default_rng(0)
    h, w = 720, 1280
    half = scene.images[cam.name].copy()
    seg2 = detect_view(half, cam, groups, sim_rig.tracker).bands["seg2"]
    half[int(seg2.centroid_px[1]):] = 0  # cut right through seg2's band
    cases = {
        "blank": (np.zeros((h, w, 3), np.uint8),
                  "no pixels of its colour; the image is nearly black (brightest 0 of 255)"),
        "grey": (np.full((h, w, 3), 128, np.uint8), "no pixels of its colour"),
        "white": (np.full((h, w, 3), 255, np.uint8),
                  "no pixels of its colour; the image is over-exposed (most of it at full white)"),
        "noise": (rng.integers(0, 256, (h, w, 3), dtype=np.uint8), None),
    }
    for label, (image, reason) in cases.items():
        view = detect_view(image, cam, groups, sim_rig.tracker)
        assert not view.bands, label
        assert set(view.missing) == {"seg1", "seg2"}, label
        if reason:
            assert all(r == reason for r in view.missing.values()), (label, view.missing)
    view = detect_view(half, cam, groups, sim_rig.tracker)
    assert "seg1" in view.bands and "seg2" not in view.bands
    assert view.missing["seg2"].startswith(("band cut off", "not band-shaped")), view.missing["seg2"]
    over = make_scene(sim_rig, scene.shape, dataclasses.replace(sim_rig.sim.render, exposure=12.0), seed=1)
    view = detect_view(over.images[cam.name], cam, groups, sim_rig.tracker)
    assert not view.bands and set(view.missing) == {"seg1", "seg2"}


def test_a_band_at_the_image_border_is_not_measured(sim_rig, scene, setup):
    cams, groups = setup
    cam = cams[0]
    image = scene.images[cam.name]
    x = int(cam.project(scene.positions_mm[:1])[0, 0])
    shifted = np.zeros_like(image)
    shifted[:, : 1280 - (x - 10)] = image[:, x - 10:]  # seg1's band now runs off the left edge
    view = detect_view(shifted, cam, groups, sim_rig.tracker)
    assert "seg1" not in view.bands
    assert "image border" in view.missing["seg1"]


def test_wrong_images_are_errors(sim_rig, setup):
    cams, groups = setup
    for bad, what in ((np.zeros((720, 1280), np.uint8), "colour image"),
                      (np.zeros((720, 1280, 3), np.float32), "colour image"),
                      (np.zeros((480, 640, 3), np.uint8), "640x480"),
                      ([[0]], "image array")):
        with pytest.raises(TrackingError, match=what):
            detect_view(bad, cams[0], groups, sim_rig.tracker)
