"""The optional tables of a rig file, with their documented defaults.

Each table is a frozen dataclass; every field is a key of the table, with its
default and a one-line doc (``ruanvision rig keys`` prints them all). A rig file
without the table gets every default; unknown keys are an error.
"""

from __future__ import annotations

from dataclasses import dataclass

from .tables import setting


@dataclass(frozen=True)
class SimRenderSettings:
    """``[sim.render]``: how the simulated cameras draw the scene."""

    background_rgb: tuple[int, int, int] = setting(
        (52, 56, 62), "backdrop colour behind the robot (0-255)", minimum=0, maximum=255)
    body_rgb: tuple[int, int, int] = setting(
        (226, 220, 204), "pale silicone of the segments (0-255)", minimum=0, maximum=255)
    disc_rgb: tuple[int, int, int] = setting(
        (244, 244, 238), "PLA joint discs (0-255)", minimum=0, maximum=255)
    base_rgb: tuple[int, int, int] = setting(
        (96, 98, 104), "the fixed base mount (0-255)", minimum=0, maximum=255)
    light_dir: tuple[float, float, float] = setting(
        (-0.55, 0.45, -0.70), "direction toward the key light, world frame (normalised)",
        minimum=-1000.0, maximum=1000.0)
    ambient: float = setting(0.38, "ambient share of the lighting", minimum=0.0, maximum=1.0)
    diffuse: float = setting(0.62, "diffuse (Lambert) share of the lighting", minimum=0.0, maximum=10.0)
    specular: float = setting(0.10, "specular highlight: the light's white added, times 255 levels at "
                                    "its peak", minimum=0.0, maximum=10.0)
    exposure: float = setting(1.0, "exposure multiplier: above 1 brightens and clips", positive=True,
                              maximum=100.0)
    noise_std: float = setting(2.0, "sensor noise, standard deviation in 8-bit levels", minimum=0.0,
                               maximum=255.0)
    blur_px: float = setting(0.6, "lens blur, Gaussian sigma in pixels (0 = none)", minimum=0.0,
                             maximum=50.0)
    supersample: int = setting(3, "antialiasing: samples per pixel along each axis",
                               minimum=2, maximum=6)
    facets: int = setting(64, "facets around the body's circumference", minimum=12, maximum=256)
    disc_thickness_mm: float = setting(2.0, "thickness of each joint disc", minimum=0.0, maximum=100.0)
    disc_overhang_mm: float = setting(1.0, "how far the discs stand out of the body", minimum=0.0,
                                      maximum=100.0)
    # What a real rig has and a perfect one would not: the tracker must not care.
    ring_proud_mm: float = setting(
        0.2, "how far the ring bands (tape) stand out of the body", minimum=0.0, maximum=3.0)
    body_diameter_offset_mm: float = setting(
        0.4, "the cast body's diameter minus the rig's diameter_mm", minimum=-5.0, maximum=5.0)
    jpeg_quality: int = setting(
        85, "frames as a USB webcam delivers them: JPEG of this quality with jpeg_chroma "
            "(0 = lossless)", minimum=0, maximum=100)
    jpeg_chroma: str = setting(
        "4:2:0", "the JPEG's chroma sampling: '4:2:0' (most webcams' MJPEG: colour at half "
                 "resolution each way), '4:2:2' (some UVC webcams': half across only) or '4:4:4'")
    sway_blur_px: float = setting(
        1.0, "largest motion blur of the robot's sway during an exposure, pixels (0 = none)",
        minimum=0.0, maximum=20.0)
    clutter: int = setting(
        4, "coloured objects on the backdrop beside the robot, some in the rings' colours",
        minimum=0, maximum=40)


@dataclass(frozen=True)
class SimSettings:
    """``[sim]``: the simulated robot. Per-spring arrays have one row per segment
    (base first) of three values (springs A, B, C); left out, the built-in rows
    tuned to the paper's measured workspace are used (segments beyond the third
    reuse the third row)."""

    seed: int = setting(0, "seed of the repeat-to-repeat scatter; runs repeat exactly", minimum=0)
    spring_bend_deg: tuple[tuple[float, ...], ...] | None = setting(
        None, "bend of a free, unloaded segment from each fully contracted spring", minimum=0.0,
        maximum=180.0)
    spring_shortening_mm: tuple[tuple[float, ...], ...] | None = setting(
        None, "axial shortening of the segment from each fully contracted spring (two together: at most "
              "half the segment)", minimum=0.0, maximum=1000.0)
    spring_direction_offset_deg: tuple[tuple[float, ...], ...] | None = setting(
        None, "turn of each spring's bending direction from its angle in [robot], about +z (a "
              "spring that does not sit, or pull, exactly where it should)",
        minimum=-60.0, maximum=60.0)
    pair_gain: float = setting(
        1.0, "bend of two springs together relative to the vector sum of each alone (a factor "
             "on every spring_pair_gain)", positive=True, maximum=10.0)
    spring_pair_gain: tuple[tuple[float, ...], ...] | None = setting(
        None, "bend of each pair of springs relative to their vector sum: one row per segment "
              "of [AB, BC, CA] (the body folds differently between each pair)", positive=True,
        maximum=10.0)
    bend_taper: tuple[float, ...] | None = setting(
        None, "how each segment's spring bend spreads along it, one number per segment: 0 "
              "uniform (PCC); t puts 1+t times the mean curvature at the segment's base and "
              "1-t at its end, the total bend unchanged (the body creases unevenly, the "
              "paper's 'folds')", minimum=-1.0, maximum=1.0)
    bending_stiffness_nmm2: float = setting(
        7.4e4, "bending stiffness EI of the silicone body", positive=True, maximum=1e12)
    weight_n_per_mm: float = setting(
        6.0e-3, "weight of the body per millimetre of length (gravity sag)", minimum=0.0, maximum=10.0)
    tip_load_n: float = setting(0.02, "extra weight at the tip (end disc, ring)", minimum=0.0,
                                maximum=1000.0)
    heat_tau_s: float = setting(1.6, "SMA heating time constant", positive=True, maximum=1000.0)
    cool_tau_s: float = setting(5.0, "SMA cooling time constant", positive=True, maximum=1000.0)
    scatter_strength: float = setting(
        0.012, "repeat-to-repeat relative scatter of each spring's effect", minimum=0.0, maximum=1.0)
    scatter_bend_deg: float = setting(
        0.15, "repeat-to-repeat scatter of each segment's bend", minimum=0.0, maximum=30.0)
    hysteresis_bend_deg: float = setting(
        0.3, "play of each segment's bend: the pose lags reversals by this much", minimum=0.0,
        maximum=30.0)
    render: SimRenderSettings = SimRenderSettings()


@dataclass(frozen=True)
class CampaignSettings:
    """``[campaign]``: the timing of each step of a sweep, in robot seconds, and its checks.

    A step switches its springs on, waits ``heat_min_s``, then grabs a frame every
    ``settle_interval_s`` until the markers moved less than ``settle_threshold_mm``
    over ``settle_frames`` frames (or ``settle_max_s`` after switching on), captures
    ``frames`` frames, switches the springs off and lets them cool for ``cool_s``.
    """

    heat_min_s: float = setting(3.0, "heating before the first settle check", minimum=0.0,
                                 maximum=600.0)
    settle_interval_s: float = setting(0.5, "time between settle checks", positive=True, maximum=60.0)
    settle_frames: int = setting(3, "frames that must agree for the body to count as settled",
                                 minimum=2, maximum=100)
    settle_threshold_mm: float = setting(
        0.3, "largest marker movement across those frames for 'settled'", positive=True, maximum=100.0)
    settle_max_s: float = setting(
        10.0, "longest heating before capturing anyway (kept under the driver's on-time limit)",
        positive=True, maximum=600.0)
    frames: int = setting(3, "frames captured per step", minimum=1, maximum=100)
    frame_interval_s: float = setting(0.1, "time between captured frames", minimum=0.0, maximum=60.0)
    cool_s: float = setting(15.0, "cooling after the springs are switched off", minimum=0.0,
                            maximum=3600.0)
    repeats: int = setting(1, "times the whole list of configurations is measured", minimum=1,
                           maximum=1000)
    retries: int = setting(2, "extra attempts for a step whose rings were not all found", minimum=0,
                           maximum=20)
    max_reprojection_px: float = setting(
        2.0, "a frame whose marker reprojection RMS exceeds this is not good", positive=True,
        maximum=1000.0)
    return_to_rest: bool = setting(
        True, "cool to rest between configurations (false: only what the driver's cool-down needs)")
    order: str = setting("listed", "'listed' (as given) or 'shuffled' (seeded, to expose drift)")
    seed: int = setting(0, "seed of the shuffled order", minimum=0)
    sim_speed: float = setting(
        100.0, "how much faster than real time the simulated rig runs (default of --speed)",
        positive=True, maximum=100000.0)
    jpeg_quality: int = setting(92, "JPEG quality of the frames kept", minimum=50, maximum=100)


@dataclass(frozen=True)
class DriverSettings:
    """Optional keys of ``[driver]`` beside ``port`` and ``baudrate``: how the host
    talks to the SMA driver. The safety limits themselves live in the firmware
    (and the simulated device); the host reads them in the handshake."""

    timeout_s: float = setting(
        0.5, "wait for one reply before retrying the command (wall time)", positive=True, maximum=60.0)
    retries: int = setting(
        3, "resends of a command after a timeout or a corrupted line", minimum=0, maximum=20)
    heartbeat_s: float = setting(
        0.25, "ping the board when the link has been idle this long; below half its "
              "watchdog (1 s on the shipped firmware)", positive=True, maximum=60.0)
    reconnect_attempts: int = setting(
        3, "tries to reopen a lost port before a command gives up", minimum=0, maximum=100)
    reconnect_delay_s: float = setting(0.5, "pause between reconnection tries", minimum=0.0,
                                       maximum=60.0)
    boot_wait_s: float = setting(
        3.0, "how long the handshake keeps trying: opening an UNO's port resets it and "
             "its bootloader runs first", positive=True, maximum=60.0)
    duty: tuple[float, ...] | None = setting(
        None, "heating power (PWM duty 0-1) per spring in bitmask order (1A, 1B, 1C, 2A...); "
              "default full power; below 1 only on PWM pins", minimum=0.0, maximum=1.0)


@dataclass(frozen=True)
class ModelSettings:
    """``[model]``: the nominal PCC model that ``ruanvision predict`` predicts the workspace from.

    Each fully contracted spring bends its segment toward the spring (a uniform
    curvature ``bend / rest length``) and shortens it; two springs together add
    their bends as vectors, scaled by ``pair_gain``, and their shortenings. Per-spring
    arrays have one row per segment (base first) of three values (springs A, B, C);
    left out, the built-in nominal rows are used: equal springs that bend segment 1
    by 20 degrees and every later segment by 35 (the largest tilts the paper measured),
    no shortening (the textbook inextensible backbone) and no direction offset.
    """

    spring_bend_deg: tuple[tuple[float, ...], ...] | None = setting(
        None, "bend each fully contracted spring gives its segment, curvature = bend / rest length "
              "(built in: 20 for every spring of segment 1, 35 beyond)",
        minimum=0.0, maximum=180.0)
    spring_shortening_mm: tuple[tuple[float, ...], ...] | None = setting(
        None, "axial shortening of the segment from each fully contracted spring, negative: lengthening "
              "(built in: 0)", minimum=-1000.0, maximum=1000.0)
    spring_direction_offset_deg: tuple[tuple[float, ...], ...] | None = setting(
        None, "turn of each spring's bending direction from its angle in [robot], about +z (built in: 0)",
        minimum=-60.0, maximum=60.0)
    pair_gain: float = setting(
        1.0, "bend of two springs together relative to the vector sum of each alone", positive=True,
        maximum=10.0)


@dataclass(frozen=True)
class TrackerSettings:
    """``[tracker]``: how rings are found in each view and fused across views.

    The defaults suit the shipped rigs and the paper's robot (pale silicone,
    saturated rings, PLA joint discs); a rig file without the table gets them.
    """

    hue_tolerance_deg: float = setting(
        16.0, "largest hue difference (degrees) between a band pixel and its marker's color_rgb",
        positive=True, maximum=90.0)
    min_saturation: float = setting(
        0.35, "smallest saturation (0-1) of a band pixel; body, discs and backdrop are greyer",
        minimum=0.0, maximum=1.0)
    min_value: float = setting(
        0.08, "smallest brightness (0-1) of a band pixel: darker pixels carry no reliable hue",
        minimum=0.0, maximum=1.0)
    min_area_px: float = setting(
        60.0, "smallest band blob, in full-resolution pixels", positive=True, maximum=1e7)
    search_step_px: int = setting(
        2, "subsampling of the full-frame colour search (1 = every pixel)", minimum=1, maximum=8)
    profile_step_px: float = setting(
        2.5, "spacing of the sub-pixel edge profiles along a band", minimum=0.5, maximum=8.0)
    max_thickness_ratio: float = setting(
        1.6, "a band's thickness over its length may exceed width_mm / diameter_mm by this factor",
        minimum=1.0, maximum=100.0)
    max_extra_blobs: int = setting(
        6, "blobs of a ring's colour measured beyond one per marker (a backdrop has clutter of "
           "the rings' colours)", minimum=0, maximum=50)
    max_alternatives: int = setting(
        2, "other consistent ways to see a marker (clutter of its colour) fitted to tell them apart",
        minimum=0, maximum=10)
    refine: bool = setting(
        True, "fit the band model to the edges of all views at once (false: the paper's "
              "centroid-and-triangulate)")
    max_reprojection_px: float = setting(
        1.5, "a marker whose fitted band misses its edges by more (RMS) is reported not found",
        positive=True, maximum=1000.0)
    width_tolerance: float = setting(
        0.3, "the fitted band width may differ from width_mm by this fraction (segments shorten)",
        positive=True, maximum=0.9)
    max_iterations: int = setting(
        40, "iterations of the least-squares band fit", minimum=1, maximum=1000)
    predict: bool = setting(
        True, "when tracking a sequence, search near the previous frame's bands first")
    roi_margin_px: float = setting(
        40.0, "margin around each band's predicted image when tracking a sequence", minimum=0.0,
        maximum=10000.0)
    disc_thickness_mm: float = setting(
        2.0, "thickness of the PLA joint discs at the segment ends", minimum=0.0, maximum=100.0)
    disc_overhang_mm: float = setting(
        1.0, "how far the joint discs stand out of the body: they can hide a band's edge "
             "(0 = no discs)", minimum=0.0, maximum=100.0)
    luma_edges: bool = setting(
        True, "where a frame's colour is blurrier than its brightness (a webcam's JPEG keeps "
              "brightness at full resolution, colour at half), place a band's edges across it by brightness")
    body_silhouettes: bool = setting(
        True, "also fit the body's silhouettes just beyond each band (sharp in brightness "
              "whatever the colour edges)")
    ring_thickness_mm: float = setting(
        0.0, "how far the rings stand out of the body (tape: 0.1-0.3): the prior of each band's "
             "radius, which the fit measures", minimum=0.0, maximum=5.0)
    ring_thickness_tolerance_mm: float = setting(
        0.2, "how far a ring may stand out of the body otherwise than ring_thickness_mm (1 sigma)",
        positive=True, maximum=5.0)
    diameter_tolerance_mm: float = setting(
        1.0, "how far the cast body's diameter may be off diameter_mm (1 sigma of the radius "
             "prior: twice the radius's)", positive=True, maximum=10.0)
