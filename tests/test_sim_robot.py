from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ruanvision.configs import Configuration
from ruanvision.errors import UnsafeConfigurationError
from ruanvision.geometry.pcc import PccRobot, fit_arcs, tilt_deg
from ruanvision.sim.robot import SimRobot
from ruanvision.sim.workspace import PAPER_WORKSPACE, paper_comparison, sweep

# Springs that bend straight toward themselves, pairs that add as vectors, uniform bends.
UNIFORM = {"spring_direction_offset_deg": ((0.0,) * 3,) * 2, "spring_pair_gain": ((1.0,) * 3,) * 2,
           "bend_taper": (0.0, 0.0)}


@pytest.fixture(scope="module")
def paper(sim_rig):
    return paper_comparison(sweep(sim_rig))


def test_rest_pose_hangs_straight(sim_rig):
    shape = SimRobot(sim_rig).settled_shape("0/0")
    np.testing.assert_allclose(shape.marker_positions_mm, [[0, 0, 75], [0, 0, 155]], atol=0.5)
    assert tilt_deg(shape.marker_axes).max() < 0.5
    np.testing.assert_allclose(shape.tip_mm, [0, 0, 160], atol=0.6)


def test_workspace_reproduces_the_paper_within_5_percent(paper):
    """Issue 15: every extreme `ruanvision sim workspace` compares with the paper within 5 %."""
    for key, value in PAPER_WORKSPACE.items():
        if isinstance(value, tuple):
            assert value[0] <= paper[key] <= value[1], key
        else:
            assert paper[key] == pytest.approx(value, rel=0.05), key
    assert paper["tip_x_max_mm"] - paper["tip_x_min_mm"] == pytest.approx(95.0, rel=0.05)
    assert paper["tip_y_max_mm"] - paper["tip_y_min_mm"] == pytest.approx(70.0, rel=0.05)


def test_equal_springs_without_shortening_are_not_the_real_robot(sim_rig):
    """The issue's point: pure PCC with equal springs gives too wide a y range and too little rise."""
    # Equal springs strong enough for the paper's ~95 mm of x travel:
    equal = dataclasses.replace(sim_rig.sim, spring_bend_deg=((15.0,) * 3, (32.0,) * 3),
                                spring_shortening_mm=((0.0,) * 3, (0.0,) * 3), weight_n_per_mm=0.0,
                                tip_load_n=0.0, **UNIFORM)
    fig = paper_comparison(sweep(sim_rig, SimRobot(sim_rig, equal)))
    assert fig["tip_x_max_mm"] - fig["tip_x_min_mm"] == pytest.approx(95.0, rel=0.15)
    assert fig["tip_y_max_mm"] - fig["tip_y_min_mm"] > 1.25 * 70.0
    assert fig["tip_rise_mm"] < 20.0


def test_springs_differ_in_strength(sim_rig):
    robot = SimRobot(sim_rig)
    tilts = [tilt_deg(robot.settled_shape(c).marker_axes)[0] for c in ("A/0", "B/0", "C/0")]
    assert max(tilts) - min(tilts) > 3.0


def test_gravity_departs_from_pcc_but_not_by_much(sim_rig):
    robot = SimRobot(sim_rig)
    pcc = PccRobot.from_rig(sim_rig)
    shape = robot.settled_shape("A/AB")
    fit = fit_arcs(pcc, shape.marker_positions_mm, shape.marker_axes)
    assert 0.01 < fit.residual_mm < 2.0 or fit.axis_residual_deg > 0.05
    flat = dataclasses.replace(sim_rig.sim, weight_n_per_mm=0.0, tip_load_n=0.0, scatter_bend_deg=0.0,
                               scatter_strength=0.0, hysteresis_bend_deg=0.0, bend_taper=(0.0, 0.0))
    shape = SimRobot(sim_rig, flat).settled_shape("A/AB")
    fit = fit_arcs(pcc, shape.marker_positions_mm, shape.marker_axes)
    assert fit.residual_mm < 1e-6  # without gravity the sim is exactly PCC


def test_runs_repeat_exactly_with_a_seed_and_scatter_a_little(sim_rig):
    ra, rb = SimRobot(sim_rig, seed=4), SimRobot(sim_rig, seed=4)
    a = [ra.settled_shape(c).marker_positions_mm for c in ("A/B", "0/0", "A/B")]
    b = [rb.settled_shape(c).marker_positions_mm for c in ("A/B", "0/0", "A/B")]
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[2], b[2])
    spread = np.linalg.norm(a[0] - a[2], axis=1).max()
    assert 0.01 < spread < 2.0  # repeat-to-repeat scatter: present, small


def test_heating_and_cooling_follow_the_time_constants(sim_rig):
    robot = SimRobot(sim_rig)
    robot.set_springs(Configuration.parse("A/0").mask, 0.0)
    assert robot.contraction(0.5)[0, 0] < 0.05  # SMA transforms late on heating
    assert robot.contraction(6.0)[0, 0] > 0.99
    assert robot.contraction(6.0)[0, 1] == 0.0
    robot.set_springs(0, 6.0)
    assert robot.contraction(7.0)[0, 0] > 0.9  # ...and relaxes late on cooling
    assert robot.contraction(40.0)[0, 0] < 0.01
    # the body follows: bent while heated, back near rest when cool
    robot.set_springs(Configuration.parse("A/0").mask, 40.0)
    assert tilt_deg(robot.shape(46.0).marker_axes)[0] > 10.0
    robot.set_springs(0, 46.0)
    assert tilt_deg(robot.shape(90.0).marker_axes)[0] < 1.0


def test_hysteresis_leaves_a_small_residual_bend(sim_rig):
    quiet = dataclasses.replace(sim_rig.sim, scatter_bend_deg=0.0, scatter_strength=0.0,
                                hysteresis_bend_deg=0.5)
    robot = SimRobot(sim_rig, quiet)
    robot.settled_shape("B/0")
    back = tilt_deg(robot.settled_shape("0/0").marker_axes)[0]
    assert 0.2 < back < 0.6


def test_duty_scales_the_heating(sim_rig):
    robot = SimRobot(sim_rig)
    duty = [0.3] + [1.0] * 5
    robot.set_springs(Configuration.parse("A/0").mask, 0.0, duty=duty)
    assert robot.contraction(30.0)[0, 0] < 0.01  # 30 % power never reaches the transformation


def test_time_cannot_go_back_and_unsafe_masks_are_refused(sim_rig):
    robot = SimRobot(sim_rig)
    robot.shape(5.0)
    with pytest.raises(ValueError, match="backwards"):
        robot.shape(4.0)
    with pytest.raises(UnsafeConfigurationError):
        robot.set_springs(0b111, 6.0)


def test_three_segment_robot(sim3_rig):
    shape = SimRobot(sim3_rig).settled_shape("A/B/C")
    assert shape.marker_positions_mm.shape == (3, 3)
    assert shape.segment_lengths_mm.shape == (3,)
    assert (shape.segment_lengths_mm < 80.0).all()
