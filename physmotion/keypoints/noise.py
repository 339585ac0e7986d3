"""The noise model of the simulated detections (:mod:`physmotion.keypoints.simulated`): its
parameters (:class:`NoiseParams`, every component, zero disables it) and the presets.

* ``hmr``: an HMR-class per-frame network (:data:`HMR`, calibrated in docs/keypoints.md by
  benchmarks/calibrate_keypoints.py against the paper's Table 3, kinematic fit included);
* ``blazepose``: mapped by :func:`blazepose_params` from the measured model
  ``resources/noise/blazepose_noise_model.json`` (BlazePose on the Pose2Sim demo), with the
  error structure (:data:`BLAZEPOSE_STRUCTURE`: the 2D/3D shared error, depth errors, dropouts)
  and the flip rate of our three real BlazePose video views on top.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from physmotion.body import skeleton
from physmotion.errors import InputError, reject_unknown_keys

#: The bundled measured BlazePose noise model (a copy of shared/data/video's; see its _source).
BLAZEPOSE_MODEL_PATH = (
    Path(__file__).resolve().parents[2] / "resources" / "noise" / "blazepose_noise_model.json"
)

_J = skeleton.NUM_JOINTS
_B = skeleton.NUM_BONES


def _per_joint(groups: Mapping[str, float], default: float = 1.0) -> tuple[float, ...]:
    """A (24,) tuple from values per joint-name group (``knee`` -> left_knee, right_knee)."""
    out = []
    for name in skeleton.JOINT_NAMES:
        base = name.removeprefix("left_").removeprefix("right_")
        out.append(float(groups.get(base, default)))
    return tuple(out)


def _per_bone(groups: Mapping[str, float], default: float = 1.0) -> tuple[float, ...]:
    """A (23,) tuple per bone (indexed by child joint) from values per child-joint group."""
    return _per_joint(groups, default)[1:]


# Relative 2D error of each keypoint, from the measured BlazePose per-joint multipliers (nose ->
# head, foot_index -> ball of the foot, shoulders -> neck and collars, hips -> pelvis and
# spine; the hands are not measured and take the foot_index value).
JOINT_MULTIPLIER_2D: tuple[float, ...] = _per_joint(
    {
        "pelvis": 0.9, "hip": 0.9, "spine1": 0.9, "spine2": 0.9, "spine3": 0.85,
        "knee": 0.9, "ankle": 0.95, "foot": 1.1, "neck": 0.85, "collar": 0.85, "head": 1.2,
        "shoulder": 0.85, "elbow": 1.0, "wrist": 1.05, "hand": 1.1,
    }
)  # fmt: skip

# Measured mean bone-direction errors of BlazePose 3D (degrees) per bone (child joint): hip
# line, torso side, shoulder line, thigh, shank, foot, upper arm, forearm (hands: forearm).
BLAZEPOSE_BONE_DIRECTION_DEG: tuple[float, ...] = _per_bone(
    {
        "hip": 19.0, "spine1": 8.5, "spine2": 8.5, "spine3": 8.5, "neck": 8.5, "head": 8.5,
        "collar": 7.8, "shoulder": 7.8, "knee": 12.0, "ankle": 14.0, "foot": 34.0,
        "elbow": 18.0, "wrist": 24.0, "hand": 24.0,
    }
)  # fmt: skip


def _bone_direction_multiplier(deg: tuple[float, ...]) -> tuple[float, ...]:
    d = np.asarray(deg, dtype=np.float64)
    return tuple(float(v) for v in d / d.mean())


@dataclass(frozen=True)
class NoiseParams:
    """Every parameter of the detection noise model; zero disables a component.

    2D quantities (suffix ``_h``) are fractions of the person's image height ``h`` (the median
    over frames of the vertical extent of the exact 2D joint projection, about the nose-to-foot
    height), per image coordinate; they are converted to pixels with the simulated person's
    ``h``. 3D quantities are metres (``_m``) or radians (``_rad``) in camera axes. Correlation
    times (``_tau_s``) are seconds, rates per second (``_hz``), so every preset works at any
    fps. An AR(1) process with correlation time tau has lag-1 autocorrelation
    ``exp(-1 / (fps tau))``; tau 0 makes it white.
    """

    # -- 2D keypoints (fractions of h, per coordinate) --
    white_2d_h: float = 0.0
    bias_2d_h: float = 0.0
    drift_2d_h: float = 0.0
    drift_tau_2d_s: float = 0.1
    drift_jump_rate_2d_hz: float = 0.0
    drift_jump_fraction_2d: float = 0.0
    common_mode_2d: float = 0.0
    adjacent_corr_2d: float = 0.0
    joint_multiplier_2d: tuple[float, ...] = (1.0,) * _J
    # -- 3D keypoints (camera frame) --
    bone_ratio_mean: tuple[float, ...] = (1.0,) * _B
    bone_ratio_sigma: float = 0.0
    dir_bias_rad: float = 0.0
    dir_drift_rad: float = 0.0
    dir_tau_s: float = 0.1
    dir_jump_rate_hz: float = 0.0
    dir_jump_fraction: float = 0.0
    dir_multiplier: tuple[float, ...] = (1.0,) * _B
    joint_white_3d_m: float = 0.0
    joint_drift_3d_m: float = 0.0
    joint_tau_3d_s: float = 0.1
    depth_factor_3d: float = 1.0
    frame_rotation_sigma_deg: float = 0.0
    scale_sigma: float = 0.0
    scale_tau_s: float = 0.0
    scale_bias_sigma: float = 0.0
    # -- outliers / occlusions --
    outlier_rate: float = 0.0
    outlier_burst_s: float = 0.1
    outlier_median_h: float = 0.07
    outlier_p90_h: float = 0.17
    outlier_confidence: tuple[float, float] = (0.05, 0.3)
    # -- whole-body left/right flips --
    flip_rate_hz: float = 0.0
    flip_duration_s: float = 0.3
    # -- confidence of normal keypoints --
    confidence_range: tuple[float, float] = (0.7, 1.0)
    confidence_error_slope: float = 1.0
    confidence_sigma: float = 0.05
    # -- later components (each its own random stream; zero: off) --
    # 2D error shared with the 3D (one network makes both): weight of the projection of the
    # noisy 3D (placed at the true root, without scale and outliers) in the 2D keypoints; the
    # 2D parameters above are then the independent part.
    shared_2d: float = 0.0
    # per-sequence factor (1 - compression) (1 + sigma n_b) on each bone's camera-depth
    # component, the bone's length kept: errs most where a bone points along the optical axis
    depth_compression: float = 0.0
    depth_stretch_sigma: float = 0.0
    # depth-sign ambiguity: episodes per limb (arm, leg below the shoulder / hip) mirrored in
    # depth about the limb's root (rate per limb and second, mean duration)
    limb_depth_flip_rate_hz: float = 0.0
    limb_depth_flip_s: float = 0.3
    # dropouts: bursts per keypoint with confidence 0 (fraction of keypoint-frames, duration)
    dropout_rate: float = 0.0
    dropout_burst_s: float = 0.2
    # confidence loss per unit of 3D error (in person heights), added to the 2D error's
    confidence_error_3d_weight: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "joint_multiplier_2d": _J,
            "bone_ratio_mean": _B,
            "dir_multiplier": _B,
            "outlier_confidence": 2,
            "confidence_range": 2,
        }
        for name, n in checks.items():
            value = getattr(self, name)
            if len(value) != n:
                raise InputError(f"keypoints.noise.{name}: expected {n} values, got {len(value)}")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            values = value if isinstance(value, tuple) else (value,)
            if not all(math.isfinite(float(v)) for v in values):
                raise InputError(f"keypoints.noise.{f.name}: must be finite, got {value}")
            if f.name not in ("bone_ratio_mean",) and any(float(v) < 0 for v in values):
                raise InputError(f"keypoints.noise.{f.name}: must be >= 0, got {value}")
        for name in (
            "drift_jump_fraction_2d", "dir_jump_fraction", "common_mode_2d", "shared_2d",
            "depth_compression",
        ):  # fmt: skip
            if getattr(self, name) > 1:
                raise InputError(f"keypoints.noise.{name}: must be in [0, 1]")
        if self.adjacent_corr_2d > 0.5:
            raise InputError("keypoints.noise.adjacent_corr_2d: must be in [0, 0.5]")
        for name in ("outlier_rate", "dropout_rate"):
            if getattr(self, name) >= 1:
                raise InputError(f"keypoints.noise.{name}: must be in [0, 1)")
        if self.limb_depth_flip_rate_hz * self.limb_depth_flip_s >= 1:
            raise InputError(
                "keypoints.noise: limb_depth_flip_rate_hz x limb_depth_flip_s must be < 1"
            )
        if self.outlier_p90_h < self.outlier_median_h:
            raise InputError("keypoints.noise.outlier_p90_h: must be >= outlier_median_h")
        if min(self.bone_ratio_mean) <= 0:
            raise InputError("keypoints.noise.bone_ratio_mean: must be > 0")
        for name in ("outlier_confidence", "confidence_range"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi <= 1:
                raise InputError(f"keypoints.noise.{name}: need 0 <= low <= high <= 1")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tuples as lists)."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }


#: The HMR-class preset (calibration: docs/keypoints.md, "Error structure"). One network makes
#: the 2D and the 3D (paper 3.1, Iqbal et al.'s 2.5D heatmaps): the 2D keypoints are the
#: projection of the noisy 3D plus a small independent part; the 3D error is depth-dominated
#: (the image fixes the lateral part), with per-bone depth compression/stretch and limb
#: depth-sign episodes the 2D cannot reveal; small rates of whole-body flips and dropouts.
HMR = NoiseParams(
    white_2d_h=0.002,
    bias_2d_h=0.002,
    drift_2d_h=0.003,
    drift_tau_2d_s=0.08,
    common_mode_2d=0.1,
    adjacent_corr_2d=0.3,
    joint_multiplier_2d=JOINT_MULTIPLIER_2D,
    bone_ratio_sigma=0.05,
    dir_bias_rad=0.04,
    dir_drift_rad=0.025,
    dir_tau_s=0.6,
    dir_multiplier=_bone_direction_multiplier(BLAZEPOSE_BONE_DIRECTION_DEG),
    joint_white_3d_m=0.0025,
    joint_drift_3d_m=0.0,
    joint_tau_3d_s=0.1,
    depth_factor_3d=7.0,
    frame_rotation_sigma_deg=4.0,
    scale_sigma=0.02,
    scale_tau_s=0.05,
    scale_bias_sigma=0.02,
    outlier_rate=0.01,
    outlier_burst_s=0.1,
    outlier_median_h=0.07,
    outlier_p90_h=0.17,
    flip_rate_hz=0.05,
    flip_duration_s=0.3,
    shared_2d=1.0,
    depth_compression=0.15,
    depth_stretch_sigma=0.15,
    limb_depth_flip_rate_hz=0.15,
    limb_depth_flip_s=0.3,
    dropout_rate=0.01,
    dropout_burst_s=0.2,
    confidence_error_3d_weight=0.5,
)

# The error structure of the blazepose preset (not in the measured model: docs/keypoints.md,
# "Error structure"). BlazePose's 3D (world landmarks) is a regression head beside its 2D
# heatmaps, so only part of its lateral 3D error is in the 2D: shared 0.5, the independent 2D
# (bias, drift) scaled by 0.7 so the total 2D error stays near the measured one; the rest as
# the hmr preset, whole-body flips at the rate of the three Pose2Sim views (28 of 300 frames).
BLAZEPOSE_STRUCTURE: dict[str, float] = {
    "shared_2d": 0.5,
    "depth_compression": 0.1,
    "depth_stretch_sigma": 0.15,
    "limb_depth_flip_rate_hz": 0.15,
    "limb_depth_flip_s": 0.3,
    "dropout_rate": 0.02,
    "dropout_burst_s": 0.2,
    "confidence_error_3d_weight": 0.5,
}
BLAZEPOSE_INDEPENDENT_2D = 0.7
BLAZEPOSE_FLIP_RATE_HZ = 0.28

# Calibrated constants of the BlazePose mapping (docs/keypoints.md, "Calibration"): the mean
# over bones of the per-axis sigma of the bone-direction perturbation (rad), set so the raw 3D
# MPJPE matches the measured 115 mm; its correlation time (s), set so the simulated lag-1
# autocorrelation of the bone-direction errors matches the measured 0.86 at 60 fps; the
# per-joint 3D drift (m), set so the bone-length std over time matches the measured ~20 mm
# (the measured per-joint AR(1) sigmas, 35/35/95 mm, are carried by the bone-direction
# perturbations here, as the model's note recommends).
BLAZEPOSE_DIR_SIGMA_RAD = 0.13
BLAZEPOSE_DIR_TAU_S = 0.4
BLAZEPOSE_JOINT_DRIFT_M = 0.003
# Not measured (one subject, one clip): the per-sequence random spread of the bone-length
# ratios about the measured mean ratios (``bone_ratio_mean``), a project choice.
BLAZEPOSE_BONE_RATIO_SIGMA = 0.03
# Not measured: the mean duration of an outlier burst (s).
BLAZEPOSE_OUTLIER_BURST_S = 0.1


#: The frame rate the measured model's per-frame quantities refer to.
MEASURED_FPS = 60.0


def _tau(rho: float) -> float:
    """Correlation time (s) of an AR(1) with lag-1 autocorrelation ``rho`` at 60 fps."""
    return -1.0 / (MEASURED_FPS * math.log(rho))


def _jump_fraction(sigma: float, rho: float, p: float, s_jump: float) -> float:
    """The jumps' share ``p s_jump^2 / (sigma^2 (1 - rho^2))`` of an AR(1)'s innovation variance."""
    return min(1.0, p * s_jump**2 / (sigma**2 * (1.0 - rho**2)))


def _blazepose_bones(d3: Mapping[str, Any]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per bone (child joint) from the measured model's 3D part: the mean bone-length ratios
    (the limbs measured, 1 elsewhere) and the bone-direction errors (degrees)."""
    ratios = d3["bone_length_ratio_mono_over_gt"]
    bone_ratio = _per_bone(
        {
            "knee": ratios["thigh"], "ankle": ratios["shank"],
            "elbow": ratios["upper_arm"], "wrist": ratios["forearm"],
        }
    )  # fmt: skip
    dirs = d3["bone_direction_error_deg_mostly_out_of_plane"]
    dir_deg = _per_bone(
        {
            "hip": dirs["hip_line"], "spine1": dirs["torso_side"], "spine2": dirs["torso_side"],
            "spine3": dirs["torso_side"], "neck": dirs["torso_side"], "head": dirs["torso_side"],
            "collar": dirs["shoulder_line"], "shoulder": dirs["shoulder_line"],
            "knee": dirs["thigh"], "ankle": dirs["shank"], "foot": dirs["foot"],
            "elbow": dirs["upper_arm"], "wrist": dirs["forearm"], "hand": dirs["forearm"],
        }
    )  # fmt: skip
    return bone_ratio, dir_deg


def blazepose_params(path: str | os.PathLike = BLAZEPOSE_MODEL_PATH) -> NoiseParams:
    """The ``blazepose`` preset, mapped from the measured model's generating parameters.

    Mapping (the model's units: 2D fractions of h per coordinate at 60 fps; 3D mm at 60 fps):

    * rho at 60 fps -> correlation time ``tau = -1 / (60 ln rho)`` (fps-free);
    * jump probability per frame p at 60 fps -> rate ``60 p`` per second; the jumps' share of
      the innovation variance ``p s_jump^2 / (sigma^2 (1 - rho^2))`` is kept;
    * 3D per-joint clip bias vs AR(1) variance sets the bias/drift split of the bone-direction
      perturbations, whose per-bone size follows the measured bone-direction errors;
    * the per-frame scale (std, lag-1 autocorrelation), global scale spread, frame rotation,
      depth/lateral ratio, bone-length ratios, outliers and flips are taken as measured.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: the BlazePose noise model is missing (bundled resource)")
    with path.open() as fh:
        m = json.load(fh)
    d2, d3 = m["2d"], m["3d"]
    inn2 = d2["ar1_innovations"]
    rho2 = float(d2["ar1_rho_at_60fps"])
    inn3 = d3["ar1_innovations"]
    rho3 = np.asarray(d3["ar1_rho_at_60fps_xyz"], dtype=np.float64)
    sig3 = np.asarray(d3["ar1_stationary_sigma_xyz"], dtype=np.float64)
    jump3 = np.asarray(inn3["jump_sigma_xyz"], dtype=np.float64)
    frac3 = float(
        np.mean([_jump_fraction(s, r, inn3["jump_prob_per_frame"], j)
                 for s, r, j in zip(sig3, rho3, jump3, strict=True)])
    )  # fmt: skip
    bias3 = np.asarray(d3["per_joint_clip_bias_sigma_xyz"], dtype=np.float64)
    bias_share = float((bias3**2).sum() / ((bias3**2).sum() + (sig3**2).sum()))
    bone_ratio, dir_deg = _blazepose_bones(d3)
    out = d2["outliers"]
    flip = d2["left_right_flip"]
    return NoiseParams(
        white_2d_h=float(d2["white_sigma"]),
        bias_2d_h=BLAZEPOSE_INDEPENDENT_2D * float(d2["per_joint_clip_bias_sigma"]),
        drift_2d_h=BLAZEPOSE_INDEPENDENT_2D * float(d2["ar1_stationary_sigma"]),
        drift_tau_2d_s=_tau(rho2),
        drift_jump_rate_2d_hz=MEASURED_FPS * float(inn2["jump_prob_per_frame"]),
        drift_jump_fraction_2d=_jump_fraction(
            d2["ar1_stationary_sigma"], rho2, inn2["jump_prob_per_frame"], inn2["jump_sigma"]
        ),
        common_mode_2d=float(d2["rigid_common_mode_variance_fraction"]),
        adjacent_corr_2d=min(
            0.5,
            (d2["adjacent_joint_error_corr"] - d2["rigid_common_mode_variance_fraction"])
            / (1.0 - d2["rigid_common_mode_variance_fraction"]),
        ),
        joint_multiplier_2d=JOINT_MULTIPLIER_2D,
        bone_ratio_mean=bone_ratio,
        bone_ratio_sigma=BLAZEPOSE_BONE_RATIO_SIGMA,
        dir_bias_rad=BLAZEPOSE_DIR_SIGMA_RAD * math.sqrt(bias_share),
        dir_drift_rad=BLAZEPOSE_DIR_SIGMA_RAD * math.sqrt(1.0 - bias_share),
        dir_tau_s=BLAZEPOSE_DIR_TAU_S,
        dir_jump_rate_hz=MEASURED_FPS * float(inn3["jump_prob_per_frame"]),
        dir_jump_fraction=frac3,
        dir_multiplier=_bone_direction_multiplier(dir_deg),
        joint_white_3d_m=float(d3["white_sigma"]) / 1000.0,
        joint_drift_3d_m=BLAZEPOSE_JOINT_DRIFT_M,
        joint_tau_3d_s=float(np.mean([_tau(r) for r in rho3[:2]])),
        depth_factor_3d=float(d3["depth_over_lateral_rms"]),
        frame_rotation_sigma_deg=float(d3["frame_rotation_offset_deg"]) / math.sqrt(math.pi / 2),
        scale_sigma=float(d3["per_frame_scale_std"]),
        scale_tau_s=_tau(float(d3["per_frame_scale_lag1_autocorr"])),
        scale_bias_sigma=float(d3["global_scale_spread"]),
        outlier_rate=float(out["rate"]),
        outlier_burst_s=BLAZEPOSE_OUTLIER_BURST_S,
        outlier_median_h=float(out["magnitude_median"]),
        outlier_p90_h=float(out["magnitude_p90"]),
        outlier_confidence=(0.05, 0.5),
        flip_rate_hz=BLAZEPOSE_FLIP_RATE_HZ,
        flip_duration_s=float(flip["episode_duration_s"]),
        **BLAZEPOSE_STRUCTURE,
    )


PRESETS: tuple[str, ...] = ("hmr", "blazepose")


def noise_params(preset: str, overrides: Mapping[str, Any] | None = None) -> NoiseParams:
    """The parameters of ``preset`` with ``overrides`` (``keypoints.noise``) applied.

    Unknown presets or override keys are an ``InputError`` naming them; list values become
    tuples (per-joint/per-bone arrays).
    """
    if preset == "hmr":
        base = HMR
    elif preset == "blazepose":
        base = blazepose_params()
    else:
        raise InputError(
            f"keypoints.preset: unknown preset '{preset}' (known: {', '.join(PRESETS)})"
        )
    overrides = dict(overrides or {})
    known = {f.name for f in dataclasses.fields(NoiseParams)}
    reject_unknown_keys(overrides, known, "keypoints.noise")
    clean: dict[str, Any] = {}
    for key, value in overrides.items():
        default = getattr(base, key)
        if isinstance(default, tuple):
            if not isinstance(value, (list, tuple)):
                raise InputError(f"keypoints.noise.{key}: expected a list of {len(default)}")
            clean[key] = tuple(float(v) for v in value)
        else:
            if isinstance(value, (list, tuple, dict)):
                raise InputError(f"keypoints.noise.{key}: expected a number, got {value!r}")
            clean[key] = float(value)
    return dataclasses.replace(base, **clean)
