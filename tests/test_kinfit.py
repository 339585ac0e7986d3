"""The kinematic fit (physmotion/fitting/kinfit.py; paper 3.3 without physics): recovery of a motion
drawn from the spline and shape family, the L-BFGS loop's bookkeeping (counts, best iterate,
divergence), the stage artifact, and bad detections (all low-confidence, partly NaN)."""

from __future__ import annotations

import logging

import h5py
import numpy as np
import pytest
import torch
import yaml
from conftest import REPO

from physmotion.body import skeleton
from physmotion.body.contacts import contact_points
from physmotion.body.kinematics import forward_kinematics, forward_kinematics_np, rest_offsets
from physmotion.body.rotations import quat_exp, quat_mul
from physmotion.body.shape import ShapeSpace
from physmotion.errors import InputError
from physmotion.fitting import (
    ground_prior,
    inputs,
    kinematic_loss,
    kinematic_settings,
    motion_model,
    starting_point,
)
from physmotion.fitting import kinfit as kf
from physmotion.fitting.losses import project_points
from physmotion.fitting.pose_prior import PRIOR_JOINTS, PosePrior
from physmotion.fitting.splines import HermiteSpline, root_rotation
from physmotion.io.artifacts import Artifact, write_artifact

F64 = torch.float64
FPS = 50.0
# Camera 4.5 m in front of the subject (who faces -y), 1 m up, looking along +y.
K = np.array([[1000.0, 0.0, 499.5], [0.0, 1000.0, 499.5], [0.0, 0.0, 1.0]])
R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
CAM_CENTRE = np.array([0.0, -4.5, 1.0])
T_VEC = -R @ CAM_CENTRE

_LOG_QUIET = logging.getLogger("test_kinfit")
PRIORS_OFF = {"w_beta": 0.0, "w_gmm": 0.0, "w_pacc": 0.0, "w_thetaacc": 0.0, "w_ground": 0.0}


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One torch thread, as in the workflow's jobs (small ops are slower on more threads)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _shape_space() -> ShapeSpace:
    """A small symmetric shape space: size + one proportion direction (legs vs arms)."""
    mean = skeleton.TEMPLATE_BONE_LENGTHS.copy()
    direction = np.zeros(skeleton.NUM_BONES)
    for j in (4, 5, 7, 8):  # knees, ankles: leg bones
        direction[j - 1] = 1.0
    for j in (18, 19, 20, 21):  # elbows, wrists: arm bones
        direction[j - 1] = -1.0
    direction /= np.linalg.norm(direction)
    return ShapeSpace(
        mean=mean,
        basis=np.stack([np.ones(skeleton.NUM_BONES), direction]),
        prior_std=np.array([0.06, 0.2]),
    )


def _base_motion(n: int, seed: int = 0) -> inputs.InitialMotion:
    """A smooth walking-like motion: the root moves sideways, turns a little, joints sway."""
    rng = np.random.default_rng(seed)
    time = np.arange(n) / FPS
    root = np.stack([0.4 * time - 0.2, 0.05 * np.sin(2 * time), 0.95 + 0.01 * np.sin(6 * time)], 1)
    yaw = 0.3 * np.sin(0.8 * time)
    xy = quat_exp(torch.as_tensor(np.stack([0.05 * np.sin(3 * time), 0.0 * time], 1)).to(F64))
    xy = torch.cat([xy[:, :1], xy[:, 1:3], torch.zeros(n, 1, dtype=F64)], 1)
    xy = xy / xy.norm(dim=-1, keepdim=True)
    amp = rng.uniform(0.05, 0.4, size=(1, 23, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, 23, 3))
    aa = amp * np.sin(2.0 * time[:, None, None] + phase)
    local = quat_exp(torch.as_tensor(aa, dtype=F64))
    return inputs.InitialMotion(
        root_pos=torch.as_tensor(root, dtype=F64),
        yaw=torch.as_tensor(yaw, dtype=F64),
        xy_quat=xy,
        local_quat=local,
        bone_lengths=torch.as_tensor(skeleton.TEMPLATE_BONE_LENGTHS, dtype=F64),
    )


def _ground_truth(base: inputs.InitialMotion, ss: ShapeSpace, beta: np.ndarray, seed: int = 1):
    """Joints of ``base`` changed by random spline offsets and shape ``beta`` (the fit's family)."""
    rng = np.random.default_rng(seed)
    n = base.n_frames
    model = motion_model.KinematicModel(
        base, ss, torch.as_tensor(beta, dtype=F64), 1.0, knot_every=8
    )
    with torch.no_grad():
        for spline, sigma in (
            (model.root_offset, 0.05),
            (model.yaw_offset, 0.1),
            (model.xy_offset, 0.05),
            (model.joint_offset, 0.1),
        ):
            spline.knot_values.copy_(
                torch.as_tensor(rng.normal(0, sigma, spline.knot_values.shape))
            )
            spline.tangents.copy_(torch.as_tensor(rng.normal(0, sigma / 8, spline.tangents.shape)))
        motion = model()
    assert motion.joints.shape == (n, 24, 3)
    return motion


def _detections(joints: torch.Tensor, confidence: float = 1.0) -> inputs.Detections:
    """Noise-free detections of ``joints``: the exact projection and camera-frame 3D at scale 1."""
    kp2d = project_points(joints, K, R, T_VEC)
    rel = (joints - joints[:, :1]) @ torch.as_tensor(R).T
    conf = torch.full(joints.shape[:2], confidence, dtype=F64)
    return inputs.Detections(
        kp2d, rel, conf, *(torch.as_tensor(a, dtype=F64) for a in (K, R, T_VEC))
    )


def test_noise_free_detections_are_recovered_with_the_priors_off():
    """Ground truth from the spline + shape family; the fit starts from the base motion and the
    mean body, and recovers the joints, the shape and the scale.

    The pose, shape and smoothness priors are off. The scale prior stays on: 2D keypoints and
    3D keypoints up to scale cannot tell a body from one ``k`` times larger, ``k`` times
    further away, with ``s`` times ``k`` (the monocular ambiguity), and ``(s - 1)^2`` (zero at
    the ground truth, which has ``s = 1``) picks the solution. ``w_3d`` is raised from the
    default to speed up convergence; with exact data every weighting has the same minimum.
    """
    ss = _shape_space()
    base = _base_motion(33)
    beta_true = np.array([0.05, -0.15])
    gt = _ground_truth(base, ss, beta_true)
    det = _detections(gt.joints)
    cfg = {
        "iterations": 500,
        "beta_init": "zero",
        "beta_prior_center": "mean",
        "progress": False,
        "tolerance_change": 1e-14,
        "tolerance_grad": 1e-12,
        "weights": {**PRIORS_OFF, "w_3d": 5.0, "w_scale": 1000.0},
    }
    res = kf.fit_kinematics(base, det, ss, None, FPS, cfg)
    err = np.linalg.norm(res.motion["joints"] - gt.joints.numpy(), axis=-1)
    start, _ = forward_kinematics(
        base.root_pos,
        root_rotation(base.yaw, base.xy_quat),
        base.local_quat,
        rest_offsets(ss.bone_lengths(torch.zeros(2, dtype=F64))),
    )
    err0 = np.linalg.norm(start.numpy() - gt.joints.numpy(), axis=-1)
    assert err0.mean() > 0.05  # the start is 5 cm or more off
    assert err.mean() < 1.5e-3, err.mean()
    assert np.percentile(err, 99) < 5e-3 and err.max() < 1e-2, (np.percentile(err, 99), err.max())
    np.testing.assert_allclose(res.beta, beta_true, atol=2e-3)
    assert abs(res.scale - 1.0) < 1e-3
    # Bookkeeping: history lengths, counts, the best iterate kept.
    opt = res.optim
    assert 0 < opt.iterations <= 500 and opt.evaluations >= opt.iterations
    assert all(len(v) == opt.iterations + 1 for v in opt.history.values())
    total = np.asarray(opt.history["total"])
    assert np.all(np.diff(total) <= 1e-12)
    assert opt.best_iteration == int(np.argmin(total))


def test_zero_offsets_reproduce_the_initial_motion():
    ss = _shape_space()
    base = _base_motion(30)
    model = motion_model.KinematicModel(base, ss, torch.zeros(2, dtype=F64), 1.0)
    with torch.no_grad():
        m = model()
    np.testing.assert_allclose(m.root_pos.numpy(), base.root_pos.numpy(), atol=1e-12)
    np.testing.assert_allclose(m.local_quat.numpy(), base.local_quat.numpy(), atol=1e-12)
    q = root_rotation(base.yaw, base.xy_quat).numpy()
    assert np.abs(np.abs((m.root_quat.numpy() * q).sum(-1)) - 1).max() < 1e-12


def test_rescaling_about_the_camera_keeps_the_projection():
    ss = _shape_space()
    base = _base_motion(20)
    q = root_rotation(base.yaw, base.xy_quat)
    Rt, tt = torch.as_tensor(R), torch.as_tensor(T_VEC)
    bones = ss.bone_lengths(torch.zeros(2, dtype=F64))
    j0, _ = forward_kinematics(base.root_pos, q, base.local_quat, rest_offsets(bones))
    root = starting_point.rescale_about_camera(base.root_pos, 0.9, Rt, tt)
    j1, _ = forward_kinematics(root, q, base.local_quat, rest_offsets(0.9 * bones))
    uv0, uv1 = project_points(j0, K, R, T_VEC), project_points(j1, K, R, T_VEC)
    assert (uv0 - uv1).abs().max() < 1e-9


def test_the_initial_body_comes_from_the_3d_detections():
    ss = _shape_space()
    base = _base_motion(30)
    beta_true = np.array([-0.04, 0.1])
    gt = _ground_truth(base, ss, beta_true)
    det = _detections(gt.joints)
    lengths = starting_point.detection_bone_lengths(det, 0.3)
    np.testing.assert_allclose(lengths, ss.bone_lengths(torch.as_tensor(beta_true)), rtol=1e-9)
    np.testing.assert_allclose(
        starting_point.initial_beta(ss, lengths).numpy(), beta_true, atol=1e-9
    )
    clipped = starting_point.initial_beta(ss, lengths * 2.0, max_std=3.0).numpy()
    assert clipped[0] == pytest.approx(0.18)  # 3 prior std of the size direction


# --- the stage artifact and bad detections -------------------------------------------------


def _write_inputs(tmp_path, n: int = 40, kp_mutate=None):
    """smooth.h5, keypoints.h5, shape_space.h5, pose_prior.h5 of a synthetic chunk."""
    ss = _shape_space()
    base = _base_motion(n)
    gt = _ground_truth(base, ss, np.array([0.02, 0.05]))
    det = _detections(gt.joints, confidence=0.9)
    rng = np.random.default_rng(3)
    kp2d = det.keypoints2d.numpy() + rng.normal(0, 2.0, (n, 24, 2))
    kp3d = det.keypoints3d.numpy() + rng.normal(0, 0.01, (n, 24, 3))
    kp3d[:, 0] = 0.0
    conf = det.confidence.numpy()
    if kp_mutate is not None:
        kp2d, kp3d, conf = kp_mutate(kp2d, kp3d, conf)
    camera = {
        "camera/K": (K, "px"),
        "camera/R": (R, "1"),
        "camera/t": (T_VEC, "m"),
        "camera/image_size": (np.array([1000, 1000]), "px"),
    }
    meta = {"dataset": "syn", "subject": "s1", "sequence": "q1", "chunk": "c00", "split": "val"}
    root_quat = root_rotation(base.yaw, base.xy_quat).numpy()
    joints, glob = forward_kinematics_np(
        base.root_pos.numpy(), root_quat, base.local_quat.numpy(), base.bone_lengths.numpy()
    )
    yaw = base.yaw.numpy()
    motion = {
        "joints": (joints, "m"),
        "root_pos": (base.root_pos.numpy(), "m"),
        "root_quat": (root_quat, "1"),
        "local_quat": (base.local_quat.numpy(), "1"),
        "global_quat": (glob, "1"),
        "bone_lengths": (base.bone_lengths.numpy(), "m"),
        "root/yaw_delta": (np.concatenate([yaw[:1], np.diff(yaw)]), "rad"),
        "root/xy_quat": (base.xy_quat.numpy(), "1"),
    }
    paths = {name: tmp_path / f"{name}.h5" for name in ("smooth", "keypoints", "ss", "prior")}
    write_artifact(
        paths["smooth"],
        "smooth",
        FPS,
        {**motion, **camera},
        attrs=meta,
        float64=["root/yaw_delta", "root_pos", "local_quat", "root/xy_quat"],
    )
    write_artifact(
        paths["keypoints"],
        "keypoints",
        FPS,
        {
            "keypoints2d": (kp2d, "px"),
            "keypoints3d": (kp3d, "m"),
            "confidence": (conf, "1"),
            **camera,
        },
        attrs=meta,
    )
    ss.save(paths["ss"])
    d = 3 * len(PRIOR_JOINTS)
    PosePrior(
        means=np.zeros((2, d)),
        covariances=np.stack([np.eye(d) * 0.2, np.eye(d) * 0.5]),
        weights=np.array([0.5, 0.5]),
    ).save(paths["prior"])
    return paths, gt


def _run(paths, tmp_path, **cfg):
    # The synthetic motion is not placed on a floor: the ground prior is off.
    cfg.setdefault("weights", {"w_ground": 0.0})
    out = tmp_path / "kinfit.h5"
    res = kf.make_kinfit_artifact(
        paths["smooth"],
        paths["keypoints"],
        paths["ss"],
        paths["prior"],
        out,
        {"iterations": 40, "progress": False, **cfg},
    )
    return out, res


def test_stage_writes_the_motion_splines_and_loss_history(tmp_path):
    paths, gt = _write_inputs(tmp_path)
    out, res = _run(paths, tmp_path)
    art = Artifact(out)
    assert art.attrs["stage"] == "kinfit"
    assert art.attrs["iterations"] == res.optim.iterations > 0
    assert art.attrs["evaluations"] == res.optim.evaluations >= res.optim.iterations
    for name in ("joints", "root_pos", "root_quat", "local_quat", "global_quat", "bone_lengths"):
        assert np.isfinite(art.read(name)).all(), name
    assert art.read("joints").shape == (40, 24, 3)
    assert art.read("shape/beta").shape == (2,)
    assert art.read("scale").shape == ()
    n_knots = len(art.read("spline/knots"))
    assert art.read("spline/joints/knot_values").shape == (n_knots, 23, 3)
    assert art.read("spline/root_pos/tangents").shape == (n_knots, 3)
    for term in (*kinematic_loss.TERMS, "total"):
        hist = art.read(f"loss/{term}")
        assert hist.shape == (res.optim.iterations + 1,), term
    total = art.read("loss/total")
    assert total[-1] < total[0]
    # Joints are the forward kinematics of the stored motion; the root is yaw * tilt.
    joints, _ = forward_kinematics_np(
        art.read("root_pos"),
        art.read("root_quat"),
        art.read("local_quat"),
        art.read("bone_lengths"),
    )
    assert np.abs(joints - art.read("joints")).max() < 1e-5
    yaw = np.cumsum(art.read("root/yaw_delta"))
    q = root_rotation(torch.as_tensor(yaw), torch.as_tensor(art.read("root/xy_quat"))).numpy()
    assert np.abs(np.abs((q * art.read("root_quat")).sum(-1)) - 1).max() < 1e-6
    # Metadata and camera copied; the fit moved towards the ground truth.
    assert art.attrs["subject"] == "s1" and "camera/K" in art
    before = np.linalg.norm(Artifact(paths["smooth"]).read("joints") - gt.joints.numpy(), axis=-1)
    after = np.linalg.norm(art.read("joints") - gt.joints.numpy(), axis=-1)
    assert after.mean() < before.mean()


@pytest.mark.parametrize("center", ["detections", "mean"])
def test_stage_stores_the_shape_prior_centre_it_used(tmp_path, center):
    """``shape/beta_prior_center``: the detected body (the synthetic subject's beta, 0.02 and
    0.05, up to the 1 cm keypoint noise) or the mean body (0), in float64."""
    paths, _ = _write_inputs(tmp_path)
    out, res = _run(paths, tmp_path, iterations=2, beta_prior_center=center)
    with h5py.File(out) as f:
        stored = f["shape/beta_prior_center"]
        assert stored.dtype == np.float64 and stored.attrs["units"].startswith("1")
        stored = stored[()]
    if center == "mean":
        assert (stored == 0.0).all()
    else:
        np.testing.assert_allclose(stored, [0.02, 0.05], atol=0.02)
        np.testing.assert_array_equal(stored, res.info["beta_init"])  # the fit's start body
    np.testing.assert_array_equal(stored, res.beta_prior_center)


def test_all_low_confidence_detections_are_a_clear_error_and_write_nothing(tmp_path):
    def low(kp2d, kp3d, conf):
        return kp2d, kp3d, np.full_like(conf, 0.1)

    paths, _ = _write_inputs(tmp_path, kp_mutate=low)
    with pytest.raises(InputError, match=r"no keypoint has confidence >= 0\.3"):
        _run(paths, tmp_path)
    assert not (tmp_path / "kinfit.h5").exists()
    assert not list(tmp_path.glob("*.tmp*"))


@pytest.mark.parametrize("weights", [{"w_ground": 0.0}, {}], ids=["no_ground", "default_ground"])
def test_partly_nan_detections_give_a_finite_fit(tmp_path, weights):
    """Also with the default gated ground prior, whose gate reads the same holed 2D."""

    def holes(kp2d, kp3d, conf):
        kp2d, kp3d, conf = kp2d.copy(), kp3d.copy(), conf.copy()
        kp2d[::3, :10] = np.nan  # a third of the frames lose 10 keypoints in 2D
        kp3d[5:20, 4:] = np.nan  # 15 frames lose all but 4 keypoints in 3D
        conf[30:] = np.nan  # the last frames have no usable confidence at all
        conf[:, 23] = 0.0
        return kp2d, kp3d, conf

    paths, _ = _write_inputs(tmp_path, kp_mutate=holes)
    out, res = _run(paths, tmp_path, weights=weights)
    with h5py.File(out) as f:
        for name, ds in f.items():
            if isinstance(ds, h5py.Dataset) and ds.dtype.kind == "f":
                assert np.isfinite(ds[()]).all(), name
        assert np.isfinite(f["loss/total"][()]).all()
        if not weights:  # the gate found still feet off the floor: the prior was at work
            assert f["loss/ground"][0] > 0
    assert res.optim.history["total"][-1] < res.optim.history["total"][0]


# --- configuration ---------------------------------------------------------------------------


def test_config_errors_name_the_key():
    with pytest.raises(InputError, match=r"kinfit\.iterationz"):
        kf.resolve_config({"iterationz": 3})
    with pytest.raises(InputError, match=r"kinfit\.weights\.w_foo"):
        kf.resolve_config({"weights": {"w_foo": 1.0}})
    with pytest.raises(InputError, match=r"kinfit\.base"):
        kf.resolve_config({"base": "values"})
    with pytest.raises(InputError, match=r"kinfit\.ground_points"):
        kf.resolve_config({"ground_points": "flat"})
    assert kf.resolve_config({"ground_points": "foot_flat"})["ground_points"] == "foot_flat"
    cfg = kf.resolve_config({"weights": {"w_pacc": 0.5}})
    assert cfg["weights"]["w_pacc"] == 0.5 and cfg["weights"]["w_2d"] == 1e-3


def test_config_yaml_and_schema_cover_every_kinfit_key():
    config = yaml.safe_load((REPO / "config.yaml").read_text())["kinfit"]
    schema = yaml.safe_load((REPO / "workflow/schemas/config.schema.yaml").read_text())
    props = schema["properties"]["kinfit"]["properties"]
    assert set(config) == set(kf.DEFAULT_CONFIG) == set(props)
    assert (
        set(config["weights"])
        == set(kinematic_settings.KINFIT_WEIGHT_KEYS)
        == set(props["weights"]["properties"])
    )
    # valid as shipped, and the library's defaults are config.yaml's values
    assert kf.resolve_config(config) == kf.resolve_config({})


def test_model_parameters_are_the_papers_variables():
    base = _base_motion(50)
    model = motion_model.KinematicModel(base, _shape_space(), torch.zeros(2, dtype=F64), 1.0)
    names = dict(model.named_parameters())
    assert set(names) == {
        "beta",
        "scale",
        *(
            f"{s}.{p}"
            for s in ("root_offset", "yaw_offset", "xy_offset", "joint_offset")
            for p in ("knot_values", "tangents")
        ),
    }
    assert isinstance(model.joint_offset, HermiteSpline)
    assert model.joint_offset.knot_values.shape == (8, 23, 3)  # knots 0, 8, ..., 48, 49
    assert all(p.dtype == F64 for p in model.parameters())
    # q_t = q_base_t * exp(offset_t): a knot offset changes the rotation as composed.
    with torch.no_grad():
        model.joint_offset.knot_values[1, 3] = torch.tensor([0.1, 0.0, 0.0])
        m = model()
    expected = quat_mul(base.local_quat[8, 3], quat_exp(torch.tensor([0.1, 0.0, 0.0], dtype=F64)))
    np.testing.assert_allclose(m.local_quat[8, 3].numpy(), expected.numpy(), atol=1e-12)


def test_the_loss_computes_the_keypoint_weights_once_and_matches_the_raw_losses(monkeypatch):
    """KinfitLoss caches ``keypoint_weights`` of its (constant) detections: the 2D and 3D terms
    equal the losses' raw-input path bit for bit (NaN, zero and low confidences included), the
    weights are computed on the first evaluation only, and ``dataclasses.replace`` with other
    detections starts a fresh cache."""
    import dataclasses

    from physmotion.fitting import losses

    ss = _shape_space()
    base = _base_motion(10, 2)
    gt = _ground_truth(base, ss, np.array([0.03, -0.04]), seed=3)
    det = _detections(gt.joints, confidence=0.8)
    rng = np.random.default_rng(5)
    det.keypoints2d = det.keypoints2d + torch.as_tensor(rng.normal(0, 5.0, det.keypoints2d.shape))
    det.keypoints2d[2, 4] = float("nan")
    det.keypoints3d[3, 7, 1] = float("inf")
    det.confidence[1, :3] = 0.1  # below min_confidence
    det.confidence[5, 9] = float("nan")
    det.confidence[6, 10] = 0.0
    loss = kinematic_loss.KinematicLoss(
        det, kf.DEFAULT_CONFIG["weights"], FPS, ss, min_confidence=0.3
    )
    model = motion_model.KinematicModel(base, ss, torch.tensor([0.01, 0.0], dtype=F64), 1.03)
    calls = []
    real = kinematic_loss.keypoint_weights

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(kinematic_loss, "keypoint_weights", counting)
    for _ in range(3):
        motion = model()
        terms = loss.terms(motion, model.scale, model.beta)
    monkeypatch.undo()
    assert len(calls) == 2  # 2D and 3D, once
    raw2 = losses.reprojection_loss(
        motion.joints, det.keypoints2d, det.confidence, det.K, det.R, det.t,
        sigma_px=loss.sigma_px, min_confidence=0.3,
    )  # fmt: skip
    raw3 = losses.root_relative_3d_loss(
        motion.joints, det.keypoints3d, det.confidence, det.R, model.scale, 0.3
    )
    assert torch.equal(terms["2d"], raw2) and torch.equal(terms["3d"], raw3)
    g_cached = torch.autograd.grad(
        terms["2d"] + terms["3d"], model.joint_offset.knot_values, retain_graph=True
    )
    g_raw = torch.autograd.grad(raw2 + raw3, model.joint_offset.knot_values)
    assert torch.equal(g_cached[0], g_raw[0])
    assert torch.isfinite(terms["2d"]) and float(terms["2d"].detach()) > 0
    other = dataclasses.replace(loss, det=_detections(gt.joints, confidence=0.8))
    with torch.no_grad():
        motion = model()
        plain = other.terms(motion, model.scale, model.beta)["2d"]
    assert float(plain) < float(terms["2d"].detach())


def test_the_ground_gate_marks_still_feet_loaded():
    """A foot whose 2D ankle and ball keypoints stand still is loaded; a moving one is not;
    with the lower-foot rule a still foot held high is not either."""
    t, fps = 40, 50.0
    k2 = np.zeros((t, 24, 2))
    k2[:, :, 1] = np.linspace(0.0, 400.0, 24)  # the person 400 px high in the image
    k2[:, [8, 11], 0] = np.arange(t)[:, None] * 8.0  # right foot: 8 px/frame = 1 height/s
    conf = np.ones((t, 24))
    eye = np.eye(3)
    det = inputs.Detections.from_arrays(
        keypoints2d=k2, keypoints3d=np.zeros((t, 24, 3)), confidence=conf, K=eye, R=eye,
        t=np.zeros(3),
    )  # fmt: skip
    cfg = {"ground_gate_speed": 0.3, "ground_gate_span_s": 0.06, "ground_gate_lower_m": 0.0}
    joints = torch.zeros(t, 24, 3, dtype=torch.float64)
    loaded = ground_prior.loaded_feet(det, joints, fps, cfg, 0.3).numpy()
    assert loaded[:, 0].all() and not loaded[:, 1].any()
    conf[:, [7, 10]] = 0.0  # the left foot's keypoints unknown: not loaded
    det_low = inputs.Detections.from_arrays(
        keypoints2d=k2, keypoints3d=np.zeros((t, 24, 3)), confidence=conf, K=eye, R=eye,
        t=np.zeros(3),
    )  # fmt: skip
    assert not ground_prior.loaded_feet(det_low, joints, fps, cfg, 0.3).numpy().any()
    k2[:, [8, 11], 0] = 0.0  # both feet still now; the right foot 20 cm up in the base motion
    det_still = inputs.Detections.from_arrays(
        keypoints2d=k2, keypoints3d=np.zeros((t, 24, 3)), confidence=np.ones((t, 24)), K=eye,
        R=eye, t=np.zeros(3),
    )  # fmt: skip
    joints[:, [8, 11], 2] = 0.2
    both = ground_prior.loaded_feet(det_still, joints, fps, cfg, 0.3).numpy()
    assert both.all()
    lower = ground_prior.loaded_feet(
        det_still, joints, fps, {**cfg, "ground_gate_lower_m": 0.05}, 0.3
    )
    assert lower.numpy()[:, 0].all() and not lower.numpy()[:, 1].any()


def _standing_on_the_floor(ss: ShapeSpace, n: int = 30):
    """A body with flat feet on the floor in every frame (rest pose, moving root), its joints,
    and noise-free detections whose 3D is 10 % short."""
    moving = _base_motion(n)
    identity = torch.zeros(n, 23, 4, dtype=F64)
    identity[..., 0] = 1.0
    flat_xy = torch.zeros(n, 4, dtype=F64)
    flat_xy[:, 0] = 1.0
    bones = ss.bone_lengths(torch.tensor([0.03, 0.1], dtype=F64))
    q = root_rotation(moving.yaw, flat_xy)
    joints, glob = forward_kinematics(moving.root_pos, q, identity, rest_offsets(bones))
    lift = contact_points(joints, glob, bones)[..., 2].amin(dim=1)  # (T,): feet on the floor
    root = moving.root_pos - torch.stack([0.0 * lift, 0.0 * lift, lift], 1)
    gt = inputs.InitialMotion(root, moving.yaw, flat_xy, identity, bones)
    gt_joints, _ = forward_kinematics(root, q, identity, rest_offsets(bones))
    det = _detections(gt_joints)
    det = inputs.Detections(
        det.keypoints2d, 0.9 * det.keypoints3d, det.confidence, det.K, det.R, det.t
    )
    return gt, gt_joints, det


def test_depth_init_best_keeps_the_start_whose_fit_ends_lower():
    ss = _shape_space()
    gt, _, det = _standing_on_the_floor(ss)
    base = {"base": "smooth", "ground_points": "foot_flat", "progress": False, "iterations": 5}
    final = {}
    for depth_init in ("input", "ground", "best"):
        res = kf.fit_kinematics(gt, det, ss, None, FPS, {**base, "depth_init": depth_init})
        final[depth_init] = res.optim.history["total"][res.optim.best_iteration]
    assert final["best"] == min(final["input"], final["ground"])
    assert final["ground"] < final["input"]  # the floor agrees with the true size here


def test_depth_init_ground_undoes_a_short_detected_body():
    """A standing body with flat feet on the floor; its 3D detections are 10 % short (as a
    detector's can be), so the start, moved about the camera for the detected body, is 10 %
    small and near with the feet in the air. ``depth_init: ground`` scales it back (same 2D)
    until the feet meet the floor: the start's joints are the ground truth's again."""
    ss = _shape_space()
    gt, gt_joints, det = _standing_on_the_floor(ss)
    cfg = kinematic_settings.resolve_config(
        {"base": "smooth", "ground_points": "foot_flat", "progress": False}
    )
    starts = {}
    for depth_init in ("input", "ground"):
        setup = starting_point.prepare_fit(
            gt, det, ss, None, FPS, {**cfg, "depth_init": depth_init}, _LOG_QUIET, "t"
        )
        with torch.no_grad():
            starts[depth_init] = setup.model().joints
    err = {k: (v - gt_joints).norm(dim=-1).mean().item() for k, v in starts.items()}
    assert err["input"] > 0.3  # 10 % of 4.5 m
    assert err["ground"] < 0.01, err
