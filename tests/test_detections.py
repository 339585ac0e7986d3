"""The detection simulator: each noise component against its analytical statistics."""

from __future__ import annotations

import dataclasses
import json
import math
import runpy
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from physmotion.body import skeleton
from physmotion.body.kinematics import forward_kinematics_np
from physmotion.body.rotations import quat_exp
from physmotion.cameras.camera import look_at_camera, project, world_to_camera
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact, write_artifact
from physmotion.keypoints.noise import (
    BLAZEPOSE_FLIP_RATE_HZ,
    BLAZEPOSE_INDEPENDENT_2D,
    BLAZEPOSE_MODEL_PATH,
    HMR,
    NoiseParams,
    blazepose_params,
    noise_params,
)
from physmotion.keypoints.random_processes import ar1_process, ar1_rho, sequence_rng
from physmotion.keypoints.simulated import simulate_keypoints
from physmotion.keypoints.simulated_stage import make_keypoints_artifact

FPS = 50.0
REPO = Path(__file__).resolve().parents[1]
ONES_2D = (1.0,) * skeleton.NUM_JOINTS


def make_gt(n: int, fps: float = FPS, speed: float = 0.0, yaw: float = 0.3) -> dict:
    """A walking-like motion by forward kinematics of sinusoidal joint angles."""
    t = np.arange(n) / fps
    phase = 2 * math.pi * 0.9 * t
    aa = np.zeros((n, 23, 3))
    names = skeleton.JOINT_NAMES
    for side, sign in (("left", 1.0), ("right", -1.0)):
        aa[:, names.index(f"{side}_hip") - 1, 0] = 0.45 * sign * np.sin(phase)
        aa[:, names.index(f"{side}_knee") - 1, 0] = 0.5 * (1 + sign * np.sin(phase + 1.0))
        aa[:, names.index(f"{side}_shoulder") - 1, 1] = sign * 1.2
        aa[:, names.index(f"{side}_elbow") - 1, 2] = 0.3 * np.sin(phase)
    aa[:, names.index("spine2") - 1, 2] = 0.1 * np.sin(phase)
    local = quat_exp(torch.as_tensor(aa)).numpy()
    root_quat = np.tile([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], (n, 1))
    fwd = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    root_pos = np.array([0.2, -0.5, 0.95]) + speed * t[:, None] * fwd
    root_pos[:, 2] += 0.02 * np.sin(2 * phase)
    bones = skeleton.TEMPLATE_BONE_LENGTHS
    joints, glob = forward_kinematics_np(root_pos, root_quat, local, bones)
    return {
        "joints": joints,
        "root_pos": root_pos,
        "root_quat": root_quat,
        "local_quat": local,
        "global_quat": glob,
        "bone_lengths": bones,
    }


def camera_for(gt: dict, **kw):
    return look_at_camera(gt["root_pos"].mean(axis=0), 0.3, **kw)


def only(**kw) -> NoiseParams:
    """Every component off except ``kw`` (per-joint multipliers 1)."""
    return NoiseParams(joint_multiplier_2d=ONES_2D, **kw)


def simulate(gt, params, seed=0, name="test/s/seq/c00", cam=None, fps=FPS):
    cam = cam or camera_for(gt)
    return simulate_keypoints(gt, cam, fps, params, sequence_rng(seed, name)), cam


@pytest.fixture(scope="module")
def gt_long():
    return make_gt(6000)


def lag1(x: np.ndarray) -> float:
    """Lag-1 autocorrelation along axis 0, pooled over the other axes."""
    x = x - x.mean(axis=0)
    return float((x[1:] * x[:-1]).sum() / (x * x).sum())


# -------------------------------------------------------------------------------------------


def test_zero_noise_is_exact(gt_long):
    gt = make_gt(300, speed=0.3)
    det, cam = simulate(gt, only())
    np.testing.assert_allclose(det["keypoints2d"], project(gt["joints"], cam), atol=1e-9)
    expected3d = (gt["joints"] - gt["joints"][:, :1]) @ cam.R.T
    np.testing.assert_allclose(det["keypoints3d"], expected3d, atol=1e-12)
    assert not det["outlier"].any() and not det["flip"].any()
    np.testing.assert_array_equal(det["scale"], 1.0)
    c = det["confidence"]
    assert c.shape == (300, 24) and (c >= 0.7).all() and (c <= 1.0).all()


def test_white_2d_and_3d_std(gt_long):
    s2, s3 = 0.01, 0.004
    det, _ = simulate(gt_long, only(white_2d_h=s2, joint_white_3d_m=s3))
    h = float(det["person_height_px"])
    assert 300 < h < 500  # a ~1.6 m person 4.5 m away at f = 1150 px
    err2 = det["keypoints2d"] - det["clean2d"]
    assert err2.std() == pytest.approx(s2 * h, rel=0.03)
    assert abs(err2.mean()) < 0.02 * s2 * h
    err3 = (det["keypoints3d"] - det["clean3d"])[:, 1:]
    assert err3.std(axis=(0, 1)) == pytest.approx([s3] * 3, rel=0.03)
    np.testing.assert_array_equal(det["keypoints3d"][:, 0], 0.0)  # pelvis-relative


def test_joint_multipliers_scale_2d_noise(gt_long):
    mult = np.ones(24)
    mult[15] = 2.0
    det, _ = simulate(gt_long, NoiseParams(white_2d_h=0.01, joint_multiplier_2d=tuple(mult)))
    err = det["keypoints2d"] - det["clean2d"]
    assert err[:, 15].std() / err[:, 1].std() == pytest.approx(2.0, rel=0.06)


@pytest.mark.parametrize(("jump_rate", "jump_fraction"), [(0.0, 0.0), (4.8, 0.94)])
def test_ar1_drift_statistics(gt_long, jump_rate, jump_fraction):
    sigma, tau = 0.012, 0.11
    params = only(
        drift_2d_h=sigma,
        drift_tau_2d_s=tau,
        drift_jump_rate_2d_hz=jump_rate,
        drift_jump_fraction_2d=jump_fraction,
    )
    det, _ = simulate(gt_long, params)
    err = (det["keypoints2d"] - det["clean2d"]) / det["person_height_px"]
    assert lag1(err) == pytest.approx(math.exp(-1.0 / (FPS * tau)), abs=0.01)
    assert err.std() == pytest.approx(sigma, rel=0.05)
    inc = np.diff(err, axis=0).ravel()
    kurtosis = float(np.mean(inc**4) / np.mean(inc**2) ** 2)
    if jump_rate == 0:
        assert kurtosis == pytest.approx(3.0, abs=0.2)  # Gaussian increments
    else:
        assert kurtosis > 6.0  # mostly smooth, rare jumps


def test_ar1_process_at_other_rates():
    rng = np.random.default_rng(5)
    for fps, tau in ((60.0, 0.11), (25.0, 0.5)):
        x = ar1_process(rng, (20000, 8), np.array([1.0, 2.0] * 4), tau, fps, 3.0, 0.9)
        assert lag1(x) == pytest.approx(math.exp(-1.0 / (fps * tau)), abs=0.015)
        assert x.std(axis=0)[::2].mean() == pytest.approx(1.0, rel=0.05)
        assert x.std(axis=0)[1::2].mean() == pytest.approx(2.0, rel=0.05)
    assert ar1_rho(0.0, 50.0) == 0.0
    white = ar1_process(rng, (20000, 4), 3.0, 0.0, 50.0)
    assert abs(lag1(white)) < 0.02 and white.std() == pytest.approx(3.0, rel=0.03)


def test_scale_error(gt_long):
    det, _ = simulate(gt_long, only(scale_sigma=0.02, scale_tau_s=0.0))
    s = det["scale"]
    assert s.std() == pytest.approx(0.02, rel=0.05)
    assert abs(lag1(s)) < 0.05
    np.testing.assert_allclose(det["keypoints3d"], det["clean3d"] * s[:, None, None], atol=1e-12)
    det, _ = simulate(gt_long, only(scale_sigma=0.02, scale_tau_s=0.11))
    assert lag1(det["scale"]) == pytest.approx(math.exp(-1 / (FPS * 0.11)), abs=0.02)
    np.testing.assert_allclose(det["keypoints2d"], det["clean2d"], atol=1e-9)  # 3D only


def test_depth_factor(gt_long):
    det, _ = simulate(
        gt_long, only(joint_drift_3d_m=0.01, joint_tau_3d_s=0.05, depth_factor_3d=2.7)
    )
    err = (det["keypoints3d"] - det["clean3d"])[:, 1:]
    sx, sy, sz = err.std(axis=(0, 1))
    assert sx == pytest.approx(0.01, rel=0.05) and sy == pytest.approx(0.01, rel=0.05)
    assert sz / (0.5 * (sx + sy)) == pytest.approx(2.7, rel=0.05)


def test_bone_length_bias_is_fk_of_gt_rotations_with_biased_lengths():
    gt = make_gt(200)
    det, cam = simulate(gt, only(bone_ratio_sigma=0.1))
    kp = det["keypoints3d"]
    lengths = skeleton.bone_lengths_from_joints(kp)
    assert lengths.std(axis=0).max() < 1e-9  # constant over time
    ratio = lengths[0] / gt["bone_lengths"]
    np.testing.assert_allclose(ratio, ratio[np.array(skeleton.MIRROR[1:]) - 1], atol=1e-9)
    assert ratio.std() > 0.03
    fk, _ = forward_kinematics_np(
        np.zeros((200, 3)), gt["root_quat"], gt["local_quat"], gt["bone_lengths"] * ratio
    )
    np.testing.assert_allclose(kp, fk @ cam.R.T, atol=1e-9)


def test_direction_perturbations_keep_bone_lengths():
    gt = make_gt(500)
    params = only(dir_bias_rad=0.1, dir_drift_rad=0.1, dir_tau_s=0.3, depth_factor_3d=2.7)
    det, _ = simulate(gt, params)
    lengths = skeleton.bone_lengths_from_joints(det["keypoints3d"])
    np.testing.assert_allclose(
        lengths, np.broadcast_to(gt["bone_lengths"], lengths.shape), atol=1e-9
    )
    err = (det["keypoints3d"] - det["clean3d"])[:, skeleton.EVAL_JOINTS[1:]]
    rms = np.sqrt((err**2).mean(axis=(0, 1)))
    assert rms[2] > 1.5 * max(rms[0], rms[1])  # mostly out of plane
    assert np.linalg.norm(err, axis=-1).mean() > 0.03


def test_outliers_have_low_confidence_and_the_configured_rate(gt_long):
    params = only(outlier_rate=0.05, outlier_burst_s=0.1, outlier_median_h=0.07, outlier_p90_h=0.17)
    det, _ = simulate(gt_long, params)
    mask = det["outlier"]
    assert mask.mean() == pytest.approx(0.05, rel=0.15)
    # Mean burst length: frames in bursts / bursts (rising edges).
    starts = (mask[1:] & ~mask[:-1]).sum() + mask[0].sum()
    assert mask.sum() / starts == pytest.approx(0.1 * FPS, rel=0.15)
    conf = det["confidence"]
    assert (conf[mask] <= 0.3).all() and (conf[~mask & det["visible"]] >= 0.7).all()
    disp = np.linalg.norm(det["keypoints2d"] - det["clean2d"], axis=-1) / det["person_height_px"]
    np.testing.assert_allclose(disp[~mask], 0.0, atol=1e-9)
    assert np.median(disp[mask]) == pytest.approx(0.07, rel=0.15)
    assert np.quantile(disp[mask], 0.9) == pytest.approx(0.17, rel=0.2)
    err3 = np.linalg.norm(det["keypoints3d"] - det["clean3d"], axis=-1)
    assert (err3[mask & (np.arange(24) > 0)] > 0).all() and err3[~mask].max() < 1e-9


def test_points_outside_the_image_have_zero_confidence():
    gt = make_gt(400, speed=1.5)  # walks 12 m towards the camera and past it
    cam = look_at_camera(gt["root_pos"][0], 0.3, 4.5, 1.5, 0.0, 1150.0, (400, 300))
    det, _ = simulate(gt, only(white_2d_h=0.01), cam=cam)
    kp = det["keypoints2d"]
    w, h = cam.image_size
    inside = (kp[..., 0] >= -0.5) & (kp[..., 0] <= w - 0.5) & (kp[..., 1] >= -0.5)
    inside &= kp[..., 1] <= h - 0.5
    in_front = world_to_camera(gt["joints"], cam)[..., 2] > 0
    assert 0.1 < (inside & in_front).mean() < 0.9
    assert (inside & ~in_front).any()  # behind the camera, projected into the image
    np.testing.assert_array_equal(det["confidence"][~inside | ~in_front], 0.0)
    assert (det["confidence"][inside & in_front] >= 0.7).all()


def test_left_right_flips(gt_long):
    rate, duration = 0.5, 0.3
    det, _ = simulate(gt_long, only(flip_rate_hz=rate, flip_duration_s=duration))
    flip = det["flip"]
    seconds = flip.size / FPS
    episodes = int((flip[1:] & ~flip[:-1]).sum() + flip[0])
    assert episodes / seconds == pytest.approx(rate, rel=0.2)
    assert flip.sum() / episodes / FPS == pytest.approx(duration, rel=0.15)
    mirror = list(skeleton.MIRROR)
    np.testing.assert_allclose(det["keypoints2d"][flip], det["clean2d"][flip][:, mirror])
    np.testing.assert_allclose(
        det["keypoints3d"][flip], det["clean3d"][flip][:, mirror], atol=1e-12
    )
    np.testing.assert_allclose(det["keypoints2d"][~flip], det["clean2d"][~flip])
    assert (det["confidence"][flip] >= 0.7).all()  # flips come with high confidence


def test_confidence_is_anticorrelated_with_error(gt_long):
    det, _ = simulate(gt_long, only(drift_2d_h=0.02, drift_tau_2d_s=0.1))
    err = np.linalg.norm(det["keypoints2d"] - det["clean2d"], axis=-1)
    c = det["confidence"]
    assert -0.8 < np.corrcoef(err.ravel(), c.ravel())[0, 1] < -0.1
    assert c.mean() > 0.85


def test_seeding_is_deterministic():
    gt = make_gt(200)
    a, _ = simulate(gt, HMR, seed=3)
    b, _ = simulate(gt, HMR, seed=3)
    for key in ("keypoints2d", "keypoints3d", "confidence", "outlier", "flip", "scale"):
        np.testing.assert_array_equal(a[key], b[key])
    c, _ = simulate(gt, HMR, seed=4)
    d, _ = simulate(gt, HMR, seed=3, name="test/s/seq/c01")
    assert not np.allclose(a["keypoints2d"], c["keypoints2d"])
    assert not np.allclose(a["keypoints2d"], d["keypoints2d"])
    # The name hash is stable across interpreter runs (no use of Python's salted hash()).
    assert sequence_rng(0, "cmu/s07/walk_01/c00").integers(0, 2**31, 3).tolist() == [
        273565039,
        644298462,
        204049434,
    ]


def test_components_use_independent_streams():
    gt = make_gt(300)
    a, _ = simulate(gt, only(white_2d_h=0.01))
    b, _ = simulate(gt, only(white_2d_h=0.01, dir_drift_rad=0.1, scale_sigma=0.02))
    np.testing.assert_array_equal(a["keypoints2d"], b["keypoints2d"])


def test_noise_params_overrides_and_errors():
    p = noise_params("hmr", {"white_2d_h": 0.02, "joint_multiplier_2d": [1.0] * 24})
    assert p.white_2d_h == 0.02 and p.joint_multiplier_2d == ONES_2D
    assert p.dir_bias_rad == HMR.dir_bias_rad
    with pytest.raises(InputError, match="white_sigma"):
        noise_params("hmr", {"white_sigma": 1.0})
    with pytest.raises(InputError, match="openpose"):
        noise_params("openpose")
    with pytest.raises(InputError, match="joint_multiplier_2d"):
        noise_params("hmr", {"joint_multiplier_2d": [1.0] * 3})
    with pytest.raises(InputError, match="outlier_rate"):
        noise_params("hmr", {"outlier_rate": -0.1})
    with pytest.raises(InputError, match="flip_rate_hz"):
        simulate(make_gt(60), only(flip_rate_hz=5.0, flip_duration_s=0.5))
    json.dumps(p.to_dict())


def test_blazepose_mapping_from_measured_model():
    model = json.loads(BLAZEPOSE_MODEL_PATH.read_text())
    shared = Path("/work/shared/data/video/blazepose_noise_model.json")
    if shared.exists():
        assert json.loads(shared.read_text()) == model  # the bundled copy is the measured one
    p = blazepose_params()
    d2, d3 = model["2d"], model["3d"]
    # 60 fps rho <-> correlation time; jumps per frame at 60 fps <-> rate per second.
    assert ar1_rho(p.drift_tau_2d_s, 60.0) == pytest.approx(d2["ar1_rho_at_60fps"])
    assert ar1_rho(p.scale_tau_s, 60.0) == pytest.approx(d3["per_frame_scale_lag1_autocorr"])
    assert p.drift_jump_rate_2d_hz / 60.0 == pytest.approx(
        d2["ar1_innovations"]["jump_prob_per_frame"]
    )
    # The Gaussian part of the mixture reproduces the measured small innovations at 60 fps.
    rho = d2["ar1_rho_at_60fps"]
    # (the measured 2D error is shared with the 3D in part: the independent 2D drift and bias
    # are the measured ones times BLAZEPOSE_INDEPENDENT_2D, docs/keypoints.md)
    var = (p.drift_2d_h / BLAZEPOSE_INDEPENDENT_2D) ** 2 * (1 - rho**2)
    prob = 1 - math.exp(-p.drift_jump_rate_2d_hz / 60.0)
    small = math.sqrt((1 - p.drift_jump_fraction_2d) * var / (1 - prob))
    assert small == pytest.approx(d2["ar1_innovations"]["gaussian_sigma"], rel=0.1)
    assert p.white_2d_h == d2["white_sigma"]
    assert p.bias_2d_h == pytest.approx(BLAZEPOSE_INDEPENDENT_2D * d2["per_joint_clip_bias_sigma"])
    assert p.joint_white_3d_m == pytest.approx(d3["white_sigma"] / 1000.0)
    assert p.depth_factor_3d == d3["depth_over_lateral_rms"]
    assert p.scale_sigma == d3["per_frame_scale_std"]
    assert p.outlier_rate == d2["outliers"]["rate"]
    # flips: the rate of the three Pose2Sim views (28 of 300 frames), above the model's 0.15
    assert p.flip_rate_hz == BLAZEPOSE_FLIP_RATE_HZ
    assert p.flip_rate_hz > d2["left_right_flip"]["whole_body_episodes_per_view_second"]
    assert p.bone_ratio_mean[skeleton.JOINT_NAMES.index("left_wrist") - 1] == 0.82
    # It runs at the workflow's rate and stays finite.
    det, _ = simulate(make_gt(300), p)
    assert np.isfinite(det["keypoints3d"]).all() and (det["confidence"] <= 1).all()


def _write_ingest(path: Path, n: int = 120) -> dict:
    gt = make_gt(n)
    write_artifact(
        path,
        stage="ingest",
        fps=FPS,
        datasets={k: (v, "m" if k in ("joints", "root_pos", "bone_lengths") else "1")
                  for k, v in gt.items()},
        attrs={"dataset": "cmu", "subject": "s07", "sequence": "walk_01", "action": "walking",
               "split": "train", "chunk": "c00"},
    )  # fmt: skip
    return gt


def test_make_keypoints_artifact(tmp_path):
    ingest = tmp_path / "ingest.h5"
    gt = _write_ingest(ingest)
    cfg = {"backend": "simulated", "seed": 1, "camera": {"distance_m": 4.0}, "preset": "hmr",
           "noise": {"flip_rate_hz": 0.5}}  # fmt: skip
    out = tmp_path / "keypoints.h5"
    det = make_keypoints_artifact(ingest, out, cfg, fps=FPS)
    art = Artifact(out)
    assert art.attrs["stage"] == "keypoints" and art.fps == FPS
    assert art.attrs["subject"] == "s07" and art.attrs["split"] == "train"
    assert art.attrs["preset"] == "hmr" and art.attrs["seed"] == 1
    assert json.loads(art.attrs["noise_params"])["flip_rate_hz"] == 0.5
    assert art.read("keypoints2d").shape == (120, 24, 2)
    assert art.units("keypoints3d") == "m (camera frame, root-relative, up to scale)"
    assert art.units("camera/K") == "px" and art.units("camera/t") == "m"
    for name in ("confidence", "camera/R", "camera/image_size", "noise/clean2d", "noise/flip",
                 "noise/outlier", "noise/scale"):  # fmt: skip
        assert name in art
    np.testing.assert_allclose(art.read("keypoints3d"), det["keypoints3d"], rtol=1e-6, atol=1e-6)
    # Aimed at the mean pelvis position.
    K, R, t = art.read("camera/K"), art.read("camera/R"), art.read("camera/t")
    c = R @ gt["root_pos"].mean(axis=0) + t
    np.testing.assert_allclose((K @ c)[:2] / c[2], K[:2, 2], atol=1e-3)
    # Deterministic; a different chunk name draws different noise.
    again = make_keypoints_artifact(ingest, tmp_path / "k2.h5", cfg)
    np.testing.assert_array_equal(again["keypoints2d"], det["keypoints2d"])
    other = make_keypoints_artifact(ingest, tmp_path / "k3.h5", cfg, metadata={"chunk": "c01"})
    assert not np.allclose(other["keypoints2d"], det["keypoints2d"])


def test_make_keypoints_artifact_rejects_bad_config(tmp_path):
    ingest = tmp_path / "ingest.h5"
    _write_ingest(ingest, 60)
    out = tmp_path / "keypoints.h5"
    with pytest.raises(InputError, match="onnx"):
        make_keypoints_artifact(ingest, out, {"backend": "onnx"})
    with pytest.raises(InputError, match="colour"):
        make_keypoints_artifact(ingest, out, {"colour": 1})
    with pytest.raises(InputError, match="jitter"):
        make_keypoints_artifact(ingest, out, {"noise": {"jitter": 1.0}})
    assert not out.exists()


def test_stage_script(tmp_path):
    ingest = tmp_path / "ingest.h5"
    _write_ingest(ingest, 60)
    out = tmp_path / "keypoints.h5"
    options = {"keypoints": {"backend": "simulated", "seed": 0, "preset": "blazepose",
                             "camera": {}, "noise": {}},
               "fps": FPS, "dataset": "cmu", "subject": "s07", "sequence": "walk_01",
               "chunk": "c00"}  # fmt: skip
    fake = SimpleNamespace(
        input=[str(ingest)],
        output=[str(out)],
        log=[str(tmp_path / "keypoints.log")],
        params=SimpleNamespace(options=options),
        threads=1,
        rule="keypoints",
    )
    runpy.run_path(str(REPO / "scripts" / "keypoints.py"), init_globals={"snakemake": fake})
    art = Artifact(out)
    assert art.attrs["preset"] == "blazepose" and art.attrs["rng_name"] == "cmu/s07/walk_01/c00"
    assert dataclasses.is_dataclass(NoiseParams)
