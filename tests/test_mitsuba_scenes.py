"""benchmarks/mitsuba_scenes.py: the independent (Mitsuba 3) image source for the tracker's benchmark.

Small images and few samples per pixel: the whole file runs in well under a minute.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("mitsuba")

ROOT = Path(__file__).resolve().parents[1]
MODULE = ROOT / "benchmarks" / "mitsuba_scenes.py"
RIG2 = ROOT / "calibration" / "ruan-sim.toml"
RIG3 = ROOT / "calibration" / "ruan-3seg-sim.toml"


def _load():
    spec = importlib.util.spec_from_file_location("mitsuba_scenes", MODULE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["mitsuba_scenes"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    mod.set_threads(2)
    return mod


ms = _load()


def test_imports_nothing_from_ruanvision():
    code = (
        "import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('m', {str(MODULE)!r})\n"
        "m = importlib.util.module_from_spec(spec); sys.modules['m'] = m; spec.loader.exec_module(m)\n"
        f"rig = m.load_rig({str(RIG2)!r})\n"
        "scene = m.make_scene(rig, 0, 0, (160, 90), 'realistic')\n"
        "m.scene_shapes(scene)\n"
        "print(sorted(k for k in sys.modules if k.split('.')[0] == 'ruanvision'))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"
    assert "mitsuba" in MODULE.read_text()  # the check ran against the real module


# -- kinematics -------------------------------------------------------------------------------


def test_one_arc_is_webster_jones_closed_form():
    theta, phi, L = math.radians(40.0), math.radians(-65.0), 78.0
    bb = ms.Backbone([ms.SegmentShape(40.0, -65.0, L)])
    P, R = bb.frames(np.array([L]))
    k = theta / L
    want = np.array([math.cos(phi) * (1 - math.cos(theta)) / k, math.sin(phi) * (1 - math.cos(theta)) / k,
                     math.sin(theta) / k])
    np.testing.assert_allclose(P[0], want, atol=1e-9)
    np.testing.assert_allclose(R[0][:, 2], [math.cos(phi) * math.sin(theta), math.sin(phi) * math.sin(theta),
                                            math.cos(theta)], atol=1e-12)
    np.testing.assert_allclose(R[0].T @ R[0], np.eye(3), atol=1e-12)


def test_chained_segments_and_curvature_slope():
    shape = [ms.SegmentShape(20.0, 30.0, 80.0), ms.SegmentShape(35.0, 170.0, 72.0)]
    bb = ms.Backbone(shape)
    # Segment 2 is an arc in segment 1's tip frame.
    P1, R1 = bb.frames(np.array([80.0]))
    p2, r2 = ms.arc_transform(math.radians(35.0) / 72.0, math.radians(170.0), np.array([72.0]))
    P, R = bb.frames(np.array([152.0]))
    np.testing.assert_allclose(P[0], P1[0] + R1[0] @ p2[0], atol=1e-9)
    np.testing.assert_allclose(R[0], R1[0] @ r2[0], atol=1e-12)
    # Pure PCC is one arc per segment however finely it is split; a curvature slope bends the
    # same total angle, but not along a circle.
    sloped = ms.Backbone([ms.SegmentShape(40.0, 0.0, 80.0, 0.3)])
    pcc = ms.Backbone([ms.SegmentShape(40.0, 0.0, 80.0)])
    tip_t = sloped.frames(np.array([80.0]))[1][0][:, 2]
    assert math.degrees(math.acos(tip_t[2])) == pytest.approx(40.0, abs=1e-9)
    mid = sloped.frames(np.array([40.0]))[1][0][:, 2]
    # Half way: the integral of kappa0 (1 + g (2 s / L - 1)) over the first half, theta / 2 (1 - g / 2).
    assert math.degrees(math.acos(mid[2])) == pytest.approx(40.0 / 2 * (1 - 0.3 / 2), abs=1e-6)
    assert np.linalg.norm(sloped.frames(np.array([80.0]))[0] - pcc.frames(np.array([80.0]))[0]) > 0.5


# -- projection ---------------------------------------------------------------------------------


def _dot_centroids(cam, points_mm, radius_mm, lens, spp=48):
    """Render small bright spheres; each one's intensity centroid (px) in a window around it."""
    shapes = {f"dot{i}": {"type": "sphere", "center": [float(v) for v in p], "radius": radius_mm,
                          "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}}
              for i, p in enumerate(points_mm)}
    img = ms.render_views(shapes, [cam], [lens], spp, [3])[0][..., 1].astype(np.float64)
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    out = []
    for uv in cam.project(np.asarray(points_mm)):
        win = (np.abs(xs - uv[0]) < 8) & (np.abs(ys - uv[1]) < 8)
        w = img * win
        out.append([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])
    return np.array(out)


@pytest.mark.parametrize("lens_kind", ["pinhole", "thinlens"])
@pytest.mark.parametrize("strong", [False, True])
def test_projection_matches_opencv(lens_kind, strong):
    """A small bright sphere's image centroid is cv2.projectPoints of its centre within 0.05 px,
    near the centre and near two corners of a distorted camera."""
    rig = ms.load_rig(RIG2)
    cam = rig.cameras[0].scaled((320, 180))
    if strong:  # a stronger lens with its principal point well off the centre
        K = cam.K.copy()
        K[0, 2] += 22.0
        K[1, 2] -= 9.0
        cam = dataclasses.replace(cam, K=K, dist=np.array([-0.15, 0.09, 0.001, -0.0008, -0.02]))
    pix = np.array([(166.0, 84.0), (9.5, 7.0), (309.0, 172.0)])  # centre, two corners
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    xn = cv2.undistortPoints(pix[:, None], cam.K, cam.dist, criteria=crit).reshape(-1, 2)
    points = cam.centre_mm + (np.column_stack([xn, np.ones(3)]) * 460.0) @ cam.R
    want = cv2.projectPoints(points, cam.rvec, cam.tvec_mm, cam.K, cam.dist)[0].reshape(-1, 2)
    np.testing.assert_allclose(want, pix, atol=1e-6)
    lens = None if lens_kind == "pinhole" else ms.Lens(2.0, 490.0)  # 30 mm out of focus: ~0.5 px blur
    got = _dot_centroids(cam, points, 3.7, lens)  # about 3 px radius
    assert np.abs(got - want).max() < 0.05, got - want


# -- scenes ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def realistic(tmp_path_factory):
    out = tmp_path_factory.mktemp("realistic")
    lines: list[str] = []
    folders = ms.render_benchmark(RIG2, out, 1, 5, (640, 360), "realistic", spp=4, log=lines.append)
    return folders[0], lines


@pytest.fixture(scope="module")
def ideal(tmp_path_factory):
    out = tmp_path_factory.mktemp("ideal")
    folders = ms.render_benchmark(RIG3, out, 1, 2, (640, 360), "ideal", spp=4, log=lambda s: None)
    return folders[0]


def _truth(folder):
    return json.loads((folder / "truth.json").read_text())


def _ring_like(bgr_px, rgb):
    """Is this pixel the ring's colour (hue within 20 degrees, clearly saturated)?"""
    hsv = cv2.cvtColor(np.uint8([[bgr_px]]), cv2.COLOR_BGR2HSV)[0, 0].astype(float)
    ref = cv2.cvtColor(np.uint8([[rgb[::-1]]]), cv2.COLOR_BGR2HSV)[0, 0].astype(float)
    dh = abs(hsv[0] - ref[0]) * 2.0
    return bool(min(dh, 360.0 - dh) < 20.0 and hsv[1] > 0.35 * 255)


def _front_points(rig_cam_centre, P, R, r):
    """Points on the tube's side facing the camera, at backbone points P with frames R."""
    out = []
    for p, f in zip(P, R, strict=True):
        v = rig_cam_centre - p
        v = v - np.dot(v, f[:, 2]) * f[:, 2]
        out.append(p + r * v / np.linalg.norm(v))
    return np.array(out)


def _sample(img, uv, r=0):
    u, v = np.round(uv).astype(int)
    return np.round(img[v - r:v + r + 1, u - r:u + r + 1].reshape(-1, 3).mean(axis=0)).astype(np.uint8)


def test_written_scene_layout_and_schema(realistic):
    folder, lines = realistic
    truth = _truth(folder)
    assert truth["source"] == "mitsuba" and truth["preset"] == "realistic"
    assert sorted(truth["images"]) == ["front", "side"]
    assert all(name.endswith(".jpg") for name in truth["images"].values())
    assert (folder / "rig.toml").is_file()
    d = truth["deviations"]
    assert all(0.1 <= p <= 0.3 for p in d["proud_mm"])
    assert abs(d["body_diameter_error_mm"]) <= 0.6 and all(abs(e) <= 0.3 for e in d["band_width_error_mm"])
    assert 70 <= d["image"]["quality"] <= 90 and 0 <= d["motion_blur_px"] <= 3
    for m in truth["markers"]:
        assert set(m) >= {"name", "position_mm", "axis", "tilt_deg", "direction_deg", "radius_mm", "width_mm",
                          "visible_in"}
        assert np.linalg.norm(m["axis"]) == pytest.approx(1.0, abs=1e-12)
        assert m["tilt_deg"] == pytest.approx(math.degrees(math.acos(m["axis"][2])), abs=1e-9)
        assert m["tilt_deg"] <= 50.0 + 1e-9
    assert "rings seen by 2+ cameras" in lines[0]
    rig_path, images, again = ms.read_scene(folder)
    assert rig_path == folder / "rig.toml" and again == truth
    assert {k: v.shape for k, v in images.items()} == {"front": (360, 640, 3), "side": (360, 640, 3)}


def test_rig_toml_is_a_valid_rig_with_the_true_cameras(realistic):
    from ruanvision.geometry.camera import cameras_from_rig
    from ruanvision.rig import load_rig

    folder, _ = realistic
    truth = _truth(folder)
    rig = load_rig(folder / "rig.toml")
    assert rig.robot.diameter_mm == 30.0  # nominal: the tracker is not told the true body
    cams = {c.name: c for c in cameras_from_rig(rig)}
    assert all(c.size_px == (640, 360) for c in cams.values())
    for m in truth["markers"]:  # ruanvision's camera model agrees with the truth's pixels
        for name, uv in m["center_px"].items():
            np.testing.assert_allclose(cams[name].project(np.array([m["position_mm"]]))[0], uv, atol=1e-6)


def test_truth_lies_on_the_rendered_band(realistic):
    """The front of the band at its true centre is the ring's colour in every view that sees it."""
    folder, _ = realistic
    truth = _truth(folder)
    rig = ms.load_rig(folder / "rig.toml")
    source = ms.load_rig(RIG2)
    checked = 0
    for i, m in enumerate(truth["markers"]):
        p = np.array(m["position_mm"])
        for cam in rig.cameras:
            if cam.name not in m["visible_in"]:
                continue
            img = cv2.imread(str(folder / truth["images"][cam.name]))
            v = cam.centre_mm - p
            axis = np.array(m["axis"])
            v = v - np.dot(v, axis) * axis
            front = p + m["radius_mm"] * v / np.linalg.norm(v)
            px = _sample(img, cam.project(front[None])[0], r=1)
            assert _ring_like(px, source.markers[i].color_rgb), (m["name"], cam.name, px)
            checked += 1
    assert checked >= 2


def test_band_edges_where_the_truth_says(ideal):
    """Ideal preset (no blur, exact sizes): on the band's side facing each camera that sees it,
    2 px inside its true edges (in the image) is ring, 2 px outside is not."""
    truth = _truth(ideal)
    assert all(name.endswith(".png") for name in truth["images"].values())
    rig = ms.load_rig(ideal / "rig.toml")
    source = ms.load_rig(RIG3)
    shape = [ms.SegmentShape(**s) for s in truth["pose"]["segments"]]
    bb = ms.Backbone(shape)
    starts = np.concatenate([[0.0], np.cumsum([s.length_mm for s in shape])])
    checked = 0
    for i, m in enumerate(truth["markers"]):
        mk = source.markers[i]
        k = mk.segment - 1
        # The discs are rigid: shortening compresses the silicone between them (joint discs
        # straddle a segment's ends, the tip disc lies inside the last segment's).
        t = truth["deviations"]["disc_thickness_mm"]
        lo = t / 2 if k > 0 else 0.0
        hi = t if k == len(shape) - 1 else t / 2
        scale = (shape[k].length_mm - lo - hi) / (source.segment_lengths_mm[k] - lo - hi)
        c = starts[k] + lo + (mk.at_mm - lo) * scale
        half = m["width_mm"] / 2
        np.testing.assert_allclose(bb.frames(np.array([c]))[0][0], m["position_mm"], atol=1e-9)
        for cam in rig.cameras:
            if cam.name not in m["visible_in"]:
                continue
            img = cv2.imread(str(ideal / truth["images"][cam.name]))
            for edge, inward in ((c - half, 1.0), (c + half, -1.0)):
                P, R = bb.frames(np.array([edge, edge + 0.1 * inward]))
                uv = cam.project(_front_points(cam.centre_mm, P, R, m["radius_mm"] - 0.05))
                step_mm = 2.0 / (np.linalg.norm(uv[1] - uv[0]) / 0.1)  # 2 px along the surface
                if step_mm > 0.8 * half:
                    continue  # seen nearly end-on: too foreshortened to tell
                for s_mm, want in ((edge + inward * step_mm, True), (edge - inward * step_mm, False)):
                    P, R = bb.frames(np.array([s_mm]))
                    q = cam.project(_front_points(cam.centre_mm, P, R, m["radius_mm"] - 0.05))[0]
                    assert _ring_like(_sample(img, q), mk.color_rgb) is want, (m["name"], cam.name, want)
                checked += 1
    assert checked >= 6


def test_bands_move_with_the_silicone_and_never_run_into_a_disc():
    """Shortening compresses the silicone between the rigid discs: the tip band, against the
    tip disc at rest, stays against it; a band wider than nominal there lies against the
    disc's face instead of inside it; the first band keeps its gap to the joint disc's face."""
    rig = ms.load_rig(RIG2)
    t = rig.disc_thickness_mm
    shape = [ms.SegmentShape(0.0, 0.0, 0.88 * L) for L in rig.segment_lengths_mm]
    ends = np.cumsum([s.length_mm for s in shape])
    for extra in (0.0, 0.3):
        build = ms.Build(15.0, (15.2, 15.2), tuple(m.width_mm + extra for m in rig.markers), 16.0, t)
        (_, _, b1), (_, a2, b2) = ms.band_spans(rig, shape, build)
        assert b2 <= ends[1] - t + 1e-9  # the tip disc spans [end - t, end]
        assert abs(b2 - (ends[1] - t)) < 0.15 + 1e-9
        assert b1 < ends[0] - t / 2 and a2 > ends[0] + t / 2  # the joint disc's [end -+ t/2]
    # At rest and nominal width, the spans are the rig's.
    rest = [ms.SegmentShape(0.0, 0.0, L) for L in rig.segment_lengths_mm]
    build = ms.Build(15.0, (15.2, 15.2), tuple(m.width_mm for m in rig.markers), 16.0, t)
    got = ms.band_spans(rig, rest, build)
    for m, (c, a, b), start in zip(rig.markers, got, [0.0, rig.segment_lengths_mm[0]], strict=True):
        assert c == pytest.approx(start + m.at_mm, abs=1e-9)
        assert b - a == pytest.approx(m.width_mm, abs=1e-9)


def test_jpeg_is_4_2_0(realistic):
    folder, _ = realistic
    truth = _truth(folder)
    data = (folder / truth["images"]["front"]).read_bytes()
    i = data.index(b"\xff\xc0")  # baseline start of frame: per component (id, sampling HV, table)
    n = data[i + 9]
    comps = {data[i + 10 + 3 * c]: data[i + 11 + 3 * c] for c in range(n)}
    assert comps == {1: 0x22, 2: 0x11, 3: 0x11}


def _sampling(data: bytes) -> dict[int, int]:
    """A baseline JPEG's components: id -> sampling factors (H << 4 | V)."""
    i = data.index(b"\xff\xc0")
    return {data[i + 10 + 3 * c]: data[i + 11 + 3 * c] for c in range(data[i + 9])}


def test_jpeg_chroma_setting_4_2_2_and_4_4_4():
    rig = ms.load_rig(RIG2)
    real = ms.PRESETS["realistic"]
    for chroma, luma_sampling in (("4:2:2", 0x21), ("4:4:4", 0x11)):
        scene = ms.make_scene(rig, 3, 2, (320, 180), real.override([f"jpeg_chroma={chroma}"]))
        fmt = scene.deviations["image"]
        assert fmt["format"] == "jpeg" and fmt["chroma"] == chroma
        # The same scene otherwise: the same pose, the same quality.
        base = ms.make_scene(rig, 3, 2, (320, 180), real)
        assert scene.shape == base.shape and fmt["quality"] == base.deviations["image"]["quality"]
        img = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
        ext, data = ms.encode(img, fmt)
        assert ext == "jpg" and _sampling(data) == {1: luma_sampling, 2: 0x11, 3: 0x11}
    with pytest.raises(ms.SceneError, match="not a valid value for jpeg_chroma"):
        real.override(["jpeg_chroma=4:1:1"])


def test_cache_reuses_a_scene_and_key_follows_the_arguments(realistic, tmp_path):
    folder, _ = realistic
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    lines: list[str] = []
    ms.render_benchmark(RIG2, folder.parent, 1, 5, (640, 360), "realistic", spp=4, log=lines.append)
    assert lines[0] == "scene-000  cached"
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before
    rig = ms.load_rig(RIG2)
    real, ideal = ms.PRESETS["realistic"], ms.PRESETS["ideal"]
    keys = {ms.scene_key(rig, *a) for a in [(5, 0, (320, 180), real, 4), (6, 0, (320, 180), real, 4),
                                            (5, 1, (320, 180), real, 4), (5, 0, (320, 180), ideal, 4),
                                            (5, 0, (320, 180), real, 8), (5, 0, (640, 360), real, 4),
                                            (5, 0, (320, 180), real.override(["proud_mm=0.2"]), 4)]}
    assert len(keys) == 7


def test_presets_share_poses_and_cameras_and_settings_override_one_deviation():
    rig = ms.load_rig(RIG3)
    real = ms.make_scene(rig, 3, 2, (320, 180), "realistic")
    ideal = ms.make_scene(rig, 3, 2, (320, 180), "ideal")
    one = ms.make_scene(rig, 3, 2, (320, 180), ms.PRESETS["ideal"].override(["proud_mm=0.25"]))
    for a, b in zip(real.cameras, ideal.cameras, strict=True):
        np.testing.assert_array_equal(a.rvec, b.rvec)
        np.testing.assert_array_equal(a.tvec_mm, b.tvec_mm)
    assert [(s.bend_deg, s.phi_deg, s.length_mm) for s in real.shape] == \
        [(s.bend_deg, s.phi_deg, s.length_mm) for s in ideal.shape]
    assert all(s.curvature_slope == 0 for s in ideal.shape) and any(s.curvature_slope for s in real.shape)
    assert one.shape == ideal.shape and one.deviations["proud_mm"] == [0.25] * 3
    assert one.deviations["image"] == {"format": "png"} and not any(p.kind != "wall" for p in one.props)
    assert ideal.deviations["proud_mm"] == [0.0] * 3 and ideal.lenses == (None, None)
    with pytest.raises(ms.SceneError, match="KEY one of"):
        ms.PRESETS["ideal"].override(["proud=0.2"])
    with pytest.raises(ms.SceneError, match="LO <= HI"):
        ms.PRESETS["ideal"].override(["motion_blur_px=3:1"])
    with pytest.raises(ms.SceneError, match="not a valid value for glossy"):
        ms.PRESETS["ideal"].override(["glossy=yes"])


def test_same_seed_same_images():
    rig = ms.load_rig(RIG2)
    a = ms.make_scene(rig, 11, 3, (160, 90), "realistic")
    b = ms.make_scene(rig, 11, 3, (160, 90), "realistic")
    c = ms.make_scene(rig, 12, 3, (160, 90), "realistic")
    assert json.dumps(a.deviations) == json.dumps(b.deviations) != json.dumps(c.deviations)
    ia, ib = ms.render_scene(a, 2), ms.render_scene(b, 2)
    assert all(np.array_equal(ia[k], ib[k]) for k in ia)


def test_clutter_never_hides_the_robot():
    """Ray cast from every camera to points all over the robot's surface: the first thing hit
    is the robot (the clutter is placed behind it in every view)."""
    mi = ms.mitsuba()
    rig = ms.load_rig(RIG3)
    scene = ms.make_scene(rig, 4, 0, (320, 180), "realistic")
    clutter = [p for p in scene.props if p.kind != "wall"]
    assert len(clutter) >= 10
    def hue(rgb):
        return int(cv2.cvtColor(np.uint8([[rgb[::-1]]]), cv2.COLOR_BGR2HSV)[0, 0, 0])

    ring_hues = [hue(m.color_rgb) for m in rig.markers]
    hues = [hue(p.color_rgb) for p in clutter]
    assert sum(min(abs(h - r) for r in ring_hues) <= 5 for h in hues) >= 3  # in the rings' colours
    world = ms.load_scene({k: v for k, v in ms.scene_shapes(scene).items() if k != "ambient"})
    robot_ids = {"body", "discs", "base_disc", "mount"} | {f"band_{i}" for i in range(len(rig.markers))}
    bb = ms.Backbone(scene.shape)
    P, R = bb.frames(np.linspace(1.0, bb.length_mm - 1.0, 60))  # not the rims at the very ends
    for cam in scene.cameras:
        for q in _front_points(cam.centre_mm, P, R, scene.build.body_radius_mm):
            d = q - cam.centre_mm
            si = world.ray_intersect(mi.Ray3f(cam.centre_mm.tolist(), (d / np.linalg.norm(d)).tolist()))
            assert si.is_valid() and si.shape.id() in robot_ids, (cam.name, si.shape.id())


def test_a_hidden_ring_is_not_visible():
    rig = ms.load_rig(RIG2)
    scene = ms.make_scene(rig, 1, 0, (320, 180), "ideal")
    before = ms.visibility(scene)
    cam = scene.cameras[0]
    assert cam.name in before[1]
    ring = np.array(ms.marker_truth(rig, scene.shape, scene.build)[1]["position_mm"])
    block = ms.Prop("box", tuple(float(v) for v in 0.5 * (ring + cam.centre_mm)), 10.0, (200, 200, 200), None,
                    {"frame": np.eye(3).tolist(), "half_mm": [5.0, 5.0, 5.0]}, cam.name)
    after = ms.visibility(dataclasses.replace(scene, props=(*scene.props, block)))
    assert cam.name not in after[1] and after[0] == before[0]
    assert [c for c in before[1] if c != cam.name] == after[1]


def test_bad_rig_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(RIG2.read_text().replace("diameter_mm = 30.0", "diameter_mm = -3.0"))
    out = subprocess.run([sys.executable, str(MODULE), "render", "--rig", str(bad), "--scenes", "1",
                          "--out", str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2
    assert out.stderr.strip() == "error: bad.toml: robot.diameter_mm: must be positive, got -3.0"
