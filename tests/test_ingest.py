"""The ingest stage end to end on the bundled files: artifact contents, FK, ground, errors."""

import gzip
import runpy
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from conftest import bundled_skeleton_options, default_config

from physmotion.body import contacts, skeleton
from physmotion.body.kinematics import forward_kinematics_np
from physmotion.datasets.ingest import (
    floor_normal,
    ingest_sequence,
    level_floor,
    sequence_frame_count,
    stance_candidates,
    write_ingest_chunk,
)
from physmotion.datasets.retarget import JOINT_MAPS
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact

ROOT = Path(__file__).resolve().parents[1]
RES = ROOT / "resources" / "cmu"
FILES = {
    "daz": RES / "daz_retarget_24fps" / "16_15.bvh.gz",
    "cmu_mb": RES / "mb_120fps" / "07_01.bvh.gz",
    "cmu_max": RES / "max_120fps" / "131_01.bvh.gz",
}
SKELETONS = bundled_skeleton_options()
INGEST = default_config()["ingest"]
META = {
    "dataset": "cmu",
    "subject": "s1",
    "sequence": "q1",
    "action": "walking",
    "split": "train",
    "chunk": "c00",
}


def _write(out, kind, start=0, stop=None, path=None, skeleton_options=None, offset=0.0, **kw):
    path = FILES[kind] if path is None else path
    opts = dict(SKELETONS[kind], name=kind) if skeleton_options is None else skeleton_options
    if stop is None:
        stop = sequence_frame_count(path, opts, 50.0)
    return write_ingest_chunk(
        out, path, opts, INGEST, 50.0, offset, start, stop, kw.get("min_frames", 50), META
    )


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ingest")
    out = {}
    for kind in FILES:
        path = folder / f"{kind}.h5"
        _write(path, kind)
        out[kind] = Artifact(path)
    return out


@pytest.mark.parametrize("kind", list(FILES))
def test_artifact_contents(artifacts, kind):
    art = artifacts[kind]
    n = sequence_frame_count(FILES[kind], SKELETONS[kind], 50.0)
    assert art.attrs["stage"] == "ingest" and art.fps == 50.0 and art.attrs["frames"] == n
    shapes = {
        "joints": (n, 24, 3),
        "root_pos": (n, 3),
        "root_quat": (n, 4),
        "local_quat": (n, 23, 4),
        "global_quat": (n, 24, 4),
        "bone_lengths": (23,),
        "source_joints": (n, 24, 3),
        "retarget_error": (24,),
    }
    for name, shape in shapes.items():
        assert art.read(name).shape == shape, name
    assert art.units("joints") == "m" and art.units("root_quat") == "quaternion wxyz"
    for key, value in META.items():
        assert art.attrs[key] == value
    assert art.attrs["source_skeleton"] == kind and art.attrs["sequence_frames"] == n
    assert art.attrs["chunk_start"] == 0 and art.attrs["source_fps"] in (24.0, 120.0)
    assert art.attrs["source_file"] == str(FILES[kind])
    assert np.isclose(art.attrs["retarget_error_mm"], 1000 * art.read("retarget_error").mean())
    assert art.config["skeleton_options"]["joint_map"] == kind
    np.testing.assert_allclose(np.linalg.norm(art.read("local_quat"), axis=-1), 1.0, atol=1e-6)


@pytest.mark.parametrize("kind", list(FILES))
def test_fk_of_stored_rotations_reproduces_joints(artifacts, kind):
    art = artifacts[kind]
    joints, glob = forward_kinematics_np(
        art.read("root_pos"),
        art.read("root_quat"),
        art.read("local_quat"),
        art.read("bone_lengths"),
    )
    assert np.abs(joints - art.read("joints")).max() < 1e-3
    dots = np.abs((glob * art.read("global_quat")).sum(-1))
    assert dots.min() > 1 - 1e-6


@pytest.mark.parametrize("kind", list(FILES))
def test_ground_under_the_feet_in_stance(artifacts, kind):
    """Independent stance test: frames where an ankle moves slower than 0.1 m/s; the lowest
    contact point of those feet has median height ~0."""
    art = artifacts[kind]
    joints, glob, bl = art.read("joints"), art.read("global_quat"), art.read("bone_lengths")
    pts = contacts.contact_points(
        torch.as_tensor(joints), torch.as_tensor(glob), torch.as_tensor(bl)
    ).numpy()
    low = pts[..., 2].reshape(-1, 2, 4).min(-1)  # (T, 2) lowest corner per foot
    speed = np.linalg.norm(np.gradient(joints[:, [7, 8]], axis=0), axis=-1) * 50.0
    still = speed < 0.1
    assert still.sum() >= 5
    assert abs(np.median(low[still])) < 0.01
    # Plausible stance heights of the joints above the ground: ankles and balls of the feet.
    assert 0.03 < np.median(joints[:, [7, 8], 2][still]) < 0.13
    assert 0.005 < np.median(joints[:, [10, 11], 2][still]) < 0.07


@pytest.mark.parametrize("kind", list(FILES))
def test_retarget_error_and_source_joints(artifacts, kind):
    art = artifacts[kind]
    err = np.linalg.norm(art.read("joints") - art.read("source_joints"), axis=-1).mean(0)
    assert err.mean() < 0.03  # resampled GT vs resampled source positions
    assert art.attrs["retarget_error_mm"] < 25.0


@pytest.mark.parametrize("kind", list(FILES))
def test_header_frame_count_matches_ingest(kind):
    seq = ingest_sequence(FILES[kind], SKELETONS[kind], INGEST, 50.0)
    n = sequence_frame_count(FILES[kind], SKELETONS[kind], 50.0)
    assert seq["sequence_frames"] == n == seq["joints"].shape[0]
    # Independent count: frames of the file (less the T-pose) over its duration at 50 fps.
    with gzip.open(FILES[kind], "rt") as f:
        text = f.read()
    frames = int(text.split("Frames:")[1].split()[0]) - SKELETONS[kind]["drop_first_frame"]
    rate = 24 if "daz" in kind else 120
    assert n == (frames - 1) * 50 // rate + 1


def test_chunks_concatenate_to_the_sequence(tmp_path):
    n = sequence_frame_count(FILES["daz"], SKELETONS["daz"], 50.0)
    _write(tmp_path / "all.h5", "daz")
    _write(tmp_path / "a.h5", "daz", 0, 30)
    _write(tmp_path / "b.h5", "daz", 30, n)
    whole = Artifact(tmp_path / "all.h5").read("joints")
    parts = [Artifact(tmp_path / f"{c}.h5").read("joints") for c in "ab"]
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    assert Artifact(tmp_path / "b.h5").attrs["chunk_start"] == 30


def test_ground_offset_lifts_everything(tmp_path):
    a = ingest_sequence(FILES["daz"], SKELETONS["daz"], INGEST, 50.0, 0.0)
    b = ingest_sequence(FILES["daz"], SKELETONS["daz"], INGEST, 50.0, 0.05)
    np.testing.assert_allclose(b["joints"][..., 2] - a["joints"][..., 2], 0.05, atol=1e-12)
    np.testing.assert_allclose(b["joints"][..., :2], a["joints"][..., :2])


# ---------------------------------------------------------------------------------------------
# Floor levelling.


def test_floor_normal_of_a_sloped_walk():
    """Points on z = 0.03 x - 0.01 spread 3 m along x and 20 cm along y: the slope along the
    walk is measured exactly (normal (-0.03, 0, 1) normalised), the cross slope, which the points
    cannot measure, is not; a few corners 4 cm under the floor are ignored."""
    rng = np.random.default_rng(0)
    half = rng.uniform(-1.5, 1.5, 100)
    x, y = np.repeat(half, 2), np.tile([-0.1, 0.1], 100)  # uncorrelated: principal axes x, y
    z = 0.03 * x - 0.01
    z[:6] -= 0.04
    normal, directions = floor_normal(np.column_stack([x, y, z]), min_span_m=1.0)
    assert directions == 1
    expected = np.array([-0.03, 0.0, 1.0]) / np.hypot(0.03, 1.0)
    np.testing.assert_allclose(normal, expected, atol=1e-9)
    # spread in both directions: both slopes
    y2 = rng.uniform(-1.5, 1.5, 200)
    normal2, directions2 = floor_normal(np.column_stack([x, y2, 0.02 * x + 0.05 * y2]))
    assert directions2 == 2
    np.testing.assert_allclose(normal2, np.array([-0.02, -0.05, 1.0]) / np.sqrt(1.0029), atol=1e-9)


def test_floor_normal_of_a_person_standing_still():
    rng = np.random.default_rng(1)
    points = np.column_stack([rng.uniform(-0.2, 0.2, (50, 2)), rng.normal(0.0, 0.005, 50)])
    normal, directions = floor_normal(points, min_span_m=1.0)
    assert directions == 0
    np.testing.assert_array_equal(normal, [0.0, 0.0, 1.0])


def _stance_tilt_deg(motion):
    cand, _ = stance_candidates(
        motion["joints"], motion["global_quat"], motion["bone_lengths"], 50.0, 0.2
    )
    normal, _ = floor_normal(cand)
    return np.degrees(np.arccos(normal[2]))


def test_level_floor_removes_a_known_tilt():
    """A bundled walk, levelled, then tipped 2 degrees about a horizontal axis (scipy's rotation,
    independent of ours): levelling measures about 2 degrees, removes it, and gives back the
    levelled walk's joints up to a shift (a rigid turn: local rotations untouched)."""
    from scipy.spatial.transform import Rotation

    seq = ingest_sequence(FILES["daz"], SKELETONS["daz"], INGEST, 50.0)
    assert seq["floor_levelled"] and 0.0 < seq["floor_tilt_deg"] < 1.0
    assert _stance_tilt_deg(seq) < 0.01
    # about x: a slope along y, the direction of the walk (the one tilt a straight walk shows)
    tip = Rotation.from_rotvec(np.radians(2.0) * np.array([1.0, 0.0, 0.0]))
    tipped = {k: np.array(seq[k]) for k in ("root_pos", "local_quat", "bone_lengths")}
    tipped["source_joints"] = tip.apply(seq["source_joints"].reshape(-1, 3)).reshape(
        seq["source_joints"].shape
    )
    tipped["root_pos"] = tip.apply(seq["root_pos"])
    root = Rotation.from_quat(seq["root_quat"][:, [1, 2, 3, 0]])  # (w, x, y, z) -> scipy's
    tipped["root_quat"] = (tip * root).as_quat()[:, [3, 0, 1, 2]]
    tipped["joints"], tipped["global_quat"] = forward_kinematics_np(
        tipped["root_pos"], tipped["root_quat"], tipped["local_quat"], tipped["bone_lengths"]
    )
    local_before = tipped["local_quat"].copy()
    done = level_floor(tipped, 50.0, 0.2)
    assert done["floor_levelled"]
    assert abs(done["floor_tilt_deg"] - 2.0) < 0.05
    assert _stance_tilt_deg(tipped) < 0.05
    np.testing.assert_array_equal(tipped["local_quat"], local_before)
    shift = (tipped["joints"] - seq["joints"]).reshape(-1, 3).mean(0)
    err = np.linalg.norm(tipped["joints"] - seq["joints"] - shift, axis=-1)
    assert err.max() < 0.005  # 2 degrees: 14 cm over the walk's 4 m; back to within 5 mm


def test_level_floor_can_be_off_and_leaves_steep_ground(tmp_path):
    off = ingest_sequence(FILES["daz"], SKELETONS["daz"], {**INGEST, "level_floor": False}, 50.0)
    assert not off["floor_levelled"]
    steep = ingest_sequence(
        FILES["daz"], SKELETONS["daz"], {**INGEST, "level_max_tilt_deg": 0.01}, 50.0
    )
    assert not steep["floor_levelled"] and steep["floor_tilt_deg"] > 0.01
    np.testing.assert_array_equal(steep["joints"], off["joints"])
    attrs = _write(tmp_path / "a.h5", "daz")
    assert attrs["floor_levelled"] and attrs["floor_tilt_deg"] > 0


# ---------------------------------------------------------------------------------------------
# Errors: clear messages, and no output file.


def _assert_nothing_written(folder):
    assert list(folder.iterdir()) == []


def test_missing_file_writes_nothing(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(InputError, match=r"missing\.bvh: motion file not found"):
        _write(out / "ingest.h5", "daz", 0, 10, path=tmp_path / "missing.bvh")
    _assert_nothing_written(out)


def test_truncated_file_writes_nothing(tmp_path):
    text = gzip.decompress(FILES["daz"].read_bytes()).decode()
    cut = tmp_path / "cut.bvh"
    cut.write_text(text[: len(text) - 3000])  # frame lines lost, the last one cut mid-way
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(InputError, match=r"cut\.bvh, line \d+: "):
        _write(out / "ingest.h5", "daz", 0, 10, path=cut)
    _assert_nothing_written(out)


def test_map_naming_a_missing_joint_writes_nothing(tmp_path):
    jm = dict(JOINT_MAPS["daz"], head="skull")
    opts = dict(SKELETONS["daz"], joint_map=jm, name="daz_custom")
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(
        InputError,
        match=r"16_15\.bvh\.gz: joint map 'daz_custom' maps head "
        r"to source joint 'skull'",
    ):
        _write(out / "ingest.h5", "daz", 0, 10, skeleton_options=opts)
    _assert_nothing_written(out)


def test_too_short_for_min_frames_writes_nothing(tmp_path):
    n = sequence_frame_count(FILES["daz"], SKELETONS["daz"], 50.0)
    with pytest.raises(InputError, match=rf"16_15\.bvh\.gz: the sequence has {n} frames"):
        _write(tmp_path / "ingest.h5", "daz", min_frames=n + 1)
    _assert_nothing_written(tmp_path)


def test_fewer_than_two_source_frames(tmp_path):
    text = gzip.decompress(FILES["daz"].read_bytes()).decode()
    head, motion = text.split("MOTION\n")
    lines = motion.splitlines()
    one = tmp_path / "one.bvh"
    one.write_text(head + "MOTION\nFrames: 2\n" + lines[1] + "\n" + "\n".join(lines[2:4]) + "\n")
    with pytest.raises(InputError, match=r"one\.bvh: 2 frame\(s\).*at least 2 source frames"):
        sequence_frame_count(one, SKELETONS["daz"], 50.0)
    with pytest.raises(InputError, match=r"one\.bvh: 2 frame\(s\)"):
        ingest_sequence(one, SKELETONS["daz"], INGEST, 50.0)


def test_snakemake_script(tmp_path):
    n = sequence_frame_count(FILES["cmu_mb"], SKELETONS["cmu_mb"], 50.0)
    options = {
        **META,
        "skeleton_options": dict(SKELETONS["cmu_mb"], name="cmu_mb"),
        "ingest": INGEST,
        "fps": 50,
        "ground_offset_m": 0.0,
        "chunk_start": 0,
        "chunk_stop": n,
        "min_frames": 50,
    }
    out = tmp_path / "results" / "ingest.h5"
    smk = SimpleNamespace(
        rule="ingest",
        threads=1,
        input=SimpleNamespace(motion=str(FILES["cmu_mb"])),
        output=[str(out)],
        log=[str(tmp_path / "ingest.log")],
        params=SimpleNamespace(options=options),
    )
    runpy.run_path(str(ROOT / "scripts" / "ingest.py"), init_globals={"snakemake": smk})
    art = Artifact(out)
    assert art.read("joints").shape == (n, skeleton.NUM_JOINTS, 3)
    assert "retargeting error" in (tmp_path / "ingest.log").read_text()
