"""BVH parser: values read by hand from the files, FK against scipy, and every error path."""

import gzip
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physmotion.errors import InputError
from physmotion.io.bvh import (
    bvh_forward_kinematics,
    read_bvh,
    read_bvh_header,
    rest_positions,
)

RES = Path(__file__).resolve().parents[1] / "resources" / "cmu"
MB = RES / "mb_120fps" / "07_01.bvh.gz"
MAX = RES / "max_120fps" / "131_01.bvh.gz"
DAZ = RES / "daz_retarget_24fps" / "16_15.bvh.gz"
SHARED_0101 = Path("/work/shared/data/cmu_mocap/mb_120fps/01_01.bvh")

# A small hand-made file: root with 6 channels, a ZYX joint, a ZXY joint with an End Site, and
# a second End Site directly under the root's other child.
FIXTURE = """HIERARCHY
ROOT hips
{
  OFFSET 1.0 2.0 3.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT chest
  {
    OFFSET 0.0 10.0 0.0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT arm
    {
      OFFSET 5.0 0.0 0.0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 4.0 0.0 1.0
      }
    }
  }
  JOINT leg
  {
    OFFSET 2.0 -8.0 0.0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0.0 -9.0 0.0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.04
0.5 1.5 -2.0 10.0 20.0 30.0 -15.0 5.0 25.0 40.0 -30.0 60.0 0.0 0.0 45.0
1.0 1.0 1.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0 0.0
-3.25 0.0 7.5 90.0 -45.0 170.0 33.0 -12.0 8.0 -120.0 75.0 -5.0 12.5 -7.5 2.5
"""


def _write(tmp_path, text, name="f.bvh"):
    p = tmp_path / name
    if name.endswith(".gz"):
        p.write_bytes(gzip.compress(text.encode()))
    else:
        p.write_text(text)
    return p


def test_fixture_structure_by_hand(tmp_path):
    b = read_bvh(_write(tmp_path, FIXTURE))
    assert b.names == ["hips", "chest", "arm", "arm_End", "leg", "leg_End"]
    assert b.parents.tolist() == [-1, 0, 1, 2, 0, 4]
    np.testing.assert_array_equal(b.offsets[3], [4.0, 0.0, 1.0])
    np.testing.assert_array_equal(b.offsets[4], [2.0, -8.0, 0.0])
    assert b.channels[2] == ["Zrotation", "Xrotation", "Yrotation"]
    assert b.channels[3] == [] and b.channels[5] == []
    assert b.is_end_site.tolist() == [False, False, False, True, False, True]
    assert b.frame_time == 0.04 and b.fps == 25.0 and b.n_frames == 3 and b.n_channels == 15
    assert b.frames.dtype == np.float64 and b.frames.shape == (3, 15)
    assert b.channel_values("arm", "Xrotation")[0] == -30.0
    assert b.channel_values("leg", "Xrotation")[2] == 2.5
    assert b.channel_values("hips", "Zposition")[2] == 7.5


def test_gzip_and_plain_agree(tmp_path):
    a = read_bvh(_write(tmp_path, FIXTURE, "a.bvh"))
    b = read_bvh(_write(tmp_path, FIXTURE, "b.bvh.gz"))
    np.testing.assert_array_equal(a.frames, b.frames)
    assert a.names == b.names


def test_bundled_mb_values_by_hand():
    b = read_bvh(MB)
    assert (b.n_frames, b.frame_time) == (317, 0.0083333) and b.fps == 120.0
    assert len(b.names) == 38 and b.n_channels == 96  # 31 joints + 7 End Sites
    np.testing.assert_array_equal(
        b.offsets[b.joint_index("LeftUpLeg")], [1.85590, -1.73949, 0.84976]
    )
    np.testing.assert_array_equal(
        b.offsets[b.joint_index("LeftToeBase_End")], [-0.0, -0.0, 1.00661]
    )
    # File line 189 = frame 1: "8.8721 15.7583 -31.7081 3.7012 4.9122 5.5217 0 -0 -0 -1.1861 ..."
    np.testing.assert_array_equal(
        b.frames[1, :6], [8.8721, 15.7583, -31.7081, 3.7012, 4.9122, 5.5217]
    )
    assert b.channel_values("LeftUpLeg", "Zrotation")[1] == -1.1861
    assert b.channel_values("LeftUpLeg", "Xrotation")[1] == 24.7335


def test_bundled_max_values_by_hand():
    # CRLF line endings, "Frame Time: .0083333", ZXY channels on the arms.
    b = read_bvh(MAX)
    assert read_bvh_header(MAX) == (994, 0.0083333)
    assert b.channels[b.joint_index("LeftShoulder")] == ["Zrotation", "Xrotation", "Yrotation"]
    np.testing.assert_array_equal(b.offsets[b.joint_index("LeftElbow")], [0.0, -4.25106, 0.0])
    # File line 188 = frame 0: columns 58-60 are LeftShoulder Z, X, Y; the last is RThumb Y.
    np.testing.assert_array_equal(b.frames[0, 57:60], [12.313, 8.9283, -72.4255])
    assert b.channel_values("RThumb", "Yrotation")[0] == -0.2728
    assert b.frames[0, 0] == 5.23


def test_bundled_daz_header_and_values():
    b = read_bvh(DAZ)
    assert read_bvh_header(DAZ) == (95, 0.0416667) and b.fps == 24.0
    assert "lFoot_End" in b.names and "lMid1" in b.names
    np.testing.assert_array_equal(b.frames[1, :3], [6.1614, 84.3744, -140.7750])
    np.testing.assert_array_equal(b.offsets[b.joint_index("abdomen")], [0.0, 20.68810, -0.73152])


@pytest.mark.skipif(not SHARED_0101.exists(), reason="shared data not mounted")
def test_shared_0101_header_matches_sources_md():
    # SOURCES.md: 01_01.bvh has 2752 frames (2751 AMC frames + the synthetic T-pose frame 0).
    assert read_bvh_header(SHARED_0101) == (2752, 0.0083333)


def test_header_reader_does_not_read_frames(tmp_path):
    broken = FIXTURE.replace("1.0 1.0 1.0 0.0", "x y z w")
    p = _write(tmp_path, broken)
    assert read_bvh_header(p) == (3, 0.04)
    with pytest.raises(InputError):
        read_bvh(p)


def _reference_fk(b, frame):
    """Independent FK with scipy: intrinsic Euler sequence in channel order, joint by joint."""
    pos = np.zeros((b.n_joints, 3))
    rot = [None] * b.n_joints
    for j in range(b.n_joints):
        chans = b.channels[j]
        start = int(b.channel_start[j])
        vals = {c: b.frames[frame, start + k] for k, c in enumerate(chans)}
        rot_chans = [c for c in chans if c.endswith("rotation")]
        if rot_chans:
            seq = "".join(c[0] for c in rot_chans)  # uppercase = intrinsic: R = R1 R2 R3
            local = Rotation.from_euler(seq, [vals[c] for c in rot_chans], degrees=True)
        else:
            local = Rotation.identity()
        trans = b.offsets[j] + np.array([vals.get(f"{a}position", 0.0) for a in "XYZ"])
        p = b.parents[j]
        if p < 0:
            rot[j], pos[j] = local, trans
        else:
            rot[j] = rot[p] * local
            pos[j] = pos[p] + rot[p].apply(trans)
    return pos, np.stack([r.as_matrix() for r in rot])


@pytest.mark.parametrize("source", ["fixture", "max", "mb"])
def test_fk_matches_scipy_reference(tmp_path, source):
    path = {"fixture": _write(tmp_path, FIXTURE), "max": MAX, "mb": MB}[source]
    b = read_bvh(path)
    pos, rot = bvh_forward_kinematics(b)
    for frame in (0, 1, b.n_frames - 1):
        ref_pos, ref_rot = _reference_fk(b, frame)
        np.testing.assert_allclose(pos[frame], ref_pos, atol=1e-9)
        np.testing.assert_allclose(rot[frame], ref_rot, atol=1e-12)


def test_fk_by_hand_on_the_fixture(tmp_path):
    b = read_bvh(_write(tmp_path, FIXTURE))
    pos, _ = bvh_forward_kinematics(b)
    # Frame 1: no rotation, root translated by (1, 1, 1) from its OFFSET (1, 2, 3).
    np.testing.assert_allclose(pos[1, 0], [2.0, 3.0, 4.0])
    np.testing.assert_allclose(pos[1, 3], [2.0 + 5.0 + 4.0, 3.0 + 10.0, 4.0 + 1.0])
    # Frame 0: the leg's End Site hangs 9 units below the leg joint rotated by 45 deg about x:
    # leg_End - leg = R_root R_leg (0, -9, 0), R_leg = Rx(45).
    r_root = Rotation.from_euler("ZYX", [10.0, 20.0, 30.0], degrees=True)
    expect = r_root.apply(Rotation.from_euler("X", 45.0, degrees=True).apply([0.0, -9.0, 0.0]))
    np.testing.assert_allclose(pos[0, 5] - pos[0, 4], expect, atol=1e-12)
    np.testing.assert_allclose(rest_positions(b)[5], [1.0 + 2.0, 2.0 - 8.0 - 9.0, 3.0])


# ---------------------------------------------------------------------------------------------
# Errors: each names the file, the line and the problem.


def test_missing_file(tmp_path):
    p = tmp_path / "nope.bvh"
    for reader in (read_bvh, read_bvh_header):
        with pytest.raises(InputError, match=r"nope\.bvh: motion file not found"):
            reader(p)


def test_corrupt_gzip(tmp_path):
    p = tmp_path / "bad.bvh.gz"
    p.write_bytes(b"this is not gzip at all" * 10)
    with pytest.raises(InputError, match=r"bad\.bvh\.gz: cannot read"):
        read_bvh(p)


def test_truncated_gzip(tmp_path):
    data = MB.read_bytes()
    p = tmp_path / "cut.bvh.gz"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut\.bvh\.gz"):
        read_bvh(p)


def test_truncated_motion_block(tmp_path):
    p = _write(tmp_path, FIXTURE.rsplit("\n", 2)[0] + "\n")  # last frame line removed
    with pytest.raises(InputError, match=r"f\.bvh, line 34: MOTION block truncated.*Frames: 3.*2"):
        read_bvh(p)


def test_truncated_hierarchy(tmp_path):
    p = _write(tmp_path, FIXTURE[: FIXTURE.index("  JOINT leg")])
    with pytest.raises(InputError, match=r"f\.bvh, line \d+: hierarchy ends"):
        read_bvh(p)


def test_wrong_value_count(tmp_path):
    text = FIXTURE.replace("1.0 1.0 1.0 0.0 0.0 0.0", "1.0 1.0 1.0 0.0 0.0")
    with pytest.raises(InputError, match=r"f\.bvh, line 34: frame 1 has 14 values.*15 channels"):
        read_bvh(_write(tmp_path, text))


def test_non_numeric_value(tmp_path):
    text = FIXTURE.replace("-120.0", "-12O.0")
    with pytest.raises(InputError, match=r"f\.bvh, line 35: frame 2, value 10: '-12O.0'"):
        read_bvh(_write(tmp_path, text))


def test_non_numeric_offset(tmp_path):
    text = FIXTURE.replace("OFFSET 5.0 0.0 0.0", "OFFSET 5.0 abc 0.0")
    with pytest.raises(InputError, match=r"f\.bvh, line 12: OFFSET of 'arm': 'abc'"):
        read_bvh(_write(tmp_path, text))


def test_unknown_channel(tmp_path):
    text = FIXTURE.replace("Zrotation Xrotation Yrotation", "Zrotation Wrotation Yrotation")
    with pytest.raises(
        InputError, match=r"f\.bvh, line 13: unknown channel 'Wrotation' of joint 'arm'"
    ):
        read_bvh(_write(tmp_path, text))


def test_bad_frames_header(tmp_path):
    text = FIXTURE.replace("Frames: 3", "Frames: three")
    with pytest.raises(InputError, match=r"f\.bvh, line 31: 'Frames:' needs an integer"):
        read_bvh_header(_write(tmp_path, text))
    with pytest.raises(InputError, match=r"line 31"):
        read_bvh(tmp_path / "f.bvh")


def test_not_a_bvh(tmp_path):
    p = _write(tmp_path, "hello\nworld\n")
    with pytest.raises(InputError, match=r"f\.bvh, line 1: not a BVH file"):
        read_bvh(p)
    with pytest.raises(InputError, match=r"f\.bvh: no MOTION section found"):
        read_bvh_header(p)
