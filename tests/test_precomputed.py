"""Backend ``precomputed``: detections files (HDF5, NPZ, JSON lines) -> keypoints.h5.

Every expected value here is written out by hand (keypoint positions, layout recipes,
interpolated frames, camera shifts), or comes from the simulator's own camera placement; none
is the code's own earlier output.
"""

from __future__ import annotations

import importlib.util
import json

import h5py
import numpy as np
import pytest
import torch
from conftest import REPO, RESOURCES, bundled_skeleton_options, default_config

from physmotion.body import skeleton
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact, write_artifact
from physmotion.keypoints.detections_file import read_detections
from physmotion.keypoints.layouts import get_layout
from physmotion.keypoints.precomputed import (
    SequenceClock,
    check_span,
    make_precomputed_keypoints_artifact,
    precomputed_keypoints,
)

J = skeleton.JOINT_NAMES.index
K = np.array([[1000.0, 0.0, 499.5], [0.0, 1000.0, 499.5], [0.0, 0.0, 1.0]])
# world z up; the camera at (0, -4, 1.5) looking along +y
R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
T = np.array([0.0, 1.5, 4.0])


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _fake_ingest(path, source_frames, source_fps, start=0, stop=None, **attrs):
    """The attributes of an ingest artifact that the backend reads (no motion)."""
    with h5py.File(path, "w") as f:
        f.attrs.update(
            {
                "stage": "ingest",
                "fps": 50.0,
                "source_frames": source_frames,
                "source_fps": source_fps,
                "source_file": "mocap/take.bvh",
                "chunk_start": start,
                "chunk_stop": stop,
                **attrs,
            }
        )
    return path


def _project(points):
    """Pinhole pixels of world points (..., 3) through K, R, T."""
    cam = points @ R.T + T
    uv = cam @ K.T
    return uv[..., :2] / uv[..., 2:]


def _rest_body(frames: int) -> np.ndarray:
    """(T, 24, 3) our rest skeleton (T-pose facing -y: towards the camera) stepping along x."""
    offsets = skeleton.rest_offsets(skeleton.TEMPLATE_BONE_LENGTHS)
    rest = np.zeros((24, 3))
    for j in range(1, 24):
        rest[j] = rest[skeleton.PARENTS[j]] + offsets[j]
    rest[:, 2] += 0.95
    return rest[None] + np.linspace(0, 0.3, frames)[:, None, None] * np.array([1.0, 0, 0])


# --- readers -------------------------------------------------------------------------------

# COCO-17 in Pose2Sim's spelling, in a shuffled order with one marker no layout knows.
FILE_NAMES = ["RHip", "LHip", "Nose", "LEye", "REye", "LEar", "REar", "LShoulder", "RShoulder",
              "LElbow", "RElbow", "LWrist", "RWrist", "Marker1", "LKnee", "RKnee", "LAnkle",
              "RAnkle"]  # fmt: skip


def _hand_made():
    """3 rows (frames 0, 1, 3 of 4) of 18 file keypoints: keypoint i of row r at pixel
    (100 + 10 i + r, 200 + 5 i), 3D (i / 100, r / 10, 2), confidence 0.5 + i / 100."""
    i = np.arange(18)
    k2 = np.stack([np.stack([100 + 10 * i + r, 200 + 5 * i], -1) for r in range(3)]).astype(float)
    k3 = np.stack(
        [np.stack([i / 100, np.full(18, r / 10), np.full(18, 2.0)], -1) for r in range(3)]
    )
    conf = np.tile(0.5 + i / 100, (3, 1))
    k2[1, 2] = np.nan  # the nose missing in row 1
    conf[2, 14] = np.nan  # LKnee's confidence unknown in row 2
    return k2, k3, conf


def _write_h5(path, k2, k3, conf, **extra):
    with h5py.File(path, "w") as f:
        f["keypoints2d"], f["keypoints3d"], f["confidence"] = k2, k3, conf
        f["frame_index"] = np.array([0, 1, 3])
        f["camera/K"], f["camera/R"], f["camera/t"] = K, R, T
        f["camera/image_size"] = np.array([1000, 1000])
        f.attrs["fps"] = 25.0
        f.attrs["frames"] = 4
        f.attrs["keypoint_names"] = FILE_NAMES
        f.attrs.update(extra)


def _write_npz(path, k2, k3, conf):
    np.savez(path, keypoints2d=k2, keypoints3d=k3, confidence=conf, frame_index=[0, 1, 3],
             K=K, R=R, t=T, image_size=[1000, 1000], fps=25.0, frames=4,
             keypoint_names=np.array(FILE_NAMES))  # fmt: skip


def _write_jsonl(path, k2, k3, conf):
    def nulls(a):
        return [[None if np.isnan(v) else v for v in p] for p in a.tolist()]

    header = {"fps": 25, "frames": 4, "keypoint_names": FILE_NAMES, "K": K.tolist(),
              "R": R.tolist(), "t": T.tolist(), "image_size": [1000, 1000]}  # fmt: skip
    lines = [json.dumps(header)]
    for row, frame in enumerate([0, 1, 3]):
        c = [None if np.isnan(v) else v for v in conf[row]]
        lines.append(json.dumps({"frame": frame, "keypoints2d": nulls(k2[row]),
                                 "keypoints3d": nulls(k3[row]), "confidence": c}))  # fmt: skip
    lines.insert(3, json.dumps({"frame": 2, "keypoints2d": None}))  # nobody in frame 2
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(("suffix", "write"), [(".h5", _write_h5), (".npz", _write_npz),
                                               (".jsonl", _write_jsonl)])  # fmt: skip
def test_the_three_readers_give_the_same_detections(tmp_path, suffix, write):
    k2, k3, conf = _hand_made()
    path = tmp_path / f"det{suffix}"
    write(path, k2, k3, conf)
    det = read_detections(path)
    coco = get_layout("coco17")
    assert det.layout.name == "coco17"  # guessed from the names
    assert (det.fps, det.frames) == (25.0, 4)
    np.testing.assert_array_equal(det.frame_index, [0, 1, 3])
    np.testing.assert_array_equal(det.K, K)
    np.testing.assert_array_equal(det.R, R)
    np.testing.assert_array_equal(det.t, T)
    assert det.image_size == (1000, 1000)
    # layout keypoint -> file column, by hand: COCO order nose, left_eye, ... right_ankle
    column = {"nose": 2, "left_eye": 3, "right_eye": 4, "left_ear": 5, "right_ear": 6,
              "left_shoulder": 7, "right_shoulder": 8, "left_elbow": 9, "right_elbow": 10,
              "left_wrist": 11, "right_wrist": 12, "left_hip": 1, "right_hip": 0,
              "left_knee": 14, "right_knee": 15, "left_ankle": 16, "right_ankle": 17}  # fmt: skip
    for name, col in column.items():
        k = coco.index(name)
        np.testing.assert_array_equal(det.keypoints2d[:, k], k2[:, col], err_msg=name)
        np.testing.assert_array_equal(det.keypoints3d[:, k], k3[:, col], err_msg=name)
    # confidence: as given; 0 where the 2D is missing or the confidence is NaN
    assert det.confidence[0, coco.index("left_knee")] == pytest.approx(0.64)
    assert det.confidence[1, coco.index("nose")] == 0.0
    assert det.confidence[2, coco.index("left_knee")] == 0.0
    assert det.confidence[2, coco.index("right_knee")] == pytest.approx(0.65)
    k2_full, _, conf_full = det.full()
    assert np.isnan(k2_full[2]).all() and (conf_full[2] == 0).all()  # frame 2 has no row


def test_an_explicit_layout_reads_columns_in_its_order(tmp_path):
    k2 = np.arange(2 * 17 * 2, dtype=float).reshape(2, 17, 2) + 300
    path = tmp_path / "d.npz"
    np.savez(path, keypoints2d=k2, K=K, R=R, t=T, fps=50.0, layout="coco17")
    det = read_detections(path)
    np.testing.assert_array_equal(det.keypoints2d, k2)
    np.testing.assert_array_equal(det.confidence, np.ones((2, 17)))  # default: 1 where finite
    assert det.keypoints3d is None and det.frames == 2


# --- layouts -------------------------------------------------------------------------------


def _layout_file(tmp_path, layout: str):
    """2 frames of the layout's keypoints: keypoint k at (100 + 10 k + f, 300 + 7 k)."""
    n = get_layout(layout).num_keypoints
    k = np.arange(n)
    k2 = np.stack([np.stack([100 + 10 * k + f, 300 + 7.0 * k], -1) for f in range(2)])
    path = tmp_path / f"{layout}.npz"
    np.savez(path, keypoints2d=k2, confidence=np.full((2, n), 0.8), K=K, R=R, t=T, fps=50.0,
             layout=layout)  # fmt: skip
    return path, k2


def _lerp(a, b, f):
    return a + f * (b - a)


# canonical joint -> (its value from the layout's keypoints, direct or derived), by hand from
# docs/video.md "From 33 landmarks to our 24 joints" and docs/retargeting.md "Human3.6M"
EXPECTED = {
    "physmotion24": {j: (lambda kp, j=j: kp[:, j]) for j in range(24)},
    "coco17": {
        J("left_knee"): lambda kp: kp[:, 13],
        J("right_wrist"): lambda kp: kp[:, 10],
        J("head"): lambda kp: 0.5 * (kp[:, 3] + kp[:, 4]),  # mid-ear
    },
    "halpe26": {
        J("left_ankle"): lambda kp: kp[:, 15],
        J("head"): lambda kp: 0.5 * (kp[:, 3] + kp[:, 4]),
        # heel -> mean of the toes, 0.7 of the way
        J("left_foot"): lambda kp: _lerp(kp[:, 24], 0.5 * (kp[:, 20] + kp[:, 22]), 0.7),
        J("right_foot"): lambda kp: _lerp(kp[:, 25], 0.5 * (kp[:, 21] + kp[:, 23]), 0.7),
    },
    "h36m17": {
        J("right_knee"): lambda kp: kp[:, 2],
        J("left_hip"): lambda kp: _lerp(kp[:, 0], kp[:, 4], 0.6),  # root -> H36M hip
        J("pelvis"): lambda kp: _lerp(kp[:, 0], kp[:, 7], 0.5),  # root -> spine
        J("spine1"): lambda kp: kp[:, 7],
        J("neck"): lambda kp: kp[:, 8],  # thorax
        J("head"): lambda kp: kp[:, 9],  # Neck/Nose: at the nose, as our head (not the top)
        J("spine3"): lambda kp: _lerp(kp[:, 7], kp[:, 8], 0.7),
    },
}
DIRECT = {  # the joints above that are one keypoint (confidence as given, not halved)
    "coco17": (J("left_knee"), J("right_wrist")),
    "halpe26": (J("left_ankle"),),
    "h36m17": (J("right_knee"), J("spine1"), J("neck"), J("head")),
}
MISSING = {
    "physmotion24": [],
    "coco17": ["left_foot", "right_foot", "left_hand", "right_hand"],
    "halpe26": ["left_hand", "right_hand"],
    "h36m17": ["left_foot", "right_foot", "left_hand", "right_hand"],
}


@pytest.mark.parametrize("layout", sorted(EXPECTED))
def test_each_layout_maps_to_our_joints(tmp_path, layout):
    path, kp = _layout_file(tmp_path, layout)
    out = precomputed_keypoints(read_detections(path), 50.0, 0, 2)
    k2, conf = out["keypoints2d"], out["confidence"]
    for joint, value in EXPECTED[layout].items():
        np.testing.assert_allclose(k2[:, joint], value(kp), atol=1e-9, err_msg=str(joint))
        direct = layout == "physmotion24" or joint in DIRECT[layout]
        np.testing.assert_allclose(conf[:, joint], 0.8 if direct else 0.4, err_msg=str(joint))
    for name in MISSING[layout]:
        assert np.isnan(k2[:, J(name)]).all() and (conf[:, J(name)] == 0).all(), name
    assert (conf[:, [J(n) for n in MISSING[layout]]] == 0).all()
    # a 2D-only file: no 3D for the fits, a complete one for the IK's start
    assert np.isnan(out["keypoints3d"]).all()
    assert np.isfinite(out["keypoints3d_init"]).all()


def test_missing_joints_are_placed_for_the_ik_with_zero_rotation_to_the_parent():
    """The hand continues the forearm; the foot keeps its rest angle to the shank."""
    from physmotion.keypoints.precomputed import initial_keypoints3d

    body = _rest_body(3)
    body[:, J("left_wrist")] = body[:, J("left_elbow")] + [0.0, 0.0, -0.25]  # forearm down
    body[:, J("left_hand")] = np.nan
    body[:, J("left_foot")] = np.nan
    cam = (body - body[:, :1]) @ R.T  # camera axes, pelvis-relative
    out = initial_keypoints3d(_project(body), cam, K) @ R  # back to world axes
    length = skeleton.TEMPLATE_BONE_LENGTHS
    hand = out[:, J("left_hand")] - out[:, J("left_wrist")]
    np.testing.assert_allclose(hand, np.tile([0.0, 0.0, -length[J("left_hand") - 1]], (3, 1)),
                               atol=1e-9)  # fmt: skip
    foot = out[:, J("left_foot")] - out[:, J("left_ankle")]
    rest = length[J("left_foot") - 1] * skeleton.REST_DIRECTIONS[J("left_foot") - 1]
    np.testing.assert_allclose(foot, np.tile(rest, (3, 1)), atol=1e-9)


# --- frames: NaN, missing rows, other rates, wrong lengths ---------------------------------


def test_nan_and_missing_frames_get_zero_confidence(tmp_path):
    body = _rest_body(5)
    k2, k3 = _project(body), (body - body[:, :1]) @ R.T
    k2[1] = np.nan  # frame 1: NaN everywhere; frame 3: no row at all
    keep = [0, 1, 2, 4]
    path = tmp_path / "d.npz"
    np.savez(path, keypoints2d=k2[keep], keypoints3d=k3[keep], frame_index=keep, frames=5,
             K=K, R=R, t=T, fps=50.0, layout="physmotion24")  # fmt: skip
    out = precomputed_keypoints(read_detections(path), 50.0, 0, 5)
    conf = out["confidence"]
    assert (conf[[1, 3]] == 0).all() and (conf[[0, 2, 4]] == 1).all()
    assert np.isnan(out["keypoints2d"][[1, 3]]).all()
    assert np.isnan(out["keypoints3d"][3]).all()
    # the IK's start: the missing frames interpolated linearly in time (the body moves along x)
    init = out["keypoints3d_init"]
    np.testing.assert_allclose(init[3], 0.5 * (k3[2] + k3[4]), atol=1e-12)
    np.testing.assert_allclose(init[1], k3[1], atol=1e-12)  # frame 1's 3D was there


def test_detections_at_another_rate_are_resampled_to_the_working_grid(tmp_path):
    """25 fps over 1.28 s onto 50 fps: values linear in time are reproduced exactly."""
    t = np.arange(33) / 25.0
    k2 = np.zeros((33, 24, 2))
    k2[..., 0] = 100 + 40 * t[:, None]
    k2[..., 1] = 500 - 10 * t[:, None]
    path = tmp_path / "d.npz"
    np.savez(path, keypoints2d=k2, K=K, R=R, t=T, fps=25.0, layout="physmotion24")
    det = read_detections(path)
    check_span(det, SequenceClock(65, 50.0, "mocap"))
    out = precomputed_keypoints(det, 50.0, 10, 65)
    tk = np.arange(10, 65) / 50.0
    np.testing.assert_allclose(out["keypoints2d"][..., 0], np.tile(100 + 40 * tk, (24, 1)).T)
    np.testing.assert_allclose(out["keypoints2d"][..., 1], np.tile(500 - 10 * tk, (24, 1)).T)


@pytest.mark.parametrize(
    ("frames", "fps", "ok"),
    [
        (65, 50.0, True),  # 1.28 s against the mocap's 31 frames at 24 fps = 1.292 s
        (64, 50.0, True),  # 1.26 s: within one 24 fps frame
        (32, 24.0, True),  # the mocap's own clock (resampled)
        (62, 50.0, False),  # 1.22 s: two 24 fps frames short
        (65, 30.0, False),  # the wrong rate: 2.13 s
        (65, 60.0, False),  # 1.07 s
    ],
)
def test_a_wrong_rate_or_length_is_an_error_naming_the_file(tmp_path, frames, fps, ok):
    ingest = _fake_ingest(tmp_path / "ingest.h5", source_frames=32, source_fps=24.0, stop=65)
    body = _rest_body(frames)
    path = tmp_path / "walk_det.npz"
    np.savez(path, keypoints2d=_project(body), keypoints3d=(body - body[:, :1]) @ R.T, K=K, R=R,
             t=T, fps=fps, layout="physmotion24")  # fmt: skip
    out = tmp_path / "keypoints.h5"
    run = lambda: make_precomputed_keypoints_artifact(  # noqa: E731
        path, out, 50.0, ingest_path=ingest, metadata={"subject": "s1", "sequence": "walk"}
    )
    if ok:
        run()
        assert Artifact(out).read("keypoints2d").shape == (65, 24, 2)
        return
    with pytest.raises(InputError) as err:
        run()
    msg = str(err.value)
    assert str(path) in msg and "s1/walk" in msg and "mocap/take.bvh" in msg
    assert f"{frames} frames at {fps:g} fps" in msg and "32 frames at 24 fps" in msg
    assert "`fps`" in msg  # what to check
    assert not out.exists()


# --- camera ----------------------------------------------------------------------------------


def test_h36m_cameras_follow_the_ground_truths_ground_shift(tmp_path):
    """Human3.6M files give the camera in Human3.6M's frame; the ingest lifted the ground truth
    by ground_shift_m, so the same point must project to the same pixel in both frames."""
    ingest = _fake_ingest(tmp_path / "ingest.h5", 65, 50.0, stop=65, source_format="h36m",
                          ground_shift_m=0.1)  # fmt: skip
    body = _rest_body(65)
    path = tmp_path / "d.npz"
    np.savez(path, keypoints2d=_project(body), K=K, R=R, t=T, fps=50.0, layout="physmotion24")
    make_precomputed_keypoints_artifact(path, tmp_path / "kp.h5", 50.0, ingest_path=ingest)
    art = Artifact(tmp_path / "kp.h5")
    t_ours = art.read("camera/t")
    np.testing.assert_allclose(t_ours, [0.0, 1.6, 4.0])  # t - 0.1 R e_z, R e_z = (0, -1, 0)
    x_h36m = np.array([0.3, 0.2, 1.0])
    x_ours = x_h36m + np.array([0, 0, 0.1])
    np.testing.assert_allclose(R @ x_ours + t_ours, R @ x_h36m + T)
    assert art.attrs["camera_source"] == "file" and art.attrs["has_keypoints3d"] == 0


@pytest.fixture(scope="module")
def simulated_chunk(tmp_path_factory):
    """The bundled 16_35 (65 frames) ingested and filmed by the simulator (hmr noise)."""
    from physmotion.datasets.ingest import write_ingest_chunk
    from physmotion.keypoints.simulated_stage import make_keypoints_artifact

    tmp = tmp_path_factory.mktemp("sim")
    cfg = default_config()
    meta = {"dataset": "cmu", "subject": "s16", "sequence": "16_35", "chunk": "c00",
            "action": "running", "split": "train"}  # fmt: skip
    write_ingest_chunk(tmp / "ingest.h5", RESOURCES / "daz_retarget_24fps/16_35.bvh.gz",
                       {**bundled_skeleton_options()["daz"], "name": "daz"}, cfg["ingest"],
                       50.0, 0.0, 0, 65, 50, meta)  # fmt: skip
    make_keypoints_artifact(tmp / "ingest.h5", tmp / "keypoints.h5", cfg["keypoints"], 50.0, meta)
    return tmp


def _converter():
    spec = importlib.util.spec_from_file_location(
        "convert_keypoints", REPO / "scripts" / "convert_keypoints.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_without_extrinsics_the_camera_is_estimated_from_the_floor(simulated_chunk, tmp_path):
    det = tmp_path / "det.npz"
    args = [str(simulated_chunk / "keypoints.h5"), "--format", "npz", "-o", str(det)]
    assert _converter().main([*args, "--no-extrinsics"]) == 0
    out = make_precomputed_keypoints_artifact(
        det, tmp_path / "kp.h5", 50.0, ingest_path=simulated_chunk / "ingest.h5"
    )
    camera = out["camera"]
    # the simulator's camera stands 1.5 m above the floor (config keypoints.camera.height_m)
    assert camera.center[2] == pytest.approx(1.5, abs=0.15)
    assert Artifact(tmp_path / "kp.h5").attrs["camera_source"] == "estimated"
    # a 2D-only file cannot estimate the floor: it needs R, t
    assert _converter().main([*args, "--no-extrinsics", "--no-3d"]) == 0
    with pytest.raises(InputError, match="2D-only file needs the camera's R and t"):
        make_precomputed_keypoints_artifact(
            det, tmp_path / "kp2.h5", 50.0, ingest_path=simulated_chunk / "ingest.h5"
        )


def test_whole_body_flips_are_repaired_and_recorded(simulated_chunk, tmp_path):
    """Exact detections of the ground truth (the simulator's noise-free projection and 3D) with
    the left/right labels swapped on two stretches come out with the true labels, and the
    stretches are recorded in ``flips/repaired``; with the repair off they stay swapped."""
    sim = Artifact(simulated_chunk / "keypoints.h5")
    clean2d, clean3d = sim.read("noise/clean2d"), sim.read("noise/clean3d")
    n = clean2d.shape[0]
    flipped = np.zeros(n, dtype=bool)
    flipped[12:27] = True
    flipped[40:48] = True
    mirror = np.array(skeleton.MIRROR)
    k2, k3 = clean2d.copy(), clean3d.copy()
    k2[flipped], k3[flipped] = clean2d[flipped][:, mirror], clean3d[flipped][:, mirror]
    conf = np.full((n, 24), 0.9)
    conf[:, 3] = 0.5  # a per-keypoint confidence, to see it follow its keypoint (spine1: no pair)
    conf[:, skeleton.JOINT_NAMES.index("left_wrist")] = 0.6
    conf[flipped] = conf[flipped][:, mirror]
    camera = {f"camera/{k}": (sim.read(f"camera/{k}"), "") for k in ("K", "R", "t", "image_size")}
    original = tmp_path / "flipped.h5"
    write_artifact(original, "keypoints", 50.0, {"keypoints2d": (k2, "px"),
                   "keypoints3d": (k3, "m"), "confidence": (conf, "1"), **camera})  # fmt: skip
    det = tmp_path / "det.npz"
    assert _converter().main([str(original), "--format", "npz", "-o", str(det)]) == 0
    ingest = simulated_chunk / "ingest.h5"
    out = make_precomputed_keypoints_artifact(det, tmp_path / "kp.h5", 50.0, ingest_path=ingest)
    art = Artifact(tmp_path / "kp.h5")
    np.testing.assert_array_equal(art.read("flips/repaired"), flipped)
    np.testing.assert_allclose(out["keypoints2d"], clean2d, atol=1e-3)
    np.testing.assert_allclose(out["keypoints3d"], clean3d, atol=1e-5)
    left_wrist = skeleton.JOINT_NAMES.index("left_wrist")
    np.testing.assert_allclose(out["confidence"][:, left_wrist], 0.6, atol=1e-6)
    kept = make_precomputed_keypoints_artifact(
        det, tmp_path / "kept.h5", 50.0, ingest_path=ingest, repair_flips=False
    )
    np.testing.assert_allclose(kept["keypoints2d"], k2, atol=1e-3)
    assert not Artifact(tmp_path / "kept.h5").read("flips/repaired").any()


# --- round trip ------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["h5", "npz", "jsonl"])
def test_converted_keypoints_read_back_equal(tmp_path, fmt):
    """Our keypoints.h5 -> convert_keypoints.py -> backend precomputed -> the same arrays."""
    rng = np.random.default_rng(7)
    n = 30
    k2 = rng.uniform(0, 1000, (n, 24, 2))
    k3 = rng.normal(0, 0.3, (n, 24, 3))
    k3[:, 0] = 0.0  # pelvis-relative, as every keypoints artifact is
    conf = rng.uniform(0, 1, (n, 24))
    conf[:5, 3] = 0.0
    camera = {"camera/K": (K, "px"), "camera/R": (R, "1"), "camera/t": (T, "m"),
              "camera/image_size": (np.array([1000, 1000]), "px")}  # fmt: skip
    original = tmp_path / "keypoints.h5"
    write_artifact(original, "keypoints", 50.0, {"keypoints2d": (k2, "px"),
                   "keypoints3d": (k3, "m"), "confidence": (conf, "1"), **camera})  # fmt: skip
    det = tmp_path / f"det.{fmt}"
    assert _converter().main([str(original), "--format", fmt, "-o", str(det)]) == 0
    ingest = _fake_ingest(tmp_path / "ingest.h5", n, 50.0, stop=n)
    back = tmp_path / "back.h5"
    # random keypoints jump every frame: the flip repair would relabel some (tested below)
    make_precomputed_keypoints_artifact(det, back, 50.0, ingest_path=ingest, repair_flips=False)
    a, b = Artifact(original), Artifact(back)
    for name in ("keypoints2d", "keypoints3d", "confidence", "camera/K", "camera/R", "camera/t",
                 "camera/image_size"):  # fmt: skip
        np.testing.assert_array_equal(b.read(name), a.read(name), err_msg=name)
    np.testing.assert_array_equal(b.read("keypoints2d"), k2.astype(np.float32))  # not re-fitted


# --- bad files -------------------------------------------------------------------------------


def _npz(tmp_path, **over):
    fields = {"keypoints2d": np.full((3, 17, 2), 300.0), "K": K, "R": R, "t": T, "fps": 50.0,
              "layout": "coco17", "image_size": [1000, 1000]}  # fmt: skip
    fields.update(over)
    path = tmp_path / "bad.npz"
    np.savez(path, **{k: v for k, v in fields.items() if v is not None})
    return path


@pytest.mark.parametrize(
    ("over", "match"),
    [
        ({"keypoints2d": np.full((3, 17, 2), 0.5)}, "look normalised; give pixels"),
        ({"R": np.eye(3) * 2}, "not a rotation matrix"),
        ({"R": None}, "both camera R and t"),
        ({"K": None}, "no camera intrinsics `K`"),
        ({"layout": "openpose25"}, "unknown keypoint layout 'openpose25'"),
        ({"layout": "halpe26"}, "layout halpe26 has 26 keypoints, the file 17"),
        ({"fps": None}, "no `fps`"),
        ({"frames": 2}, "beyond `frames` = 2"),
    ],
)
def test_bad_files_are_input_errors_naming_the_file(tmp_path, over, match):
    path = _npz(tmp_path, **over)
    with pytest.raises(InputError, match=match) as err:
        read_detections(path)
    assert str(path) in str(err.value)


def test_jsonl_problems_name_the_line(tmp_path):
    path = tmp_path / "d.jsonl"
    path.write_text(json.dumps({"frame": 0, "keypoints2d": [[1, 2]]}) + "\n")
    with pytest.raises(InputError, match="line 1: the first line must be the header"):
        read_detections(path)
    header = json.dumps({"fps": 50, "layout": "coco17", "K": K.tolist()})
    path.write_text(header + "\n" + json.dumps({"keypoints2d": [[1, 2, 3]] * 17}) + "\n")
    with pytest.raises(InputError, match=r"line 2: `keypoints2d` must be a list of \[x, y\]"):
        read_detections(path)
    with pytest.raises(InputError, match=r"unknown detections format '\.csv'"):
        read_detections(tmp_path / "d.csv")


# --- the fits on a layout without feet -------------------------------------------------------

# COCO-17 in Pose2Sim's spelling, made from our joints; the ears either side of the head
COCO_FROM_OURS = {"Nose": "head", "LEye": "head", "REye": "head", "LShoulder": "left_shoulder",
                  "RShoulder": "right_shoulder", "LElbow": "left_elbow", "RElbow": "right_elbow",
                  "LWrist": "left_wrist", "RWrist": "right_wrist", "LHip": "left_hip",
                  "RHip": "right_hip", "LKnee": "left_knee", "RKnee": "right_knee",
                  "LAnkle": "left_ankle", "RAnkle": "right_ankle"}  # fmt: skip


def _as_coco(x: np.ndarray) -> np.ndarray:
    side = 0.25 * (x[:, J("left_shoulder")] - x[:, J("right_shoulder")])
    cols = [x[:, J(ours)] for ours in COCO_FROM_OURS.values()]
    return np.stack([*cols, x[:, J("head")] + side, x[:, J("head")] - side], axis=1)


def test_kinfit_and_physfit_run_on_coco17_detections(simulated_chunk, tmp_path):
    """COCO-17 has no feet (balls of the feet) and no hands: they are missing, confidence 0,
    placed for the IK only; the fits then run and stay finite and close to the ground truth."""
    from physmotion.body.ik import make_ik_artifact
    from physmotion.body.shape import ShapeSpace
    from physmotion.evaluation.estimation import evaluate_chunk
    from physmotion.fitting.kinfit import make_kinfit_artifact
    from physmotion.fitting.physfit import make_physfit_artifact
    from physmotion.fitting.pose_prior import PRIOR_JOINTS, PosePrior
    from physmotion.fitting.smoothing import make_smooth_artifact

    src = Artifact(simulated_chunk / "keypoints.h5")
    conf = src.read("confidence")
    path = tmp_path / "coco.npz"
    fields = {
        "keypoints2d": _as_coco(src.read("keypoints2d")),
        "keypoints3d": _as_coco(src.read("keypoints3d")),
        "confidence": _as_coco(conf[..., None])[..., 0],
        "keypoint_names": [*COCO_FROM_OURS, "LEar", "REar"],
        **{k: src.read(f"camera/{k}") for k in ("K", "R", "t")},
        "fps": 50.0,
    }
    np.savez(path, **fields)
    p = {s: tmp_path / f"{s}.h5" for s in ("keypoints", "ik", "smooth", "kinfit", "physfit")}
    make_precomputed_keypoints_artifact(
        path, p["keypoints"], 50.0, ingest_path=simulated_chunk / "ingest.h5"
    )
    kp = Artifact(p["keypoints"])
    assert kp.attrs["layout"] == "coco17"
    feet = [J(n) for n in ("left_foot", "right_foot", "left_hand", "right_hand")]
    assert (kp.read("confidence")[:, feet] == 0).all()
    assert np.isnan(kp.read("keypoints3d")[:, feet]).all()
    ss, prior = tmp_path / "ss.h5", tmp_path / "prior.h5"
    # priors as the workflow fits them on train subjects: here the take's own (train) body
    body = Artifact(simulated_chunk / "ingest.h5").read("bone_lengths")
    ShapeSpace(mean=body, basis=np.ones((1, 23)), prior_std=np.array([0.06])).save(ss)
    d = 3 * len(PRIOR_JOINTS)
    PosePrior(means=np.zeros((1, d)), covariances=np.eye(d)[None] * 0.3,
              weights=np.ones(1)).save(prior)  # fmt: skip
    make_ik_artifact(p["keypoints"], p["ik"], {})
    make_smooth_artifact(p["ik"], p["smooth"], {})
    kinfit = {"iterations": 15, "progress": False}
    make_kinfit_artifact(p["smooth"], p["keypoints"], ss, prior, p["kinfit"], kinfit)
    physfit = {"iterations": 8, "force_warmup_iterations": 4, "progress": False}
    make_physfit_artifact(p["kinfit"], p["keypoints"], ss, prior, p["physfit"], physfit, kinfit)
    for stage in ("ik", "kinfit", "physfit"):
        assert np.isfinite(Artifact(p[stage]).read("joints")).all(), stage
    table = evaluate_chunk(
        simulated_chunk / "ingest.h5", {s: str(p[s]) for s in ("ik", "kinfit", "physfit")}
    )
    mpjpe = table[table["fps"] == 50].set_index("stage")["mpjpe_mm"]
    # the simulated hmr detections' own IK is about 80 mm off on average (docs/keypoints.md),
    # up to about 120 mm on one short take such as this running one; the fits stay near it
    assert mpjpe["ik"] < 150, mpjpe
    assert mpjpe["kinfit"] < 1.1 * mpjpe["ik"] and mpjpe["physfit"] < 1.1 * mpjpe["ik"], mpjpe


def test_a_video_dataset_checks_against_the_video_and_takes_its_image_size(tmp_path):
    """No ground truth: the clock is the video's (100 frames at 60 fps, 1088 x 1920)."""
    video = REPO / "resources" / "video" / "pose2sim_demo_singleperson_cam03.mp4"
    body = _rest_body(100)
    path = tmp_path / "cam03.npz"
    np.savez(path, keypoints2d=_project(body), keypoints3d=(body - body[:, :1]) @ R.T, K=K, R=R,
             t=T, fps=60.0, layout="physmotion24")  # fmt: skip
    # frames 0..82 at 50 fps cover the video's 1.65 s
    make_precomputed_keypoints_artifact(path, tmp_path / "kp.h5", 50.0, video_path=video,
                                        start=0, stop=83)  # fmt: skip
    art = Artifact(tmp_path / "kp.h5")
    np.testing.assert_array_equal(art.read("camera/image_size"), [1088, 1920])
    assert art.read("keypoints2d").shape == (83, 24, 2)
    np.savez(path, keypoints2d=_project(body), K=K, R=R, t=T, fps=50.0, layout="physmotion24")
    with pytest.raises(InputError, match=r"the video .*cam03\.mp4\) spans 100 frames at 60 fps"):
        make_precomputed_keypoints_artifact(path, tmp_path / "kp2.h5", 50.0, video_path=video,
                                            start=0, stop=83)  # fmt: skip


def test_h36m_takes_find_their_files_by_the_datasets_pattern(tmp_path):
    from h36m_fixtures import h36m_positions, write_npz

    from physmotion.datasets.h36m import NPZ_FILE, discover_sheet

    walk = h36m_positions("walk")
    write_npz(tmp_path / NPZ_FILE, {"S9": {"Walking": walk[:120], "Walking 1": walk[:130]}})
    dataset = {"backend": "precomputed", "subjects": ["S9"], "actions": ["Walking"],
               "detections": "{subject}/det/{take}.{camera}.h5"}  # fmt: skip
    (tmp_path / "S9" / "det").mkdir(parents=True)
    (tmp_path / "S9" / "det" / "Walking 1.54138969.h5").touch()
    with pytest.raises(InputError, match=r"no detections file for S9 'Walking' .*Walking\.5413"):
        discover_sheet(dataset, tmp_path)
    (tmp_path / "S9" / "det" / "Walking.54138969.h5").touch()
    sheet = discover_sheet(dataset, tmp_path).set_index("sequence")
    assert sheet.loc["Walking_1", "detections_path"] == str(
        tmp_path / "S9" / "det" / "Walking 1.54138969.h5"
    )
