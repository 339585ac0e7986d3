"""Human3.6M as a dataset (format h36m) on fixtures in the real file formats: the generated
sample sheet and chunks, the ingested ground truth, the published cameras, and the errors."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import default_config
from h36m_fixtures import OTHER_TAKES, PROTOCOL_TAKES, h36m_positions, write_cdf, write_npz

from physmotion.body import contacts, skeleton
from physmotion.cameras.h36m import h36m_camera
from physmotion.datasets.h36m import (
    CDF_DIR,
    NPZ_FILE,
    discover_sheet,
    parse_take,
    read_positions,
    source_options,
    synthesis_splits,
)
from physmotion.datasets.ingest import ingest_sequence, write_ingest_chunk
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact
from physmotion.keypoints.simulated_stage import make_keypoints_artifact
from physmotion.workflow.dag import build_chunk_table

REPO = Path(__file__).resolve().parents[1]
CAMERAS = REPO / "resources" / "h36m" / "cameras.json"
META = {"dataset": "h36m", "subject": "S9", "sequence": "Walking_1", "action": "Walking"}
META |= {"split": "val", "chunk": "c00"}


@pytest.fixture(scope="module")
def walk():
    return h36m_positions("walk")  # (369, 32, 3) m


@pytest.fixture(scope="module")
def npz_root(tmp_path_factory, walk):
    """Every take of S9 and S11 (the real names), 60 frames each; S9 'Walking 1' 2500 frames."""
    root = tmp_path_factory.mktemp("h36m_npz")
    data = {}
    for subject, takes in PROTOCOL_TAKES.items():
        data[subject] = {t: walk[i : i + 60] for i, t in enumerate(takes + OTHER_TAKES[subject])}
    data["S9"]["Walking 1"] = np.concatenate([walk, walk[::-1]] * 4)[:2500]
    data["S1"] = {"Walking": walk[:60]}
    write_npz(root / NPZ_FILE, data)
    return root


@pytest.fixture(scope="module")
def cdf_root(tmp_path_factory, walk):
    """The original release's layout, with its own spellings (TakingPhoto, WalkingDog) and
    S11's Directions take (left out by default)."""
    root = tmp_path_factory.mktemp("h36m_cdf")
    takes = {
        "S9": ["Walking 1", "Walking", "TakingPhoto 1", "TakingPhoto", "WalkingDog 1", "WalkDog"],
        "S11": ["Walking 1", "Walking", "Directions 1", "Directions", "Eating"],
    }
    for subject, names in takes.items():
        for i, take in enumerate(names):
            write_cdf(root / subject / CDF_DIR / f"{take}.cdf", walk[10 * i : 10 * i + 120])
    return root


def _config(root, **dataset):
    config = default_config()
    config["datasets"] = {"h36m": {"format": "h36m", **dataset}}
    config["h36m_root"] = None if root is None else str(root)
    return config


def test_take_names_and_the_synthesis_split():
    assert parse_take("Photo 1") == ("TakingPhoto", 1)
    assert parse_take("WalkingDog") == ("WalkDog", None)
    assert parse_take("Discussion 2") == ("Discussion", 2)
    # S9 Discussion: takes 1 and 2; S11 Greeting: 'Greeting 2' and 'Greeting'
    assert synthesis_splits(["Discussion 1", "Discussion 2"]) == {
        "Discussion 1": "val",
        "Discussion 2": "train",
    }
    assert synthesis_splits(["Greeting", "Greeting 2"]) == {
        "Greeting 2": "val",
        "Greeting": "train",
    }


def test_sheet_from_the_npz_archive_lists_the_protocol_takes_and_chunks(npz_root):
    chunks = build_chunk_table(_config(npz_root)).reset_index(drop=True)
    seqs = chunks.drop_duplicates(["subject", "sequence"])
    assert set(seqs["subject"]) == {"S9", "S11"}  # S1 is not in the protocol
    assert len(seqs) == 20 + 19  # S11's Directions is not in the archive
    assert set(seqs["action"]) == {
        "Directions", "Discussion", "Greeting", "Posing", "Purchases", "TakingPhoto", "Waiting",
        "Walking", "WalkDog", "WalkTogether",
    }  # fmt: skip
    s9 = seqs[seqs["subject"] == "S9"].set_index("sequence")
    s11 = seqs[seqs["subject"] == "S11"].set_index("sequence")
    assert {"TakingPhoto", "TakingPhoto_1", "WalkDog_1", "Discussion_2"} <= set(s9.index)
    assert "Eating" not in s9.index and "Smoking_2" not in s11.index
    assert s9.loc["TakingPhoto_1", "skeleton_options"]["take"] == "S9/Photo 1"
    assert s9.loc["TakingPhoto_1", "path"] == str(npz_root / NPZ_FILE)
    assert (seqs["split"] == "val").all()  # the paper's test subjects
    assert s9.loc["Walking_1", "synth_split"] == "val"
    assert s9.loc["Walking", "synth_split"] == "train"
    assert s11.loc["Greeting_2", "synth_split"] == "val"
    assert s11.loc["Greeting", "synth_split"] == "train"
    assert s11.loc["Directions_1", "synth_split"] == "val"
    assert (seqs["camera"] == "54138969").all()
    walking = chunks[(chunks["subject"] == "S9") & (chunks["sequence"] == "Walking_1")]
    assert walking[["chunk", "start", "stop"]].values.tolist() == [
        ["c00", 0, 1250],
        ["c01", 1250, 2500],
    ]
    assert (chunks[chunks["sequence"] != "Walking_1"]["sequence_frames"] == 60).all()


def test_sheet_from_the_cdf_files(cdf_root):
    config = _config(cdf_root, actions=["Walking", "TakingPhoto", "WalkDog"], subjects=["S9"])
    chunks = build_chunk_table(config)
    assert sorted(chunks["sequence"]) == [
        "TakingPhoto", "TakingPhoto_1", "WalkDog", "WalkDog_1", "Walking", "Walking_1",
    ]  # fmt: skip
    row = chunks.set_index("sequence").loc["WalkDog_1"]
    assert row["path"] == str(cdf_root / "S9" / CDF_DIR / "WalkingDog 1.cdf")
    assert row["sequence_frames"] == 120 and row["skeleton_options"]["take"] == ""
    s11 = discover_sheet({"actions": ["Directions"], "subjects": ["S11"]}, cdf_root)
    assert s11["sequence"].tolist() == ["Directions_1"]  # S11/Directions left out by default
    s11 = discover_sheet({"actions": ["Directions"], "subjects": ["S11"], "exclude": []}, cdf_root)
    assert s11["sequence"].tolist() == ["Directions", "Directions_1"]


def test_ground_truth_is_z_up_with_the_feet_on_the_ground(cdf_root, npz_root, tmp_path):
    path = cdf_root / "S9" / CDF_DIR / "Walking 1.cdf"
    seq = ingest_sequence(path, source_options(), None, 50.0)
    joints = seq["joints"]
    assert joints.shape == (120, 24, 3)
    assert seq["retarget_error_mm"] < 15.0
    J = skeleton.JOINT_NAMES.index
    assert (joints[:, J("head"), 2] > joints[:, J("pelvis"), 2] + 0.4).all()  # z up
    assert (joints[:, J("pelvis"), 2] > joints[:, J("left_ankle"), 2] + 0.6).all()
    points = contacts.contact_points(
        torch.as_tensor(joints),
        torch.as_tensor(seq["global_quat"]),
        torch.as_tensor(seq["bone_lengths"]),
    ).numpy()
    lowest = points[..., 2].min(axis=1)  # per frame
    assert abs(np.median(lowest)) < 0.02  # the feet are on the ground, z = 0
    assert 0.0 < np.median(joints[:, [J("left_foot"), J("right_foot")], 2]) < 0.08
    # the archive's copy of the same take (metres, float32) gives the same ground truth
    walk = read_positions(path)
    write_npz(tmp_path / NPZ_FILE, {"S9": {"Walking 1": walk}})
    same = ingest_sequence(tmp_path / NPZ_FILE, source_options("S9/Walking 1"), None, 50.0)
    np.testing.assert_allclose(same["joints"], joints, atol=1e-4)


def _by_hand(point_mm, subject="S9", camera="54138969"):
    """The published numbers, projected by hand (Human3.6M's model, VideoPose3D's form)."""
    doc = json.loads(CAMERAS.read_text())
    intr, ext = doc["intrinsics"][camera], doc["extrinsics"][subject][camera]
    w, x, y, z = ext["orientation"]
    r_c2w = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    cam = r_c2w.T @ (np.asarray(point_mm) - np.asarray(ext["translation"]))
    u, v = cam[0] / cam[2], cam[1] / cam[2]
    k1, k2, k3 = intr["radial_distortion"]
    p1, p2 = intr["tangential_distortion"]
    r2 = u * u + v * v
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    tan = p1 * u + p2 * v
    ud, vd = u * (radial + tan) + p1 * r2, v * (radial + tan) + p2 * r2
    (fx, fy), (cx, cy) = intr["focal_length"], intr["center"]
    return np.array([fx * ud + cx, fy * vd + cy]), np.array([fx * u + cx, fy * v + cy])


def test_projection_with_the_published_s9_camera(walk):
    head_mm = walk[0, 15] * 1000.0  # the head top, frame 0
    foot_mm = walk[0, 4] * 1000.0
    cam = h36m_camera(CAMERAS, "S9", "54138969")
    for point in (head_mm, foot_mm):
        distorted, pinhole = _by_hand(point)
        np.testing.assert_allclose(cam.distort(point / 1000.0), distorted, atol=1e-3)
        x_cam = cam.R @ (point / 1000.0) + cam.t
        np.testing.assert_allclose((cam.K @ x_cam)[:2] / x_cam[2], pinhole, atol=1e-3)
        np.testing.assert_allclose(cam.undistort(distorted), pinhole, atol=1e-3)
        assert 0 < distorted[0] < 1000 and 0 < distorted[1] < 1002  # in the image
    head, foot = _by_hand(head_mm)[0], _by_hand(foot_mm)[0]
    assert head[1] < foot[1] - 200  # upright: the head well above the feet
    assert cam.image_size == (1000, 1002)
    # in our frame (the ingest's ground shift) the same point gives the same pixel
    shifted = h36m_camera(CAMERAS, "S9", "54138969", ground_shift_m=0.3)
    np.testing.assert_allclose(
        shifted.distort(head_mm / 1000.0 + [0.0, 0.0, 0.3]), _by_hand(head_mm)[0], atol=1e-3
    )


def _ingest_chunk(cdf_root, out):
    src = cdf_root / "S9" / CDF_DIR / "Walking 1.cdf"
    write_ingest_chunk(out, src, source_options(), None, 50.0, 0.0, 0, 120, 50, META)
    return Artifact(out)


def test_simulated_detections_come_through_the_real_camera(cdf_root, tmp_path):
    art = _ingest_chunk(cdf_root, tmp_path / "ingest.h5")
    assert art.attrs["source_format"] == "h36m"
    shift = float(art.attrs["ground_shift_m"])
    camera = {"calibration": str(CAMERAS), "name": "S9/54138969"}  # as the workflow passes it
    det = make_keypoints_artifact(art.path, tmp_path / "keypoints.h5", {"camera": camera})
    real = h36m_camera(CAMERAS, "S9", "54138969", shift)
    np.testing.assert_allclose(det["camera/K"], real.K)
    np.testing.assert_allclose(det["camera/t"], real.t)
    assert Artifact(tmp_path / "keypoints.h5").config["camera"] == camera
    # the clean 2D keypoints are the real camera's pinhole pixels of the ground truth, whose
    # world frame is Human3.6M's (mm -> m) lifted by the ground shift
    pelvis_h36m_mm = (art.read("joints")[0, 0] - [0.0, 0.0, shift]) * 1000.0
    np.testing.assert_allclose(det["clean2d"][0, 0], _by_hand(pelvis_h36m_mm)[1], atol=1e-3)
    assert (det["confidence"] > 0).mean() > 0.9


def test_missing_or_malformed_files_are_named_with_the_fix(npz_root, cdf_root, tmp_path, walk):
    with pytest.raises(InputError, match=r"h36m_root=/path/to/h36m.*data_3d_h36m\.npz"):
        build_chunk_table(_config(None))
    with pytest.raises(InputError, match=rf"no Human3\.6M files in {tmp_path}.*{NPZ_FILE}"):
        discover_sheet({}, tmp_path)
    # a missing subject: the archive, and the CDF folder to put it in
    write_npz(tmp_path / NPZ_FILE, {"S9": {"Walking 1": walk[:60]}})
    with pytest.raises(InputError, match=rf"subject S11 is not in {tmp_path / NPZ_FILE}"):
        discover_sheet({"actions": ["Walking"]}, tmp_path)
    with pytest.raises(InputError, match=r"release's S5/MyPoseFeatures/D3_Positions/\*\.cdf"):
        discover_sheet({"subjects": ["S9", "S11", "S5"], "actions": ["Walking"]}, cdf_root)
    with pytest.raises(InputError, match=r"no take of action Greeting for subject S9"):
        discover_sheet({"actions": ["Greeting"], "subjects": ["S9"]}, cdf_root)
    with pytest.raises(InputError, match=r"not Human3\.6M action names"):
        discover_sheet({"actions": ["Photo"]}, cdf_root)
    # a wrong array shape (17 joints) in the archive
    bad = tmp_path / "bad"
    bad.mkdir()
    write_npz(bad / NPZ_FILE, {"S9": {"Walking 1": walk[:60, :17]}})
    with pytest.raises(InputError, match=r"\[S9\]\[Walking 1\]: positions of shape \(60, 17, 3\)"):
        read_positions(bad / NPZ_FILE, "S9/Walking 1")
    with pytest.raises(InputError, match=r"expected \(frames, 32, 3\).*prepare_data_h36m\.py"):
        build_chunk_table(_config(bad, subjects=["S9"], actions=["Walking"]))
    # a CDF whose Pose has the wrong channel count (D2_Positions: 64)
    wrong = tmp_path / "cdf" / "S9" / CDF_DIR / "Walking 1.cdf"
    write_cdf(wrong, walk[:60], channels=64)
    with pytest.raises(InputError, match=r"Walking 1\.cdf: `Pose` has 64 channels.*expected 96"):
        build_chunk_table(_config(tmp_path / "cdf", subjects=["S9"], actions=["Walking"]))
    with pytest.raises(InputError, match=r"D3_Positions file of the Human3\.6M release"):
        read_positions(wrong)
    with pytest.raises(InputError, match="remove its `sheet` key"):
        discover_sheet({"sheet": "x.tsv"}, npz_root)


def test_keypoints_from_the_videos_find_each_take_s_video(npz_root, cdf_root, tmp_path):
    """With a `backend`, each take's video of the camera is an input, found under either
    spelling of the action; a sequence covers the frames that both the motion capture and the
    video have; the camera comes from the camera file through the video path's calibration."""
    import cv2

    from physmotion.io.video import probe_video
    from physmotion.keypoints.video import _camera

    root = tmp_path / "root"
    root.mkdir()
    (root / NPZ_FILE).symlink_to(npz_root / NPZ_FILE)
    videos = root / "S9" / "Videos"
    videos.mkdir(parents=True)

    def video(name, frames):
        out = cv2.VideoWriter(
            str(videos / f"{name}.54138969.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 50.0,
            (1000, 1002),
        )  # fmt: skip
        for _ in range(frames):
            out.write(np.zeros((1002, 1000, 3), np.uint8))
        out.release()

    for name, frames in (("Walking 1", 55), ("Walking", 80), ("TakingPhoto 1", 60)):
        video(name, frames)
    config = _config(root, subjects=["S9"], actions=["Walking"], backend="blazepose")
    chunks = build_chunk_table(config).set_index("sequence")
    assert chunks.loc["Walking_1", "video"] == str(videos / "Walking 1.54138969.mp4")
    assert chunks.loc["Walking_1", "sequence_frames"] == 55  # the video is the shorter
    assert chunks.loc["Walking", "sequence_frames"] == 60  # the motion capture is
    photo = {"subjects": ["S9"], "actions": ["TakingPhoto"], "backend": "onnx"}
    with pytest.raises(InputError, match=r"put the release's S9/Videos/TakingPhoto\.54138969\.mp4"):
        discover_sheet(photo, root)  # the archive's take 'Photo' has no video
    video("Photo", 60)  # the other spelling
    videos_of = discover_sheet(photo, root).set_index("sequence")["video"]
    assert videos_of["TakingPhoto_1"].endswith("S9/Videos/TakingPhoto 1.54138969.mp4")
    assert videos_of["TakingPhoto"].endswith("S9/Videos/Photo.54138969.mp4")
    # the video path's camera: the calibration, in the frame of the chunk's ingest artifact
    ingest = _ingest_chunk(cdf_root, tmp_path / "ingest.h5")
    shift = float(ingest.attrs["ground_shift_m"])
    info = probe_video(videos / "Walking 1.54138969.mp4")
    dataset = {"calibration": str(CAMERAS), "ground_shift_from": str(ingest.path)}
    cam = _camera(dataset, "S9/54138969", info)
    point_mm = np.array([100.0, -200.0, 900.0])
    np.testing.assert_allclose(
        cam.distort(point_mm / 1000.0 + [0.0, 0.0, shift]), _by_hand(point_mm)[0], atol=1e-3
    )
    pixels = _by_hand(point_mm)[0][None]
    np.testing.assert_allclose(cam.undistort(pixels)[0], _by_hand(point_mm)[1], atol=1e-3)


def test_camera_file_errors():
    with pytest.raises(InputError, match="no extrinsics for subject S2"):
        h36m_camera(CAMERAS, "S2", "54138969")
    with pytest.raises(InputError, match="no camera '123'"):
        h36m_camera(CAMERAS, "S9", "123")


def test_every_published_camera_sees_the_capture_area():
    """Consistency of the bundled numbers: unit quaternions, each camera 1.4-1.7 m up, aimed
    within 12 degrees of the capture centre, image rows level (roll under 6 degrees), and a
    person standing at the centre projects upright inside the image."""
    doc = json.loads(CAMERAS.read_text())
    for subject in ("S1", "S5", "S6", "S7", "S8", "S9", "S11"):
        for cid in ("54138969", "55011271", "58860488", "60457274"):
            q = np.asarray(doc["extrinsics"][subject][cid]["orientation"])
            assert abs(np.linalg.norm(q) - 1.0) < 1e-6
            cam = h36m_camera(CAMERAS, subject, cid)
            assert 1.4 < cam.center[2] < 1.7
            axis = cam.R[2]
            to_centre = np.array([0.0, 0.0, 1.0]) - cam.center
            angle = math.degrees(math.acos(axis @ to_centre / np.linalg.norm(to_centre)))
            assert angle < 12.0
            assert abs(cam.R[0, 2]) < math.sin(math.radians(6.0))
            feet, head = cam.distort(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.7]]))
            assert head[1] < feet[1] and all(0 < p[1] < 1000 for p in (feet, head))


def test_schema_h36m_needs_no_root_or_sheet_but_other_formats_do():
    from physmotion.workflow.config import ConfigError, load_schema, validate_config

    schema = load_schema(REPO / "workflow" / "schemas" / "config.schema.yaml")
    config = _config("/data/h36m")
    validate_config(config, schema)
    config["datasets"]["mocap"] = {"format": "bvh", "root": "x"}
    with pytest.raises(ConfigError, match=r"datasets\.mocap: 'sheet' is a required property"):
        validate_config(config, schema)
