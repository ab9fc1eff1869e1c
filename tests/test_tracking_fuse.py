"""Fusion across views: triangulation, axes from planes, the band-model fit (round trips)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ruanvision.geometry.camera import Camera, cameras_from_rig, look_at
from ruanvision.tracking.fuse import ViewEdges, axis_from_planes, refine_bands, triangulate_centres
from ruanvision.tracking.model import (
    BOTTOM,
    SIDE,
    TOP,
    MarkerModel,
    Occluder,
    band_curves_mm,
    band_outline_px,
)
from tests.tracking_helpers import band_near

DIST = [-0.09, 0.06, 0.0004, -0.0003, 0.0]


def camera_at(name: str, azimuth_deg: float, elevation_mm: float = 85.0, distance_mm: float = 460.0,
              dist=DIST) -> Camera:
    a = np.radians(azimuth_deg)
    eye = (distance_mm * np.cos(a), distance_mm * np.sin(a), elevation_mm)
    rvec, tvec = look_at(eye, (0.0, 0.0, 100.0))
    return Camera.create(name, (1280, 720), [[1500, 0, 640], [0, 1500, 360], [0, 0, 1]], dist, rvec, tvec)


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def image_axes(cams, centres, axes, step_mm=3.0):
    """(C, M, 2) centres and unit image directions of the axes, exactly projected."""
    c_px = np.stack([cam.project(centres) for cam in cams])
    d = np.stack([cam.project(centres + step_mm * axes) for cam in cams]) - c_px
    return c_px, d / np.linalg.norm(d, axis=2, keepdims=True)


# -- triangulation -------------------------------------------------------------

def test_golden_two_views_match_cv2_triangulate_points(sim_rig):
    cams = cameras_from_rig(sim_rig)
    rng = np.random.default_rng(3)
    X = rng.uniform([-40, -40, 40], [40, 40, 160], (25, 3))
    px = np.stack([c.project(X) for c in cams])
    ours, n = triangulate_centres(cams, px)
    # OpenCV's linear triangulation on undistorted pixels with the pinhole matrices.
    und = [c.undistort_px(px[i]).T for i, c in enumerate(cams)]
    Xh = cv2.triangulatePoints(cams[0].projection_matrix, cams[1].projection_matrix, und[0], und[1])
    golden = (Xh[:3] / Xh[3]).T
    np.testing.assert_allclose(ours, golden, atol=1e-6)
    np.testing.assert_allclose(ours, X, atol=1e-6)
    assert (n == 2).all()


def test_triangulation_needs_two_views_and_says_so():
    cams = [camera_at("a", 90), camera_at("b", 180), camera_at("c", 135)]
    X = np.array([[5.0, -3.0, 80.0], [0.0, 2.0, 150.0]])
    px = np.stack([c.project(X) for c in cams])
    px[1:, 1] = np.nan  # the second point only seen by camera a
    out, n = triangulate_centres(cams, px)
    np.testing.assert_allclose(out[0], X[0], atol=1e-6)
    assert np.isnan(out[1]).all() and list(n) == [3, 1]


# -- axes from planes -----------------------------------------------------------

def test_axis_from_planes_round_trip_two_orthogonal_views(sim_rig):
    cams = cameras_from_rig(sim_rig)
    centres = np.array([[8.0, -2.0, 72.0], [-20.0, 15.0, 140.0]])
    axes = np.array([unit([0.3, 0.05, 1.0]), unit([-0.4, 0.5, 0.8])])
    c_px, d_px = image_axes(cams, centres, axes)
    got = axis_from_planes(cams, c_px, d_px)
    np.testing.assert_allclose(got, axes, atol=1e-5)


angles = st.floats(0.0, 360.0)


@settings(max_examples=40, deadline=None)
@given(st.lists(angles, min_size=2, max_size=4),
       st.tuples(st.floats(-0.7, 0.7), st.floats(-0.7, 0.7)), st.randoms(use_true_random=False))
def test_axis_from_planes_recovers_the_axis_from_any_views_in_any_order(azimuths, tilt, rnd):
    # Some pair of views at least 25 degrees from looking along the same line: the
    # planes are then not parallel. Elevations varied.
    assume(any(25.0 <= abs(a - b) % 180.0 <= 155.0 for a in azimuths for b in azimuths))
    cams = [camera_at(f"c{i}", a, elevation_mm=40.0 + 30.0 * i) for i, a in enumerate(azimuths)]
    centres = np.array([[3.0, -4.0, 110.0]])
    axes = unit([tilt[0], tilt[1], 1.0])[None]
    c_px, d_px = image_axes(cams, centres, axes)
    got = axis_from_planes(cams, c_px, d_px)
    # The planes are spanned by a finite (10 px) step along the distorted image axis.
    np.testing.assert_allclose(got, axes, atol=1e-4)
    order = list(range(len(cams)))
    rnd.shuffle(order)
    permuted = axis_from_planes([cams[i] for i in order], c_px[order], d_px[order])
    np.testing.assert_allclose(permuted, got, atol=1e-9)
    # Image directions given backwards (but consistently) flip the axis; lengths do not matter.
    np.testing.assert_allclose(axis_from_planes(cams, c_px, -d_px), -got, atol=1e-4)


def test_axis_from_planes_checks_shapes_and_needs_two_views(sim_rig):
    cams = cameras_from_rig(sim_rig)
    with pytest.raises(ValueError, match="expected"):
        axis_from_planes(cams, np.zeros((1, 2, 2)), np.zeros((1, 2, 2)))
    c_px = np.full((2, 1, 2), np.nan)
    c_px[0, 0] = (640, 300)
    assert np.isnan(axis_from_planes(cams, c_px, np.ones((2, 1, 2)))).all()


# -- the band-model fit ------------------------------------------------------------

def synthetic_edges(cam: Camera, view: int, centre, axis, radius, half_width, noise_px=0.0, rng=None):
    """Edge points exactly on a straight band's visible outline (no discs)."""
    cur = band_curves_mm(cam, centre, axis, radius, half_width, n_arc=60)
    pts, kinds = [], []
    for key, kind, sl in (("top", TOP, slice(6, -6)), ("bottom", BOTTOM, slice(6, -6)),
                          ("side_a", SIDE, slice(8, -8)), ("side_b", SIDE, slice(8, -8))):
        px = cam.project(cur[key][sl])
        pts.append(px)
        kinds.append(np.full(len(px), kind, np.int8))
    p = np.vstack(pts)
    if noise_px:
        p = p + rng.normal(0.0, noise_px, p.shape)
    return ViewEdges(view, p, np.concatenate(kinds))


def test_band_outline_runs_through_the_visible_edges():
    cam = camera_at("front", 90)
    centre, axis = np.array([2.0, 1.0, 120.0]), unit([0.3, -0.2, 1.0])
    outline = band_outline_px(cam, centre, axis, 15.0, 3.0)
    edges = synthetic_edges(cam, 0, centre, axis, 15.0, 3.0)
    poly = outline.astype(np.float32).reshape(-1, 1, 2)
    d = [abs(cv2.pointPolygonTest(poly, (float(x), float(y)), True)) for x, y in edges.points_px]
    assert max(d) < 0.05  # every edge point on the outline
    # Its extent along the band: the body's diameter at the band's distance.
    span = np.ptp(outline @ np.array([1.0, 0.0]))
    assert span == pytest.approx(30.0 * 1500.0 / np.linalg.norm(cam.center_mm - centre), rel=0.03)


def model(name="m", occluders=()) -> MarkerModel:
    return MarkerModel(name, 0, (220, 40, 35), 15.0, 3.0, 75.0, tuple(occluders))


@pytest.mark.parametrize(("tilt", "azimuth"), [(0.0, 0.0), (20.0, 30.0), (45.0, -120.0)])
def test_fit_round_trip_recovers_centre_axis_and_width(tilt, azimuth):
    cams = [camera_at("front", 90), camera_at("side", 180)]
    t, a = np.radians(tilt), np.radians(azimuth)
    axis = np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])
    centre = np.array([6.0, -4.0, 95.0])
    edges = [[synthetic_edges(c, i, centre, axis, 15.0, 2.7) for i, c in enumerate(cams)]]
    # Start a few mm and degrees off, at the nominal width: where the linear estimate leaves it.
    start_axis = unit(axis + np.array([0.05, -0.04, 0.0]))
    fit = refine_bands(cams, [model()], edges, centre + np.array([2.0, -1.5, 1.0]), start_axis[None])[0]
    assert fit.success
    # Exact edges: the fit stops within micrometres (its steps fall under 20 um).
    np.testing.assert_allclose(fit.centre_mm, centre, atol=0.01)
    assert np.degrees(np.arccos(min(1.0, fit.axis @ axis))) < 0.01
    assert fit.half_width_mm == pytest.approx(2.7, abs=0.01)
    assert np.linalg.norm(fit.bend_per_mm) < 1e-4
    assert fit.rms_px < 0.02 and fit.n_rejected == 0


def test_fit_with_noise_and_three_views_in_any_order():
    rng = np.random.default_rng(5)
    cams = [camera_at("a", 90), camera_at("b", 180), camera_at("c", 215, elevation_mm=20.0)]
    centre, axis = np.array([-3.0, 2.0, 130.0]), unit([0.2, -0.3, 1.0])
    edges = [synthetic_edges(c, i, centre, axis, 15.0, 3.0, 0.1, rng) for i, c in enumerate(cams)]
    fits = []
    for order in ([0, 1, 2], [2, 0, 1]):
        cams_o = [cams[i] for i in order]
        edges_o = [ViewEdges(order.index(e.view), e.points_px, e.kinds) for e in edges]
        fits.append(refine_bands(cams_o, [model()], [edges_o], centre[None] + 1.0, axis[None])[0])
    for fit in fits:
        assert np.linalg.norm(fit.centre_mm - centre) < 0.02
        assert np.degrees(np.arccos(min(1.0, fit.axis @ axis))) < 0.05
        assert 0.07 < fit.rms_px < 0.13  # the noise, not a misfit
    np.testing.assert_allclose(fits[0].centre_mm, fits[1].centre_mm, atol=1e-4)


def test_fit_rejects_outliers():
    cams = [camera_at("front", 90), camera_at("side", 180)]
    centre, axis = np.array([0.0, 0.0, 75.0]), unit([0.1, 0.1, 1.0])
    edges = [synthetic_edges(c, i, centre, axis, 15.0, 3.0) for i, c in enumerate(cams)]
    bad = edges[0].points_px.copy()
    bad[20:25, 1] += 8.0  # five stray points, 8 px into the band from the top arc's middle
    edges[0] = ViewEdges(0, bad, edges[0].kinds)
    fit = refine_bands(cams, [model()], [edges], centre[None] + 0.5, axis[None])[0]
    assert fit.n_rejected >= 5
    assert np.linalg.norm(fit.centre_mm - centre) < 5e-3 and fit.rms_px < 0.01


def test_a_few_stray_points_far_off_are_out_of_the_misfit():
    # Too few to fit again without them (the Huber loss already weighs them down),
    # but tens of pixels off: a body's silhouette read on clutter. They must not count
    # in the misfit (which gates the marker) nor in the covariance.
    cams = [camera_at("front", 90), camera_at("side", 180)]
    centre, axis = np.array([0.0, 0.0, 75.0]), unit([0.1, 0.1, 1.0])
    rng = np.random.default_rng(3)
    edges = [synthetic_edges(c, i, centre, axis, 15.0, 3.0, 0.1, rng) for i, c in enumerate(cams)]
    n = sum(len(e.points_px) for e in edges)
    bad = edges[0].points_px.copy()
    k = max(1, min(3, int(0.02 * n)))  # "a handful": no new round of the fit for them
    bad[30:30 + k, 1] += 30.0
    edges[0] = ViewEdges(0, bad, edges[0].kinds)
    fit = refine_bands(cams, [model()], [edges], centre[None] + 0.5, axis[None])[0]
    assert fit.n_rejected >= k
    assert fit.rms_px < 0.15  # the noise (0.1 px), not the strays' 30 px
    assert np.linalg.norm(fit.centre_mm - centre) < 0.03
    assert np.all(np.isfinite(fit.position_cov_mm2)) and np.sqrt(np.diag(fit.position_cov_mm2)).max() < 0.1


def test_a_disc_hiding_the_edge_is_modelled():
    """Seen from the tip side, a disc right below the band hides its lower edge;
    points on the disc's rim fit the model with the disc, not without."""
    cams = [camera_at("front", 90, elevation_mm=400.0), camera_at("side", 180)]
    centre, axis = np.array([0.0, 0.0, 155.0]), unit([0.0, 0.0, 1.0])
    disc = Occluder(1.0, 16.0)
    edges = []
    for i, c in enumerate(cams):
        e = synthetic_edges(c, i, centre, axis, 15.0, 3.0)
        cur = band_curves_mm(c, centre, axis, 16.0, 3.0, n_arc=60)  # the disc's rim, at +h
        to_cam = c.center_mm - centre
        if np.dot(to_cam, axis) > 0:  # tip side: the rim is the visible lower boundary
            pts = np.vstack([e.points_px[e.kinds != BOTTOM], c.project(cur["bottom"][8:-8])])
            kinds = np.concatenate([e.kinds[e.kinds != BOTTOM],
                                    np.full(len(cur["bottom"][8:-8]), BOTTOM, np.int8)])
            e = ViewEdges(i, pts, kinds)
        edges.append(e)
    with_disc = refine_bands(cams, [model(occluders=[disc])], [edges], centre[None] + 1.0, axis[None])[0]
    without = refine_bands(cams, [model()], [edges], centre[None] + 1.0, axis[None])[0]
    assert with_disc.rms_px < 0.05
    assert np.linalg.norm(with_disc.centre_mm - centre) < 0.01
    # Without the disc the band's radius bends to take in the rim (it is fitted
    # too), which neither fits the edges nor keeps the centre.
    assert without.rms_px > 2.0 * with_disc.rms_px
    assert np.linalg.norm(without.centre_mm - centre) > 0.03


def test_scipy_reference_reaches_the_same_fit(sim_rig, monkeypatch):
    """The block Levenberg-Marquardt against scipy.optimize.least_squares on real edges:
    started where the Levenberg-Marquardt ended, with its points and weights, scipy does not
    move the fit; run whole, both land together. (Each solver weighs the runs at its own
    intermediate fit, so their objectives differ a little: along a shallow valley, such as
    a band seen as a crescent in one view, their fits part by a few hundredths of a mm.)"""
    from scipy.optimize import least_squares

    import ruanvision.tracking.fuse as fuse

    ends = []
    lm = fuse._levenberg_marquardt

    def keep(prob, x0, *args, **kwargs):
        out = lm(prob, x0, *args, **kwargs)
        ends.append((prob, out[0].copy()))
        return out

    monkeypatch.setattr(fuse, "_levenberg_marquardt", keep)
    from ruanvision.sim.scenes import make_scene, pcc_shape
    from ruanvision.tracking.detect import colour_groups, detect_view
    from ruanvision.tracking.model import marker_models

    scene = make_scene(sim_rig, pcc_shape(sim_rig, [12.0, 30.0], [40.0, -100.0], [78.0, 74.0]), seed=2)
    cams = cameras_from_rig(sim_rig)
    models = marker_models(sim_rig)
    groups = colour_groups(models, sim_rig.tracker)
    views = [detect_view(scene.images[c.name], c, groups, sim_rig.tracker) for c in cams]
    bands = [[band_near(views[v], cams[v], g, scene.positions_mm[i]) for v in range(2)]
             for i, g in enumerate((0, 1))]
    edges = [[ViewEdges(v, b.edge_points_px, b.edge_kind, b.edge_group) for v, b in enumerate(row)]
             for row in bands]
    start = scene.positions_mm + np.array([0.8, -0.5, 0.6])
    axes = scene.axes + np.array([0.03, 0.0, 0.0])
    ours = refine_bands(cams, models, edges, start, axes, solver="lm")
    ref = refine_bands(cams, models, edges, start, axes, solver="scipy")
    for a, b in zip(ours, ref, strict=True):
        assert np.linalg.norm(a.centre_mm - b.centre_mm) < 0.1
        assert np.degrees(np.arccos(min(1.0, a.axis @ b.axis))) < 0.25
        assert a.rms_px == pytest.approx(b.rms_px, abs=0.03)  # (weights and kept points differ)
    (prob, x), = ends
    sol = least_squares(prob.active_residuals, x, jac=prob.active_jacobian, method="trf",
                        loss=fuse._ScipyHuber(prob), xtol=1e-12, ftol=1e-12, gtol=1e-12)
    c0, u0 = prob.solution(x)[:2]
    c1, u1 = prob.solution(sol.x)[:2]
    assert np.linalg.norm(c1 - c0, axis=1).max() < 5e-3
    assert np.degrees(np.arccos(np.minimum(1.0, np.sum(u0 * u1, axis=1)))).max() < 0.01
    with pytest.raises(ValueError, match="unknown solver"):
        refine_bands(cams, models, edges, start, axes, solver="nope")


def test_each_run_may_be_shifted_as_a_whole_so_exact_edges_keep_a_sigma(monkeypatch):
    """Edges exactly on the outline leave no residual to measure an uncertainty by, yet a
    real edge's run sits off by tenths of a pixel as a whole (shading, JPEG, sRGB): the
    sigmas keep what a shift of _RUN_SHIFT_PX per run would move the fit by, in
    proportion to it."""
    import ruanvision.tracking.fuse as fuse

    cams = [camera_at("front", 90), camera_at("side", 180)]
    centre, axis = np.array([6.0, -4.0, 95.0]), unit([0.2, -0.1, 1.0])
    edges = [[synthetic_edges(c, i, centre, axis, 15.0, 3.0) for i, c in enumerate(cams)]]

    def sigmas(shift_px, tilt_px=0.0, bow_px=0.0):
        monkeypatch.setattr(fuse, "_RUN_SHIFT_PX", shift_px)
        monkeypatch.setattr(fuse, "_RUN_TILT_PX", tilt_px)
        monkeypatch.setattr(fuse, "_RUN_BOW_PX", bow_px)
        fit = refine_bands(cams, [model()], edges, centre[None] + 0.5, axis[None])[0]
        assert fit.rms_px < 0.02
        return np.sqrt(np.diag(fit.position_cov_mm2)), np.sqrt(np.trace(fit.axis_cov))

    none, half, full = sigmas(0.0), sigmas(0.1), sigmas(0.2)
    # Without the shifts almost nothing is left; with them the sigmas are tenths of a
    # pixel's worth (about 0.3 mm per pixel here), and they scale with the shift.
    assert none[0].max() < 0.1 * full[0].min()
    assert full[0].min() > 0.005 and full[0].max() < 0.1
    np.testing.assert_allclose(full[0], 2.0 * half[0], rtol=0.05)
    assert full[1] == pytest.approx(2.0 * half[1], rel=0.05)
    # A run tilted as a whole (one end in, the other out) turns the band: the sigmas
    # keep that too, in proportion to the tilt, and add to the shifts' in quadrature.
    t_half, t_full, both = sigmas(0.0, 0.1), sigmas(0.0, 0.2), sigmas(0.2, 0.2)
    assert t_full[1] > 0.2 * full[1] and t_full[0].min() > 0.005
    np.testing.assert_allclose(t_full[0], 2.0 * t_half[0], rtol=0.05)
    assert t_full[1] == pytest.approx(2.0 * t_half[1], rel=0.05)
    np.testing.assert_allclose(both[0] ** 2, full[0] ** 2 + t_full[0] ** 2, rtol=0.05)
    assert both[1] ** 2 == pytest.approx(full[1] ** 2 + t_full[1] ** 2, rel=0.05)
    # And bowed (ends one way, middle the other): likewise, in proportion, in quadrature.
    b_half, b_full = sigmas(0.0, 0.0, 0.1), sigmas(0.0, 0.0, 0.2)
    all3 = sigmas(0.2, 0.2, 0.2)
    assert b_full[0].min() > 0.002 and b_full[1] > 0.1 * full[1]
    np.testing.assert_allclose(b_full[0], 2.0 * b_half[0], rtol=0.05)
    assert b_full[1] == pytest.approx(2.0 * b_half[1], rel=0.05)
    np.testing.assert_allclose(all3[0] ** 2, both[0] ** 2 + b_full[0] ** 2, rtol=0.05)


def test_a_bodys_silhouettes_are_shifted_by_their_own_size(monkeypatch):
    """The body's silhouettes beyond the band sit further off as a whole than the band's
    edges (a shaded limb fades into a dark backdrop): their runs count with
    _BODY_SHIFT_PX, the band's with _RUN_SHIFT_PX."""
    import dataclasses

    import ruanvision.tracking.fuse as fuse
    from ruanvision.tracking.model import BODY_TOP

    cams = [camera_at("front", 90), camera_at("side", 180)]
    centre, axis, h = np.array([6.0, -4.0, 95.0]), unit([0.2, -0.1, 1.0]), 3.0
    edges = []
    for v, cam in enumerate(cams):
        band = synthetic_edges(cam, v, centre, axis, 15.0, h)
        # The body's silhouettes 1.3-2.3 half-widths before the band's centre: the
        # generators of a longer slice of the same tube (the body is flush here).
        cur = band_curves_mm(cam, centre, axis, 15.0, 2.3 * h)
        along = (np.r_[cur["side_a"], cur["side_b"]] - centre) @ axis
        body = np.r_[cur["side_a"], cur["side_b"]][(along > -2.3 * h) & (along < -1.3 * h)]
        assert len(body) >= 8
        edges.append(dataclasses.replace(band, points_px=np.vstack([band.points_px, cam.project(body)]),
                                         kinds=np.r_[band.kinds, np.full(len(body), BODY_TOP, np.int8)]))

    monkeypatch.setattr(fuse, "_RUN_TILT_PX", 0.0)
    monkeypatch.setattr(fuse, "_RUN_BOW_PX", 0.0)

    def sigmas(run_px, body_px):
        monkeypatch.setattr(fuse, "_RUN_SHIFT_PX", run_px)
        monkeypatch.setattr(fuse, "_BODY_SHIFT_PX", body_px)
        fit = refine_bands(cams, [model()], [edges], centre[None] + 0.5, axis[None])[0]
        assert fit.rms_px < 0.02
        return np.sqrt(np.diag(fit.position_cov_mm2))

    none, band_only = sigmas(0.0, 0.0), sigmas(0.3, 0.0)
    body_half, body_full, both = sigmas(0.0, 0.25), sigmas(0.0, 0.5), sigmas(0.3, 0.5)
    # The body's runs alone leave a sigma, in proportion to their shift.
    assert body_full.max() > 0.005 and np.all(body_full > 10.0 * none)
    np.testing.assert_allclose(body_full, 2.0 * body_half, rtol=0.05)
    np.testing.assert_allclose(both ** 2, band_only ** 2 + body_full ** 2, rtol=0.05)


def test_held_radii_with_a_sigma_widen_the_sigmas_by_what_moving_them_moves_the_band():
    """A campaign holds the radii its rest pose measured, and those are off by about
    that fit's sigma for the whole run. Held with a sigma, the radii stay held, and the
    covariance adds what moving both radii by it moves the band by: the same shift that
    fitting again with the radii moved gives (to first order)."""
    cams = [camera_at("front", 90), camera_at("side", 180)]
    centre, axis = np.array([6.0, -4.0, 95.0]), unit([0.5, -0.3, 1.0])  # tilted: the radius moves it
    edges = [[synthetic_edges(c, i, centre, axis, 15.0, 3.0) for i, c in enumerate(cams)]]

    def fit(held):
        return refine_bands(cams, [model()], edges, centre[None] + 0.3, axis[None], held_radii_mm=[held])[0]

    exact, widened = fit((15.0, 15.0)), fit((15.0, 15.0, 0.1))
    # Still held, and fitted alike: only the uncertainty differs.
    assert widened.radius_mm == pytest.approx(15.0, abs=1e-6)
    np.testing.assert_allclose(widened.centre_mm, exact.centre_mm, atol=1e-6)
    assert widened.radius_sigma_mm == pytest.approx(0.1, rel=1e-3)
    assert exact.radius_sigma_mm < 1e-3
    d = 0.01
    moved = fit((15.0 + d, 15.0 + d))
    v = (moved.centre_mm - exact.centre_mm) / d  # mm of centre per mm of both radii
    assert np.linalg.norm(v) > 0.1
    np.testing.assert_allclose(widened.position_cov_mm2 - exact.position_cov_mm2, 0.1**2 * np.outer(v, v),
                               atol=0.05 * 0.1**2 * float(v @ v))
    dv = moved.axis - exact.axis
    extra = np.trace(widened.axis_cov) - np.trace(exact.axis_cov)
    assert extra == pytest.approx(0.1**2 * float(dv @ dv) / d**2, rel=0.1, abs=1e-9)


def test_a_points_place_along_its_run_runs_from_minus_one_to_one():
    """The run tilt's lever: each point's place along its run, about the run's middle,
    -1 at its first point's end and +1 at its last's, whatever the run's direction."""
    import ruanvision.tracking.fuse as fuse

    s = np.linspace(0.0, 1.0, 9)
    arc = np.column_stack([3.0 + 2.0 * s, 1.0 - 0.5 * s + 0.1 * (s - 0.5) ** 2])  # a slightly curved run
    line = np.column_stack([-1.0 - 0.2 * s[:5], 2.0 + 0.4 * s[:5]])  # a short one, running the other way
    q = np.vstack([arc, line])
    group = np.r_[np.zeros(9, np.int64), np.ones(5, np.int64)]
    t = fuse._along_runs(q, group)
    for g in (0, 1):
        tg = t[group == g]
        assert np.all(np.diff(tg) > 0), tg
        assert max(abs(tg[0]), abs(tg[-1])) == pytest.approx(1.0)
        assert tg[0] < -0.9 and tg[-1] > 0.9
    np.testing.assert_allclose(t[group == 1], np.linspace(-1.0, 1.0, 5), atol=1e-9)
    assert fuse._along_runs(np.zeros((0, 2)), np.zeros(0, np.int64)).shape == (0,)


def test_a_points_residual_depends_on_the_fit_alone_not_on_where_it_was_measured_before():
    """Each evaluation starts every point's search for its nearest point on its
    curve where the last one ended. After a fit's long steps (a radius 1 mm off
    its prior, trial steps every way) that start may be far, or on the wrong
    side of an arc seen nearly edge-on; such points are searched for again, so
    that the residuals at a set of parameters are those a fresh evaluation gives
    (a point once stuck on an arc's far end read 100 px off, and its band misfit)."""
    import ruanvision.tracking.fuse as fuse

    rng = np.random.default_rng(3)
    cams = [camera_at("front", 90), camera_at("side", 180)]
    worst = 0.0
    for _ in range(60):
        t, a = np.radians(rng.uniform(0, 50)), rng.uniform(-np.pi, np.pi)
        axis = np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])
        centre = np.array([6.0, -4.0, 95.0])
        edges = [[synthetic_edges(c, i, centre, axis, 16.2, 3.0) for i, c in enumerate(cams)]]
        prob = fuse._Problem(cams, [model()], edges, axis[None])
        truth = np.zeros(fuse._N_PAR)
        truth[:3], truth[5], truth[8:10] = centre, 3.0, (16.2, 16.0)
        start = truth.copy()
        start[8:10] -= 1.0
        for k in range(6):  # from the start toward the truth, with trial steps every way
            jump = np.concatenate([rng.normal(0, 0.5, 3), rng.normal(0, 0.02, 2), rng.normal(0, 0.1, 1),
                                   [0.0, 0.0], rng.normal(0, 0.5, 2)])
            prob.residuals(start + k / 5 * (truth - start) + jump)
        fresh = fuse._Problem(cams, [model()], edges, axis[None]).residuals(truth)
        worst = max(worst, float(np.abs(prob.residuals(truth) - fresh).max()))
    assert worst < 0.01


def test_lossless_views_get_their_own_sigma_scales_a_jpeg_view_the_jpeg_ones():
    """A marker seen only in lossless frames is fitted alike and its sigmas scaled by
    the lossless scales; one JPEG view among its views keeps the JPEG scales."""
    from ruanvision.tracking import fuse

    rng = np.random.default_rng(3)
    cams = [camera_at("front", 90), camera_at("side", 180)]
    centre, axis = np.array([6.0, -4.0, 95.0]), unit([0.3, -0.2, 1.0])
    base = [synthetic_edges(c, i, centre, axis, 15.0, 3.0, 0.1, rng) for i, c in enumerate(cams)]

    def fit(flags):
        edges = [[ViewEdges(e.view, e.points_px, e.kinds, jpeg=f) for e, f in zip(base, flags, strict=True)]]
        return refine_bands(cams, [model()], edges, centre[None] + 0.3, axis[None])[0]

    jpeg, lossless, mixed = fit((True, True)), fit((False, False)), fit((True, False))
    np.testing.assert_allclose(lossless.centre_mm, jpeg.centre_mm, atol=1e-9)
    k_pos = (fuse._SIGMA_SCALE_POSITION_LOSSLESS / fuse._SIGMA_SCALE_POSITION) ** 2
    k_ax = (fuse._SIGMA_SCALE_AXIS_LOSSLESS / fuse._SIGMA_SCALE_AXIS) ** 2
    assert k_pos < 0.9 and k_ax < 0.9  # the lossless frames' scales are the smaller
    np.testing.assert_allclose(lossless.position_cov_mm2, k_pos * jpeg.position_cov_mm2, rtol=1e-6)
    np.testing.assert_allclose(lossless.axis_cov, k_ax * jpeg.axis_cov, rtol=1e-6)
    assert lossless.radius_sigma_mm == pytest.approx(np.sqrt(k_pos) * jpeg.radius_sigma_mm, rel=1e-6)
    np.testing.assert_allclose(mixed.position_cov_mm2, jpeg.position_cov_mm2, rtol=1e-9)
    np.testing.assert_allclose(mixed.axis_cov, jpeg.axis_cov, rtol=1e-9)
