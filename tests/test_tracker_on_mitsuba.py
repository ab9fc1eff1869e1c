"""The tracker on images it did not make: scenes from the independent Mitsuba renderer
(benchmarks/mitsuba_scenes.py, which imports nothing of ruanvision). Few and small, for
the suite; `python benchmarks/tracker_accuracy.py` carries the figures."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from tests.tracking_helpers import REPO_ROOT, angle_deg

pytest.importorskip("mitsuba")
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))
import mitsuba_scenes as ms

from ruanvision.rig import load_rig
from ruanvision.tracking import Tracker


def scenes(tmp_path_factory, preset: str, n: int):
    out = tmp_path_factory.mktemp(f"mitsuba-{preset}")
    folders = ms.render_benchmark(REPO_ROOT / "calibration" / "ruan-sim.toml", out, n, 5, (960, 540),
                                  preset=preset, spp=8, log=lambda line: None)
    for folder in folders:
        rig_path, images, truth = ms.read_scene(folder)
        yield load_rig(rig_path), images, truth


def test_an_ideal_scene_is_measured_to_a_few_tenths(tmp_path_factory):
    """Rings flush with a body of the rig's diameter, lossless, a plain backdrop: both found,
    well inside a millimetre, each error inside a few of its reported sigmas."""
    for rig, images, truth in scenes(tmp_path_factory, "ideal", 1):
        result = Tracker(rig).track(images)
        for m, t in zip(result.markers, truth["markers"], strict=True):
            assert m.found, m.reason
            err = m.position_mm - np.asarray(t["position_mm"])
            assert np.linalg.norm(err) < 0.3, (m.name, err)
            assert angle_deg(m.axis, np.asarray(t["axis"])) < 0.6
            assert m.radius_mm == pytest.approx(t["radius_mm"], abs=0.15)
            assert (np.abs(err) < 5 * m.position_sigma_mm).all(), (m.name, err, m.position_sigma_mm)


def test_a_real_rigs_scene_never_gives_a_wrong_ring(tmp_path_factory):
    """Tape rings, a body off its diameter, webcam JPEG, motion blur, soft shadows and
    clutter of the rings' colours: what is reported found is within a millimetre; what is
    not has its reason."""
    n_found = 0
    for rig, images, truth in scenes(tmp_path_factory, "realistic", 2):
        result = Tracker(rig).track(images)
        for m, t in zip(result.markers, truth["markers"], strict=True):
            if m.found:
                n_found += 1
                assert np.linalg.norm(m.position_mm - np.asarray(t["position_mm"])) < 1.0, m.name
            else:
                assert m.reason
    assert n_found >= 1
