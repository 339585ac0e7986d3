"""Synthesis windows and datasets (physmotion.synthesis.windows): window indices and content,
the canonical heading, the pelvis velocity, and build_dataset on tiny synthetic artifacts."""

from __future__ import annotations

import h5py
import numpy as np
import pandas as pd
import pytest

from physmotion.body import skeleton
from physmotion.errors import InputError
from physmotion.io.artifacts import write_artifact
from physmotion.synthesis import windows as sw

FPS = 50.0
H, F = sw.HISTORY, sw.FUTURE
L = H + F


def _rest_joints() -> np.ndarray:
    """(24, 3) rest pose of the template body (faces -y, left towards +x), pelvis at 0."""
    off = skeleton.rest_offsets(skeleton.TEMPLATE_BONE_LENGTHS)
    pos = np.zeros((skeleton.NUM_JOINTS, 3))
    for j in range(1, skeleton.NUM_JOINTS):
        pos[j] = pos[skeleton.PARENTS[j]] + off[j]
    return pos


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _motion(frames: int, seed: int = 0) -> np.ndarray:
    """(T, 24, 3) a moving, turning body: rest pose with smooth per-joint wobble, heading
    turning over time, pelvis walking a curve."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    amp = rng.normal(0.0, 0.05, (skeleton.NUM_JOINTS, 3))
    phase = rng.uniform(0, 2 * np.pi, (skeleton.NUM_JOINTS, 3))
    local = _rest_joints() + amp * np.sin(2 * np.pi * 1.3 * t[:, None, None] + phase)
    yaw = 0.8 * np.sin(0.7 * t) + 0.3
    rot = np.stack([_rot_z(a) for a in yaw])
    pelvis = np.stack([1.1 * t, 0.4 * np.sin(t), 0.9 + 0.02 * np.sin(5 * t)], axis=1)
    return np.einsum("tij,tkj->tki", rot, local) + pelvis[:, None]


# --- windows ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("frames", "stride", "expected"),
    [
        (300, 5, np.arange(0, 176, 5)),
        (300, 25, np.arange(0, 176, 25)),
        (125, 5, [0]),
        (124, 5, []),
        (10, 1, []),
    ],
)
def test_window_starts(frames, stride, expected):
    starts = sw.window_starts(frames, L, stride)
    assert starts.tolist() == list(expected)
    assert np.all(starts + L <= frames)  # no window runs past the chunk's end


def test_extract_windows_counts_and_chunk_end():
    joints = _motion(301)
    windows, starts = sw.extract_windows(joints, FPS, stride=5)
    assert windows.shape == ((301 - L) // 5 + 1, L, sw.FEATURE_DIM) == (36, 125, 45)
    assert windows.dtype == np.float32
    assert starts[0] == 0 and starts[-1] == 175 and np.all(starts + L <= 301)


def test_short_chunk_gives_no_window():
    windows, starts = sw.extract_windows(_motion(L - 1), FPS, stride=1)
    assert windows.shape == (0, L, sw.FEATURE_DIM) and starts.shape == (0,)


def test_features_layout():
    joints = _motion(40)
    feats = sw.motion_features(joints, FPS)
    assert feats.shape == (40, 45)
    k = sw.POSE_JOINTS.index(skeleton.JOINT_NAMES.index("left_wrist"))
    assert np.allclose(feats[:, 3 * k : 3 * k + 3], joints[:, 20] - joints[:, 0])
    assert sw.FEATURE_NAMES[3 * k] == "left_wrist_x" and len(sw.FEATURE_NAMES) == 45
    assert 0 not in sw.POSE_JOINTS and len(sw.POSE_JOINTS) == 14


def test_window_content_is_the_rotated_feature_slice():
    joints = _motion(260)
    feats = sw.motion_features(joints, FPS)
    windows, starts = sw.extract_windows(joints, FPS, stride=7)
    yaw = sw.heading_yaw(joints[starts + H - 1])
    for n, s in enumerate(starts):
        expected = sw.rotate_features(feats[s : s + L], -yaw[n])
        assert np.allclose(windows[n], expected, atol=1e-5)
    # a body facing +x throughout: the windows are the feature slices themselves
    facing_x = np.repeat((_rest_joints() @ _rot_z(np.pi / 2).T)[None], 200, axis=0)
    facing_x[:, 20:] += 0.1 * np.sin(np.arange(200) / 7)[:, None, None]  # the hands swing
    facing_x += np.arange(200)[:, None, None] * np.array([0.01, 0.0, 0.0])  # walks along x
    w, s = sw.extract_windows(facing_x, FPS, stride=10)
    f = sw.motion_features(facing_x, FPS)
    assert np.allclose(w[3], f[s[3] : s[3] + L], atol=1e-6)


def test_heading_convention():
    rest = _rest_joints()
    assert np.isclose(sw.heading_yaw(rest), -np.pi / 2)  # the rest pose faces -y
    assert np.isclose(sw.heading_yaw(rest @ _rot_z(np.pi / 2).T), 0.0)  # turned to face +x


@pytest.mark.parametrize("angle", [0.3, 2.0, -2.9, np.pi])
def test_windows_do_not_depend_on_world_heading(angle):
    joints = _motion(240, seed=3)
    turned = joints @ _rot_z(angle).T + np.array([5.0, -3.0, 0.0])
    a, sa = sw.extract_windows(joints, FPS, stride=9)
    b, sb = sw.extract_windows(turned, FPS, stride=9)
    assert np.array_equal(sa, sb)
    assert np.allclose(a, b, atol=1e-5)


def test_heading_at_last_history_frame_is_plus_x():
    windows, _ = sw.extract_windows(_motion(200, seed=1), FPS, stride=11)
    # hip line right -> left at the last history frame points along +y: forward = +x
    k1, k2 = sw.POSE_JOINTS.index(1), sw.POSE_JOINTS.index(2)
    left = windows[:, H - 1, 3 * k1 : 3 * k1 + 2] - windows[:, H - 1, 3 * k2 : 3 * k2 + 2]
    assert np.allclose(left[:, 0], 0.0, atol=1e-5) and np.all(left[:, 1] > 0)


def test_velocity_of_a_constant_velocity_pelvis():
    v = np.array([1.2, -0.4, 0.1])
    t = np.arange(180) / FPS
    joints = _rest_joints()[None] + t[:, None, None] * v
    feats = sw.motion_features(joints, FPS)
    assert np.allclose(feats[:, 42:], v)  # frame 0 included (forward difference)
    windows, _ = sw.extract_windows(joints, FPS, stride=20)
    # the rest pose faces -y: the canonical heading turns it by +90 deg, (x, y) -> (-y, x)
    assert np.allclose(windows[:, :, 42:], [0.4, 1.2, 0.1], atol=1e-5)


def test_velocity_is_a_backward_difference():
    joints = _motion(50)
    feats = sw.motion_features(joints, FPS)
    assert np.allclose(feats[1:, 42:], (joints[1:, 0] - joints[:-1, 0]) * FPS)
    assert np.allclose(feats[0, 42:], feats[1, 42:])


# --- datasets ---------------------------------------------------------------------------------


def _write(path, joints, split="train", stage="ingest", fps=FPS, name=("s1", "q1", "c00")):
    subject, sequence, chunk = name
    write_artifact(
        path,
        stage,
        fps,
        {"joints": (joints, "m")},
        attrs={
            "dataset": "d",
            "subject": subject,
            "sequence": sequence,
            "chunk": chunk,
            "split": split,
        },
    )
    return str(path)


def _chunks(tmp_path):
    """Three chunks (train 160 frames, train 100 = too short, val 150), each as ingest and
    kinfit (kinfit = the ground truth plus an offset, so the two are told apart)."""
    spec = {
        ("s1", "a", "c00"): ("train", 160),
        ("s1", "b", "c00"): ("train", 100),
        ("s2", "c", "c00"): ("val", 150),
    }
    entries, motion = [], {}
    for i, (name, (split, frames)) in enumerate(spec.items()):
        gt = _motion(frames, seed=i)
        kin = gt.copy()
        kin[:, 1:] += 0.01 * np.sin(np.arange(frames))[:, None, None]  # pose and velocity
        # as stored: write_artifact keeps float32
        motion[name] = {"gt": gt.astype(np.float32), "kinfit": kin.astype(np.float32)}
        for source, stage, joints in (("gt", "ingest", gt), ("kinfit", "kinfit", kin)):
            folder = tmp_path.joinpath("d", *name)
            path = _write(folder / f"{stage}.h5", joints, split, stage, name=name)
            entries.append(sw.ChunkEntry(path, split, source, *name, dataset="d"))
    return entries, motion


def test_build_dataset_kinfit(tmp_path, caplog):
    entries, motion = _chunks(tmp_path)
    out = tmp_path / "kinfit.h5"
    table = sw.build_dataset(entries, "kinfit", out, train_stride=5, val_stride=25)
    data = sw.read_dataset(out)
    train_w, _ = sw.extract_windows(motion[("s1", "a", "c00")]["kinfit"], FPS, stride=5)
    val_w, val_s = sw.extract_windows(motion[("s2", "c", "c00")]["gt"], FPS, stride=25)
    assert np.allclose(data.train.windows, train_w)
    assert len(data.train) == (160 - L) // 5 + 1 == 8
    # val windows come from the ground truth even though the source is kinfit
    assert np.allclose(data.val.windows, val_w) and np.array_equal(data.val.starts, val_s)
    assert table["source"].tolist() == ["kinfit", "kinfit", "gt"]
    assert table["windows"].tolist() == [8, 0, 2]
    assert data.chunks["path"].iloc[2].endswith("ingest.h5")
    assert set(data.train.chunk_index) == {0} and set(data.val.chunk_index) == {2}
    ends = data.val.starts + L
    assert np.all(ends <= data.chunks["frames"].to_numpy()[data.val.chunk_index])
    assert "shorter than a window" in caplog.text and "/b/" in caplog.text
    assert (data.source, data.history, data.future, data.fps) == ("kinfit", H, F, FPS)
    with h5py.File(out) as f:
        assert f.attrs["stage"] == "dataset" and f.attrs["source"] == "kinfit"
        assert f.attrs["history"] == H and f.attrs["future"] == F
        assert f["train/windows"].dtype == np.float32
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        assert all("units" in f[n].attrs for n in names)
        assert {"train/starts", "val/chunk_index", "chunks/subject", "chunks/windows"} <= set(names)


def test_val_windows_identical_across_sources(tmp_path):
    entries, _ = _chunks(tmp_path)
    sw.build_dataset(entries, "gt", tmp_path / "gt.h5")
    sw.build_dataset(entries, "kinfit", tmp_path / "kinfit.h5")
    gt, kin = sw.read_dataset(tmp_path / "gt.h5"), sw.read_dataset(tmp_path / "kinfit.h5")
    assert np.array_equal(gt.val.windows, kin.val.windows)
    assert not np.allclose(gt.train.windows, kin.train.windows)


def test_dataset_entries_split_from_synth_split(tmp_path):
    chunks = pd.DataFrame(
        {
            "dataset": ["d"] * 3,
            "subject": ["s1", "s1", "s2"],
            "sequence": ["a", "b", "c"],
            "chunk": ["c00"] * 3,
            "split": ["train", "train", "val"],
            "synth_split": ["", "val", ""],
        }
    )
    entries = sw.dataset_entries(chunks, "physfit", "results")
    assert [e.split for e in entries] == ["train", "val", "val"]
    assert [e.source for e in entries] == ["physfit", "gt", "gt"]
    assert entries[0].path == "results/d/s1/a/c00/physfit.h5"
    assert entries[1].path == "results/d/s1/b/c00/ingest.h5"
    no_synth = sw.dataset_entries(chunks.drop(columns="synth_split"), "gt", "r")
    assert [e.split for e in no_synth] == ["train", "train", "val"]


def test_build_dataset_uses_the_entries_split(tmp_path):
    """A chunk the sheet's synth_split moves to val (its artifact says split train) gives
    val windows from its ground truth."""
    entries, _ = _chunks(tmp_path)
    moved = [
        sw.ChunkEntry(e.path, "val", "gt", e.subject, e.sequence, e.chunk, e.dataset)
        if e.sequence == "a" and e.source == "gt"
        else e
        for e in entries
        if not (e.sequence == "a" and e.source == "kinfit")
    ]
    moved.append(sw.ChunkEntry(entries[0].path, "train", "gt", "s1", "x", "c00", "d"))
    with pytest.raises(InputError, match="sequence 'a'"):  # wiring check: artifact says 'a'
        sw.build_dataset(moved, "gt", tmp_path / "bad.h5")
    moved.pop()
    long_train = _write(tmp_path / "t" / "ingest.h5", _motion(130, 7), name=("s3", "t", "c00"))
    moved.append(sw.ChunkEntry(long_train, "train", "gt", "s3", "t", "c00", "d"))
    sw.build_dataset(moved, "gt", tmp_path / "gt.h5", val_stride=25)
    data = sw.read_dataset(tmp_path / "gt.h5")
    assert len(data.val) == 2 + 2  # chunk a (160 frames) and chunk c (150 frames)
    assert set(data.chunks.loc[data.chunks["split"] == "val", "sequence"]) == {"a", "c"}


def _raises(entries, source, path, match):
    with pytest.raises(InputError, match=match):
        sw.build_dataset(entries, source, path)
    assert not path.exists()
    assert not list(path.parent.glob(f".{path.name}*"))  # no temporary file left behind


def test_build_dataset_errors(tmp_path):
    entries, _ = _chunks(tmp_path)
    out = tmp_path / "out.h5"
    _raises([e for e in entries if e.split == "val"], "gt", out, "no.*train chunk")
    _raises([e for e in entries if e.split == "train"], "gt", out, "val chunk's ground truth")
    short_only = [e for e in entries if e.sequence != "a"]
    _raises(short_only, "gt", out, r"no train window.*125 frames")
    short_val = _write(tmp_path / "v" / "ingest.h5", _motion(90), "val", name=("s9", "v", "c00"))
    no_val = [e for e in entries if e.split == "train"]
    no_val.append(sw.ChunkEntry(short_val, "val", "gt", "s9", "v", "c00", "d"))
    _raises(no_val, "gt", out, "no val window")
    slow = _write(tmp_path / "slow.h5", _motion(200), fps=25.0, name=("s1", "a", "c00"))
    bad_fps = [*entries[1:], sw.ChunkEntry(slow, "train", "gt", "s1", "a", "c00", "d")]
    _raises(bad_fps, "gt", out, r"slow\.h5: 25 fps.*50 fps")
    write_artifact(tmp_path / "nojoints.h5", "ingest", FPS, {"root_pos": (np.zeros((200, 3)), "m")})
    bad = [
        *entries[1:],
        sw.ChunkEntry(str(tmp_path / "nojoints.h5"), "train", "gt", "s1", "a", "c00", "d"),
    ]
    _raises(bad, "gt", out, r"nojoints\.h5: no dataset 'joints'")
