"""The IK stage (paper sections 3.1-3.2): body scale, swing-twist rotations, root translation.

Keypoints are synthesised from known motions: forward kinematics of a known body, an exact
pinhole projection for 2D, and camera-frame pelvis-relative 3D up to a per-frame scale.
"""

from __future__ import annotations

import logging
import runpy
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from physmotion.body import skeleton
from physmotion.body.ik import (
    estimate_bone_lengths,
    ik_from_keypoints,
    make_ik_artifact,
    reference_mean_bone_length,
    solve_local_rotations,
    solve_root_translation,
)
from physmotion.body.kinematics import forward_kinematics_np
from physmotion.body.rotations import quat_exp, quat_from_yaw, quat_mul
from physmotion.errors import InputError
from physmotion.fitting.smoothing import make_smooth_artifact
from physmotion.io.artifacts import Artifact, write_artifact

FPS = 50.0
_PAR = np.array(skeleton.PARENTS[1:])


def _unit_bones(joints: np.ndarray) -> np.ndarray:
    d = joints[:, 1:] - joints[:, _PAR]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _random_body(rng: np.random.Generator) -> np.ndarray:
    return skeleton.symmetric_bone_lengths(
        skeleton.TEMPLATE_BONE_LENGTHS * rng.uniform(0.85, 1.15, 23)
    )


def _motion(rng: np.random.Generator, frames: int = 120, amplitude: float = 0.5):
    """A smooth random motion: sinusoidal joint rotations, a walking, turning root."""
    time = np.arange(frames) / FPS
    freq = rng.uniform(0.3, 1.5, (1, 23, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, 23, 3))
    aa = amplitude * np.sin(2 * np.pi * freq * time[:, None, None] + phase)
    local = quat_exp(torch.as_tensor(aa)).numpy()
    tilt = quat_exp(torch.as_tensor(0.1 * np.sin(time)[:, None] * np.array([1.0, 0.5, 0.0])))
    root_quat = quat_mul(quat_from_yaw(torch.as_tensor(0.6 * time)), tilt).numpy()
    root_pos = np.stack([0.8 * time - 0.5, 0.3 * np.sin(time), 0.95 + 0.02 * time], -1)
    return root_pos, root_quat, local


def _look_at(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera R, t (OpenCV axes: x right, y down, z forward) for a z-up world."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def _camera():
    K = np.array([[1150.0, 0.0, 500.0], [0.0, 1150.0, 500.0], [0.0, 0.0, 1.0]])
    R, t = _look_at(np.array([0.7, -4.5, 1.5]), np.array([0.0, 0.0, 0.9]))
    return K, R, t


def _project(K: np.ndarray, p_cam: np.ndarray) -> np.ndarray:
    uvw = p_cam @ K.T
    return uvw[..., :2] / uvw[..., 2:]


def _keypoints(joints: np.ndarray, K, R, t, rng=None, scale_jitter=0.0):
    """Exact 2D projection and camera-frame pelvis-relative 3D up to a per-frame scale."""
    cam = joints @ R.T + t
    kp2d = _project(K, cam)
    rel = cam - cam[:, :1]
    if rng is not None and scale_jitter > 0:
        rel = rel * rng.uniform(1 - scale_jitter, 1 + scale_jitter, (len(joints), 1, 1))
    return kp2d, rel


# --- rotations ---------------------------------------------------------------------------


def test_swing_twist_ik_reproduces_bone_directions_of_random_poses():
    rng = np.random.default_rng(0)
    frames = 64
    body = _random_body(rng)
    local = quat_exp(torch.as_tensor(rng.normal(scale=0.8, size=(frames, 23, 3)))).numpy()
    root_q = quat_exp(torch.as_tensor(rng.normal(scale=1.5, size=(frames, 3)))).numpy()
    joints, _ = forward_kinematics_np(np.zeros((frames, 3)), root_q, local, body)
    rq, lq = solve_local_rotations(torch.as_tensor(joints), torch.as_tensor(body))
    again, _ = forward_kinematics_np(np.zeros((frames, 3)), rq.numpy(), lq.numpy(), body)
    assert np.abs(_unit_bones(again) - _unit_bones(joints)).max() < 1e-5
    # The twist is free in positions: the zero-twist solution is not the random pose's.
    assert np.abs(np.abs((lq.numpy() * local).sum(-1)) - 1).max() > 1e-2


def test_ik_from_clean_keypoints_recovers_the_motion():
    rng = np.random.default_rng(1)
    body = _random_body(rng)
    root_pos, root_quat, local = _motion(rng)
    joints, _ = forward_kinematics_np(root_pos, root_quat, local, body)
    K, R, t = _camera()
    kp2d, kp3d = _keypoints(joints, K, R, t, rng, scale_jitter=0.2)
    conf = np.ones(kp2d.shape[:2])
    out = ik_from_keypoints(kp2d, kp3d, conf, K, R, t, body.mean())
    assert np.abs(out["bone_lengths"] - body).max() < 1e-9
    assert np.abs(_unit_bones(out["joints"]) - _unit_bones(joints)).max() < 1e-5
    assert np.abs(out["root_pos"] - root_pos).max() < 1e-6
    assert np.abs(out["joints"] - joints).max() < 1e-6
    again, glob = forward_kinematics_np(
        out["root_pos"], out["root_quat"], out["local_quat"], out["bone_lengths"]
    )
    assert np.allclose(again, out["joints"], atol=1e-12)
    assert np.allclose(glob, out["global_quat"], atol=1e-12)
    assert np.allclose(np.linalg.norm(out["local_quat"], axis=-1), 1.0, atol=1e-9)
    # The per-frame scale brings the jittered 3D keypoints back to the body.
    lengths = skeleton.bone_lengths_from_joints(out["keypoints3d_world"])
    assert np.abs(lengths - body).max() < 1e-9


# --- body scale --------------------------------------------------------------------------


def test_bone_lengths_ignore_low_confidence_frames_and_symmetrise_and_rescale():
    rng = np.random.default_rng(2)
    body = _random_body(rng)
    root_pos, root_quat, local = _motion(rng, frames=100)
    joints, _ = forward_kinematics_np(np.zeros_like(root_pos), root_quat, local, body)
    joints = joints * rng.uniform(0.8, 1.2, (100, 1, 1))  # per-frame scale jitter
    conf = np.ones((100, 24))
    bad = rng.random(100) < 0.6  # most frames: a wildly wrong, unconfident left forearm
    joints[bad, 20] += rng.normal(scale=0.3, size=(bad.sum(), 3))
    conf[bad, 20] = 0.05
    lengths, scale = estimate_bone_lengths(joints, conf, reference_mean=0.25)
    expected = body * 0.25 / body.mean()
    assert np.abs(lengths - expected).max() < 1e-9
    assert lengths[19] == pytest.approx(lengths[20])  # left/right wrist bones equal
    assert lengths.mean() == pytest.approx(0.25)
    rescaled = skeleton.bone_lengths_from_joints(joints * scale[:, None, None])
    assert np.abs(rescaled[~bad] - expected).max() < 1e-9
    # Confidence ignored: the outlier frames would bias the forearm.
    naive, _ = estimate_bone_lengths(joints, np.ones((100, 24)), reference_mean=0.25)
    assert np.abs(naive - expected).max() > 1e-3


def test_reference_mean_bone_length_from_config():
    assert reference_mean_bone_length({"mean_bone_length_m": None}) == pytest.approx(
        skeleton.TEMPLATE_BONE_LENGTHS.mean()
    )
    assert reference_mean_bone_length({"mean_bone_length_m": 0.21}) == 0.21
    with pytest.raises(InputError, match="mean_bone_length_m"):
        reference_mean_bone_length({"mean_bone_length_m": -1})


# --- root translation --------------------------------------------------------------------


def _root_problem(seed: int, frames: int = 80):
    rng = np.random.default_rng(seed)
    body = _random_body(rng)
    _, root_quat, local = _motion(rng, frames)
    rel, _ = forward_kinematics_np(np.zeros((frames, 3)), root_quat, local, body)
    K, R, _ = _camera()
    joints_cam = rel @ R.T
    t_true = np.stack(
        [rng.uniform(-0.5, 0.5, frames), rng.uniform(-0.3, 0.3, frames), rng.uniform(3, 6, frames)],
        -1,
    )
    kp2d = _project(K, joints_cam + t_true[:, None])
    return rng, K, joints_cam, t_true, kp2d


def test_root_translation_exact_from_exact_projections():
    _, K, joints_cam, t_true, kp2d = _root_problem(3)
    t_c, valid = solve_root_translation(kp2d, joints_cam, np.ones(kp2d.shape[:2]), K)
    assert valid.all()
    assert np.abs(t_c - t_true).max() < 1e-6


def test_root_translation_degrades_gracefully_with_2d_noise():
    rng, K, joints_cam, t_true, kp2d = _root_problem(4)
    conf = np.ones(kp2d.shape[:2])
    errors = []
    for sigma in (1.0, 4.0):
        noisy = kp2d + rng.normal(scale=sigma, size=kp2d.shape)
        t_c, _ = solve_root_translation(noisy, joints_cam, conf, K)
        errors.append(np.linalg.norm(t_c - t_true, axis=-1).mean())
    assert errors[0] < 0.02  # 1 px: about a centimetre at 3-6 m
    assert errors[1] < 0.08
    assert 2.0 < errors[1] / errors[0] < 8.0  # roughly proportional to the noise


def test_wrong_person_scale_scales_the_depth_by_the_same_ratio():
    # Pinhole projection is invariant to scaling the whole scene, so with the body k times too
    # large the exact solution is t_c * k: depth wrong by the scale ratio.
    _, K, joints_cam, t_true, kp2d = _root_problem(5)
    conf = np.ones(kp2d.shape[:2])
    for k in (0.8, 1.25):
        t_c, _ = solve_root_translation(kp2d, k * joints_cam, conf, K)
        assert np.abs(t_c[:, 2] / t_true[:, 2] - k).max() < 1e-9
        assert np.abs(t_c - k * t_true).max() < 1e-6


def test_wrong_reference_scale_end_to_end_scales_camera_frame_root():
    rng = np.random.default_rng(6)
    body = _random_body(rng)
    root_pos, root_quat, local = _motion(rng, frames=60)
    joints, _ = forward_kinematics_np(root_pos, root_quat, local, body)
    K, R, t = _camera()
    kp2d, kp3d = _keypoints(joints, K, R, t)
    conf = np.ones(kp2d.shape[:2])
    true_cam = root_pos @ R.T + t
    out = ik_from_keypoints(kp2d, kp3d, conf, K, R, t, 1.1 * body.mean())
    assert np.abs(out["root_cam"] - 1.1 * true_cam).max() < 1e-6


def test_zero_confidence_outlier_is_ignored():
    _, K, joints_cam, t_true, kp2d = _root_problem(7)
    corrupt = kp2d.copy()
    corrupt[:, 15] += np.array([250.0, -180.0])  # head detections far off
    conf = np.ones(kp2d.shape[:2])
    t_trusted, _ = solve_root_translation(corrupt, joints_cam, conf, K)
    assert np.abs(t_trusted - t_true).max() > 0.01  # the outlier matters when trusted
    conf[:, 15] = 0.0
    t_c, valid = solve_root_translation(corrupt, joints_cam, conf, K)
    assert valid.all()
    assert np.abs(t_c - t_true).max() < 1e-6


def test_frames_with_too_few_confident_keypoints_are_interpolated(caplog):
    _, K, joints_cam, _, _ = _root_problem(8, frames=40)
    frames = np.arange(40)
    t_true = np.stack([0.02 * frames, 0.1 + 0 * frames, 4.0 + 0.01 * frames], -1)  # linear
    kp2d = _project(K, joints_cam + t_true[:, None])
    conf = np.ones(kp2d.shape[:2])
    conf[10:14] = 0.0
    conf[20, 3:] = 0.1  # only 3 confident keypoints
    with caplog.at_level(logging.WARNING):
        t_c, valid = solve_root_translation(kp2d, joints_cam, conf, K, min_keypoints=4)
    assert not valid[10:14].any() and not valid[20] and valid.sum() == 35
    assert np.abs(t_c - t_true).max() < 1e-6
    assert "interpolated" in caplog.text
    conf[:] = 0.0
    with pytest.raises(InputError, match="no frame"):
        solve_root_translation(kp2d, joints_cam, conf, K)


# --- stage artifacts ---------------------------------------------------------------------


def _mean_sq_accel(x: np.ndarray) -> float:
    return float((np.diff(x, 2, axis=0) ** 2).mean())


def _write_keypoints(path: Path, rng: np.random.Generator, frames: int, meta: dict):
    root_pos, root_quat, local = _motion(rng, frames)
    joints, _ = forward_kinematics_np(root_pos, root_quat, local, skeleton.TEMPLATE_BONE_LENGTHS)
    K, R, t = _camera()
    kp2d, kp3d = _keypoints(joints, K, R, t, rng, scale_jitter=0.05)
    kp2d = kp2d + rng.normal(scale=2.0, size=kp2d.shape)
    kp3d = kp3d + rng.normal(scale=0.02, size=kp3d.shape)
    conf = rng.uniform(0.5, 1.0, (frames, 24))
    write_artifact(
        path, "keypoints", FPS,
        {"keypoints2d": (kp2d, "px"), "keypoints3d": (kp3d, "1"), "confidence": (conf, "1"),
         "camera/K": (K, "px"), "camera/R": (R, "1"), "camera/t": (t, "m"),
         "camera/image_size": (np.array([1000, 1000]), "px")},
        attrs=meta,
    )  # fmt: skip
    return joints, K


def test_ik_and_smooth_artifacts(tmp_path):
    rng = np.random.default_rng(9)
    frames = 100
    meta = {"dataset": "synth", "subject": "s1", "sequence": "walk", "action": "walking",
            "split": "val", "chunk": "c00"}  # fmt: skip
    kp_path = tmp_path / "keypoints.h5"
    joints, K = _write_keypoints(kp_path, rng, frames, meta)
    ik_path, sm_path = tmp_path / "ik.h5", tmp_path / "smooth.h5"
    make_ik_artifact(kp_path, ik_path, {"mean_bone_length_m": None}, fps=FPS)
    make_smooth_artifact(ik_path, sm_path, {"order": 4, "cutoff_hz": 6.0}, fps=FPS)

    outputs = {}
    for path, stage in ((ik_path, "ik"), (sm_path, "smooth")):
        art = Artifact(path)
        assert art.attrs["stage"] == stage and art.fps == FPS and art.attrs["frames"] == frames
        assert {k: art.attrs[k] for k in meta} == meta
        assert np.allclose(art.read("camera/K"), K) and art.units("joints") == "m"
        j = art.read("joints")
        fk, glob = forward_kinematics_np(
            art.read("root_pos"), art.read("root_quat"), art.read("local_quat"),
            art.read("bone_lengths"),
        )  # fmt: skip
        assert j.shape == (frames, 24, 3)
        assert np.abs(fk - j).max() < 1e-4  # float32 storage
        assert np.abs(np.abs((glob * art.read("global_quat")).sum(-1)) - 1).max() < 1e-5
        outputs[stage] = art
    assert outputs["ik"].read("bone_lengths").mean() == pytest.approx(
        skeleton.TEMPLATE_BONE_LENGTHS.mean(), rel=1e-5
    )
    sm = outputs["smooth"]
    assert sm.units("root/yaw_delta") == "rad"
    yaw = torch.as_tensor(np.cumsum(sm.read("root/yaw_delta")))
    recomposed = quat_mul(quat_from_yaw(yaw), torch.as_tensor(sm.read("root/xy_quat"))).numpy()
    assert np.abs(np.abs((recomposed * sm.read("root_quat")).sum(-1)) - 1).max() < 1e-5
    # Smoothing lowers the jitter: mean squared acceleration of the joints.
    acc_ik = _mean_sq_accel(outputs["ik"].read("joints"))
    acc_sm = _mean_sq_accel(sm.read("joints"))
    assert acc_sm < 0.2 * acc_ik
    # ... and brings the motion closer to the truth.
    err_ik = np.linalg.norm(outputs["ik"].read("joints") - joints, axis=-1).mean()
    err_sm = np.linalg.norm(sm.read("joints") - joints, axis=-1).mean()
    assert err_sm < err_ik


def test_stage_scripts_run_with_snakemake_object(tmp_path):
    meta = {"dataset": "synth", "subject": "s2", "sequence": "run", "action": "running",
            "split": "train", "chunk": "c01"}  # fmt: skip
    kp_path = tmp_path / "keypoints.h5"
    _write_keypoints(kp_path, np.random.default_rng(10), 60, {**meta, "chunk": "c00"})
    scripts = Path(__file__).resolve().parents[1] / "scripts"
    previous = kp_path
    for stage, section in (("ik", {"mean_bone_length_m": 0.22}), ("smooth", {"cutoff_hz": 5.0})):
        out = tmp_path / f"{stage}.h5"
        smk = SimpleNamespace(
            rule=stage, input=[str(previous)], output=[str(out)], log=[str(tmp_path / "x.log")],
            threads=1, params=SimpleNamespace(options={**meta, stage: section, "fps": FPS}),
        )  # fmt: skip
        runpy.run_path(str(scripts / f"{stage}.py"), init_globals={"snakemake": smk})
        art = Artifact(out)
        assert art.attrs["stage"] == stage and art.attrs["chunk"] == "c01"  # rule's metadata
        assert art.config.items() >= section.items()
        previous = out
    assert Artifact(tmp_path / "ik.h5").read("bone_lengths").mean() == pytest.approx(0.22)
