"""Ring tracker accuracy against known truth, on two image sources that share no code.

    python benchmarks/tracker_accuracy.py [--source sim,mitsuba] [--preset realistic|ideal]
        [--scenes 30] [--seed 1] [--rig RIG] [--sizes 1280x720,1920x1080] [--max-tilt 50]
        [--mitsuba-scenes 12] [--mitsuba-cache DIR] [--spp 16] [--worst 5]
    python benchmarks/tracker_accuracy.py --radius-sweep=-1,-0.5,0,0.5,1 [--source sim] [...]
    python benchmarks/tracker_accuracy.py --blur-sweep=1.5,3 [--source mitsuba] [...]
    python benchmarks/tracker_accuracy.py --held-radius 0.05 [...]
    python benchmarks/tracker_accuracy.py --lossless [...]
    python benchmarks/tracker_accuracy.py --jpeg-chroma 4:2:2 [...]

An accuracy figure measured only on the project's own renderer confirms that
renderer. So the tracker is measured on two sources:

- ``sim``: the project's simulator (:mod:`ruanvision.sim.scenes`): any pose with
  marker tilts up to ``--max-tilt``, every camera moved off its placement by up
  to 3 degrees and 30 mm and given another lens, lighting from anywhere above,
  noise, exposure and lens blur varied.
- ``mitsuba``: ``benchmarks/mitsuba_scenes.py``, a physically based renderer on
  Mitsuba 3 written apart from the project (it imports nothing of it): a glossy
  silicone tube mesh, soft shadows from area lights, depth of field, lens
  distortion applied afterwards, its own PCC kinematics and truth. Needs
  ``pip install mitsuba`` (in the test extra); scenes are cached on disk.

With ``--preset realistic`` (the default) both sources add what a real rig has
and the rig file does not say: rings of tape 0.1-0.3 mm proud of the body, the
body up to 0.6 mm off its nominal diameter, a webcam's JPEG (quality 70-85,
4:2:0 chroma), up to 3 px of motion blur, and objects in the rings' colours on
the backdrop. ``--preset ideal`` leaves them out.

Prints per source (and per image size and tilt range): how many of the rings
that two cameras see were found, how many found ones are more than 1 mm off
(reported found and wrong: the worst defect a measurement tool can have),
position and axis error RMS and max, the share of errors within 1 and 2 of the
reported sigmas (per axis of the position, per component of the axis; both
together, and each apart), the
radius error, and, for the simulator, the paper's plain method for comparison.

Targets (each source): every ring two cameras see is found, none found is more
than 1 mm off, position RMS <= 0.10 mm, axis RMS <= 0.25 deg, 60-75 % of the
errors within 1 sigma and 93-98 % within 2 sigma.

``--radius-sweep`` measures instead how the error grows with a band radius the rig
does not know (the tracker measures it; its prior is the rig's diameter_mm / 2 plus
[tracker] ring_thickness_mm): the same realistic scenes with the rings exactly
ring_thickness_mm proud and the body's diameter off by twice each offset. Target: the
position error grows by at most 0.1 mm per mm of radius error, up to 1 mm either
way, and every ring is still found. (The tracker refuses a fitted radius more than
[tracker] diameter_tolerance_mm + 0.25 mm off the rig's, and one cut out of clutter
of its colour more than a little off: at 1 mm some rings are reported not found.)

``--blur-sweep`` measures whether motion blur moves the centres (the issue: up to 3 px
it must not bias them): the same realistic scenes with the fastest ring travelling
exactly each blur during the exposure on Mitsuba (the robot really moves; its truth is
mid-exposure), and the simulator's sway_blur_px (each frame's line blur drawn up to it).
Per blur: how far the centres moved from the scene without blur, RMS and max, and their
mean movement per axis with its standard error (the bias: what moves every centre the
same way). A scene rendered again moves its centres by its new noise alone, so each is
rendered once more with 0.1 px of blur, none to speak of, for that floor; the blur's own
share is what the RMS has beyond it (scatter the blur adds, not necessarily a bias).
Target: every ring found, none wrong, and the bias under 0.03 mm on every axis.

``--held-radius MM`` measures the tracker as a campaign uses it: the radii measured
once at the rest pose and held for the run. Each scene's radii are held at the truth
moved by one error drawn for the scene (normal, MM sigma, both radii together: a rest
pose's fit is off by about that much for the whole run), with MM as their sigma, which
each frame's uncertainty then counts. The same figures and targets as above.

``--lossless`` measures what the webcam's JPEG costs: the same realistic scenes (the same
poses, cameras, light and deviations) with their frames kept lossless, on either source
(Mitsuba's are rendered once more, as PNG). The same figures and targets as above.
``--jpeg-chroma 4:2:2`` (or 4:4:4): the webcam JPEG with that chroma sampling, as some UVC
webcams send their MJPEG, on either source (Mitsuba's scenes are rendered once more).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import zlib  # noqa: E402
from collections.abc import Callable, Iterator  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ruanvision.geometry.camera import cameras_from_rig  # noqa: E402
from ruanvision.rig import JPEG_CHROMA, Rig, load_rig, resolve_rig, resolve_rig_path  # noqa: E402
from ruanvision.sim.scenes import (  # noqa: E402
    ideal_render,
    make_scene,
    perturb_cameras,
    random_deviations,
    random_render,
    random_shape,
    scale_resolution,
)
from ruanvision.tracking import Tracker  # noqa: E402
from ruanvision.tracking.model import band_box_px, marker_models  # noqa: E402

HERE = Path(__file__).resolve().parent


@dataclass
class TruthMarker:
    name: str
    position_mm: np.ndarray
    axis: np.ndarray
    radius_mm: float
    views: tuple[str, ...]  # cameras that see the whole band
    body_radius_mm: float = math.nan  # the body's beside the band


@dataclass
class BenchScene:
    source: str
    label: str  # size and index, for the worst-case list
    rig: Rig
    images: dict[str, np.ndarray]
    truth: list[TruthMarker]


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    return w, h


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def rms(v: list[float]) -> float:
    return math.sqrt(sum(x * x for x in v) / len(v)) if v else math.nan


def seen_by(rig: Rig, position_mm: np.ndarray, axis: np.ndarray, radius_mm: float,
            half_width_mm: float) -> tuple[str, ...]:
    """Cameras whose image holds the whole band, 2 px from the border."""
    out = []
    for cam in cameras_from_rig(rig):
        box = band_box_px(cam, position_mm, axis, radius_mm, half_width_mm)
        w, h = cam.size_px
        if np.isfinite(box).all() and box[0] > 2 and box[1] > 2 and box[2] < w - 3 and box[3] < h - 3:
            out.append(cam.name)
    return tuple(out)


# -- sources ---------------------------------------------------------------------------

def sim_scenes(base: Rig, sizes: list[tuple[int, int]], n: int, seed: int, max_tilt: float,
               realistic: bool, radius_off_mm: float | None = None,
               sway_px: float | None = None, lossless: bool = False,
               jpeg_chroma: str | None = None) -> Iterator[BenchScene]:
    """``radius_off_mm``: the rings stand exactly the rig's ring_thickness_mm proud and
    the body is off its diameter_mm by twice this, so that every band's radius is this
    far off the tracker's prior; ``sway_px``: the renderer's sway_blur_px (each frame's
    blur drawn up to it); ``lossless``: the frames without the webcam's JPEG;
    ``jpeg_chroma``: its chroma sampling ("4:2:2": some UVC webcams'); the scenes are
    otherwise those without them."""
    models = marker_models(base)
    for size in sizes:
        rng = np.random.default_rng([seed, size[0]])
        rig0 = scale_resolution(base, size)
        for k in range(n):
            rig = perturb_cameras(rig0, rng)
            render = random_render(rig.sim.render, rng)
            render = random_deviations(render, rng) if realistic else ideal_render(render)
            if radius_off_mm is not None:
                render = dataclasses.replace(render, ring_proud_mm=base.tracker.ring_thickness_mm,
                                             body_diameter_offset_mm=2.0 * radius_off_mm)
            if sway_px is not None:
                render = dataclasses.replace(render, sway_blur_px=sway_px)
            if lossless:
                render = dataclasses.replace(render, jpeg_quality=0)
            if jpeg_chroma is not None:
                render = dataclasses.replace(render, jpeg_chroma=jpeg_chroma)
            shape = random_shape(rig, rng, max_tilt)
            scene = make_scene(rig, shape, render, seed=int(rng.integers(0, 2**31 - 1)))
            truth = [TruthMarker(m.name, scene.positions_mm[i], scene.axes[i], float(scene.radii_mm[i]),
                                 seen_by(rig, scene.positions_mm[i], scene.axes[i], models[i].radius_mm,
                                         scene.half_widths_mm[i]), scene.body_radius_mm)
                     for i, m in enumerate(rig.markers)]
            yield BenchScene("sim", f"{size[0]}x{size[1]} scene {k}", rig, scene.images, truth)


def mitsuba_scenes(rig_path: Path, sizes: list[tuple[int, int]], n: int, seed: int, preset: str,
                   cache: Path, spp: int, radius_off_mm: float | None = None,
                   ring_thickness_mm: float = 0.0, blur_px: float | None = None,
                   lossless: bool = False, jpeg_chroma: str | None = None) -> Iterator[BenchScene]:
    """``radius_off_mm``: as for :func:`sim_scenes` (the rings ``ring_thickness_mm``
    proud, the body's diameter off by twice this); ``blur_px``: the fastest ring's travel
    during the exposure, exactly; ``lossless``: the frames saved as PNG, not as a webcam's
    JPEG; ``jpeg_chroma``: the webcam JPEG's chroma sampling (4:2:0 unless told); the
    realistic preset otherwise. (Each deviation has its own random stream
    there: fixing one leaves the others as they were.)"""
    sys.path.insert(0, str(HERE))
    import mitsuba_scenes as ms

    for size in sizes:
        variant, overrides = preset, []
        if radius_off_mm is not None:
            variant = f"radius{radius_off_mm:+.1f}"
            overrides = [f"proud_mm={ring_thickness_mm:g}", f"diameter_error_mm={2.0 * radius_off_mm:g}"]
        if blur_px is not None:
            variant = f"blur{blur_px:.1f}"
            overrides = [f"motion_blur_px={blur_px:g}"]
        if lossless:
            variant = "nojpeg" if variant == preset else f"{variant}-nojpeg"
            overrides = [*overrides, "jpeg_quality=0"]
        if jpeg_chroma not in (None, "4:2:0"):
            variant = f"chroma{jpeg_chroma.replace(':', '')}"
            overrides = [*overrides, f"jpeg_chroma={jpeg_chroma}"]
        where = cache / f"{rig_path.stem}-{size[0]}x{size[1]}-{variant}-seed{seed}-spp{spp}"
        out = ms.render_benchmark(rig_path, where, n, seed, size, preset=preset, spp=spp, overrides=overrides,
                                  log=lambda line: print(f"  mitsuba {line}", flush=True))
        for k, folder in enumerate(out):
            yield read_scene_folder("mitsuba", f"{size[0]}x{size[1]} scene {k}", Path(folder))


def read_scene_folder(source: str, label: str, folder: Path) -> BenchScene:
    """A scene folder: rig.toml (the true calibration), one image per camera, truth.json."""
    rig = load_rig(folder / "rig.toml")
    images = {}
    for cam in rig.camera_names:
        path = next((p for p in (folder / f"{cam}.png", folder / f"{cam}.jpg") if p.exists()), None)
        if path is None:
            raise SystemExit(f"{folder}: no image for camera {cam}")
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise SystemExit(f"{path}: not an image OpenCV can read")
        images[cam] = image
    data = json.loads((folder / "truth.json").read_text())
    body = 0.5 * float(data.get("deviations", {}).get("body_diameter_mm", math.nan))
    truth = [TruthMarker(m["name"], np.asarray(m["position_mm"], float), np.asarray(m["axis"], float),
                         float(m["radius_mm"]), tuple(m["visible_in"]), body) for m in data["markers"]]
    return BenchScene(source, label, rig, images, truth)


# -- measuring -----------------------------------------------------------------------

def measure(scene: BenchScene, plain: bool, held_mm: float | None = None,
            rng: np.random.Generator | None = None) -> list[dict]:
    """Per truth marker: what the tracker made of it. ``held_mm``: hold the radii
    as a campaign does, at the truth moved by one error drawn from ``rng`` for the
    scene (normal, this sigma, both radii together), with that sigma."""
    rig = scene.rig
    tracker = Tracker(rig)
    if held_mm is not None:
        assert rng is not None
        dr = float(rng.normal(0.0, held_mm)) if held_mm > 0 else 0.0
        tracker.hold_radii({t.name: (t.radius_mm + dr, t.body_radius_mm + dr, held_mm) for t in scene.truth})
    result = tracker.track(scene.images)
    base = Tracker(rig, dataclasses.replace(rig.tracker, refine=False)).track(scene.images) if plain \
        else None
    rows = []
    for i, t in enumerate(scene.truth):
        r = result.markers[i]
        row = {"source": scene.source, "label": scene.label, "marker": t.name,
               "visible": len(t.views) >= 2, "tilt": math.degrees(math.acos(max(-1.0, min(1.0, t.axis[2])))),
               "found": r.found, "reason": r.reason, "reproj": r.reprojection_px,
               "size": scene.label.split()[0]}
        if r.found:
            e = r.position_mm - t.position_mm
            row.update(pos=float(np.linalg.norm(e)), axis=angle_deg(r.axis, t.axis),
                       radius=r.radius_mm - t.radius_mm)
            sig = r.position_sigma_mm
            row["z_pos"] = list(np.abs(e) / np.maximum(sig, 1e-12))
            # The axis error in two directions across the axis, each over the sigma.
            u = t.axis / np.linalg.norm(t.axis)
            helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            e1 = np.cross(u, helper)
            e1 /= np.linalg.norm(e1)
            e2 = np.cross(u, e1)
            da = r.axis - u
            s_ax = math.radians(r.axis_sigma_deg)
            row["z_axis"] = [abs(float(da @ e1)) / s_ax, abs(float(da @ e2)) / s_ax]
            row["position_mm"] = r.position_mm
        if base is not None:
            p = base.markers[i]
            row["plain_pos"] = float(np.linalg.norm(p.position_mm - t.position_mm)) if p.found else math.nan
        rows.append(row)
    return rows


def report(label: str, sel: list[dict], plain: bool) -> dict:
    vis = [r for r in sel if r["visible"]]
    found = [r for r in vis if r["found"]]
    wrong = [r for r in sel if r["found"] and r["pos"] > 1.0]
    pos = [r["pos"] for r in found]
    ax = [r["axis"] for r in found]
    zp = np.array([z for r in found for z in r["z_pos"]])
    za = np.array([z for r in found for z in r["z_axis"]])
    rad = [r["radius"] for r in found]

    def share(z: np.ndarray, k: float) -> float:  # of the errors within k sigma
        return float(np.mean(z <= k)) if len(z) else math.nan

    both = np.concatenate([zp, za])
    cov1, cov2 = share(both, 1.0), share(both, 2.0)
    text = (f"{label:>16}  rings {len(vis):3d} seen by two, {len(found):3d} found, {len(wrong)} wrong"
            f" | position RMS {rms(pos):.3f} max {max(pos, default=math.nan):.3f} mm"
            f" | axis RMS {rms(ax):.3f} max {max(ax, default=math.nan):.2f} deg"
            f" | within 1/2 sigma {100 * cov1:.0f}/{100 * cov2:.0f} % (position {100 * share(zp, 1):.0f}/"
            f"{100 * share(zp, 2):.0f}, axis {100 * share(za, 1):.0f}/{100 * share(za, 2):.0f})"
            f" | radius error RMS {rms(rad):.3f} mm")
    if plain:
        pp = [r["plain_pos"] for r in vis if not math.isnan(r.get("plain_pos", math.nan))]
        text += f" | plain method {rms(pp):.2f} mm"
    print(text)
    return {"pos_rms": rms(pos), "axis_rms": rms(ax), "all_found": len(found) == len(vis),
            "wrong": len(wrong), "cov1": cov1, "cov2": cov2, "n": len(found)}


def _mitsuba_installed() -> bool:
    """Whether the Mitsuba source can run; says so when it cannot."""
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        print("\nmitsuba: not installed (pip install mitsuba): source skipped")
        return False
    return True


def _variant_rows(args: argparse.Namespace, base: Rig, sizes: list[tuple[int, int]], source: str, *,
                  radius_off_mm: float | None = None, blur_px: float | None = None) -> list[dict]:
    """:func:`measure`'s rows of one source's realistic scenes with one deviation fixed:
    every band's radius ``radius_off_mm`` off the rig's, or ``blur_px`` of motion blur."""
    if source == "sim":
        scenes = sim_scenes(base, sizes, args.scenes, args.seed, args.max_tilt, True,
                            radius_off_mm=radius_off_mm, sway_px=blur_px)
    else:
        scenes = mitsuba_scenes(resolve_rig_path(args.rig), sizes, args.mitsuba_scenes, args.seed,
                                "realistic", args.mitsuba_cache, args.spp, radius_off_mm=radius_off_mm,
                                ring_thickness_mm=base.tracker.ring_thickness_mm, blur_px=blur_px)
    return [r for scene in scenes for r in measure(scene, plain=False)]


def _print_missed(rows: list[dict], at: str) -> None:
    for r in rows:
        if r["visible"] and not r["found"]:
            print(f"  missed at {at}: {r['label']} {r['marker']}: {r['reason']}")


def _sweep(name: str, sources: list[str], one: Callable[[str], bool]) -> bool:
    """Run a sweep's ``one(source)`` (which prints its rows and returns whether its
    targets are met) for each source, and print the sweep's verdict and time; a
    source that cannot run (Mitsuba not installed) fails it."""
    ok = True
    t0 = time.perf_counter()
    for source in sources:
        if source == "mitsuba" and not _mitsuba_installed():
            ok = False
            continue
        print(f"\n{source}:")
        ok &= one(source)
    print(f"\n{name} targets: {'met' if ok else 'NOT met'} ({time.perf_counter() - t0:.0f} s)")
    return ok


def radius_sweep(args: argparse.Namespace, base: Rig, sizes: list[tuple[int, int]], sources: list[str],
                 offsets: list[float]) -> bool:
    """The issue's target for a radius the rig does not know: the position error grows
    by at most 0.1 mm per mm of the radius's error, up to 1 mm either way. The same
    scenes (realistic, the rings exactly the rig's ring_thickness_mm proud) with the
    body's diameter off by twice each offset; per offset what :func:`report` prints, then
    the position RMS's growth over the offset's size from offset 0."""
    thickness = base.tracker.ring_thickness_mm
    print(f"{base.name}: radius sweep {', '.join(f'{d:+g}' for d in offsets)} mm (body diameter off by twice "
          f"that, rings {thickness:g} mm proud: the rig's ring_thickness_mm); sources {', '.join(sources)}; "
          f"sizes {', '.join(f'{w}x{h}' for w, h in sizes)}; one thread")

    def one(source: str) -> bool:
        rows_of = {d: _variant_rows(args, base, sizes, source, radius_off_mm=d) for d in offsets}
        stats = {d: report(f"radius {d:+.2f} mm", rows, False) for d, rows in rows_of.items()}
        for d, rows in rows_of.items():
            _print_missed(rows, f"{d:+.2f} mm")
        # (offsets always hold 0: the growth's base)
        growth = {d: (st["pos_rms"] - stats[0.0]["pos_rms"]) / abs(d) for d, st in stats.items() if d != 0.0}
        print("  growth of the position RMS per mm of radius error: "
              + ", ".join(f"{d:+.2f} mm: {g:+.3f}" for d, g in growth.items()))
        worst = max(growth.values(), default=math.nan)
        met = bool(growth) and worst <= 0.10
        all_found = all(st["all_found"] and st["wrong"] == 0 for st in stats.values())
        print(f"  {source}: position error grows by at most {worst:+.3f} mm per mm of radius error "
              f"(target <= 0.10): {'met' if met else 'NOT met'}; every ring found, none wrong: "
              f"{'yes' if all_found else 'no'}")
        return met and all_found

    return _sweep("radius sweep", sources, one)


_BLUR_FLOOR_PX = 0.1  # a blur too small to matter, rendered afresh: the comparison's floor


def blur_sweep(args: argparse.Namespace, base: Rig, sizes: list[tuple[int, int]], sources: list[str],
               blurs: list[float]) -> bool:
    """The issue's target for motion blur: up to 3 px it must not bias the centre. The same
    scenes (realistic otherwise) with the fastest ring travelling exactly each blur during
    the exposure (Mitsuba: the robot really moves, its truth mid-exposure; the simulator:
    its sway_blur_px, a line blur of each frame drawn up to it). Per blur what
    :func:`report` prints, and how far each found centre moved from its place in the
    scene without blur (RMS and max).

    A scene rendered again differs in its noise (the sensor's, the JPEG's, Mitsuba's
    samples) even without blur, and its centres move by that alone: the sweep renders
    each scene once more with 0.1 px of blur (none to speak of) for that floor. What the
    blur itself moves is the rest, sqrt(moved^2 - floor^2): scatter or bias. The bias is
    what moves every centre the same way: the movements' mean per axis (with its standard
    error). Target: every ring found, none wrong, and the bias under 0.03 mm on every axis
    at each blur."""
    blurs = sorted({0.0, _BLUR_FLOOR_PX, *blurs})
    print(f"{base.name}: motion blur sweep {', '.join(f'{b:g}' for b in blurs)} px ({_BLUR_FLOOR_PX:g}: "
          f"the floor); sources {', '.join(sources)}; sizes {', '.join(f'{w}x{h}' for w, h in sizes)}; "
          "one thread")

    def one(source: str) -> bool:
        found_at: dict[float, dict[tuple[str, str], np.ndarray]] = {}
        met = True
        floor = math.nan
        for b in blurs:
            rows = _variant_rows(args, base, sizes, source, blur_px=b)
            found_at[b] = {(r["label"], r["marker"]): r["position_mm"] for r in rows if r["found"]}
            st = report(f"blur {b:g} px", rows, False)
            _print_missed(rows, f"{b:g} px")
            met &= st["all_found"] and st["wrong"] == 0
            if b == 0.0:
                continue
            both = sorted(set(found_at[b]) & set(found_at[0.0]))
            d = np.array([found_at[b][k] - found_at[0.0][k] for k in both]).reshape(-1, 3)
            shift = [float(v) for v in np.linalg.norm(d, axis=1)]
            text = (f"{'':>16}  centres moved from the scene without blur: RMS {rms(shift):.3f} "
                    f"max {max(shift, default=math.nan):.3f} mm ({len(shift)} rings)")
            if b == _BLUR_FLOOR_PX:
                floor = rms(shift)
                print(text + ": the floor (noise drawn again)")
                continue
            own = math.sqrt(max(0.0, rms(shift) ** 2 - floor**2))
            bias = d.mean(axis=0) if len(d) else np.full(3, math.nan)
            se = d.std(axis=0) / math.sqrt(max(len(d) - 1, 1)) if len(d) else np.full(3, math.nan)
            print(text + f"; the blur's own share {own:.3f} mm; their mean (the bias) x y z "
                  + " ".join(f"{m:+.3f}" for m in bias) + " mm, +- " + " ".join(f"{e:.3f}" for e in se))
            met &= bool(shift) and bool(np.all(np.abs(bias) <= 0.03))
        print(f"  {source}: every ring found, none wrong, the centres' mean movement (the bias) under "
              f"0.03 mm on every axis: {'met' if met else 'NOT met'}")
        return met

    return _sweep("blur sweep", sources, one)


class _Defaults(argparse.ArgumentDefaultsHelpFormatter):
    """Each option's default in its help, unless it has none or its help says it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or "(default:" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=_Defaults)
    ap.add_argument("--source", default="sim,mitsuba", help="image sources, comma-separated")
    ap.add_argument("--preset", choices=("realistic", "ideal"), default="realistic",
                    help="with or without a real rig's deviations")
    ap.add_argument("--scenes", type=int, default=30, help="simulator scenes per image size")
    ap.add_argument("--mitsuba-scenes", type=int, default=12, help="Mitsuba scenes per image size")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rig", default=None, help="rig file or shipped name (default: the simulated rig)")
    ap.add_argument("--sizes", default="1280x720,1920x1080",
                    help="image sizes, comma-separated WIDTHxHEIGHT (K scaled to each)")
    ap.add_argument("--max-tilt", type=float, default=50.0, help="largest marker tilt, degrees")
    ap.add_argument("--mitsuba-cache", type=Path, default=Path.home() / ".cache" / "ruanvision-mitsuba",
                    help="where Mitsuba scenes are rendered once and kept")
    ap.add_argument("--spp", type=int, default=12, help="Mitsuba samples per pixel")
    ap.add_argument("--worst", type=int, default=5, help="list the N worst markers per source")
    ap.add_argument("--radius-sweep", default=None, metavar="MM,MM,...",
                    help="instead: the same scenes with every band's radius this far off the rig's "
                         "(e.g. --radius-sweep=-1,-0.5,0,0.5,1; 0 is added): how the position error "
                         "grows with it")
    ap.add_argument("--held-radius", type=float, default=None, metavar="MM",
                    help="hold the radii as a campaign does, at the truth off by a normal error of "
                         "this sigma per scene (both radii together), with it as their sigma")
    ap.add_argument("--lossless", action="store_true",
                    help="the same scenes with lossless frames, without the webcam's JPEG: what the "
                         "compression costs")
    ap.add_argument("--jpeg-chroma", choices=JPEG_CHROMA, default=None,
                    help="the webcam JPEG with this chroma sampling, on either source (4:2:2: some "
                         "UVC webcams' MJPEG; Mitsuba's scenes are rendered again for it) (default: 4:2:0)")
    ap.add_argument("--blur-sweep", default=None, metavar="PX,PX,...",
                    help="instead: the same scenes with this much motion blur (e.g. --blur-sweep=1.5,3; "
                         "0 is added): how far it moves the centres")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    base = resolve_rig(args.rig)
    sizes = [_size(s) for s in args.sizes.split(",") if s.strip()]
    sources = [s.strip() for s in args.source.split(",") if s.strip()]
    unknown = set(sources) - {"sim", "mitsuba"}
    if unknown:
        ap.error(f"--source: unknown source {sorted(unknown)[0]!r} (sim, mitsuba)")
    realistic = args.preset == "realistic"
    if args.lossless and not realistic:
        ap.error("--lossless: the ideal preset's frames are lossless already")
    if args.lossless and (args.radius_sweep is not None or args.blur_sweep is not None):
        ap.error("--lossless: measured by the main run only, not with --radius-sweep or --blur-sweep")
    if args.jpeg_chroma is not None:
        if args.lossless or not realistic:
            ap.error("--jpeg-chroma: the realistic preset's JPEG frames only "
                     "(not --lossless or --preset ideal)")
        if args.radius_sweep is not None or args.blur_sweep is not None:
            ap.error("--jpeg-chroma: measured by the main run only, not with --radius-sweep or --blur-sweep")
    if args.radius_sweep is not None:
        try:
            offsets = sorted({0.0, *(float(v) for v in args.radius_sweep.split(",") if v.strip())})
        except ValueError:
            ap.error(f"--radius-sweep: expected millimetres separated by commas, got {args.radius_sweep!r}")
        if any(not math.isfinite(d) or abs(d) >= 0.25 * base.robot.diameter_mm for d in offsets):
            ap.error(f"--radius-sweep: each offset must be under a quarter of the rig's diameter_mm "
                     f"({0.25 * base.robot.diameter_mm:g} mm) either way, got {args.radius_sweep!r}")
        sys.exit(0 if radius_sweep(args, base, sizes, sources, offsets) else 1)
    if args.blur_sweep is not None:
        try:
            blurs = sorted({0.0, *(float(v) for v in args.blur_sweep.split(",") if v.strip())})
        except ValueError:
            ap.error(f"--blur-sweep: expected pixels separated by commas, got {args.blur_sweep!r}")
        if any(not math.isfinite(b) or not 0.0 <= b <= 20.0 for b in blurs):
            ap.error(f"--blur-sweep: each blur must be 0-20 px, got {args.blur_sweep!r}")
        sys.exit(0 if blur_sweep(args, base, sizes, sources, blurs) else 1)
    if args.held_radius is not None and not (math.isfinite(args.held_radius) and 0 <= args.held_radius <= 2):
        ap.error(f"--held-radius: expected 0-2 mm, got {args.held_radius!r}")
    held = "" if args.held_radius is None else f"; radii held {args.held_radius:g} mm off (1 sigma)"
    held += "; frames lossless (no webcam JPEG)" if args.lossless else ""
    held += f"; the webcam's JPEG {args.jpeg_chroma}" if args.jpeg_chroma else ""
    print(f"{base.name}: preset {args.preset}; sources {', '.join(sources)}; sizes "
          f"{', '.join(f'{w}x{h}' for w, h in sizes)}; one thread{held}")
    verdicts = []
    t0 = time.perf_counter()
    for source in sources:
        if source == "sim":
            scenes = sim_scenes(base, sizes, args.scenes, args.seed, args.max_tilt, realistic,
                                lossless=args.lossless, jpeg_chroma=args.jpeg_chroma)
        else:
            if not _mitsuba_installed():
                verdicts.append(False)
                continue
            rig_path = resolve_rig_path(args.rig)
            scenes = mitsuba_scenes(rig_path, sizes, args.mitsuba_scenes, args.seed, args.preset,
                                    args.mitsuba_cache, args.spp, lossless=args.lossless,
                                    jpeg_chroma=args.jpeg_chroma)
        # Each source draws its held radii's errors apart: the same whichever others run.
        held_rng = np.random.default_rng([args.seed, zlib.crc32(source.encode())])
        rows = []
        for scene in scenes:
            rows += measure(scene, plain=source == "sim", held_mm=args.held_radius, rng=held_rng)
        plain = source == "sim"
        print(f"\n{source}: {len({r['label'] for r in rows})} scenes")
        for size in sorted({r["size"] for r in rows}):
            report(size, [r for r in rows if r["size"] == size], plain)
        for lo, hi in ((0, 20), (20, 35), (35, 90)):
            report(f"tilt {lo}-{hi if hi < 90 else ''}", [r for r in rows if lo <= r["tilt"] < hi], plain)
        s = report(f"{source} all", rows, plain)
        for r in [r for r in rows if r["visible"] and not r["found"]]:
            print(f"  missed: {r['label']} {r['marker']}: {r['reason']}")
        for r in sorted((r for r in rows if r["found"]), key=lambda r: -r["pos"])[: args.worst]:
            print(f"  worst: {r['label']} {r['marker']} tilt {r['tilt']:.1f} deg: position "
                  f"{r['pos']:.3f} mm, axis {r['axis']:.3f} deg, reprojection {r['reproj']:.3f} px, "
                  f"radius {r['radius']:+.3f} mm")
        ok = (s["all_found"] and s["wrong"] == 0 and s["pos_rms"] <= 0.10 and s["axis_rms"] <= 0.25
              and 0.60 <= s["cov1"] <= 0.75 and 0.93 <= s["cov2"] <= 0.98)
        verdicts.append(ok)
        print(f"  {source}: targets {'met' if ok else 'NOT met'}")
    print(f"\ntargets (every ring two cameras see found, none found more than 1 mm off, position RMS "
          f"<= 0.10 mm, axis RMS <= 0.25 deg, 60-75 % within 1 sigma and 93-98 % within 2): "
          f"{'met' if verdicts and all(verdicts) else 'NOT met'} ({time.perf_counter() - t0:.0f} s)")
    sys.exit(0 if verdicts and all(verdicts) else 1)


if __name__ == "__main__":
    main()
