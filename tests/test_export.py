"""BVH and contact CSV export (physmotion.report.export): the BVH re-read with physmotion.io.bvh
gives the artifact's joints back, the CSV holds the artifact's arrays, the config keys match; the
OpenSim TRC and ground-reaction .mot read back to our world joints and to the contact forces'
resultant and moment, in the TRC source's frame where the chunk has one."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess

import numpy as np
import pytest
import torch
import yaml
from conftest import REPO, default_config
from scipy.spatial.transform import Rotation

from physmotion.body import contacts, kinematics, skeleton
from physmotion.body.contacts import CONTACT_NAMES
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact, ArtifactError, motion_datasets, write_artifact
from physmotion.io.bvh import POSITION_CHANNELS, bvh_forward_kinematics, read_bvh
from physmotion.io.mot import read_mot
from physmotion.io.trc import read_trc
from physmotion.report import export

FPS = 50.0
T = 12


def _quats(rng, n, angle_deg):
    """(n, 4) random rotations (w, x, y, z) of at most ``angle_deg``."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.deg2rad(rng.uniform(0, angle_deg, size=(n, 1)))
    return Rotation.from_rotvec(axis * ang).as_quat(scalar_first=True)


def _motion(seed=0):
    rng = np.random.default_rng(seed)
    bones = skeleton.TEMPLATE_BONE_LENGTHS * rng.uniform(0.9, 1.1, skeleton.NUM_BONES)
    rp = np.cumsum(rng.normal(0, 0.01, (T, 3)), axis=0) + np.array([0.3, -0.2, 0.95])
    rq = _quats(rng, T, 180.0)
    lq = _quats(rng, T * skeleton.NUM_BONES, 120.0).reshape(T, skeleton.NUM_BONES, 4)
    # exactly at the gimbal lock of ZXY (middle angle 90 deg) for one joint at one frame
    lq[3, 3] = Rotation.from_euler("ZXY", [30.0, 90.0, -40.0], degrees=True).as_quat(
        scalar_first=True
    )
    return {"root_pos": rp, "root_quat": rq, "local_quat": lq, "bone_lengths": bones}


def _physfit(path, seed=0):
    m = _motion(seed)
    joints, glob = kinematics.forward_kinematics_np(**m)
    rng = np.random.default_rng(seed + 1)
    forces = rng.normal(0, 50, (T, 8, 3))
    forces[..., 2] = np.abs(forces[..., 2])
    forces[2:4, :4] *= 1e-3  # the left foot carries (almost) nothing at frames 2 and 3
    c = rng.uniform(0, 1, (T, 8))
    c[0, 0] = 0.5  # the threshold itself counts as contact
    points = contacts.contact_points(
        torch.as_tensor(joints), torch.as_tensor(glob), torch.as_tensor(m["bone_lengths"])
    ).numpy()
    datasets = motion_datasets({**m, "joints": joints, "global_quat": glob})
    datasets.update(
        {"contact/forces": (forces, "N"), "contact/c": (c, "1"), "contact/points": (points, "m")}
    )
    write_artifact(path, "physfit", FPS, datasets, attrs={"body_mass_kg": 70.0},
                   float64=("contact/forces", "contact/c", "contact/points"))  # fmt: skip
    return path


def _reread_joints(path, unit="m"):
    bvh = read_bvh(path)
    pos, _ = bvh_forward_kinematics(bvh)
    idx = [bvh.names.index(n) for n in skeleton.JOINT_NAMES]
    return bvh, export.bvh_to_world(pos[:, idx], unit)


@pytest.mark.parametrize(("order", "unit"), [("ZXY", "m"), ("XYZ", "cm"), ("YZX", "m")])
def test_bvh_round_trip_gives_the_artifact_joints(tmp_path, order, unit):
    phys = _physfit(tmp_path / "physfit.h5")
    out = export.chunk_export(phys, tmp_path / "e/physfit.bvh", tmp_path / "e/contacts.csv",
                              {"rotation_order": order, "length_unit": unit})  # fmt: skip
    assert out["frames"] == T
    bvh, joints = _reread_joints(tmp_path / "e/physfit.bvh", unit)
    art = Artifact(phys)
    assert bvh.n_frames == T and bvh.fps == FPS
    assert np.abs(joints - art.read("joints")).max() < 1e-5  # 0.01 mm (float32 storage)
    assert bvh.channels[0] == [*POSITION_CHANNELS, *(f"{a}rotation" for a in order)]
    assert all(ch == [f"{a}rotation" for a in order] for ch in bvh.channels[1:] if ch)
    # every canonical joint is in the file; each leaf has an End Site half its bone further
    for leaf in ("head", "left_foot", "right_foot", "left_hand", "right_hand"):
        end = bvh.names.index(f"{leaf}_End")
        assert bvh.parents[end] == bvh.names.index(leaf)
        j = skeleton.JOINT_NAMES.index(leaf)
        rest = skeleton.rest_offsets(art.read("bone_lengths"))[j]
        expected = export.WORLD_TO_BVH @ rest * export.LENGTH_UNITS[unit] / 2
        assert np.allclose(bvh.offsets[end], expected, atol=1e-8)


def test_bvh_axes_are_y_up_facing_z_in_metres(tmp_path):
    phys = _physfit(tmp_path / "physfit.h5")
    export.chunk_export(phys, tmp_path / "a.bvh", tmp_path / "a.csv")
    bvh = read_bvh(tmp_path / "a.bvh")
    rest, _ = bvh_forward_kinematics(bvh, np.zeros((1, bvh.n_channels)))
    p = {n: rest[0, bvh.names.index(n)] for n in ("pelvis", "head", "left_hip", "left_ankle")}
    p["left_foot"] = rest[0, bvh.names.index("left_foot")]
    assert p["head"][1] - p["pelvis"][1] > 0.4  # Y up, metres (head ~0.6 m above the pelvis)
    assert p["left_foot"][2] > p["left_ankle"][2]  # the rest pose faces +Z
    assert p["left_hip"][0] > 0  # the person's left towards +X (world +x)
    # the documented map and its inverse
    v = np.array([0.1, 0.2, 0.3])
    assert np.allclose(export.WORLD_TO_BVH @ v, [0.1, 0.3, -0.2])
    assert np.allclose(export.bvh_to_world(export.WORLD_TO_BVH @ v), v)
    assert np.isclose(np.linalg.det(export.WORLD_TO_BVH), 1.0)  # a rotation: no mirroring


def _axis_matrix(axis, rad):
    """(N, 3, 3) right-handed rotations about one coordinate axis."""
    c, s, o, z = np.cos(rad), np.sin(rad), np.ones_like(rad), np.zeros_like(rad)
    rows = {
        "X": [[o, z, z], [z, c, -s], [z, s, c]],
        "Y": [[c, z, s], [z, o, z], [-s, z, c]],
        "Z": [[c, -s, z], [s, c, z], [z, z, o]],
    }[axis]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def test_euler_decomposition_is_exact_in_the_bvh_channel_order():
    rng = np.random.default_rng(3)
    rot = Rotation.from_quat(_quats(rng, 20, 180.0), scalar_first=True).as_matrix()
    for order in export.ROTATION_ORDERS:
        e = np.deg2rad(export.euler_degrees(rot, order))
        m = [_axis_matrix(a, e[:, k]) for k, a in enumerate(order)]
        back = m[0] @ m[1] @ m[2]  # the order written: "Z X Y" is Rz @ Rx @ Ry
        assert np.abs(back - rot).max() < 1e-12, order


def test_contacts_csv_holds_the_artifact_arrays(tmp_path):
    phys = _physfit(tmp_path / "physfit.h5")
    export.chunk_export(phys, tmp_path / "p.bvh", tmp_path / "contacts.csv")
    with open(tmp_path / "contacts.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], np.array(rows[1:], dtype=np.float64)
    assert header == export.contact_columns()
    assert header[:2] == ["frame", "time_s"] and len(header) == 2 + 5 * len(CONTACT_NAMES)
    art = Artifact(phys)
    forces, c = art.read("contact/forces"), art.read("contact/c")
    assert body.shape == (T, len(header))
    assert np.array_equal(body[:, 0], np.arange(T))
    assert np.array_equal(body[:, 1], np.arange(T) / FPS)
    for k, name in enumerate(CONTACT_NAMES):
        cols = {h: i for i, h in enumerate(header)}
        for a, axis in enumerate("xyz"):
            assert np.array_equal(body[:, cols[f"{name}_f{axis}_N"]], forces[:, k, a])
        assert np.array_equal(body[:, cols[f"{name}_c"]], c[:, k])
        assert np.array_equal(body[:, cols[f"{name}_contact"]], (c[:, k] >= 0.5).astype(float))
    assert body[0, header.index(f"{CONTACT_NAMES[0]}_contact")] == 1.0  # c = 0.5 exactly


def test_export_errors_name_the_file_or_key(tmp_path):
    m = _motion()
    joints, glob = kinematics.forward_kinematics_np(**m)
    bare = tmp_path / "bare.h5"
    write_artifact(
        bare, "physfit", FPS, motion_datasets({**m, "joints": joints, "global_quat": glob})
    )
    with pytest.raises(ArtifactError, match="contact/forces"):
        export.chunk_export(bare, tmp_path / "x.bvh", tmp_path / "x.csv")
    assert not (tmp_path / "x.bvh").exists() and not (tmp_path / "x.csv").exists()
    with pytest.raises(InputError, match="rotation_order"):
        export.ExportOptions.from_config({"rotation_order": "XYX"})
    with pytest.raises(InputError, match="unknown config key"):
        export.ExportOptions.from_config({"unit": "m"})


def test_config_and_schema_export_keys_match_the_library():
    fields = set(export.ExportOptions.__dataclass_fields__)
    assert set(default_config()["export"]) == fields
    schema = yaml.safe_load((REPO / "workflow/schemas/config.schema.yaml").read_text())
    section = schema["properties"]["export"]
    assert set(section["properties"]) == fields and section["additionalProperties"] is False
    assert section["properties"]["rotation_order"]["enum"] == list(export.ROTATION_ORDERS)


# --- OpenSim: TRC + .mot -----------------------------------------------------------------------

Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""By hand: a y-up file's (x, y, z) is our world's (x, -z, y)."""


def _trc_ingest(path, up_axis="y", unit_m=0.001, shift=0.037, chunk_start=100, t0=0.5):
    """An ingest.h5 as a TRC dataset's (only what the export reads)."""
    opts = {"format": "trc", "up_axis": up_axis, "length_unit_m": unit_m}
    write_artifact(path, "ingest", FPS, {"joints": (np.zeros((T, 24, 3)), "m")},
                   config={"skeleton_options": opts},
                   attrs={"source_format": "trc", "ground_shift_m": shift,
                          "chunk_start": chunk_start, "source_start_time_s": t0})  # fmt: skip
    return path


def _export_opensim(tmp_path, ingest=None):
    phys = _physfit(tmp_path / "physfit.h5")
    e = tmp_path / "export"
    out = export.chunk_export(phys, e / "p.bvh", e / "c.csv", None, e / "physfit.trc",
                              e / "physfit_grf.mot", ingest)  # fmt: skip
    return Artifact(phys), out


def test_trc_export_reads_back_to_our_world_joints(tmp_path):
    art, out = _export_opensim(tmp_path)  # no ingest.h5 (video): OpenSim's y up, metres
    assert out["opensim_frame"] == export.OpenSimFrame()
    trc = read_trc(out["trc"])
    assert trc.marker_names == skeleton.JOINT_NAMES and trc.units == "m"
    assert trc.data_rate == FPS and trc.n_frames == T
    assert np.array_equal(trc.times, np.arange(T) / FPS)
    joints = art.read("joints")
    world = trc.positions @ Y_UP.T
    assert np.abs(world - joints).max() < 1e-12
    assert np.allclose(trc.positions[..., 1], joints[..., 2])  # height is the file's y
    # a BVH dataset's ingest.h5 (no source_format) gives the same default frame
    bvh_ingest = tmp_path / "bvh_ingest.h5"
    write_artifact(
        bvh_ingest, "ingest", FPS, {"joints": (joints, "m")}, attrs={"ground_shift_m": 0.2}
    )
    assert export.opensim_frame(bvh_ingest, FPS) == export.OpenSimFrame()


@pytest.mark.parametrize(
    ("up_axis", "unit_m", "units"), [("y", 0.001, "mm"), ("z", 1.0, "m"), ("y", 0.0254, "m")]
)
def test_opensim_files_are_in_the_trc_source_frame(tmp_path, up_axis, unit_m, units):
    """world = C @ (p_file * unit) + [0, 0, shift] (the ingest's map) inverted; a unit other
    than m, cm or mm (inches here) is written in metres; times on the source's clock."""
    ingest = _trc_ingest(tmp_path / "ingest.h5", up_axis, unit_m, shift=0.037)
    art, out = _export_opensim(tmp_path, ingest)
    trc = read_trc(out["trc"])
    assert trc.units == units
    unit = {"mm": 0.001, "m": 1.0}[units]
    conv = Y_UP if up_axis == "y" else np.eye(3)
    world = trc.positions * unit @ conv.T + [0.0, 0.0, 0.037]
    assert np.abs(world - art.read("joints")).max() < 1e-12
    times = 0.5 + (100 + np.arange(T)) / FPS  # source t0 + chunk start
    assert np.allclose(trc.times, times, rtol=0, atol=1e-12)
    mot = read_mot(out["mot"])
    assert np.allclose(mot.times, times, rtol=0, atol=1e-12)
    up = "xyz"[1 if up_axis == "y" else 2]
    loaded = mot.column("ground_force_r_vy" if up == "y" else "ground_force_r_vz") >= 1.0
    assert loaded.all()
    # our ground plane z = 0 is at up = -shift in the source (metres)
    assert np.allclose(mot.column(f"ground_force_r_p{up}"), -0.037)


@pytest.mark.parametrize("trc_source", [False, True])
def test_grf_mot_round_trip_keeps_resultant_and_moment(tmp_path, trc_source):
    ingest = _trc_ingest(tmp_path / "ingest.h5", "y", 0.001, shift=-0.021) if trc_source else None
    art, out = _export_opensim(tmp_path, ingest)
    shift = -0.021 if trc_source else 0.0
    mot = read_mot(out["mot"])
    assert mot.columns[:10] == ("time", "ground_force_l_vx", "ground_force_l_vy",
                                "ground_force_l_vz", "ground_force_l_px", "ground_force_l_py",
                                "ground_force_l_pz", "ground_torque_l_x", "ground_torque_l_y",
                                "ground_torque_l_z")  # fmt: skip
    assert mot.columns[10:] == tuple(c.replace("_l_", "_r_") for c in mot.columns[1:10])
    forces, points = art.read("contact/forces"), art.read("contact/points")
    for foot, s in enumerate("lr"):
        f_file, p_file, tau_file = (
            np.stack([mot.column(f"{kind}{a}") for a in "xyz"], 1)
            for kind in (f"ground_force_{s}_v", f"ground_force_{s}_p", f"ground_torque_{s}_")
        )
        f = f_file @ Y_UP.T
        p = p_file @ Y_UP.T + [0.0, 0.0, shift]
        tau = tau_file @ Y_UP.T
        # the resultant is the sum of the foot's 4 contact forces
        mine = forces[:, 4 * foot : 4 * foot + 4]
        assert np.allclose(f, mine.sum(1), rtol=1e-13, atol=1e-12)
        # the moment about the origin, point by point
        ref = np.zeros((T, 3))
        for i in range(T):
            for k in range(4 * foot, 4 * foot + 4):
                ref[i] += np.cross(points[i, k], forces[i, k])
        loaded = f[:, 2] >= 1.0
        assert loaded.sum() == (T - 2 if foot == 0 else T)  # left unloaded at frames 2 and 3
        got = np.cross(p, f) + tau
        assert np.allclose(got[loaded], ref[loaded], rtol=1e-10, atol=1e-9)
        assert np.allclose(p[loaded, 2], 0.0, atol=1e-12)  # CoP on our ground plane
        assert (tau_file[:, [0, 2]] == 0).all()  # a free torque about the vertical (file y)
        assert (p_file[~loaded] == 0).all() and (tau_file[~loaded] == 0).all()  # OpenSim's 0
        # the moment about another point is kept too: the reduction is exact
        q = np.array([0.3, -1.0, 0.8])
        ref_q = ref - np.cross(q, mine.sum(1))
        assert np.allclose(np.cross(p - q, f)[loaded] + tau[loaded], ref_q[loaded], atol=1e-9)


def test_opensim_exports_need_the_contact_points(tmp_path):
    m = _motion()
    joints, glob = kinematics.forward_kinematics_np(**m)
    datasets = motion_datasets({**m, "joints": joints, "global_quat": glob})
    datasets.update(
        {"contact/forces": (np.zeros((T, 8, 3)), "N"), "contact/c": (np.zeros((T, 8)), "1")}
    )
    write_artifact(tmp_path / "p.h5", "physfit", FPS, datasets)
    with pytest.raises(ArtifactError, match=r"p\.h5.*contact/points"):
        export.chunk_export(tmp_path / "p.h5", tmp_path / "e/a.bvh", tmp_path / "e/a.csv",
                            out_trc=tmp_path / "e/a.trc", out_mot=tmp_path / "e/a.mot")  # fmt: skip
    assert not (tmp_path / "e").exists() or not any((tmp_path / "e").iterdir())


def test_export_rule_writes_the_opensim_files():
    rules = (REPO / "workflow/rules/report.smk").read_text()
    assert 'trc=CHUNK_DIR + "/export/physfit.trc"' in rules
    assert 'mot=CHUNK_DIR + "/export/physfit_grf.mot"' in rules
    assert '"physfit.trc", "physfit_grf.mot")' in rules  # in all_chunk_exports()
    script = (REPO / "scripts/export.py").read_text()
    assert "snakemake.output.trc" in script and "snakemake.output.mot" in script
    assert 'snakemake.input.get("ingest")' in script


BLENDER_SCRIPT = """
import builtins, json, sys
_open = builtins.open
builtins.open = lambda f, mode="r", *a, **k: _open(f, mode.replace("U", ""), *a, **k)  # 'rU'
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=sys.argv[-2])  # the defaults: Scale 1.0, Forward -Z, Up Y
obj = bpy.context.selected_objects[0]
frames = []
for f in range(1, 4):
    bpy.context.scene.frame_set(f)
    bpy.context.view_layer.update()
    frames.append({b.name: list(obj.matrix_world @ b.head) for b in obj.pose.bones})
json.dump(frames, open(sys.argv[-1], "w"))
"""


@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender is not installed")
def test_blender_default_import_puts_the_joints_in_our_world_frame(tmp_path):
    """Blender's own BVH importer with its default settings: bone heads = our world joints
    (metres, z up), Blender frame 1 = frame 0."""
    phys = _physfit(tmp_path / "physfit.h5")
    export.chunk_export(phys, tmp_path / "p.bvh", tmp_path / "p.csv")
    script = tmp_path / "import_bvh.py"
    script.write_text(BLENDER_SCRIPT)
    cmd = ["blender", "-b", "--factory-startup", "--python", str(script), "--",
           str(tmp_path / "p.bvh"), str(tmp_path / "heads.json")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert (tmp_path / "heads.json").is_file(), proc.stdout[-2000:] + proc.stderr[-2000:]
    heads = json.loads((tmp_path / "heads.json").read_text())
    joints = Artifact(phys).read("joints")
    for k, frame in enumerate(heads):
        got = np.array([frame[n] for n in skeleton.JOINT_NAMES])
        assert np.abs(got - joints[k]).max() < 1e-4, k  # Blender stores float32
