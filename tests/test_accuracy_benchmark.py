"""The accuracy benchmark's own scene options (benchmarks/tracker_accuracy.py): what
they change in the scenes, and what they leave as it was."""

from __future__ import annotations

import json
import sys

import cv2
import numpy as np
import pytest

from tests.tracking_helpers import REPO_ROOT

sys.path.insert(0, str(REPO_ROOT / "benchmarks"))
import tracker_accuracy as ta

from ruanvision.rig import resolve_rig


def _chroma_detail(image: np.ndarray) -> float:
    """Mean absolute difference of the red chroma between neighbouring pixels
    across the image: a 4:2:0 JPEG halves its resolution, lowering this."""
    cr = cv2.cvtColor(image, cv2.COLOR_BGR2YCrCb)[..., 1].astype(np.float64)
    return float(np.abs(np.diff(cr, axis=1)).mean())


def test_lossless_scenes_are_the_same_scenes_without_the_webcams_jpeg():
    rig = resolve_rig(None)
    args = (rig, [(640, 360)], 2, 3, 50.0, True)
    jpeg = list(ta.sim_scenes(*args))
    lossless = list(ta.sim_scenes(*args, lossless=True))
    assert len(jpeg) == len(lossless) == 2
    for a, b in zip(jpeg, lossless, strict=True):
        # The same poses, radii and cameras: only the frames' encoding differs.
        for ta_m, tb_m in zip(a.truth, b.truth, strict=True):
            np.testing.assert_allclose(ta_m.position_mm, tb_m.position_mm, atol=1e-12)
            np.testing.assert_allclose(ta_m.axis, tb_m.axis, atol=1e-12)
            assert ta_m.radius_mm == tb_m.radius_mm
            assert ta_m.body_radius_mm == tb_m.body_radius_mm
        for cam in a.rig.camera_names:
            np.testing.assert_allclose(a.rig.camera(cam).K, b.rig.camera(cam).K, atol=1e-12)
            ia, ib = a.images[cam], b.images[cam]
            assert ia.shape == ib.shape
            # Close in brightness (the same scene), but the lossless frame keeps its
            # colour at full resolution.
            luma_diff = np.abs(cv2.cvtColor(ia, cv2.COLOR_BGR2GRAY).astype(np.float64)
                               - cv2.cvtColor(ib, cv2.COLOR_BGR2GRAY).astype(np.float64)).mean()
            assert luma_diff < 3.0
            assert _chroma_detail(ib) > 3.0 * _chroma_detail(ia)


def test_the_jpegs_chroma_sampling_changes_the_frames_alone():
    rig = resolve_rig(None)
    args = (rig, [(640, 360)], 1, 3, 50.0, True)
    (a,), (b,) = list(ta.sim_scenes(*args)), list(ta.sim_scenes(*args, jpeg_chroma="4:2:2"))
    for ta_m, tb_m in zip(a.truth, b.truth, strict=True):
        np.testing.assert_allclose(ta_m.position_mm, tb_m.position_mm, atol=1e-12)
    for cam in a.rig.camera_names:
        ya, yb = (cv2.cvtColor(x.images[cam], cv2.COLOR_BGR2YCrCb).astype(np.float64) for x in (a, b))
        assert np.abs(ya[..., 0] - yb[..., 0]).mean() < 1.0  # the same brightness
        assert np.abs(ya[..., 1:] - yb[..., 1:]).max() > 10  # the colour sampled otherwise


def test_mitsubas_scenes_take_the_chroma_sampling_too(tmp_path):
    pytest.importorskip("mitsuba")

    rig = ta.resolve_rig_path(None)
    (scene,) = ta.mitsuba_scenes(rig, [(160, 90)], 1, 3, "realistic", tmp_path, spp=1, jpeg_chroma="4:2:2")
    folder = next(tmp_path.glob("*-chroma422-seed3-spp1"))
    truth = json.loads((folder / "scene-000" / "truth.json").read_text())
    assert truth["deviations"]["image"]["chroma"] == "4:2:2"
    data = (folder / "scene-000" / "front.jpg").read_bytes()
    i = data.index(b"\xff\xc0")  # baseline start of frame: per component (id, sampling HV, table)
    sampling = {data[i + 10 + 3 * c]: data[i + 11 + 3 * c] for c in range(data[i + 9])}
    assert sampling == {1: 0x21, 2: 0x11, 3: 0x11}  # 4:2:2: the colour halved across only
    assert set(scene.images) == {"front", "side"}
