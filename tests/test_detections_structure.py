"""The error structure of the simulated detections (docs/keypoints.md): the 2D error shared
with the 3D, the depth stretch of the bones, the limbs' depth-sign episodes, dropouts and the
confidence that tracks the 3D error. Each against an independent reference; each off at zero
and drawing from its own stream, so switching it on leaves the other outputs bit-identical."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_detections import FPS, make_gt, only, simulate

from physmotion.body import skeleton
from physmotion.cameras.camera import project_camera, world_to_camera
from physmotion.errors import InputError
from physmotion.keypoints.noise import HMR, NoiseParams, blazepose_params
from physmotion.keypoints.simulated import LIMB_BONES

NAMES = skeleton.JOINT_NAMES
PARENTS = np.array(skeleton.PARENTS)
NOISE_3D = {
    "bone_ratio_sigma": 0.05, "dir_bias_rad": 0.1, "dir_drift_rad": 0.05, "dir_tau_s": 0.5,
    "joint_white_3d_m": 0.003, "depth_factor_3d": 2.0, "frame_rotation_sigma_deg": 4.0,
    "scale_sigma": 0.02, "scale_bias_sigma": 0.02,
}  # fmt: skip


@pytest.fixture(scope="module")
def gt():
    return make_gt(1500, speed=0.5)


def test_shared_2d_is_the_projection_of_the_noisy_3d(gt):
    det, cam = simulate(gt, only(shared_2d=1.0, **NOISE_3D))
    root = world_to_camera(gt["joints"][:, :1], cam)  # the true pelvis, camera frame
    metric = det["keypoints3d"] / det["scale"][:, None, None]
    np.testing.assert_allclose(det["keypoints2d"], project_camera(metric + root, cam), atol=1e-9)
    # half the share: half the (projected) error, the 3D unchanged
    half, _ = simulate(gt, only(shared_2d=0.5, **NOISE_3D))
    np.testing.assert_array_equal(half["keypoints3d"], det["keypoints3d"])
    np.testing.assert_allclose(
        half["keypoints2d"] - half["clean2d"], 0.5 * (det["keypoints2d"] - det["clean2d"]),
        atol=1e-9,
    )  # fmt: skip


def test_shared_2d_excludes_the_3d_outliers_and_adds_the_independent_part(gt):
    base = dict(shared_2d=1.0, outlier_rate=0.05, **NOISE_3D)
    det, cam = simulate(gt, only(**base))
    root = world_to_camera(gt["joints"][:, :1], cam)
    no_out, _ = simulate(gt, only(**{**base, "outlier_median_h": 0.0, "outlier_p90_h": 0.0}))
    metric = no_out["keypoints3d"] / no_out["scale"][:, None, None]
    ok = ~det["outlier"]  # outlier keypoints carry their own 2D displacement
    np.testing.assert_allclose(
        det["keypoints2d"][ok], project_camera(metric + root, cam)[ok], atol=1e-9
    )
    with_white, _ = simulate(gt, only(white_2d_h=0.01, **{**base, "outlier_rate": 0.0}))
    shared_only, _ = simulate(gt, only(**{**base, "outlier_rate": 0.0}))
    indep = with_white["keypoints2d"] - shared_only["keypoints2d"]
    h = float(det["person_height_px"])
    assert indep.std() == pytest.approx(0.01 * h, rel=0.05)


def _bone_vectors(kp3d: np.ndarray) -> np.ndarray:
    return kp3d[:, 1:] - kp3d[:, PARENTS[1:]]


def test_depth_compression_keeps_lengths_and_scales_depth(gt):
    det, _ = simulate(gt, only(depth_compression=0.4))
    clean = _bone_vectors(det["clean3d"])
    ref = clean * np.array([1.0, 1.0, 0.6])
    ref *= np.linalg.norm(clean, axis=-1, keepdims=True) / np.linalg.norm(ref, axis=-1)[..., None]
    np.testing.assert_allclose(_bone_vectors(det["keypoints3d"]), ref, atol=1e-12)
    # a bone along the optical axis errs most: error grows with the bone's depth share
    err = np.linalg.norm(_bone_vectors(det["keypoints3d"]) - clean, axis=-1).ravel()
    depth_share = (np.abs(clean[..., 2]) / np.linalg.norm(clean, axis=-1)).ravel()
    assert np.corrcoef(err, depth_share)[0, 1] > 0.5


def test_depth_stretch_is_per_bone_and_per_sequence(gt):
    a, _ = simulate(gt, only(depth_stretch_sigma=0.3), seed=0)
    b, _ = simulate(gt, only(depth_stretch_sigma=0.3), seed=1)
    za, zb, zc = (_bone_vectors(d["keypoints3d"])[..., 2] for d in (a, b, a))
    clean = _bone_vectors(a["clean3d"])
    lengths = np.linalg.norm(_bone_vectors(a["keypoints3d"]), axis=-1)
    np.testing.assert_allclose(lengths, np.linalg.norm(clean, axis=-1), atol=1e-12)
    assert not np.allclose(za, zb) and np.array_equal(za, zc)


def test_limb_depth_flips_mirror_the_limb_about_its_root(gt):
    p = only(limb_depth_flip_rate_hz=0.5, limb_depth_flip_s=0.4)
    det, _ = simulate(gt, p)
    flip = det["limb_depth_flip"]
    assert flip.shape == (gt["joints"].shape[0], 4)
    assert flip.mean() == pytest.approx(0.5 * 0.4, abs=0.08)
    ref = det["clean3d"].copy()
    for limb, bones in enumerate(LIMB_BONES):
        idx = [NAMES.index(b) for b in bones]
        root = PARENTS[idx[0]]
        z = ref[:, idx, 2]
        ref[:, idx, 2] = np.where(flip[:, limb, None], 2 * ref[:, [root], 2] - z, z)
    np.testing.assert_allclose(det["keypoints3d"], ref, atol=1e-12)
    # the 2D keypoints stay exact (no shared part): the ambiguity is invisible in the image
    np.testing.assert_array_equal(det["keypoints2d"], det["clean2d"])


def test_dropout_bursts_have_zero_confidence(gt):
    rate, burst = 0.05, 0.2
    det, _ = simulate(gt, only(dropout_rate=rate, dropout_burst_s=burst))
    drop = det["dropout"]
    assert drop.mean() == pytest.approx(rate, rel=0.25)
    np.testing.assert_array_equal(det["confidence"][drop], 0.0)
    assert (det["confidence"][~drop & det["visible"]] >= 0.7).all()
    starts = (drop[1:] & ~drop[:-1]).sum() + drop[0].sum()
    assert drop.sum() / starts == pytest.approx(burst * FPS, rel=0.25)  # mean burst length


def test_confidence_tracks_the_3d_error(gt):
    p = only(confidence_error_3d_weight=2.0, confidence_sigma=0.0, **NOISE_3D)
    det, _ = simulate(gt, p)
    metric = det["keypoints3d"] / det["scale"][:, None, None]
    h_m = float(det["person_height_m"])
    err = 2.0 * np.linalg.norm(metric - det["clean3d"], axis=-1) / h_m  # the 2D is exact
    ref = np.where(det["visible"], np.clip(1.0 - err, 0.7, 1.0), 0.0)
    np.testing.assert_allclose(det["confidence"], ref, atol=1e-12)
    assert det["confidence"].std() > 0.01


NEW = {
    "shared_2d": 0.8,
    "depth_compression": 0.2,
    "depth_stretch_sigma": 0.2,
    "limb_depth_flip_rate_hz": 0.3,
    "dropout_rate": 0.03,
    "confidence_error_3d_weight": 1.0,
}
# what each new component may change
CHANGES = {
    "shared_2d": {"keypoints2d", "confidence", "visible"},
    "depth_compression": {"keypoints3d"},
    "depth_stretch_sigma": {"keypoints3d"},
    "limb_depth_flip_rate_hz": {"keypoints3d", "limb_depth_flip"},
    "dropout_rate": {"confidence", "dropout"},
    "confidence_error_3d_weight": {"confidence"},
}


@pytest.mark.parametrize("name", sorted(NEW))
def test_a_new_component_leaves_the_others_bit_identical(gt, name):
    base = dataclasses.replace(HMR, flip_rate_hz=0.2, **dict.fromkeys(NEW, 0.0))
    off, _ = simulate(gt, base)
    on, _ = simulate(gt, dataclasses.replace(base, **{name: NEW[name]}))
    changed = {k for k in off if not np.array_equal(off[k], on[k])}
    assert changed and changed <= CHANGES[name]


def test_presets_use_the_new_components_and_validation():
    for p in (HMR, blazepose_params()):
        assert p.shared_2d > 0 and p.flip_rate_hz > 0 and p.dropout_rate > 0
    for bad in ({"shared_2d": 1.5}, {"dropout_rate": 1.0}, {"limb_depth_flip_rate_hz": 5.0}):
        with pytest.raises(InputError):
            NoiseParams(**bad)
