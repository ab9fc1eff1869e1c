from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ruanvision.geometry.pcc import (
    PccRobot,
    arc_local,
    backbone,
    direction_deg,
    fit_arcs,
    segment_frames,
    tilt_deg,
)


def Rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def Ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def webster_jones(kappa, phi, s):
    """The closed form of Webster & Jones (2010), eq. (8), for kappa != 0."""
    th = kappa * s
    T = np.eye(4)
    T[:3, :3] = Rz(phi) @ Ry(th) @ Rz(-phi)
    T[:3, 3] = [math.cos(phi) * (1 - math.cos(th)) / kappa,
                math.sin(phi) * (1 - math.cos(th)) / kappa, math.sin(th) / kappa]
    return T


arcs = st.tuples(st.floats(1e-4, 0.02), st.floats(-math.pi, math.pi), st.floats(40, 90))


@settings(max_examples=60, deadline=None)
@given(st.lists(arcs, min_size=1, max_size=3))
def test_forward_kinematics_is_webster_jones(segs):
    bend = np.array([[k * math.cos(p), k * math.sin(p)] for k, p, _ in segs])
    lengths = np.array([s for _, _, s in segs])
    frames = segment_frames(bend, lengths)
    T = np.eye(4)
    for k, p, s in segs:
        T = T @ webster_jones(k, p, s)
    np.testing.assert_allclose(frames[-1], T, atol=1e-9)


def test_straight_segment_is_smooth_through_zero_curvature():
    for k in (0.0, 1e-12, 1e-8):
        pos, rot = arc_local(np.array([[k, 0.0]]), np.array([80.0]))
        np.testing.assert_allclose(pos[0], [k * 80.0**2 / 2, 0, 80.0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(rot[0], Ry(k * 80.0), atol=1e-15)


def test_tilt_and_direction():
    axes = np.array([[0, 0, 1.0], [math.sin(0.3), 0, math.cos(0.3)], [0, -1, 0]])
    np.testing.assert_allclose(tilt_deg(axes), [0, math.degrees(0.3), 90])
    assert direction_deg(axes)[2] == pytest.approx(-90)


ROBOT = PccRobot((80.0, 80.0, 80.0), (1, 2, 3), (75.0, 75.0, 75.0))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0005, 0.012), st.floats(-math.pi, math.pi),
                          st.floats(68, 80)), min_size=3, max_size=3))
def test_fit_is_exact_on_pcc_data(segs):
    arcs_in = np.array(segs)
    pos, axes = ROBOT.markers(arcs_in)
    for use_axes in (True, False):
        fit = fit_arcs(ROBOT, pos, axes if use_axes else None)
        assert fit.residual_mm < 1e-6
        for seg, (k, p, s) in zip(fit.segments, segs, strict=True):
            assert seg.kappa_per_mm == pytest.approx(k, rel=1e-5, abs=1e-8)
            assert seg.s_mm == pytest.approx(s, rel=1e-6)
            if seg.phi_defined:
                d = (seg.phi_deg - math.degrees(p) + 180) % 360 - 180
                assert abs(d) < 1e-3


def test_straight_robot_reports_phi_undefined_not_an_arbitrary_value():
    pos, axes = ROBOT.markers(np.array([[0.0, 0.0, 80.0]] * 3))
    fit = fit_arcs(ROBOT, pos, axes)
    for seg in fit.segments:
        assert seg.kappa_per_mm == pytest.approx(0.0, abs=1e-9)
        assert seg.s_mm == pytest.approx(80.0)
        assert not seg.phi_defined and math.isnan(seg.phi_deg)
        assert "undefined" in seg.note


def test_small_bend_below_threshold_is_flagged():
    k = math.radians(0.5) / 80.0  # a 0.5 degree bend
    pos, axes = ROBOT.markers(np.array([[k, 1.0, 80.0], [0.01, 2.0, 78.0], [0.0, 0.0, 80.0]]))
    fit = fit_arcs(ROBOT, pos, axes, min_bend_deg=1.0)
    assert not fit.segments[0].phi_defined
    assert fit.segments[0].bend_deg == pytest.approx(0.5, abs=1e-4)
    assert fit.segments[1].phi_defined
    assert fit.segments[1].phi_deg == pytest.approx(math.degrees(2.0), abs=1e-4)


def test_noise_gives_proportionate_errors():
    rng = np.random.default_rng(3)
    arcs_in = np.array([[0.004, 0.5, 77.0], [0.007, -2.0, 74.0], [0.003, 1.0, 79.0]])
    pos, axes = ROBOT.markers(arcs_in)
    noisy = pos + rng.normal(0, 0.1, pos.shape)
    ax = axes + rng.normal(0, math.radians(0.2), axes.shape)
    ax /= np.linalg.norm(ax, axis=1, keepdims=True)
    fit = fit_arcs(ROBOT, noisy, ax)
    assert fit.residual_mm < 0.3
    for seg, (k, p, s) in zip(fit.segments, arcs_in, strict=True):
        assert abs(seg.s_mm - s) < 1.0
        assert abs(seg.kappa_per_mm - k) < 4e-4
        assert abs((seg.phi_deg - math.degrees(p) + 180) % 360 - 180) < 3.0


@pytest.mark.parametrize("first", [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, -20.0]])
def test_a_marker_on_or_behind_its_segments_base_is_fitted_badly_not_refused(first):
    """A measured marker at (or behind) the robot's base is a bad measurement, and the
    arcs fitted to it say so by their residual; it is not an exception (the closed-form
    start put the segment's length under its bound, or divided by a zero chord)."""
    pos, axes = ROBOT.markers(np.array([[0.004, 0.5, 77.0], [0.007, -2.0, 74.0], [0.003, 1.0, 79.0]]))
    pos[0] = first
    fit = fit_arcs(ROBOT, pos, axes)
    assert math.isfinite(fit.residual_mm) and fit.residual_mm > 1.0
    for seg, rest in zip(fit.segments, ROBOT.segment_lengths_mm, strict=True):
        assert math.isfinite(seg.s_mm) and seg.s_mm >= 0.05 * rest - 1e-9


def test_unmeasured_marker_leaves_that_segment_and_the_next_unfitted():
    pos, axes = ROBOT.markers(np.array([[0.004, 0.5, 77.0], [0.007, -2.0, 74.0], [0.003, 1.0, 79.0]]))
    pos[1] = np.nan
    fit = fit_arcs(ROBOT, pos, axes)
    assert fit.segments[0].kappa_per_mm == pytest.approx(0.004, rel=1e-5)
    assert math.isnan(fit.segments[1].kappa_per_mm) and "no measured marker" in fit.segments[1].note
    assert math.isnan(fit.segments[2].kappa_per_mm) and "base is not known" in fit.segments[2].note


def test_two_markers_on_a_segment_are_both_used():
    robot = PccRobot((80.0,), (1, 1), (40.0, 75.0))
    pos, axes = robot.markers(np.array([[0.006, 0.9, 76.0]]))
    fit = fit_arcs(robot, pos + np.array([[0.2, 0, 0], [-0.2, 0, 0]]), axes)
    assert fit.segments[0].residual_mm == pytest.approx(0.2, abs=0.05)


def test_backbone_runs_base_to_tip():
    pts, seg = backbone(np.array([[0.005, 0.0, 80.0], [0.005, 1.0, 80.0]]), step_mm=1.0)
    np.testing.assert_allclose(pts[0], 0.0)
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert steps.max() < 1.0 + 1e-9 and steps.sum() == pytest.approx(160.0, rel=1e-3)
    assert seg[0] == 0 and seg[-1] == 1


def test_bad_arcs_raise():
    with pytest.raises(ValueError, match="arc lengths must be positive"):
        ROBOT.markers(np.array([[0.0, 0.0, -1.0]] * 3))
