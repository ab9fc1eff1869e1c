"""The per-frame Tracker: accuracy on rendered scenes, any number of views, sequences, reasons."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ruanvision.errors import RigFileError, TrackingError
from ruanvision.rig import parse_rig
from ruanvision.sim.scenes import make_scene, pcc_shape, random_scene
from ruanvision.tracking import FrameResult, MarkerResult, Tracker
from tests.tracking_helpers import angle_deg


@pytest.fixture(scope="module")
def scenes(sim_rig):
    """A handful of varied scenes (poses with tilts to 50 degrees, moved cameras, new
    lenses, lighting, noise, exposure): the benchmark's kind, few enough for a test."""
    rng = np.random.default_rng(11)
    return [random_scene(sim_rig, rng) for _ in range(4)]


def test_accuracy_on_varied_scenes_and_better_than_the_plain_method(scenes):
    errors, axis_errors, plain = [], [], []
    for scene in scenes:
        rig = scene.rig
        result = Tracker(rig).track(scene.images)
        baseline = Tracker(rig, dataclasses.replace(rig.tracker, refine=False)).track(scene.images)
        for i, m in enumerate(result.markers):
            assert m.found, m.reason
            assert m.views == ("front", "side") and m.reason == ""
            errors.append(np.linalg.norm(m.position_mm - scene.positions_mm[i]))
            axis_errors.append(angle_deg(m.axis, scene.axes[i]))
            plain.append(np.linalg.norm(baseline.markers[i].position_mm - scene.positions_mm[i]))
            assert 0.0 < m.reprojection_px < 0.5
            # In a webcam's JPEG the band's edges across it are placed in the sRGB levels,
            # a few tenths of a pixel into the darker band (its image's light mixed
            # linearly): the width comes out a little narrow (on the benchmark's scenes
            # by 0.16 mm on average, at most 0.55); the fit's centre does not move with it.
            assert m.width_mm == pytest.approx(2 * scene.half_widths_mm[i], abs=0.4)
            assert m.tilt_deg == pytest.approx(np.degrees(np.arccos(m.axis[2])))
            assert m.direction_deg == pytest.approx(np.degrees(np.arctan2(m.axis[1], m.axis[0])))
    # (The benchmark's figures on these scenes' kind: position RMS 0.14 mm, max 0.33;
    # axis RMS 0.28 deg, max 0.8.)
    assert max(errors) <= 0.3 and max(axis_errors) <= 1.0
    assert np.sqrt(np.mean(np.square(errors))) * 5 < np.sqrt(np.mean(np.square(plain)))


def test_to_dict_is_exactly_the_spec_object(scenes, sim_rig):
    result = Tracker(scenes[0].rig).track(scenes[0].images)
    d = result.to_dict()
    assert list(d) == ["markers"]
    assert [m["name"] for m in d["markers"]] == list(sim_rig.marker_names)
    for m in d["markers"]:
        # The contract's keys, in its order; then what the tracker adds (new fields
        # are how the contract is extended).
        assert list(m)[:7] == ["name", "found", "position_mm", "axis", "tilt_deg", "direction_deg",
                               "reprojection_px"]
        assert list(m)[7:] == ["radius_mm", "radius_sigma_mm", "position_sigma_mm", "position_cov_mm2",
                               "axis_sigma_deg"]
        assert m["found"] is True and len(m["position_mm"]) == 3 and len(m["axis"]) == 3
        assert all(isinstance(v, float) for v in m["position_mm"] + m["axis"])
        assert np.linalg.norm(m["axis"]) == pytest.approx(1.0)
        assert 14.0 < m["radius_mm"] < 16.5 and 0.0 < m["radius_sigma_mm"] < 0.2
        cov = np.array(m["position_cov_mm2"])
        assert cov.shape == (3, 3) and np.allclose(cov, cov.T) and (np.linalg.eigvalsh(cov) > 0).all()
        assert np.sqrt(np.diag(cov)) == pytest.approx(m["position_sigma_mm"])
        assert 0.0 < max(m["position_sigma_mm"]) < 0.5 and 0.0 < m["axis_sigma_deg"] < 1.0
    missing = MarkerResult.missing("seg2", "not seen by camera side (no pixels of its colour)")
    assert missing.to_dict() == {"name": "seg2", "found": False,
                                 "reason": "not seen by camera side (no pixels of its colour)"}
    assert np.isnan(missing.position_mm).all() and np.isnan(missing.reprojection_px)
    assert set(result.timing_s) == {"detect", "fuse", "refine", "total"}
    assert {d.marker for d in result.detections["front"]} == {"seg1", "seg2"}


def test_a_blank_view_leaves_its_markers_not_found_with_the_reason(scenes):
    scene = scenes[1]
    images = dict(scene.images)
    images["side"] = np.zeros_like(images["side"])
    result = Tracker(scene.rig).track(images)
    for m in result.markers:
        assert not m.found
        assert m.reason == ("not seen by camera side (no pixels of its colour; the image is nearly "
                            "black (brightest 0 of 255))")
        assert m.views == ("front",)
    both = Tracker(scene.rig).track({k: np.full_like(v, 255) for k, v in scene.images.items()})
    for m in both.markers:
        assert m.reason.startswith("not seen by cameras front (") and "over-exposed" in m.reason


def test_noise_and_truncated_images_never_crash(scenes):
    scene = scenes[2]
    rng = np.random.default_rng(4)
    tracker = Tracker(scene.rig)
    noise = {k: rng.integers(0, 256, v.shape, dtype=np.uint8) for k, v in scene.images.items()}
    for m in tracker.track(noise).markers:
        assert not m.found and m.reason
    half = {k: v.copy() for k, v in scene.images.items()}
    for v in half.values():
        v[v.shape[0] // 2:] = 0
    result = tracker.track(half)  # the lower half black: whatever was there is not found
    for m, truth in zip(result.markers, scene.positions_mm, strict=True):
        if m.found:
            assert np.linalg.norm(m.position_mm - truth) < 0.5
        else:
            assert m.reason


def test_three_cameras_and_any_two_of_them(sim_3cam_rig):
    rig = sim_3cam_rig
    scene = make_scene(rig, pcc_shape(rig, [15.0, 30.0], [60.0, -150.0], [77.0, 72.0]), seed=5)
    result = Tracker(rig).track(scene.images)
    for i, m in enumerate(result.markers):
        assert m.found and m.views == ("front", "side", "diag")
        assert np.linalg.norm(m.position_mm - scene.positions_mm[i]) < 0.2
        assert angle_deg(m.axis, scene.axes[i]) < 0.4
        assert set(m.view_reprojection_px) == {"front", "side", "diag"}
    images = dict(scene.images)
    images["front"] = np.zeros_like(images["front"])
    pair = Tracker(rig).track(images)
    for i, m in enumerate(pair.markers):
        assert m.found and m.views == ("side", "diag")
        assert np.linalg.norm(m.position_mm - scene.positions_mm[i]) < 0.3


def test_a_sequence_is_tracked_near_the_last_positions_and_recovers_from_jumps(sim_rig):
    robot_shapes = [pcc_shape(sim_rig, [10.0 + k, 20.0 + 2 * k], [30.0, -90.0 + 5 * k], [78.0, 74.0])
                    for k in range(3)]
    jump = pcc_shape(sim_rig, [18.0, 45.0], [-150.0, 100.0], [76.0, 71.0])
    scenes = [make_scene(sim_rig, s, seed=k) for k, s in enumerate([*robot_shapes, jump])]
    tracker = Tracker(sim_rig)
    cold = Tracker(sim_rig, dataclasses.replace(sim_rig.tracker, predict=False))
    for scene in scenes:
        a = tracker.track(scene.images)
        b = cold.track(scene.images)
        for i, (ma, mb) in enumerate(zip(a.markers, b.markers, strict=True)):
            assert ma.found and mb.found
            assert np.linalg.norm(ma.position_mm - scene.positions_mm[i]) < 0.3
            # Searching the predicted region (profiles placed from a full-resolution blob)
            # and warm-starting the fit change the result by a fraction of its error
            # (the default simulated frames are a webcam's JPEG: tenths of a mm).
            assert np.linalg.norm(ma.position_mm - mb.position_mm) < 0.08
    tracker.reset()
    assert tracker.track(scenes[0].images).markers[0].found


def test_the_three_segment_rig(sim3_rig):
    scene = make_scene(sim3_rig, pcc_shape(sim3_rig, [8.0, 20.0, 25.0], [0.0, 100.0, -60.0],
                                           [78.0, 75.0, 74.0]), seed=1)
    result = Tracker(sim3_rig).track(scene.images)
    assert [m.name for m in result.markers] == ["seg1", "seg2", "seg3"]
    for i, m in enumerate(result.markers):
        assert m.found, m.reason
        assert np.linalg.norm(m.position_mm - scene.positions_mm[i]) < 0.3


def test_bad_input_is_an_error(scenes):
    scene = scenes[0]
    tracker = Tracker(scene.rig)
    with pytest.raises(TrackingError, match="no image for camera 'side'"):
        tracker.track({"front": scene.images["front"]})
    with pytest.raises(TrackingError, match="no camera named 'top'"):
        tracker.track({**scene.images, "top": scene.images["front"]})
    with pytest.raises(TrackingError, match="640x480"):
        tracker.track({**scene.images, "side": np.zeros((480, 640, 3), np.uint8)})
    with pytest.raises(TrackingError, match="mapping"):
        tracker.track([scene.images["front"]])  # type: ignore[arg-type]
    # Refused before anything reads them (the block measure of a JPEG included).
    for bad in (scene.images["side"].astype(np.float32), scene.images["side"][..., 0].copy()):
        with pytest.raises(TrackingError, match="camera side: expected a BGR uint8 colour image"):
            Tracker(scene.rig).track({**scene.images, "side": bad})


def test_tracker_table_in_the_rig_file(sim_rig_text):
    def tracker(lines: str) -> str:  # the shipped rig's [tracker] table, with these keys added
        assert sim_rig_text.count("[tracker]\n") == 1
        return sim_rig_text.replace("[tracker]\n", "[tracker]\n" + lines)

    rig = parse_rig(tracker("refine = false\nmax_reprojection_px = 2.5\n"), "t.toml")
    assert rig.tracker.refine is False and rig.tracker.max_reprojection_px == 2.5
    assert rig.tracker.ring_thickness_mm == 0.2  # the shipped rig's
    assert rig.tracker.hue_tolerance_deg == 16.0  # the rest: defaults
    with pytest.raises(RigFileError, match=r"t\.toml: tracker\.hue: unknown key"):
        parse_rig(tracker("hue = 3\n"), "t.toml")
    with pytest.raises(RigFileError, match=r"t\.toml: tracker\.min_saturation: must be at most 1"):
        parse_rig(tracker("min_saturation = 2.0\n"), "t.toml")


def test_frame_result_helpers(scenes):
    result = Tracker(scenes[3].rig).track(scenes[3].images)
    assert isinstance(result, FrameResult)
    assert result.positions_mm.shape == (2, 3) and result.axes.shape == (2, 3)
    assert result.marker("seg2") is result.markers[1]
    with pytest.raises(KeyError):
        result.marker("nope")


def test_near_readings_of_one_band_keep_the_best_fit_widened_and_far_ones_are_ambiguous(scenes, monkeypatch):
    """Where the views offer a second reading of a marker (a band cut out of clutter of its
    colour at another length), the reading that fits best is kept, its uncertainty widened
    by how far the other lies; two readings more than 2 mm apart leave it not found."""
    import ruanvision.tracking.tracker as tracker_module

    tracker = Tracker(scenes[3].rig)
    fitted = []
    real_fit = tracker._fit
    monkeypatch.setattr(tracker, "_fit", lambda *a, **k: fitted.append(real_fit(*a, **k)) or fitted[-1])
    tracker.track(scenes[3].images)
    first = fitted[0][0][0]
    assert first is not None
    offset = np.array([0.3, -0.1, 0.0])
    better = dataclasses.replace(first, centre_mm=first.centre_mm + offset, rms_px=0.8 * first.rms_px)
    monkeypatch.setattr(tracker, "_picked", lambda views, i, h: {})
    zeros = np.zeros((2, 2, 2))
    monkeypatch.setattr(tracker, "_image_arrays", lambda picks, use_centroids: (zeros, zeros))
    monkeypatch.setattr(tracker_module, "triangulate_centres", lambda cams, start: (np.zeros((1, 3)), None))
    monkeypatch.setattr(tracker_module, "axis_from_planes", lambda cams, start, dirs: np.array([[0.0, 0, 1]]))
    alternative = better
    monkeypatch.setattr(tracker, "_fit", lambda idx, picks, c0, u0, warm: [(alternative, [0, 1], "")])
    start, up = np.zeros(3), np.array([0.0, 0.0, 1.0])  # the first reading's start (its radii fitted: unused)
    fit, used, verdict = tracker._arbitrate(0, [], (first, [0, 1], ""), (object(),), {}, start, up)
    assert verdict == "" and used == [0, 1]
    np.testing.assert_allclose(fit.centre_mm, better.centre_mm)
    np.testing.assert_allclose(fit.position_cov_mm2 - better.position_cov_mm2, 0.5 * np.outer(offset, offset),
                               atol=1e-12)
    # The first reading fitting better is kept, widened the same.
    alternative = dataclasses.replace(better, rms_px=2.0 * first.rms_px)
    fit, _, verdict = tracker._arbitrate(0, [], (first, [0, 1], ""), (object(),), {}, start, up)
    assert verdict == "" and np.allclose(fit.centre_mm, first.centre_mm)
    assert np.allclose(fit.position_cov_mm2 - first.position_cov_mm2, 0.5 * np.outer(offset, offset))
    # Far apart: ambiguous, not found.
    alternative = dataclasses.replace(first, centre_mm=first.centre_mm + np.array([3.0, 0.0, 0.0]))
    fit, _, verdict = tracker._arbitrate(0, [], (first, [0, 1], ""), (object(),), {}, start, up)
    assert fit is None and verdict.startswith("ambiguous")


def test_a_body_two_millimetres_wider_than_the_rig_says_still_gives_every_ring(sim_rig):
    """The band's radius is measured: a cast body 2 mm over its diameter_mm (the radius
    1 mm over the prior) and realistic frames (JPEG, blur, clutter) still give every
    ring, its radius and its place. The fit starts 1 mm off in radius and takes long
    steps, where a solver that measured its residuals from stale nearest points, or let
    a marker done early climb its damping while the other fitted on, lost 3 of 40."""
    from ruanvision.sim.scenes import perturb_cameras, random_deviations, random_render, random_shape

    rng = np.random.default_rng([1, 1280])
    thickness = sim_rig.tracker.ring_thickness_mm
    errors, radius_errors = [], []
    for _ in range(20):
        rig = perturb_cameras(sim_rig, rng)
        render = random_deviations(random_render(rig.sim.render, rng), rng)
        render = dataclasses.replace(render, ring_proud_mm=thickness, body_diameter_offset_mm=2.0)
        scene = make_scene(rig, random_shape(rig, rng, 50.0), render, seed=int(rng.integers(0, 2**31 - 1)))
        for i, m in enumerate(Tracker(rig).track(scene.images).markers):
            assert m.found, m.reason
            errors.append(np.linalg.norm(m.position_mm - scene.positions_mm[i]))
            radius_errors.append(m.radius_mm - scene.radii_mm[i])
    assert np.sqrt(np.mean(np.square(errors))) < 0.2 and max(errors) < 0.5
    assert np.sqrt(np.mean(np.square(radius_errors))) < 0.2


def test_a_band_whose_radius_disagrees_with_the_others_is_fitted_again_with_theirs(scenes, monkeypatch):
    """The markers share one body and one tape. A band fitted to a radius 1.5 mm off
    the other markers' (a local minimum: beside a proud disc, clutter behind, its place
    1.7 mm off at a good RMS) is fitted again with the others' radii held, and that
    fit is kept where it fits as well; a fit the images say is worse is not taken."""
    import ruanvision.tracking.tracker as tracker_mod

    scene = scenes[0]
    truth = {m.name: p for m, p in zip(scene.rig.markers, scene.positions_mm, strict=True)}
    honest = Tracker(scene.rig).track(scene.images)
    real = tracker_mod.refine_bands
    calls = []

    def spoil_first(cameras, models, edges, *args, **kwargs):
        fits = real(cameras, models, edges, *args, **kwargs)
        calls.append(([m.name for m in models], kwargs.get("held_radii_mm")))
        if models[0].name == "seg1" and kwargs["held_radii_mm"][0] is None:
            # seg1 fitted with its radius free lands in the radius's other minimum.
            f = fits[0]
            fits[0] = dataclasses.replace(f, radius_mm=f.radius_mm + 1.5,
                                          body_radius_mm=f.body_radius_mm + 1.5,
                                          centre_mm=f.centre_mm + np.array([1.6, 0.2, 0.3]))
        return fits

    monkeypatch.setattr(tracker_mod, "refine_bands", spoil_first)
    out = {m.name: m for m in Tracker(scene.rig).track(scene.images).markers}
    assert [c[0] for c in calls] == [["seg1", "seg2"], ["seg1"]]
    held = calls[1][1][0]
    seg2 = {m.name: m for m in honest.markers}["seg2"]
    assert held[0] == pytest.approx(seg2.radius_mm, abs=1e-6)
    assert np.linalg.norm(out["seg1"].position_mm - truth["seg1"]) < 0.3
    assert out["seg1"].radius_mm == pytest.approx(seg2.radius_mm, abs=1e-3)

    # Where the others' radii fit worse than its own, the marker keeps its own fit:
    # here refused for its radius, not found (looked for again, alone, it is fitted the
    # same way and refused again).
    calls.clear()
    monkeypatch.setattr(tracker_mod, "_AGREE_RMS_FACTOR", 0.0)
    monkeypatch.setattr(tracker_mod, "_AGREE_RMS_PX", 0.0)
    out = {m.name: m for m in Tracker(scene.rig).track(scene.images).markers}
    assert [c[0] for c in calls] == [["seg1", "seg2"], ["seg1"], ["seg1"]]
    assert not out["seg1"].found and "mm across" in out["seg1"].reason


def test_a_fit_at_the_others_radii_that_misses_a_view_is_not_taken(scenes, monkeypatch):
    """A band refused for its radius is taken at the other markers' radii only where
    that fit misses no view's edges by more than a free band's fit does: a tip band
    cut out of a navy backdrop, held so, was found 1.8 mm off with its other view
    missed by 0.98 px RMS."""
    import ruanvision.tracking.tracker as tracker_mod

    scene = scenes[0]
    truth = {m.name: p for m, p in zip(scene.rig.markers, scene.positions_mm, strict=True)}
    real = tracker_mod.refine_bands

    def spoil(view_rms_px):
        def fake(cameras, models, edges, *args, **kwargs):
            fits = real(cameras, models, edges, *args, **kwargs)
            if models[0].name != "seg1":
                return fits
            f = fits[0]
            if kwargs["held_radii_mm"][0] is None:  # free: a radius 1.5 mm off
                fits[0] = dataclasses.replace(f, radius_mm=f.radius_mm + 1.5,
                                              body_radius_mm=f.body_radius_mm + 1.5)
            else:  # held at seg2's: one view missed by this much
                views = dict(f.view_rms_px)
                views[min(views)] = view_rms_px
                fits[0] = dataclasses.replace(f, view_rms_px=views)
            return fits
        return fake

    monkeypatch.setattr(tracker_mod, "refine_bands", spoil(0.7))
    seg1 = Tracker(scene.rig).track(scene.images).markers[0]
    assert seg1.found and np.linalg.norm(seg1.position_mm - truth["seg1"]) < 0.3
    monkeypatch.setattr(tracker_mod, "refine_bands", spoil(0.8))
    seg1 = Tracker(scene.rig).track(scene.images).markers[0]
    assert not seg1.found and "mm across" in seg1.reason


def test_held_radii_take_an_optional_sigma_and_refuse_bad_values(sim_rig):
    """A campaign holds (band, body) radii with the rest fit's sigma; without one the
    radii count as exact. A negative or non-finite sigma, or a fourth value, is an error
    that names the marker."""
    tracker = Tracker(sim_rig)
    tracker.hold_radii({"seg1": (15.3, 15.1, 0.05), "seg2": (15.3, 15.1)})
    assert tracker.held_radii_mm == {"seg1": (15.3, 15.1, 0.05), "seg2": (15.3, 15.1, 0.0)}
    for bad in ((15.3, 15.1, -0.1), (15.3, 15.1, float("nan")), (15.3, 15.1, 0.05, 1.0), (15.3, -1.0, 0.05)):
        with pytest.raises(TrackingError, match="marker seg1: expected two positive radii"):
            tracker.hold_radii({"seg1": bad})
    tracker.release_radii()
    assert tracker.held_radii_mm == {}


def test_with_radii_held_two_readings_are_judged_with_the_radii_fitted_too(sim_rig, monkeypatch):
    """Held at a radius, two readings of a band merged with clutter can run together at
    one place that neither is (a Mitsuba scene held them 3-5 mm off, both fitting well).
    With the radii held, the readings are judged with them fitted as well: where that
    says two places, the marker is not found; the held radii stay held. A marker whose
    radii are fitted is judged once."""
    import ruanvision.tracking.tracker as tracker_mod

    tracker = Tracker(sim_rig)
    tracker.hold_radii({"seg1": (15.3, 15.1, 0.05)})
    calls = []
    held_fit, free_fit = object(), object()

    def choose(self, i, views, first, alts):
        held = self.models[i].name in self._held
        calls.append((i, held, first[0]))
        if held:  # the readings ran together: one place, reported
            return held_fit, [0, 1], ""
        return None, [0, 1], "ambiguous: bands of its colour fit in the views at two places (...)"

    monkeypatch.setattr(tracker_mod.Tracker, "_choose", choose)
    monkeypatch.setattr(tracker_mod.Tracker, "_fit",
                        lambda self, idx, picks, pos, ax, **kw: [(free_fit, [0, 1], "")])
    pos, ax = np.array([0.0, 0.0, 75.0]), np.array([0.0, 0.0, 1.0])
    fit, used, why = tracker._arbitrate(0, [], (held_fit, [0, 1], ""), ("alt",), {}, pos, ax)
    assert fit is None and used == [0, 1]
    assert why.startswith("ambiguous: bands of its colour fit in the views at two places")
    assert "with its radii fitted" in why
    assert calls == [(0, True, held_fit), (0, False, free_fit)]  # the second with the radii free
    assert tracker.held_radii_mm == {"seg1": (15.3, 15.1, 0.05)}
    # Fitted radii: judged once, as the fit found it.
    calls.clear()
    assert tracker._arbitrate(1, [], (held_fit, [0, 1], ""), ("alt",), {}, pos, ax)[2].startswith("ambiguous")
    assert calls == [(1, False, held_fit)]


def test_a_cameras_encoding_is_decided_on_its_first_frames_and_scales_the_sigmas(sim_rig):
    """The tracker tells a camera's JPEG frames from lossless ones by their blocks, on its
    first frames, and keeps it (a stream does not change its encoding); a marker seen in
    lossless frames only gets the lossless sigma scales."""
    import cv2

    from ruanvision.sim.scenes import ideal_render
    from ruanvision.tracking import fuse

    scene = make_scene(sim_rig, pcc_shape(sim_rig, [14.0, 22.0], [0.0, -120.0], [78.5, 75.0]),
                       ideal_render(sim_rig.sim.render), seed=7)

    def as_jpeg(images):
        return {k: cv2.imdecode(cv2.imencode(".jpg", v, [cv2.IMWRITE_JPEG_QUALITY, 80])[1], cv2.IMREAD_COLOR)
                for k, v in images.items()}

    def bands_jpeg(result):
        flags = {d.jpeg for ds in result.detections.values() for d in ds}
        assert len(flags) == 1
        return flags.pop()

    lossless = Tracker(sim_rig)
    first = [lossless.track(scene.images) for _ in range(3)]
    assert all(m.found for r in first for m in r.markers)
    assert not bands_jpeg(first[0])
    # Decided: JPEG frames from the same cameras now are still taken for lossless ones.
    assert not bands_jpeg(lossless.track(as_jpeg(scene.images)))
    fresh = Tracker(sim_rig).track(scene.images)
    jpeg = Tracker(sim_rig).track(as_jpeg(scene.images))
    assert bands_jpeg(jpeg)
    k = fuse._SIGMA_SCALE_POSITION_LOSSLESS / fuse._SIGMA_SCALE_POSITION
    for a, b in zip(fresh.markers, first[0].markers, strict=True):
        np.testing.assert_allclose(a.position_sigma_mm, b.position_sigma_mm, rtol=1e-9)
    # The same frames taken for JPEG ones: measured as a JPEG's (edges across the bands
    # from brightness: within a tenth of a millimetre or so), with the JPEG scales'
    # wider sigmas (about 1 / k as wide; the edges differ a little).
    again = Tracker(sim_rig)
    again.assume_jpeg({cam: True for cam in scene.images})
    widened = again.track(scene.images)
    assert bands_jpeg(widened)
    for a, b in zip(fresh.markers, widened.markers, strict=True):
        assert np.linalg.norm(a.position_mm - b.position_mm) < 0.2
        ratio = float(np.mean(np.asarray(b.position_sigma_mm) / np.asarray(a.position_sigma_mm)))
        assert 0.8 / k < ratio < 1.25 / k, ratio


def test_a_tracker_says_how_it_took_each_cameras_frames_and_can_be_told(sim_rig):
    """A campaign journals how the tracker took each camera's frames (JPEG or lossless);
    a re-processing of its kept frames (JPEG, whatever the camera gave) tells it so."""
    from ruanvision.campaign.runner import _jpeg, decode_jpeg
    from ruanvision.sim.scenes import ideal_render

    scene = make_scene(sim_rig, pcc_shape(sim_rig, [10.0, 18.0], [30.0, -60.0], [78.0, 75.5]),
                       ideal_render(sim_rig.sim.render), seed=3)
    kept = {k: decode_jpeg(_jpeg(v, 92)) for k, v in scene.images.items()}  # as a campaign keeps them
    live = Tracker(sim_rig)
    assert live.jpeg_frames == {}
    live.track(scene.images)
    assert live.jpeg_frames == {"front": False, "side": False}
    guessed = Tracker(sim_rig)
    guessed.track(kept)
    assert guessed.jpeg_frames == {"front": True, "side": True}  # what the blocks say of a q92 frame
    told = Tracker(sim_rig)
    told.assume_jpeg(live.jpeg_frames)
    result = told.track(kept)
    assert told.jpeg_frames == {"front": False, "side": False}
    assert not any(d.jpeg for ds in result.detections.values() for d in ds)
    assert all(m.found for m in result.markers)
    with pytest.raises(TrackingError, match="no camera named 'top'"):
        told.assume_jpeg({"top": True})
    with pytest.raises(TrackingError, match="camera front: expected true or false"):
        told.assume_jpeg({"front": 1})


def _first_fit_of_seg2_refused(monkeypatch, reason: str) -> list[tuple[frozenset[int], frozenset[int]]]:
    """Make the tracker's first judgement of seg2's fit ``reason``: what a blob of
    clutter with the band in it gives; the detections' on_body and strips, as asked."""
    import ruanvision.tracking.tracker as tracker_mod

    judged: list[str] = []
    judge = tracker_mod.Tracker._judge

    def first_refused(self, i, fit, cut=(), held=False):
        judged.append(self.models[i].name)
        if self.models[i].name == "seg2" and judged.count("seg2") == 1:
            return reason
        return judge(self, i, fit, cut, held)

    asked: list[tuple[frozenset[int], frozenset[int]]] = []
    detect = tracker_mod.Tracker._detect

    def recorded(self, images, predicted, on_body=frozenset(), strips=frozenset(), **kwargs):
        asked.append((on_body, strips))
        return detect(self, images, predicted, on_body, strips, **kwargs)

    monkeypatch.setattr(tracker_mod.Tracker, "_judge", first_refused)
    monkeypatch.setattr(tracker_mod.Tracker, "_detect", recorded)
    return asked


def test_a_marker_refused_for_its_bands_shape_is_looked_for_again(scenes, monkeypatch):
    """A fit refused as a misfit (the views agreed on a blob of clutter with the band in
    it) sends the tracker back to the frame for that colour: on the body, opened and cut
    between the body's silhouettes; the band found there is reported, where it is."""
    from ruanvision.tracking.tracker import _misfit_reason

    scene = scenes[0]
    asked = _first_fit_of_seg2_refused(monkeypatch, _misfit_reason(9.0, scene.rig.tracker))
    tracker = Tracker(scene.rig)
    result = {m.name: m for m in tracker.track(scene.images).markers}
    blue = tracker._colour_of[[m.name for m in tracker.models].index("seg2")]
    assert asked[-1] == (frozenset({blue}), frozenset({blue}))
    for i, name in enumerate(("seg1", "seg2")):
        assert result[name].found, result[name].reason
        assert np.linalg.norm(result[name].position_mm - scene.positions_mm[i]) < 0.3


def test_a_marker_found_at_two_places_is_not_looked_for_again(scenes, monkeypatch):
    """Refused as ambiguous (two places fit), a marker stays so: a second look could
    find one of them alone, and which is a guess."""
    scene = scenes[0]
    asked = _first_fit_of_seg2_refused(monkeypatch, "ambiguous: bands of its colour fit in the views "
                                                    "at two places")
    result = {m.name: m for m in Tracker(scene.rig).track(scene.images).markers}
    assert not result["seg2"].found and result["seg2"].reason.startswith("ambiguous")
    assert result["seg1"].found
    assert all(not strips for _, strips in asked)
