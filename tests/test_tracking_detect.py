"""Per-view detection on rendered scenes: where the bands land, which blobs are candidates, and why not."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from ruanvision.errors import TrackingError
from ruanvision.geometry.camera import cameras_from_rig
from ruanvision.rig import parse_rig
from ruanvision.sim.scenes import ideal_render, make_scene, marker_material_mm, pcc_shape
from ruanvision.tracking import Tracker
from ruanvision.tracking.detect import JPEG_BLOCK_RATIO, colour_groups, detect_view, jpeg_blocks
from ruanvision.tracking.model import BODY_TOP, BOTTOM, SIDE, TOP, marker_models, reach_regions
from tests.tracking_helpers import angle_deg, band_near, signed_distance_px, true_outline_px

# Segment 1 bent 14 deg toward +x (away from the side camera), segment 2 bent back and
# toward -y: every band seen from a few degrees to ~25 degrees off edge-on.
POSE = dict(bend_deg=[14.0, 22.0], phi_deg=[0.0, -120.0], lengths_mm=[78.5, 75.0])


@pytest.fixture(scope="module")
def scene(sim_rig):
    """Rings flush with a body of the rig's diameter, lossless: the edges' precision."""
    return make_scene(sim_rig, pcc_shape(sim_rig, **POSE), ideal_render(sim_rig.sim.render), seed=7)


@pytest.fixture(scope="module")
def real_scene(sim_rig):
    """The simulated rig's defaults: tape rings, a body off its diameter, webcam JPEG, sway, clutter."""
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
        assert [len(c) for c in view.candidates] == [1, 1] and view.reasons == ("", "")
        for i, m in enumerate(sim_rig.markers):
            det = band_near(view, cam, i, scene.positions_mm[i])
            assert det.marker == ""  # which marker it is, is for the views together to say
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
                # (A silhouette's run is short, and the tip band's ends lie beside the
                # bright disc's rim: a little looser there.)
                assert abs(d[sel].mean()) < (0.2 if kind == SIDE else 0.12), (cam.name, m.name, kind,
                                                                              d[sel].mean())
                # A silhouette's brightness step can sit a little off where the band's
                # darkened limb meets a backdrop of about its brightness: the fit
                # weighs such runs by their scatter.
                limit = 1.0 if kind == SIDE else 0.6
                assert np.abs(d[sel]).max() < limit, (cam.name, m.name, kind, np.abs(d[sel]).max())
            # The body's silhouettes just above the band (toward the base): on the
            # body's outline there, which the band's continues.
            body = det.edge_points_px[det.edge_kind == BODY_TOP]
            assert len(body) >= 4, (cam.name, m.name)
            above = true_outline_px(cam, scene.shape, mats[i] - m.width_mm, 2.0 * m.width_mm, 15.0)
            assert np.median(np.abs(signed_distance_px(body, above))) < 0.25, (cam.name, m.name)
            # The rectangle: centred on the ring's image (its silhouettes' midpoints), across
            # the band along the image of the axis, pointing away from the base.
            c_px = cam.project(scene.positions_mm[i][None])[0]
            a_px = cam.project((scene.positions_mm[i] + 2.0 * scene.axes[i])[None])[0] - c_px
            assert np.linalg.norm(det.centre_px - c_px) < 2.0, (cam.name, m.name)  # where the fit starts
            assert angle_deg(det.axis_dir, a_px) < 2.0
            assert det.width_px < det.length_px / 3
            assert det.corners_px.shape == (4, 2)
            np.testing.assert_allclose(det.corners_px.mean(axis=0), det.centre_px, atol=1e-9)
            assert det.angle_deg == pytest.approx(np.degrees(np.arctan2(det.axis_dir[0], det.axis_dir[1])))
            assert det.edge_group is not None and len(det.edge_group) == len(det.edge_kind)


def test_a_coloured_object_just_beyond_the_bodys_silhouette_is_not_taken_for_the_body(sim_rig, scene, setup):
    """A cable or tape of a saturated colour standing just beyond the body's silhouette
    (behind it, seen beside it): the step from the body to the backdrop is then the
    object's outer edge, a few pixels out. The body's silhouette points there are left
    out rather than placed on it, and the others stay on the body's outline."""
    cams, groups = setup
    mats = marker_material_mm(sim_rig)
    cam = cams[0]
    i, m = 0, sim_rig.markers[0]
    clean = detect_view(scene.images[cam.name], cam, groups, sim_rig.tracker)
    det = band_near(clean, cam, i, scene.positions_mm[i])
    body = det.edge_points_px[det.edge_kind == BODY_TOP]
    # The body's silhouette above the band on the image's left: paint a blue stripe
    # 5 px wide just beyond it, over those rows and a few more.
    left = body[body[:, 0] < det.centre_px[0]]
    assert len(left) >= 3
    image = scene.images[cam.name].copy()
    x_edge = int(np.floor(left[:, 0].min()))
    y0, y1 = int(left[:, 1].min()) - 6, int(left[:, 1].max()) + 7
    image[y0:y1, x_edge - 5:x_edge] = (225, 80, 30)  # BGR, saturated blue
    det2 = band_near(detect_view(image, cam, groups, sim_rig.tracker), cam, i, scene.positions_mm[i])
    body2 = det2.edge_points_px[det2.edge_kind == BODY_TOP]
    above = true_outline_px(cam, scene.shape, mats[i] - m.width_mm, 2.0 * m.width_mm, 15.0)
    d = signed_distance_px(body2, above)
    assert len(body2) >= 3
    # None of them is on the stripe's outer edge, 5 px out: each stays on the outline.
    assert np.abs(d).max() < 1.0, d
    assert (body2[:, 0] < det2.centre_px[0]).sum() < len(left)  # the stripe's side lost its points


def test_a_shaded_band_end_is_found_where_it_meets_a_brighter_backdrop(sim_rig, setup):
    """A key light from the side, little ambient light and a backdrop brighter than the
    shaded limb: the far end of each band in the front view fades toward its limb, where
    its chroma's steepest fall lies about a pixel inside. The silhouette is found at the
    occlusion, on both ends, and the fit keeps its centre."""
    cams, groups = setup
    front = next(c for c in cams if c.name == "front")
    render = dataclasses.replace(ideal_render(sim_rig.sim.render), light_dir=(1.0, 0.6, 0.0),
                                 ambient=0.2, diffuse=1.0, background_rgb=(120, 120, 120))
    shape = pcc_shape(sim_rig, bend_deg=[3.0, 4.0], phi_deg=[0.0, 90.0], lengths_mm=[79.0, 79.0])
    shaded = make_scene(sim_rig, shape, render, seed=3)
    mats = marker_material_mm(sim_rig)
    view = detect_view(shaded.images[front.name], front, groups, sim_rig.tracker)
    for i, m in enumerate(sim_rig.markers):
        det = band_near(view, front, i, shaded.positions_mm[i])
        side = det.edge_points_px[det.edge_kind == SIDE]
        d = signed_distance_px(side, true_outline_px(front, shaded.shape, mats[i], m.width_mm, 15.0))
        left = side[:, 0] < np.median(side[:, 0])
        for end in (left, ~left):
            assert end.sum() >= 4, m.name
            assert abs(d[end].mean()) < 0.3, (m.name, d[end].mean())
    result = Tracker(sim_rig).track(shaded.images)
    for i, mk in enumerate(result.markers):
        assert mk.found, (mk.name, mk.reason)
        assert np.linalg.norm(mk.position_mm - shaded.positions_mm[i]) < 0.1, mk.name


def test_a_jpeg_frames_band_ends_lie_on_the_outline_on_the_lit_and_the_shaded_side(sim_rig, setup):
    """A webcam's JPEG (4:2:0, quality 80) and a key light from eight directions round
    the robot: a band's end is brighter than the grey backdrop on its lit side, darker
    on its shaded one. In the frame's levels a blurred step lies toward its dark side,
    so both ends sat 0.3-0.4 px inside the band (up to 0.66 px); placed in linear
    light, where the camera mixed them, they lie on the true outline."""
    cams, groups = setup
    mats = marker_material_mm(sim_rig)
    shape = pcc_shape(sim_rig, **POSE)
    runs: dict[str, list[float]] = {"lit": [], "shaded": []}
    for az in np.radians(np.arange(0.0, 360.0, 45.0)):
        light = (float(np.cos(az)), float(np.sin(az)), -0.35)
        render = dataclasses.replace(ideal_render(sim_rig.sim.render), jpeg_quality=80, light_dir=light,
                                     ambient=0.3, diffuse=0.8, background_rgb=(120, 120, 120))
        scene = make_scene(sim_rig, shape, render, seed=7)
        for cam in cams:
            view = detect_view(scene.images[cam.name], cam, groups, sim_rig.tracker)
            for i, m in enumerate(sim_rig.markers):
                det = band_near(view, cam, i, scene.positions_mm[i])
                assert det.edge_group is not None
                outline = true_outline_px(cam, shape, mats[i], m.width_mm, 15.0)
                d = signed_distance_px(det.edge_points_px, outline)
                c_px = cam.project(scene.positions_mm[i][None])[0]
                to_light = cam.project((scene.positions_mm[i] + 30.0 * np.array(light))[None])[0] - c_px
                for end in (0, 1):
                    sel = det.edge_group == 2 * SIDE + end
                    if sel.sum() >= 3:
                        lit = float((det.edge_points_px[sel].mean(axis=0) - c_px) @ to_light) > 0
                        runs["lit" if lit else "shaded"].append(float(d[sel].mean()))
    for side, means in runs.items():
        assert len(means) >= 15, side
        assert abs(np.mean(means)) < 0.15, (side, np.mean(means))
        assert np.abs(means).max() < 0.45, (side, np.abs(means).max())


def test_a_bands_run_is_the_one_on_its_centre_line_not_a_higher_peak_beyond():
    """Across a blue band, a cyan box behind the robot just beyond the tip disc projects
    higher on the band's colour than the band does: the band's edges are those of the run
    on the blob's centre line (samples 16-24 here), not of the box's higher peak; and a red
    cloth there, far below the body's level, does not open the band's run."""
    from ruanvision.tracking.detect import _runs

    S = 41
    prof = np.full((3, S), -5.0)  # the pale body, a little yellow: below grey on blue
    prof[:, 16:25] = 60.0  # the band
    prof[:, 25:28] = 0.0  # the tip disc
    prof[:, 30:39] = 140.0  # the cyan box beyond
    first, last = _runs(prof, (18, 23))
    assert (first == 16).all() and (last == 24).all()
    first, last = _runs(prof)  # with no hint of where the band is: the box's run
    assert (first == 30).all() and (last == 38).all()
    # A blue band on a red cloth: beyond the disc the profile falls far below the body's
    # level, which would then lie above half-height; the band's run is still found.
    prof[:, 30:39] = 0.0
    prof[:, 28:] = -120.0
    first, last = _runs(prof, (18, 23))
    assert (first == 16).all() and (last == 24).all()


def _paint_across_bands(scene, cam, view, markers, colour_bgr, weight, half_px=4.0, off=0.1,
                        across=(1.5, 6.0)):
    """The frame with a stripe ``2 half_px`` wide across each band, ``off`` of its length
    off its middle and ``across[0]`` band widths plus ``across[1]`` px either side of its
    line, mixed ``weight`` toward ``colour_bgr``; and the clean detections."""
    image = scene.images[cam.name].copy()
    clean = [band_near(view, cam, i, scene.positions_mm[i]) for i in range(markers)]
    paint = np.array(colour_bgr, dtype=np.float64)
    for d in clean:
        along = np.array([d.axis_dir[1], -d.axis_dir[0]])
        c = d.centre_px + off * d.length_px * along
        h, v = half_px * along, (across[0] * d.width_px + across[1]) * d.axis_dir
        stripe = np.zeros(image.shape[:2], np.uint8)
        cv2.fillPoly(stripe, [np.array([c - h - v, c + h - v, c + h + v, c - h + v]).astype(np.int32)], 255)
        image[stripe > 0] = ((1 - weight) * image[stripe > 0] + weight * paint).astype(np.uint8)
    return image, clean


def test_a_highlight_across_a_band_does_not_split_it(sim_rig, scene, setup):
    """A specular highlight on glossy tape (white light added to the band's colour, a few
    pixels wide, across each band off its middle): the band's blob stays whole, as long as
    without it, and the tracker measures every ring as before."""
    cams, groups = setup
    images = dict(scene.images)
    for cam in cams:
        view = detect_view(scene.images[cam.name], cam, groups, sim_rig.tracker)
        image, clean = _paint_across_bands(scene, cam, view, len(sim_rig.markers), (255, 255, 255), 0.5,
                                           half_px=3.0, off=0.15, across=(0.5, 3.0))
        images[cam.name] = image
        lit = detect_view(image, cam, groups, sim_rig.tracker)
        for i, d in enumerate(clean):
            got = band_near(lit, cam, i, scene.positions_mm[i])
            assert got.length_px == pytest.approx(d.length_px, rel=0.03), (cam.name, i)
    result = Tracker(sim_rig).track(images)
    for i, m in enumerate(result.markers):
        assert m.found and np.linalg.norm(m.position_mm - scene.positions_mm[i]) < 0.1, m.name


def test_a_band_split_by_a_highlights_white_core_is_joined_again(sim_rig, scene, setup, monkeypatch):
    """Where glossy tape mirrors a light its colour turns nearly white (here 8 px across
    each band, 85 % white: too pale to count as the band's colour), and the band's blob
    falls in two. The two pieces, end to end across the bright gap, are one band again: as
    long as without the highlight, and the tracker measures every ring as before. Across
    a grey gap (a cable in front of the band) the pieces stay apart."""
    import ruanvision.tracking.detect as detect

    cams, groups = setup
    n = len(sim_rig.markers)
    images = dict(scene.images)

    def near(view, i, d):
        return [b.length_px for b in view.candidates[i]
                if np.linalg.norm(b.centre_px - d.centre_px) < d.length_px]

    for cam in cams:
        regions = reach_regions(cam, groups)
        view = detect_view(scene.images[cam.name], cam, groups, sim_rig.tracker, regions=regions)
        lit, clean = _paint_across_bands(scene, cam, view, n, (255, 255, 255), 0.85)
        grey, _ = _paint_across_bands(scene, cam, view, n, (120, 120, 120), 1.0)
        images[cam.name] = lit
        joined = detect_view(lit, cam, groups, sim_rig.tracker, regions=regions)
        apart = detect_view(grey, cam, groups, sim_rig.tracker, regions=regions)
        with monkeypatch.context() as mp:
            mp.setattr(detect, "_join_split_bands", lambda cands, *args: cands)
            split = detect_view(lit, cam, groups, sim_rig.tracker, regions=regions)
        for i, d in enumerate(clean):
            got = band_near(joined, cam, i, scene.positions_mm[i])
            assert got.length_px == pytest.approx(d.length_px, rel=0.03), (cam.name, i)
            # Without joining, the highlight splits the band: its longer piece only.
            short = near(split, i, d)
            kept = near(apart, i, d)
            assert short and max(short) < 0.85 * d.length_px, (cam.name, i, short)
            assert kept and max(kept) < 0.85 * d.length_px, (cam.name, i, kept)
    result = Tracker(sim_rig).track(images)
    for i, m in enumerate(result.markers):
        assert m.found and np.linalg.norm(m.position_mm - scene.positions_mm[i]) < 0.1, m.name


def test_a_highlight_just_inside_a_bands_end_is_not_its_silhouette():
    """Glossy tape lit from the side shows a highlight close to the band's end, whose edges
    are sharp changes of colour too. The silhouette is looked for from half a pixel inside
    the outermost band sample on: the end, not the highlight's edge 1.5 px further in
    (which a search from 2 px inside took, being the innermost)."""
    from ruanvision.tracking.detect import _colour_steps, _norm3, _Rates

    crop = np.zeros((9, 40, 3), np.float32)
    crop[:] = (40, 40, 220)  # the red band (BGR)
    crop[:, 17:20] = (190, 190, 255)  # a highlight
    crop[:, 22:] = (60, 56, 52)  # the backdrop, from x = 21.5
    # The lens blurs light, so in linear light, and the frame is sRGB-encoded after.
    c = crop / 255.0
    lin = cv2.GaussianBlur(np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92).astype(np.float32),
                           (0, 0), 0.6)
    crop = np.round(255.0 * np.where(lin > 0.0031308, 1.055 * lin ** (1 / 2.4) - 0.055, 12.92 * lin)
                    ).astype(np.uint8)
    xs = np.arange(10.0, 30.0, 0.5)  # three profiles along +x, samples every half pixel
    ys = np.array([3.0, 4.0, 5.0])
    rel = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None]), axis=2)
    dr = np.tile([1.0, 0.0], (3, 1))
    at = np.full(3, int(np.searchsorted(xs, 21.0)))  # the outermost band sample: x = 21
    rate, G_lin = _Rates(crop, dr[0]).along(rel, dr, at, -8, 8, [np.arange(3)])  # both windows and more
    G = _norm3(rate)
    got = _colour_steps(G, at, 1, 4, G_lin)
    np.testing.assert_allclose(xs[0] + 0.5 * got, 21.5, atol=0.5)  # the highlight's blur pulls a little
    old = _colour_steps(G, at, 4, 4, G_lin)
    assert np.all(xs[0] + 0.5 * old < 20.5)  # the highlight's outer edge


def test_the_rates_along_profiles_are_the_whole_crops_sobel_derivative_sampled():
    """The silhouettes' colour derivatives are computed only in small boxes round the
    samples that need them, each pixel once: there they equal the whole crop's 3x3
    Sobel derivative (in the levels, and in linear light), sampled at the same points,
    the crop's own border included; profiles left out read zero."""
    from ruanvision.tracking.detect import _SRGB_TO_LINEAR, _norm3, _Rates, _sample

    rng = np.random.default_rng(5)
    crop = cv2.GaussianBlur(rng.integers(0, 256, (60, 90, 3), dtype=np.uint8), (0, 0), 1.5)
    u = np.array([np.cos(0.7), np.sin(0.7)])
    starts = np.array([[3.2, 2.5], [8.7, 5.1], [60.3, 30.6], [70.9, 41.2], [40.0, 50.0]])
    dr = np.array([[1.0], [1.0], [-1.0], [-1.0], [1.0]]) * u
    s = np.arange(0.0, 20.0, 0.5)
    rel = starts[:, None, :] + s[None, :, None] * dr[:, None, :]
    rel[1, :, 0] -= 6.0  # running off the crop's left edge
    at = np.array([10, 14, 12, 9, 20])
    rates = _Rates(crop, u)
    levels, linear = rates.along(rel, dr, at, -6, 8, [np.array([0, 1]), np.array([2, 3])], grow=3)
    sob = [cv2.Sobel(img, cv2.CV_32F, dx, 1 - dx, ksize=3, scale=0.125)
           for img in (crop.astype(np.float32), _SRGB_TO_LINEAR[crop]) for dx in (1, 0)]
    for row in range(4):
        gi = np.clip(at[row] + np.arange(-6, 9), 0, len(s) - 1)
        pts = rel[row, gi]
        want = _sample(sob[0], pts) * dr[row, 0] + _sample(sob[1], pts) * dr[row, 1]
        want_l = _norm3(_sample(sob[2], pts) * dr[row, 0] + _sample(sob[3], pts) * dr[row, 1])
        np.testing.assert_allclose(levels[row, gi], want, atol=1e-3)
        np.testing.assert_allclose(linear[row, gi], want_l, atol=1e-3)
        rest = np.setdiff1d(np.arange(len(s)), gi)
        assert not levels[row, rest].any() and not linear[row, rest].any()
    assert not levels[4].any() and not linear[4].any()
    # A later call whose samples lie in the first's boxes reads what they computed:
    # the same as a fresh one.
    at2 = at + np.array([2, -2, 1, 3, 0])
    again = rates.along(rel, dr, at2, -6, 8, [np.array([0, 1]), np.array([2, 3])])
    fresh = _Rates(crop, u).along(rel, dr, at2, -6, 8, [np.array([0, 1]), np.array([2, 3])])
    assert len(rates.done) == 2
    for got, want in zip(again, fresh, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-4)


def test_a_real_rigs_frames_still_give_every_band(sim_rig, real_scene, setup):
    """Webcam JPEG, sway blur, tape rings and clutter of the rings' colours on the backdrop:
    every band is still a candidate, centred on its ring's image."""
    cams, groups = setup
    regions = None
    for cam in cams:
        regions = reach_regions(cam, groups)
        view = detect_view(real_scene.images[cam.name], cam, groups, sim_rig.tracker, regions=regions)
        for i in range(len(sim_rig.markers)):
            det = band_near(view, cam, i, real_scene.positions_mm[i])
            c_px = cam.project(real_scene.positions_mm[i][None])[0]
            # The rectangle is only where the fit starts: within a few pixels.
            assert np.linalg.norm(det.centre_px - c_px) < 6.0, (cam.name, i)
    assert regions is not None and set(regions) == {0, 1}


def _seg2_merged_with_clutter(sim_rig, scene, side):
    """The scene's images with clutter of seg2's colour touching both ends of its band
    in the ``side`` view, on a grey-green backdrop as unsaturated as the body but darker
    (a lab's cloth); and seg2's band as the clean frame gives it."""
    clean = Tracker(sim_rig).track(scene.images)
    band = next(d for d in clean.detections[side.name] if d.marker == "seg2")
    image = scene.images[side.name].copy()
    x0, y0 = (band.centre_px - 150).astype(int)
    box = image[y0:y0 + 300, x0:x0 + 300]
    backdrop = cv2.cvtColor(box, cv2.COLOR_BGR2HSV)[..., 2] < 90  # not the body, nor a band
    box[backdrop] = (85, 100, 80)  # BGR: grey-green, value 100 against the lit body's ~150+
    colour = image[int(band.centroid_px[1]), int(band.centroid_px[0])].copy()
    across = band.axis_dir
    along = np.array([across[1], -across[0]])
    layer = image.copy()
    for sign in (-1.0, 1.0):  # a tape roll's edge behind each end of the band
        a = band.centre_px + sign * (0.5 * band.length_px - 1.0) * along
        b = a + sign * 30.0 * along
        w = 1.5 * band.width_px
        cv2.fillPoly(layer, [np.array([a - w * across, b - w * across, b + w * across,
                                       a + w * across]).astype(np.int32)], colour.tolist())
    behind = cv2.inRange(image, (85, 100, 80), (85, 100, 80)) > 0
    image[behind] = layer[behind]
    return {**scene.images, side.name: image}, band


def test_a_band_merged_with_clutter_on_a_grey_backdrop_is_cut_out_along_the_body(sim_rig, scene, setup):
    """Clutter of seg2's colour touching both ends of its band, on a grey-green backdrop as
    unsaturated as the body but darker (a lab's cloth): the band and the clutter are one
    blob, the pale-body mask takes the backdrop for body, and only the brighter body cuts
    the band out. The tracker then finds seg2 where it is, from a band marked as cut out."""
    cams, _ = setup
    side = cams[1]
    images, band = _seg2_merged_with_clutter(sim_rig, scene, side)
    _assert_seg2_found_cut_out(sim_rig, scene, images, side, band, shortest=0.7)


def _assert_seg2_found_cut_out(sim_rig, scene, images, side, band, shortest):
    """Every marker found within 0.3 mm, seg2 from a band cut out in ``side``'s view, of
    more than ``shortest`` and under 1.1 times the clean frame's band length."""
    result = Tracker(sim_rig).track(images)
    for i, m in enumerate(result.markers):
        assert m.found, (m.name, m.reason)
        assert np.linalg.norm(m.position_mm - scene.positions_mm[i]) < 0.3, m.name
    cut = next(d for d in result.detections[side.name] if d.marker == "seg2")
    assert cut.cut_out
    assert shortest * band.length_px < cut.length_px < 1.1 * band.length_px


def test_a_band_touched_by_a_cable_of_its_colour_on_a_backdrop_as_bright_as_the_body_is_found(
        sim_rig, scene, setup):
    """A thin cable of seg2's colour touching one end of its band and running on, on a
    backdrop as unsaturated and as bright as the body (so neither the pale-body nor the
    brighter-body mask tells them apart): the band and the cable are one blob, too big to
    be a band.
    Opened with a disc thinner than the band, the blob loses the cable; the tracker then
    finds seg2 where it is, from a band marked as cut out."""
    cams, _ = setup
    side = cams[1]
    clean = Tracker(sim_rig).track(scene.images)
    band = next(d for d in clean.detections[side.name] if d.marker == "seg2")
    image = scene.images[side.name].copy()
    x0, y0 = (band.centre_px - 200).astype(int)
    box = image[y0:y0 + 400, x0:x0 + 400]
    hsv = cv2.cvtColor(box, cv2.COLOR_BGR2HSV)
    body = np.median(hsv[..., 2][(hsv[..., 1] < 60) & (hsv[..., 2] >= 90)])
    backdrop = hsv[..., 2] < 90  # not the body, nor a band
    # BGR: a cool grey of the body's brightness (value within 10 levels, saturation under 70).
    box[backdrop] = (int(body), int(body) - 20, int(body) - 25)
    colour = image[int(band.centroid_px[1]), int(band.centroid_px[0])].copy()
    across = band.axis_dir
    along = np.array([across[1], -across[0]])
    end = band.centre_px + (0.5 * band.length_px - 1.0) * along
    far = end + 200.0 * (along - across) / np.sqrt(2.0)  # off diagonally, away from the body
    layer = image.copy()
    cv2.line(layer, tuple(np.round(end).astype(int)), tuple(np.round(far).astype(int)),
             colour.tolist(), 3, cv2.LINE_AA)
    behind = np.zeros(image.shape[:2], bool)
    behind[y0:y0 + 400, x0:x0 + 400] = backdrop
    image[behind] = layer[behind]
    _assert_seg2_found_cut_out(sim_rig, scene, {**scene.images, side.name: image}, side, band,
                               shortest=0.8)


def test_a_band_cut_out_of_clutter_is_trusted_at_the_other_rings_radius_when_the_rigs_is_off(
        sim_rig, scene, setup, monkeypatch):
    """A band cut out of clutter has no silhouettes of its own, so it is trusted only at
    about the radius it should have. With the rig's ring_thickness_mm 0.8 mm too thick
    (the rig's radius off), that is the other rings' measured radius: seg2 is found
    where it is (it was refused: 0.8 mm off the rig's radius)."""
    cams, _ = setup
    images, _ = _seg2_merged_with_clutter(sim_rig, scene, cams[1])
    off = dataclasses.replace(sim_rig, tracker=dataclasses.replace(
        sim_rig.tracker, ring_thickness_mm=sim_rig.tracker.ring_thickness_mm + 0.8))
    result = Tracker(off).track(images)
    for i, m in enumerate(result.markers):
        assert m.found, (m.name, m.reason)
        assert np.linalg.norm(m.position_mm - scene.positions_mm[i]) < 0.3, m.name
    assert next(d for d in result.detections[cams[1].name] if d.marker == "seg2").cut_out
    # Judged more strictly (its radius now too far from seg1's as well), it is fitted
    # again with seg1's radii held and kept at them where that fits as well.
    import ruanvision.tracking.tracker as tracker_mod

    monkeypatch.setattr(tracker_mod, "_CUT_RADIUS_MM", 0.001)
    strict = {m.name: m for m in Tracker(off).track(images).markers}
    assert strict["seg2"].found, strict["seg2"].reason
    assert strict["seg2"].radius_mm == pytest.approx(strict["seg1"].radius_mm, abs=1e-3)
    assert np.linalg.norm(strict["seg2"].position_mm - scene.positions_mm[1]) < 0.3


def test_the_blob_centroid_is_where_tilt_biases_it(sim_rig, scene, setup):
    """What the paper's method triangulates: off the ring's image once it tilts toward a camera."""
    cams, groups = setup
    side = cams[1]
    det = band_near(detect_view(scene.images["side"], side, groups, sim_rig.tracker), side, 0,
                    scene.positions_mm[0])
    c_px = side.project(scene.positions_mm[:1])[0]
    assert np.linalg.norm(det.centroid_px - c_px) > 3.0
    # The rectangle is where the fit starts: a crescent's centre comes from an
    # ellipse through half an arc, within a pixel or two.
    assert np.linalg.norm(det.centre_px - c_px) < 2.0


def shared_colour_rig(sim_rig_text: str, n_markers: int = 2):
    """The sim rig with both rings red, and optionally a third red ring mid-segment 2."""
    text = sim_rig_text.replace("color_rgb = [30, 80, 225]", "color_rgb = [220, 40, 35]")
    if n_markers == 3:
        text = text.replace('[[markers]]\nname = "seg2"',
                            '[[markers]]\nname = "mid2"\nsegment = 2\nat_mm = 35.0\nwidth_mm = 6.0\n'
                            'color_rgb = [220, 40, 35]\n\n[[markers]]\nname = "seg2"')
    return parse_rig(text, "shared.toml")


def test_markers_sharing_a_colour_are_one_group_in_order(sim_rig_text):
    rig = shared_colour_rig(sim_rig_text, 3)
    assert rig.marker_names == ("seg1", "mid2", "seg2")
    groups = colour_groups(marker_models(rig), rig.tracker)
    assert len(groups) == 1 and [m.name for m in groups[0].markers] == ["seg1", "mid2", "seg2"]
    scene = make_scene(rig, pcc_shape(rig, **POSE), ideal_render(rig.sim.render), seed=3)
    for cam in cameras_from_rig(rig):
        view = detect_view(scene.images[cam.name], cam, groups, rig.tracker)
        assert len(view.candidates[0]) == 3
        for i, name in enumerate(rig.marker_names):
            c_px = cam.project(scene.positions_mm[i][None])[0]
            assert np.linalg.norm(band_near(view, cam, 0, scene.positions_mm[i]).centre_px - c_px) < 3.0, \
                (cam.name, name)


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
    seg2 = band_near(detect_view(half, cam, groups, sim_rig.tracker), cam, 1, scene.positions_mm[1])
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
        assert view.candidates == ((), ()), label
        assert all(view.reasons), label
        if reason:
            assert all(r == reason for r in view.reasons), (label, view.reasons)
    view = detect_view(half, cam, groups, sim_rig.tracker)
    assert len(view.candidates[0]) == 1 and not view.candidates[1]
    assert view.reasons[1].startswith(("band cut off", "not band-shaped")), view.reasons[1]
    over = make_scene(sim_rig, scene.shape, dataclasses.replace(scene.render, exposure=12.0), seed=1)
    view = detect_view(over.images[cam.name], cam, groups, sim_rig.tracker)
    assert view.candidates == ((), ()) and all(view.reasons)


def test_a_band_at_the_image_border_is_not_measured(sim_rig, scene, setup):
    cams, groups = setup
    cam = cams[0]
    image = scene.images[cam.name]
    x = int(cam.project(scene.positions_mm[:1])[0, 0])
    shifted = np.zeros_like(image)
    shifted[:, : 1280 - (x - 10)] = image[:, x - 10:]  # seg1's band now runs off the left edge
    view = detect_view(shifted, cam, groups, sim_rig.tracker)
    assert not view.candidates[0]
    assert "image border" in view.reasons[0]


def test_blobs_where_no_marker_can_be_are_not_measured(sim_rig, scene, setup):
    """A ring's colour far outside the image of the robot's reach is not even a candidate."""
    cams, groups = setup
    cam = cams[0]
    regions = reach_regions(cam, groups)
    image = scene.images[cam.name].copy()
    outside = [(x, y) for x in range(40, 1240, 40) for y in range(40, 680, 40)
               if cv2.pointPolygonTest(regions[0].polygon_px.astype(np.float32), (x, y), True) < -80]
    assert outside, "the reach region covers the whole image"
    x, y = outside[0]
    image[y - 10:y + 10, x - 30:x + 30] = (35, 40, 220)  # a red label, BGR
    plain = detect_view(image, cam, groups, sim_rig.tracker)
    gated = detect_view(image, cam, groups, sim_rig.tracker, regions=regions)
    assert len(gated.candidates[0]) == 1
    assert len(plain.candidates[0]) >= 1
    # Nor is a blob of its colour far bigger than any band can look from this camera.
    big = scene.images[cam.name].copy()
    r = regions[0]
    side = int(1.6 * r.max_length_px)
    cy = int(r.polygon_px.mean(axis=0)[1])
    big[cy - side // 2:cy + side // 2, 20:20 + side] = (35, 40, 220)
    assert 50 < r.min_length_px < r.max_length_px < 400
    gated_big = detect_view(big, cam, groups, sim_rig.tracker, regions=regions)
    assert all(d.length_px < 1.3 * r.max_length_px for d in gated_big.candidates[0])


def test_wrong_images_are_errors(sim_rig, setup):
    cams, groups = setup
    for bad, what in ((np.zeros((720, 1280), np.uint8), "colour image"),
                      (np.zeros((720, 1280, 3), np.float32), "colour image"),
                      (np.zeros((480, 640, 3), np.uint8), "640x480"),
                      ([[0]], "image array")):
        with pytest.raises(TrackingError, match=what):
            detect_view(bad, cams[0], groups, sim_rig.tracker)


def test_a_jpeg_frame_is_told_from_a_lossless_one_by_its_blocks(sim_rig, scene, setup):
    """The uncertainty's scales depend on it: the same lossless frame as JPEG (4:2:0 or
    4:4:4, the quality of a webcam's and above) shows its 8x8 blocks; lossless, shifted
    by a few pixels (no grid of its own) or blurred, it does not."""
    cams, groups = setup
    img = scene.images[cams[0].name]

    def jpeg(image, quality, sampling=cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420):
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality,
                                               cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling])
        assert ok
        return cv2.imdecode(buf, cv2.IMREAD_COLOR)

    shifted = np.ascontiguousarray(np.roll(img, (3, 5), axis=(0, 1)))
    lossless = [img, shifted, cv2.GaussianBlur(img, (0, 0), 1.0)]
    for im in lossless:
        assert jpeg_blocks(im) < 1.03
    for q in (70, 85, 92):
        assert jpeg_blocks(jpeg(img, q)) > JPEG_BLOCK_RATIO + 0.03, q
    assert jpeg_blocks(jpeg(img, 85, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444)) > JPEG_BLOCK_RATIO + 0.03
    # A flat frame has no edges to tell: taken as JPEG (the more generous sigmas).
    assert jpeg_blocks(np.full_like(img, 128)) > JPEG_BLOCK_RATIO
    # detect_view says so on every band it gives.
    for im, expected in ((img, False), (jpeg(img, 80), True)):
        view = detect_view(im, cams[0], groups, sim_rig.tracker)
        bands = [d for c in view.candidates for d in c]
        assert bands and all(d.jpeg is expected for d in bands)


def test_a_jpeg_frame_is_measured_as_one_whatever_its_chroma_sampling(sim_rig, scene, setup, monkeypatch):
    """4:2:2 (a UVC webcam's MJPEG) keeps the colour sharp down the columns, where the
    colour-blur test looks; the frame's blocks still say JPEG, and its bands' edges are
    then placed from brightness as a JPEG's are. A lossless frame's are not."""
    from ruanvision.tracking import detect

    calls = []
    real = detect._luma_edges
    monkeypatch.setattr(detect, "_luma_edges", lambda *a: calls.append(1) or real(*a))
    cams, groups = setup
    img = scene.images[cams[0].name]
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                         cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422])
    assert ok
    for im, jpeg in ((img, False), (cv2.imdecode(buf, cv2.IMREAD_COLOR), True)):
        calls.clear()
        view = detect_view(im, cams[0], groups, sim_rig.tracker)
        bands = [d for c in view.candidates for d in c]
        assert len(bands) == len(sim_rig.markers)
        assert all(d.jpeg is jpeg for d in bands)
        assert (len(calls) == len(bands)) if jpeg else not calls


def _tip_band_before_a_disc_of_its_colour():
    """A drawn frame: a pale body (shaded across) down to a blue tip band, the end disc's
    white rim below it, on a dark backdrop, and a blue disc behind the tip that meets the
    band's whole bottom and both its ends: one blob with no neck. The band spans
    x 150-249, y 200-219."""
    image = np.full((400, 400, 3), 40, np.uint8)
    xs = np.arange(150, 250)
    shade = (120 + 90 * np.cos(np.linspace(-1.2, 1.2, len(xs)))).astype(np.uint8)
    image[0:200, 150:250] = np.stack([shade, shade + 4, shade + 8], axis=-1)[None]
    image[200:220, 150:250] = (200, 60, 30)  # BGR: the band
    image[220:224, 146:254] = (235, 238, 240)  # the end disc's rim
    behind = np.zeros((400, 400), np.uint8)
    cv2.circle(behind, (200, 215), 85, 255, -1)
    image[(behind > 0) & (image[..., 0] == 40)] = (200, 60, 30)
    return image


def _blue_in_the_whole_frame(sim_rig):
    """The sim rig's blue group, a region of the whole 400x400 drawn frame where a band
    is 80-110 px long, and the rig's tracker settings searching at full resolution."""
    from ruanvision.tracking.model import Reach

    groups = colour_groups(marker_models(sim_rig), sim_rig.tracker)
    blue = next(g for g in groups if g.color_rgb[2] > g.color_rgb[0])
    region = Reach(np.array([[0.0, 0.0], [399.0, 0.0], [399.0, 399.0], [0.0, 399.0]]), 80.0, 110.0)
    return blue, region, dataclasses.replace(sim_rig.tracker, search_step_px=1)


def test_a_tip_band_before_a_disc_of_its_colour_is_cut_between_the_bodys_silhouettes(sim_rig):
    """The band and the disc are one blob, and opening does not part them (no neck): cut
    between the body's silhouettes from its end, out to a band's thickness, the blob gives
    the band, its ends where the body's silhouettes are (the Mitsuba scenes where the
    closed body masks took the backdrop or part of the clutter with it are in the
    closing note; here they would serve too)."""
    from ruanvision.tracking import detect as d

    image = _tip_band_before_a_disc_of_its_colour()
    blue, region, settings = _blue_in_the_whole_frame(sim_rig)
    colours = d._Colours(image, settings)
    mask = colours.mask(blue)
    # Opening finds no piece of it.
    assert not d._pieces(mask, region, blue, 1, settings)
    cands = d._strips(mask, colours, region, blue, 1, settings)
    assert len(cands) == 1
    x0, y0, x1, y1 = cands[0].box
    assert abs(x0 - 150) <= 2 and abs(x1 - 249) <= 2
    assert abs(y0 - 200) <= 2 and abs(y1 - 219) <= 2
    band = d._measure(image, cands[0], blue, settings, np.array([200.0, -500.0]), "side", {"jpeg": False})
    assert band.length_px == pytest.approx(100.0, abs=3.0)
    assert band.width_px == pytest.approx(20.0, abs=1.5)
    assert band.centre_px == pytest.approx([199.5, 209.5], abs=1.5)


def test_a_blob_without_the_body_beside_it_is_not_cut_into_a_band(sim_rig):
    """The same disc and band without the body: nothing pale of the body's width touches
    the blob, so nothing is cut out of it (clutter alone is never made a band)."""
    from ruanvision.tracking import detect as d

    image = _tip_band_before_a_disc_of_its_colour()
    image[0:200, 150:250] = 40
    blue, region, settings = _blue_in_the_whole_frame(sim_rig)
    colours = d._Colours(image, settings)
    assert d._strips(colours.mask(blue), colours, region, blue, 1, settings) == []
