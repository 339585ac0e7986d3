"""Left/right flip detection and repair: on a synthetic case and on BlazePose's real flips in
view cam02 of the bundled Pose2Sim clip, labelled independently by triangulating three views."""

from pathlib import Path

import numpy as np
import pytest

from physmotion.cameras.calibration import read_pose2sim_toml
from physmotion.cameras.triangulation import triangulate_with_flips
from physmotion.keypoints.flips import detect_flips, repair_flips
from physmotion.keypoints.layouts import get_layout

ROOT = Path(__file__).resolve().parents[1]
DETECTIONS = ROOT / "tests" / "data" / "blazepose_pose2sim.npz"
CALIBRATION = ROOT / "resources" / "video" / "pose2sim_demo_singleperson_Calib_scene.toml"
VIEWS = ("cam01", "cam02", "cam03")
LAYOUT = get_layout("blazepose33")


def _synthetic_person(T=120, seed=0):
    """A person walking across the image: 33 keypoints, left side at +x of the right."""
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=40.0, size=(LAYOUT.num_keypoints, 2))
    for i, n in enumerate(LAYOUT.names):
        if "left" in n:
            base[i, 0] = abs(base[i, 0]) + 30.0
        elif "right" in n:
            base[i, 0] = -abs(base[i, 0]) - 30.0
    t = np.arange(T)[:, None, None]
    image = base[None] + np.concatenate([2.0 * t, 0.0 * t], axis=-1) + [500.0, 500.0]
    image[..., 1] += 3.0 * np.sin(0.1 * t[..., 0])
    world = np.concatenate([image / 500.0, np.zeros((*image.shape[:2], 1))], axis=-1)
    world[..., 2] = 0.1 * np.sign(base[None, :, 0]) * np.ones((T, 1))
    return image, world


def test_synthetic_flip_found_and_repaired():
    image, world = _synthetic_person()
    conf = np.full(image.shape[:2], 0.9)
    truth = np.zeros(len(image), dtype=bool)
    truth[30:55] = True
    truth[80] = True
    mirror = np.array(LAYOUT.mirror)
    flipped_image = np.where(truth[:, None, None], image[:, mirror], image)
    flipped_world = np.where(truth[:, None, None], world[:, mirror], world)
    found = detect_flips(flipped_image, flipped_world, LAYOUT)
    np.testing.assert_array_equal(found, truth)
    img, wld, _ = repair_flips(flipped_image, flipped_world, conf, found, LAYOUT)
    np.testing.assert_allclose(img, image)
    np.testing.assert_allclose(wld, world)
    assert not detect_flips(image, world, LAYOUT).any()


@pytest.fixture(scope="module")
def real():
    data = np.load(DETECTIONS)
    cams = read_pose2sim_toml(CALIBRATION)
    views = [cams[f"int_{v}_img"] for v in VIEWS]
    pixels = np.stack([views[k].undistort(data[f"{v}_image"]) for k, v in enumerate(VIEWS)])
    conf = np.stack([data[f"{v}_confidence"] for v in VIEWS]).astype(np.float64)
    tri = triangulate_with_flips(pixels, conf, views, LAYOUT.mirror)
    return data, tri


def test_real_flips_in_cam02_found(real):
    """The triangulation of the three views labels the frames where cam02's labels are
    swapped; the monocular detector, from cam02 alone, must find them (precision and recall
    at least 0.9) and raise no flip in the two views without any."""
    data, tri = real
    for k, view in enumerate(VIEWS):
        ref = tri.flips[:, k]
        found = detect_flips(data[f"{view}_image"], data[f"{view}_world"], LAYOUT)
        if view == "cam02":
            assert ref.sum() >= 20  # the measured flip stretch is there
            tp = (found & ref).sum()
            assert tp / found.sum() >= 0.9 and tp / ref.sum() >= 0.9, (found.sum(), ref.sum(), tp)
        else:
            assert ref.sum() == 0 and found.sum() == 0, view


def test_real_flips_repaired(real):
    """After the repair, cam02's limb keypoints agree with the triangulated body reprojected
    into cam02 as well as its unflipped frames do, and the 3D shoulder line stops turning."""
    data, tri = real
    cam = read_pose2sim_toml(CALIBRATION)["int_cam02_img"]
    image, world = data["cam02_image"], data["cam02_world"]
    conf = data["cam02_confidence"]
    found = detect_flips(image, world, LAYOUT)
    fixed, fixed_world, _ = repair_flips(image, world, conf, found, LAYOUT)
    reproj = cam.distort(tri.points)
    limbs = [LAYOUT.index(f"{s}_{p}") for s in ("left", "right") for p in ("hip", "knee", "ankle")]
    err_before = np.linalg.norm(image[:, limbs] - reproj[:, limbs], axis=-1).mean(axis=1)
    err_after = np.linalg.norm(fixed[:, limbs] - reproj[:, limbs], axis=-1).mean(axis=1)
    ref = tri.flips[:, 1]
    assert err_before[ref].mean() > 3 * err_before[~ref].mean()
    assert err_after[ref].mean() < 1.5 * err_after[~ref].mean()
    line = (
        fixed_world[:, LAYOUT.index("left_shoulder")]
        - fixed_world[:, LAYOUT.index("right_shoulder")]
    )
    turn = np.degrees(np.abs(np.diff(np.unwrap(np.arctan2(line[:, 2], line[:, 0])))))
    assert np.percentile(turn, 95) < 60.0


def test_the_simulated_backend_repairs_its_flips(tmp_path):
    """The keypoints stage on a bundled walk with whole-body flips as its only noise: the written
    detections carry the true labels (the exact projection), ``flips/repaired`` marks the
    simulator's own flipped frames (``noise/flip``, drawn independently), and with
    ``repair_flips: false`` the labels stay swapped."""
    from conftest import RESOURCES, bundled_skeleton_options, default_config

    from physmotion.datasets.ingest import write_ingest_chunk
    from physmotion.io.artifacts import Artifact
    from physmotion.keypoints.noise import NoiseParams
    from physmotion.keypoints.simulated_stage import make_keypoints_artifact

    cfg = default_config()
    meta = {"dataset": "cmu", "subject": "s16", "sequence": "16_15", "chunk": "c00",
            "action": "walking", "split": "train"}  # fmt: skip
    write_ingest_chunk(tmp_path / "ingest.h5", RESOURCES / "daz_retarget_24fps/16_15.bvh.gz",
                       {**bundled_skeleton_options()["daz"], "name": "daz"}, cfg["ingest"],
                       50.0, 0.0, 0, 194, 50, meta)  # fmt: skip
    zero = {k: 0.0 for k, v in NoiseParams().to_dict().items() if not isinstance(v, list)}
    noise = {**zero, "confidence_range": [0.9, 0.9], "flip_rate_hz": 0.8, "flip_duration_s": 0.2}
    section = {**cfg["keypoints"], "noise": noise}
    for repair in (True, False):
        out = tmp_path / f"kp_{repair}.h5"
        make_keypoints_artifact(
            tmp_path / "ingest.h5", out, {**section, "repair_flips": repair}, 50.0, meta
        )
        art = Artifact(out)
        flip = art.read("noise/flip")
        assert 10 < flip.sum() < 100  # several stretches were flipped
        repaired = art.read("flips/repaired")
        if repair:
            np.testing.assert_array_equal(repaired, flip)
            clean = art.read("noise/clean2d")
            np.testing.assert_allclose(art.read("keypoints2d"), clean, atol=1e-3)
        else:
            assert not repaired.any()
            mirror = np.array(get_layout("physmotion24").mirror)
            np.testing.assert_allclose(
                art.read("keypoints2d")[flip], art.read("noise/clean2d")[flip][:, mirror], atol=1e-3
            )
