"""Per-chunk renders (physmotion.report.render): geometry helpers, and a few-frame, low-resolution
MP4 of synthetic artifacts that is H.264, has the expected frame count and size, and decodes to
frames that show the skeletons."""

from __future__ import annotations

import base64
import re
import subprocess

import imageio_ffmpeg
import numpy as np
import pytest
import yaml
from conftest import REPO, default_config

from physmotion.body import kinematics, skeleton
from physmotion.cameras import camera
from physmotion.errors import InputError
from physmotion.evaluation import plausibility as pl
from physmotion.io.artifacts import ArtifactError, motion_datasets, write_artifact
from physmotion.report import render
from physmotion.report.scene import chunk_scene

FPS = 50.0
META = {"dataset": "syn", "subject": "s0", "sequence": "walk", "action": "walking",
        "split": "val", "chunk": "c00"}  # fmt: skip
SMALL = {"width_px": 320, "height_px": 128, "dpi": 40, "fps": 25}


# --- helpers ----------------------------------------------------------------------------------


def test_frame_indices_skip_and_cap():
    assert render.frame_step(50, 25) == 2 and render.frame_step(50, 50) == 1
    assert render.frame_step(50, 60) == 1
    assert render.frame_indices(10, 50, 25, 0).tolist() == [0, 2, 4, 6, 8]
    assert render.frame_indices(200, 50, 25, 1.0).tolist() == list(range(0, 50, 2))
    assert render.frame_indices(3, 50, 50, 20).tolist() == [0, 1, 2]


def test_view_basis_front_and_side():
    for yaw in (0.0, 0.7, -2.0):
        forward = camera.forward_from_yaw(yaw)
        left = np.array([-forward[1], forward[0], 0.0])
        front = render.view_basis(yaw, "front", 0.0)
        side = render.view_basis(yaw, "side", 0.0)
        for b in (front, side, render.view_basis(yaw, "side", 30.0)):
            assert np.allclose(b @ b.T, np.eye(2))  # orthonormal screen axes
        assert np.allclose(front[0], left)  # seen from the front: its left on our right
        assert np.allclose(side[0], forward)  # from its right side: walking goes right
        assert np.allclose(front[1], [0, 0, 1]) and np.allclose(side[1], [0, 0, 1])
    tilted = render.view_basis(0.0, "front", 90.0 - 1e-9)
    assert np.allclose(tilted[1], [0, 1, 0], atol=1e-6)  # from above: screen up = away from us
    with pytest.raises(ValueError, match="view"):
        render.view_basis(0.0, "top", 0.0)


def test_foot_arrows_sum_at_the_centre_of_pressure():
    points = np.zeros((1, 8, 3))
    points[0, :4, 0] = [0.0, 1.0, 0.0, 1.0]
    forces = np.zeros((1, 8, 3))
    forces[0, 0] = [1.0, 0.0, 30.0]
    forces[0, 1] = [0.0, 2.0, 10.0]
    origin, total = render.foot_arrows(points, forces)
    assert np.allclose(total[0, 0], [1.0, 2.0, 40.0]) and np.allclose(total[0, 1], 0.0)
    assert np.allclose(origin[0, 0], [0.25, 0.0, 0.0])  # (0 * 30 + 1 * 10) / 40
    assert np.allclose(origin[0, 1], points[0, 4:].mean(axis=0))  # no load: the points' mean


def test_crop_window_is_square_and_inside_the_image():
    px = np.array([[[100.0, 700.0], [180.0, 980.0]]])
    u0, u1, v0, v1 = render.crop_window(px, (1000, 1000))
    assert np.isclose(u1 - u0, v1 - v0) and u1 - u0 >= 300
    assert u0 <= 100 and u1 >= 180 and v0 <= 700 and v1 >= 980
    assert v1 <= 999.5 and u0 >= -0.5  # shifted inside the image
    assert render.crop_window(np.full((2, 3, 2), np.nan), (640, 480)) == (-0.5, 639.5, -0.5, 479.5)


def test_options_reject_odd_sizes_and_unknown_keys():
    with pytest.raises(InputError, match="even"):
        render.RenderOptions.from_config({"width_px": 321})
    with pytest.raises(InputError, match="unknown config key"):
        render.RenderOptions.from_config({"frame_rate": 25})
    with pytest.raises(InputError, match="force_arrows"):
        render.RenderOptions.from_config({"force_arrows": "hands"})


def test_config_and_schema_render_keys_match_the_library():
    fields = set(render.RenderOptions.__dataclass_fields__)
    assert set(default_config()["render"]) == fields
    schema = yaml.safe_load((REPO / "workflow/schemas/config.schema.yaml").read_text())
    section = schema["properties"]["render"]
    assert set(section["properties"]) == fields and section["additionalProperties"] is False


# --- a tiny chunk -----------------------------------------------------------------------------


def _motion(t: int, dx: float) -> dict[str, np.ndarray]:
    """The rest pose walking along -y (forward) with swinging legs, soles on the ground."""
    bones = skeleton.TEMPLATE_BONE_LENGTHS.copy()
    phase = np.linspace(0, np.pi, t)
    rq = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1))
    lq = np.tile([1.0, 0.0, 0.0, 0.0], (t, skeleton.NUM_BONES, 1))
    half = 0.3 * np.sin(phase) / 2  # hip swing about x, opposite legs
    lq[:, 0] = np.stack([np.cos(half), np.sin(half), 0 * half, 0 * half], 1)
    lq[:, 1] = np.stack([np.cos(-half), np.sin(-half), 0 * half, 0 * half], 1)
    rp = np.zeros((t, 3))
    rp[:, 2] = -pl.contact_points_from_motion(rp, rq, lq, bones)[..., 2].min()
    rp[:, 0] = dx
    rp[:, 1] = -np.linspace(0.0, 0.3, t)
    return {"root_pos": rp, "root_quat": rq, "local_quat": lq, "bone_lengths": bones}


def _write(path, stage, m, extra=None, attrs=None):
    joints, glob = kinematics.forward_kinematics_np(**m)
    datasets = motion_datasets({**m, "joints": joints, "global_quat": glob})
    datasets.update(extra or {})
    write_artifact(path, stage, FPS, datasets, config={"ground_offset_m": 0.0},
                   attrs={**META, **(attrs or {})})  # fmt: skip
    return joints


def _chunk(tmp_path, t=10):
    _write(tmp_path / "ingest.h5", "ingest", _motion(t, 0.0))
    _write(tmp_path / "kinfit.h5", "kinfit", _motion(t, 0.3))
    m = _motion(t, -0.3)  # apart from the others in the front view
    points = pl.contact_points_from_motion(**m)
    mass = 70.0
    forces = np.zeros((t, 8, 3))
    forces[..., 2] = mass * pl.GRAVITY / 8
    c = np.full((t, 8), 0.9)
    cam = camera.look_at_camera(np.array([0.0, -0.15, 0.9]), image_size=(400, 300))
    cam_sets = {"camera/K": (cam.K, "px"), "camera/R": (cam.R, "1"), "camera/t": (cam.t, "m"),
                "camera/image_size": (np.array(cam.image_size), "px")}  # fmt: skip
    extra = {"contact/forces": (forces, "N"), "contact/points": (points, "m"),
             "contact/c": (c, "1"), **cam_sets}  # fmt: skip
    joints = _write(tmp_path / "physfit.h5", "physfit", m, extra, {"body_mass_kg": mass})
    kp = camera.project(joints, cam)
    write_artifact(tmp_path / "keypoints.h5", "keypoints", FPS,
                   {"keypoints2d": (kp, "px"), "confidence": (np.full(kp.shape[:2], 0.9), "1"),
                    **cam_sets}, attrs=META)  # fmt: skip
    return [tmp_path / f"{s}.h5" for s in ("ingest", "kinfit", "physfit", "keypoints")]


def _ffmpeg_info(path) -> str:
    """ffmpeg's stderr description of ``path`` (ffmpeg -i without an output exits 1)."""
    exe = imageio_ffmpeg.get_ffmpeg_exe()
    proc = subprocess.run([exe, "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    return proc.stderr


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("render")
    inputs = _chunk(tmp)
    info = render.chunk_render(*inputs, tmp / "out/render.mp4", tmp / "out/render.html", SMALL)
    return tmp, info


def test_render_is_h264_with_the_expected_frames_and_size(rendered):
    tmp, info = rendered
    mp4 = tmp / "out/render.mp4"
    assert info["frames"] == 5 and info["fps"] == 25.0 and info["size"] == (320, 128)
    data = mp4.read_bytes()
    assert data[4:8] == b"ftyp" and b"avc1" in data and b"avcC" in data  # H.264 sample entry
    assert data.index(b"moov") < data.index(b"mdat")  # +faststart: the index first
    desc = _ffmpeg_info(mp4)
    stream = re.search(r"Video: (\w+).*?, (\w+)\(.*?(\d+)x(\d+)", desc)
    assert stream, desc
    assert stream.group(1) == "h264" and stream.group(2) == "yuv420p", desc
    assert (int(stream.group(3)), int(stream.group(4))) == (320, 128)
    assert "25 fps" in desc
    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(mp4))
    assert frames == 5 and secs == pytest.approx(0.2, abs=0.05)
    assert not list((tmp / "out").glob(".*"))  # no temporary left behind


def test_decoded_frame_shows_the_skeletons(rendered):
    tmp, _ = rendered
    reader = imageio_ffmpeg.read_frames(str(tmp / "out/render.mp4"))
    meta = next(reader)
    assert tuple(meta["size"]) == (320, 128)
    first = np.frombuffer(next(reader), dtype=np.uint8).reshape(128, 320, 3).astype(int)
    reader.close()
    assert first.std() > 5  # not blank
    # the physics fit's red (tab:red 214, 39, 40) in every panel, after H.264's chroma blur
    red = (first[..., 0] > 150) & (first[..., 1] < 110) & (first[..., 2] < 110)
    for lo, hi in ((0, 107), (107, 213), (213, 320)):
        assert red[:, lo:hi].sum() >= 5, (lo, hi)
    # the ground truth's black bones inside the front view (below its title)
    dark = first.max(axis=-1) < 80
    assert dark[25:100, 5:100].sum() >= 5


def test_player_page_embeds_the_mp4(rendered):
    tmp, _ = rendered
    page = (tmp / "out/render.html").read_text()
    assert "s0/walk/c00" in page and "<video" in page
    b64 = re.search(r'src="data:video/mp4;base64,([^"]+)"', page).group(1)
    assert base64.b64decode(b64) == (tmp / "out/render.mp4").read_bytes()


def test_frames_are_deterministic(tmp_path):
    inputs = _chunk(tmp_path, t=4)
    scene = chunk_scene(*inputs)
    opts = render.RenderOptions.from_config(SMALL)
    a = render.Renderer(scene, opts)
    b = render.Renderer(scene, opts)
    f0, f2 = a.frame(0), a.frame(2)
    assert f0.shape == (128, 320, 3) and f0.dtype == np.uint8
    assert np.array_equal(b.frame(2), f2) and not np.array_equal(f0, f2)
    assert np.array_equal(a.frame(0), f0)  # the background is restored between frames


def test_missing_dataset_names_file_and_dataset(tmp_path):
    inputs = _chunk(tmp_path, t=4)
    m = _motion(4, 0.0)
    _write(inputs[2], "physfit", m)  # no contact/forces
    with pytest.raises(ArtifactError, match=r"physfit\.h5.*contact/forces"):
        render.chunk_render(*inputs, tmp_path / "r.mp4", None, SMALL)
    assert not (tmp_path / "r.mp4").exists()


def test_rule_outputs_match_the_library():
    rules = (REPO / "workflow/rules/report.smk").read_text()
    assert 'category="Renders"' in rules and "/render.mp4" in rules and "/render.html" in rules
    assert "/export/physfit.bvh" in rules and "/export/contacts.csv" in rules
    assert (REPO / "workflow/report/render.rst").is_file()
