"""Human3.6M-format fixtures: nobody may ship the real files, so the tests write their own in the
real layouts (VideoPose3D's ``data_3d_h36m.npz``; the release's ``D3_Positions`` CDF files).

The motion is real motion capture: a bundled CMU take, ingested onto our skeleton, drives a
32-joint skeleton with Human3.6M's published rest geometry (the generic bone lengths of its
motion-capture skeleton, as in the forward kinematics of Martinez et al.'s
human-motion-prediction code): each Human3.6M bone turns with the global rotation of the
canonical joint it belongs to. So the joints have Human3.6M's proportions (hips 13.3 cm either
side of the root at its height, shoulders 15 cm either side of the thorax, the clavicle joints
on the thorax, the thumb base on the wrist), in Human3.6M's world frame (z up, the person near
the origin, the ankles about 8 cm above the floor at z = 0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from physmotion.body import skeleton
from physmotion.body.rotations import as_tensor, quat_rotate
from physmotion.datasets.ingest import ingest_sequence

REPO = Path(__file__).resolve().parents[1]
CMU = REPO / "resources" / "cmu"
DAZ = {"joint_map": "daz", "length_unit_m": 0.01, "up_axis": "y", "drop_first_frame": True}
# bundled takes (50 fps after ingest): walking and standing/turning motion
TAKES = {
    "walk": "daz_retarget_24fps/39_11.bvh.gz",
    "direct": "daz_retarget_24fps/18_08.bvh.gz",
}

J = skeleton.JOINT_NAMES.index


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _rest_dir(joint: str) -> np.ndarray:
    return skeleton.REST_DIRECTIONS[J(joint) - 1]


def _bones() -> list[tuple[int, int, str, np.ndarray]]:
    """(h36m joint, h36m parent, canonical joint whose rotation turns the bone, rest offset m)."""
    out = []

    def add(j, parent, drive, offset):
        out.append((j, parent, drive, np.asarray(offset, dtype=np.float64)))

    for side, s, base in (("right", -1.0, 1), ("left", 1.0, 6)):
        add(base, 0, "pelvis", [s * 0.133, 0.0, 0.0])
        add(base + 1, base, f"{side}_hip", [0.0, 0.0, -0.443])
        add(base + 2, base + 1, f"{side}_knee", 0.454 * _rest_dir(f"{side}_ankle"))
        add(base + 3, base + 2, f"{side}_ankle", 0.163 * _rest_dir(f"{side}_foot"))
        add(base + 4, base + 3, f"{side}_foot", 0.075 * _unit([0.0, -1.0, -0.1]))
    add(11, 0, "pelvis", [0.0, 0.0, 0.0001])
    add(12, 11, "spine1", [0.0, 0.0, 0.233])
    add(13, 12, "spine2", [0.0, 0.0, 0.257])
    add(14, 13, "neck", 0.121 * _rest_dir("head"))
    add(15, 14, "head", [0.0, 0.0, 0.115])
    for side, s, base, end in (("left", 1.0, 16, 0.100), ("right", -1.0, 24, 0.1375)):
        add(base, 12, "spine2", [0.0, 0.0, 0.257])  # the clavicle joint, on the thorax
        add(base + 1, base, f"{side}_collar", 0.151 * _unit([s, 0.0, -0.25]))
        add(base + 2, base + 1, f"{side}_shoulder", [s * 0.279, 0.0, 0.0])
        add(base + 3, base + 2, f"{side}_elbow", [s * 0.252, 0.0, 0.0])
        add(base + 4, base + 3, f"{side}_wrist", [0.0, 0.0, 0.0])  # thumb base = wrist
        add(base + 5, base + 4, f"{side}_wrist", 0.100 * _unit([s * 0.3, -1.0, 0.0]))
        add(base + 6, base + 3, f"{side}_wrist", [s * end, 0.0, 0.0])
        add(base + 7, base + 6, f"{side}_wrist", [0.0, 0.0, 0.0])
    return sorted(out)


def h36m_positions(take: str = "walk", frames: int | None = None, start: int = 0) -> np.ndarray:
    """(T, 32, 3) metres, float64: a bundled CMU take on Human3.6M's skeleton and world frame."""
    seq = ingest_sequence(CMU / TAKES[take], DAZ, None, 50.0)
    stop = None if frames is None else start + frames
    joints = seq["joints"][start:stop]
    glob = as_tensor(seq["global_quat"][start:stop])
    t = joints.shape[0]
    pos = np.zeros((t, 32, 3))
    pelvis = joints[:, 0]
    root_drop = quat_rotate(glob[:, 0], as_tensor(np.array([0.0, 0.0, -0.09])).expand(t, 3))
    pos[:, 0] = pelvis + root_drop.numpy()
    for j, parent, drive, offset in _bones():
        off = quat_rotate(glob[:, J(drive)], as_tensor(offset).expand(t, 3)).numpy()
        pos[:, j] = pos[:, parent] + off
    # Human3.6M's frame: the person near the origin, ankles ~8 cm above the floor z = 0
    pos[..., :2] -= pos[:, 0, :2].mean(axis=0)
    pos[..., 2] += 0.08 - np.median(np.minimum(pos[:, 3, 2], pos[:, 8, 2]))
    return pos


def write_npz(path: Path, data: dict[str, dict[str, np.ndarray]]) -> Path:
    """VideoPose3D's archive: ``positions_3d`` = a pickled dict subject -> take -> (T, 32, 3)
    float32 metres (``np.savez_compressed(..., positions_3d=output)`` as its script does)."""
    out = {s: {t: a.astype(np.float32) for t, a in takes.items()} for s, takes in data.items()}
    np.savez_compressed(path, positions_3d=out)
    return path


def write_cdf(path: Path, positions_m: np.ndarray, channels: int = 96) -> Path:
    """A D3_Positions file: zVariable ``Pose`` of shape (1, T, 96), millimetres (cdflib's
    writer; the release's files are read the same way)."""
    from cdflib.cdfwrite import CDF

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()
    t = positions_m.shape[0]
    pose = (positions_m.reshape(t, -1)[:, :channels] * 1000.0).astype(np.float32)[None]
    cdf = CDF(str(path))
    spec = {
        "Variable": "Pose",
        "Data_Type": CDF.CDF_FLOAT,
        "Num_Elements": 1,
        "Rec_Vary": True,
        "Dim_Sizes": [t, channels],
    }
    cdf.write_var(spec, var_data=pose)
    cdf.close()
    return path


# The real take names of the paper's subjects and actions (VideoPose3D's archive; the CDF
# release names TakingPhoto/WalkingDog takes like this too, or as Photo/WalkDog).
PROTOCOL_TAKES = {
    "S9": [
        "Directions", "Directions 1", "Discussion 1", "Discussion 2", "Greeting", "Greeting 1",
        "Posing", "Posing 1", "Purchases", "Purchases 1", "Photo", "Photo 1", "Waiting",
        "Waiting 1", "Walking", "Walking 1", "WalkDog", "WalkDog 1", "WalkTogether",
        "WalkTogether 1",
    ],
    "S11": [
        "Directions 1", "Discussion 1", "Discussion 2", "Greeting", "Greeting 2", "Posing",
        "Posing 1", "Purchases", "Purchases 1", "Photo", "Photo 1", "Waiting", "Waiting 1",
        "Walking", "Walking 1", "WalkDog", "WalkDog 1", "WalkTogether", "WalkTogether 1",
    ],
}  # fmt: skip
# S11 "Directions" exists in the CDF release (corrupt video), not in the archive.
OTHER_TAKES = {"S9": ["Eating", "Eating 1", "Sitting 1", "SittingDown"], "S11": ["Smoking 2"]}
