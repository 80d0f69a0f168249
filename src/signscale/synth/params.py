"""Every random range of the scene generator, in one place.

A scene draws each of its parameters from the ranges below with its own generator
``numpy.random.default_rng([seed, index])``. The defaults are documented here and nowhere
else; :class:`SceneRanges` can be replaced (e.g. in tests) to narrow them.

Ranges (uniform unless stated):

Camera (see :data:`CAMERA_MODELS`; intrinsics keep the model's horizontal field of view and
relative principal point at the output size, square pixels):

* ``camera_height_m``: 1.2 – 1.7 m above the road (dash cameras and hand-held phones).
* ``focal_jitter``: focal length × (1 ± 0.04).
* dash cameras (kitti, cityscapes, nuscenes): pitch −2° … +6°, yaw −4° … +4°,
  roll −1.5° … +1.5° about the forward axis, plus the "aim" fraction below.
* phones: aimed at the sign; pitch / yaw = direction to the board centre + an offset of up to
  ±35 % of the half field of view; roll −4° … +4°.
* ``distance_m``: 10 – 80 m from the camera centre to the board centre, denser near:
  d = 10 + 70 · u^1.6 with u uniform in [0, 1) (median ≈ 34 m).
* ``lateral_offset_m``: camera −12 … +12 m across the road from the board centre (phones up
  to ±18 m: sidewalks, side streets).
* ``board_yaw_deg``: the structure is turned about the vertical by −35° … +35° (roads that
  curve, side-street signs); the view angle to the board normal is kept below 72°.
* The main board must lie inside the frame with ``frame_margin_px`` and be at least
  ``min_board_frac`` × image width wide (38 px at 1280); otherwise the camera is resampled
  (up to ``max_tries`` times, then with a phone aimed at the board, then with the size
  limit relaxed to 8 px).

Structure:

* carriageway: 1 – 4 lanes of 3.0 – 3.6 m; sidewalks 2 – 5 m.
* cantilever column on the left (70 %) or right (median, 30 %) of the carriageway.
* roadside signs stand 0.3 – 2.0 m behind the carriageway edge, on the left (80 %).

Board look:

* ground colour: guide blue ≈ #1d4f9c, guide green ≈ #0a7d4f (rendering values used by
  implementers; the standards give chromaticity ranges, not RGB), each jittered by
  ±6 % in hue and ±12 % in saturation / value, plus ageing (fading) 0 – 25 %.
* white: 225 – 255 per channel; retro-reflective brightening at night.
* text condensing (長体) 0.62 – 1.0 of the square character frame; simulated bold stroke.

Light and nuisances (probabilities per scene):

* sky: overcast grey (45 %), hazy blue (40 %), evening (15 %).
* sun elevation 10° – 75°, azimuth 0 – 360°; ambient 0.35 – 0.7.
* night-ish exposure 12 %; sun glare 15 %; cast shadow on the board 25 %;
  partial occluder in front of the sign 35 %; a second sign structure 30 %; a structure
  for the opposite direction seen from behind (grey back face, not annotated) 20 %;
  clutter in front that hides more than half of the main board is removed;
  Gaussian or motion blur 45 % (sigma 0.3 – 1.6 px); sensor noise sigma 1 – 6;
  JPEG quality 45 – 95.
"""

from __future__ import annotations

from dataclasses import dataclass, field


#: Reference intrinsics (``/work/shared/domain/standards.md`` §7): name → (width, height, fx,
#: fy, cx, cy, typical camera height m). Phones: 26 mm-equivalent main camera, 4032 × 3024
#: sensor read out as 16:9 (≈ 69° horizontal field of view).
CAMERA_MODELS: dict[str, tuple[float, float, float, float, float, float, float]] = {
    "kitti": (1242, 375, 721.5377, 721.5377, 609.5593, 172.854, 1.65),
    "cityscapes": (2048, 1024, 2262.52, 2265.30, 1096.98, 513.137, 1.20),
    "nuscenes": (1600, 900, 1266.417, 1266.417, 816.267, 491.507, 1.51),
    "phone": (4032, 2268, 2912.0, 2912.0, 2016.0, 1134.0, 1.50),
}
#: What each camera model is, as a camera file's ``mount`` column says it
#: (:mod:`signscale.build.cameras`): dash cameras are on a vehicle, phones are hand-held.
CAMERA_MOUNTS: dict[str, str] = {"kitti": "vehicle", "cityscapes": "vehicle", "nuscenes": "vehicle",
                                 "phone": "handheld"}
#: Probability of each camera model.
CAMERA_WEIGHTS: dict[str, float] = {"kitti": 0.2, "cityscapes": 0.2, "nuscenes": 0.2, "phone": 0.4}


@dataclass(frozen=True)
class SceneRanges:
    """The documented ranges (see the module docstring); every value is (low, high) or p."""

    camera_height_m: tuple[float, float] = (1.2, 1.7)
    focal_jitter: float = 0.04
    dash_pitch_deg: tuple[float, float] = (-2.0, 6.0)
    dash_yaw_deg: tuple[float, float] = (-4.0, 4.0)
    dash_roll_deg: tuple[float, float] = (-1.5, 1.5)
    phone_aim_jitter: float = 0.35
    phone_roll_deg: tuple[float, float] = (-4.0, 4.0)
    distance_m: tuple[float, float] = (10.0, 80.0)
    distance_power: float = 1.6
    lateral_offset_m: tuple[float, float] = (-12.0, 12.0)
    phone_lateral_offset_m: tuple[float, float] = (-18.0, 18.0)
    board_yaw_deg: tuple[float, float] = (-35.0, 35.0)
    max_view_angle_deg: float = 72.0
    frame_margin_px: float = 3.0
    min_board_frac: float = 0.03
    max_tries: int = 80

    lanes: tuple[int, int] = (1, 4)
    lane_width_m: tuple[float, float] = (3.0, 3.6)
    sidewalk_m: tuple[float, float] = (2.0, 5.0)
    cantilever_left_p: float = 0.7
    roadside_setback_m: tuple[float, float] = (0.3, 2.0)
    roadside_left_p: float = 0.8

    colour_hue_jitter: float = 0.06
    colour_sv_jitter: float = 0.12
    fade: tuple[float, float] = (0.0, 0.25)
    text_condense: tuple[float, float] = (0.62, 1.0)

    sun_elevation_deg: tuple[float, float] = (10.0, 75.0)
    ambient: tuple[float, float] = (0.35, 0.7)
    night_p: float = 0.12
    glare_p: float = 0.15
    shadow_p: float = 0.25
    occluder_p: float = 0.35
    second_sign_p: float = 0.30
    back_sign_p: float = 0.20
    #: traps drawn from a separate generator (``default_rng([seed, index, 1])``), so the rest of a
    #: scene is the same with or without them: posts with instruction signs a few metres ahead,
    #: shop boards on the building fronts (see :func:`signscale.synth.background.near_signposts`)
    near_signpost_p: float = 0.5
    shop_board_p: float = 0.5
    min_main_visible: float = 0.5
    blur_p: float = 0.45
    blur_sigma_px: tuple[float, float] = (0.3, 1.6)
    noise_sigma: tuple[float, float] = (1.0, 6.0)
    jpeg_quality: tuple[int, int] = (45, 95)


@dataclass(frozen=True)
class SceneConfig:
    """What a caller chooses (not random): output size, ranges, and whether to add nuisances.

    Attributes:
        width, height: output image size in pixels.
        nuisances: False renders a clean scene (no occluders, glare, shadows, blur, noise,
            second sign, night; JPEG quality 95) — used by the geometry tests.
        ranges: the random ranges.
    """

    width: int = 1280
    height: int = 720
    nuisances: bool = True
    ranges: SceneRanges = field(default_factory=SceneRanges)
