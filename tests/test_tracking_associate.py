"""The views' consistency gates (associate.hypotheses) and the alternatives a
marker is reported with (associate.associate), on bands placed where a marker's
ring projects."""

from __future__ import annotations

import numpy as np
import pytest

from ruanvision.geometry.camera import cameras_from_rig
from ruanvision.tracking.associate import associate, hypotheses
from ruanvision.tracking.detect import BandDetection
from ruanvision.tracking.model import marker_models

POINT_MM = np.array([5.0, -10.0, 70.0])  # about where seg1 can be


def _band(camera, centre_px: np.ndarray, length_px: float, blob_length_px: float) -> BandDetection:
    axis = np.array([0.0, 1.0])
    long_dir = np.array([1.0, 0.0])
    corners = np.array([centre_px + s * 0.5 * length_px * long_dir + t * 5.0 * axis
                        for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    return BandDetection("", camera.name, centre_px, axis, length_px, 10.0, 0.0, corners,
                         10.0 * length_px, centre_px, np.zeros((0, 2)), np.zeros(0, np.int8),
                         blob_length_px=blob_length_px)


@pytest.fixture(scope="module")
def setting(sim_rig):
    cameras = cameras_from_rig(sim_rig)
    model = marker_models(sim_rig)[0]
    centres = [cam.project(POINT_MM[None])[0] for cam in cameras]
    expected = [2.0 * model.radius_mm * float(cam.K[0, 0]) / cam.to_camera(POINT_MM[None])[0, 2]
                for cam in cameras]
    return cameras, model, centres, expected


def test_a_band_whose_rectangle_is_too_long_passes_by_its_blobs_length(setting):
    cameras, model, centres, expected = setting
    # The second view's rectangle is an ellipse fitted to a short arc: 1.4 times
    # the body's size there, its blob 1.04 times.
    cands = [[_band(cameras[0], centres[0], expected[0], expected[0])],
             [_band(cameras[1], centres[1], 1.4 * expected[1], 1.04 * expected[1])]]
    found, why = hypotheses(cameras, model, cands)
    assert why == ""
    assert found[0].picks == (0, 0)
    assert np.linalg.norm(found[0].position_mm - POINT_MM) < 0.5


def test_a_band_too_long_by_both_lengths_is_not_the_bodys_size(setting):
    cameras, model, centres, expected = setting
    for blob in (1.4, np.nan):  # its blob as long, or not known
        cands = [[_band(cameras[0], centres[0], expected[0], expected[0])],
                 [_band(cameras[1], centres[1], 1.4 * expected[1], blob * expected[1])]]
        found, why = hypotheses(cameras, model, cands)
        assert found == []
        assert why == ("the views' bands of its colour that meet in space are not the body's size "
                       "at that depth")


def test_a_blob_too_short_is_not_saved_by_a_rectangle_too_long(setting):
    """Each length is judged on its own: the nearer one must pass, not their mean."""
    cameras, model, centres, expected = setting
    cands = [[_band(cameras[0], centres[0], expected[0], expected[0])],
             [_band(cameras[1], centres[1], 1.35 * expected[1], 0.7 * expected[1])]]
    found, why = hypotheses(cameras, model, cands)
    assert found == []
    assert "not the body's size" in why


def test_the_chosen_bands_in_fewer_views_are_not_an_alternative(sim_3cam_rig):
    """Three views whose bands triangulate a little apart pair by pair (the third
    view's centre 10 px off): the pairs lie 4 mm from where all three meet, but
    they are the same bands, not another reading of the marker. A different band
    in one view still is."""
    cameras = cameras_from_rig(sim_3cam_rig)
    models = marker_models(sim_3cam_rig)
    per_view = []
    for c, cam in enumerate(cameras):
        z = cam.to_camera(POINT_MM[None])[0, 2]
        length = 2.0 * models[0].radius_mm * float(cam.K[0, 0]) / z
        centre = cam.project(POINT_MM[None])[0] + (np.array([10.0, 0.0]) if c == 2 else 0.0)
        per_view.append([_band(cam, centre, length, length)])
    hyps, _ = hypotheses(cameras, models[0], per_view)
    assert max(np.linalg.norm(h.position_mm - hyps[0].position_mm) for h in hyps) > 3.0  # pairs apart
    nothing: list[BandDetection] = []
    assoc = associate(cameras, models, [[bands, nothing] for bands in per_view], [0, 1])
    assert assoc.chosen[0] is not None and assoc.chosen[0].picks == (0, 0, 0)
    assert assoc.alternatives[0] == ()
    # Another band in the second view, 4 mm along y in space: that is an alternative.
    moved = POINT_MM + np.array([0.0, 4.0, 0.0])
    other = _band(cameras[1], cameras[1].project(moved[None])[0], per_view[1][0].length_px,
                  per_view[1][0].length_px)
    views = [[per_view[0], nothing], [[*per_view[1], other], nothing], [per_view[2], nothing]]
    assoc = associate(cameras, models, views, [0, 1])
    assert any(a.picks[1] == 1 for a in assoc.alternatives[0])
