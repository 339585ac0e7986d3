"""Estimated vs measured ground reaction forces (physmotion.evaluation.force_plates; docs/forces.md
"Evaluation against force plates"): the segment table against the published values, the centre of
mass, plate mass, valid frames, the kinematic baseline, the metrics by hand, and one synthetic chunk
through compare_chunk, the figure and the table."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from conftest import REPO

from physmotion.body import contacts, kinematics, skeleton
from physmotion.body.mass import body_params
from physmotion.evaluation import force_plates as grf
from physmotion.evaluation import grf_metrics
from physmotion.io.artifacts import Artifact, motion_datasets, write_artifact
from physmotion.report.force_plates_plot import grf_figure
from physmotion.report.style import save_figure

FPS = 50.0
G = grf.GRAVITY
J = {n: i for i, n in enumerate(skeleton.JOINT_NAMES)}

# --- centre of mass ---------------------------------------------------------------------------


def _standing(frames: int, shift=(0.3, -0.2)) -> dict[str, np.ndarray]:
    """A person standing still in the rest pose, soles on z = 0 (the template body)."""
    bl = skeleton.TEMPLATE_BONE_LENGTHS.copy()
    root_pos = np.zeros((frames, 3))
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (frames, 1))
    local_quat = np.tile([1.0, 0.0, 0.0, 0.0], (frames, 23, 1))
    joints, gq = kinematics.forward_kinematics_np(root_pos, root_quat, local_quat, bl)
    pts = contacts.contact_points(torch.tensor(joints), torch.tensor(gq), torch.tensor(bl))
    lift = -float(pts[..., 2].min())
    offset = np.array([shift[0], shift[1], lift])
    return {
        "joints": joints + offset,
        "root_pos": root_pos + offset,
        "root_quat": root_quat,
        "local_quat": local_quat,
        "global_quat": gq,
        "bone_lengths": bl,
    }


def test_com_of_an_artifact_is_the_body_models_and_on_the_midline(tmp_path):
    motion = _standing(3)
    path = tmp_path / "ingest.h5"
    write_artifact(path, "ingest", FPS, motion_datasets(motion))
    com = grf.center_of_mass(Artifact(path))
    # the rest pose is left/right symmetric about x = shift: the COM is on the midline,
    # between the knees and the neck in height
    assert com[:, 0] == pytest.approx(0.3, abs=1e-6)
    j = motion["joints"][0]
    assert j[J["left_knee"], 2] < com[0, 2] < j[J["neck"], 2]
    # the body model's own: every body's mass at its centre, summed by hand (float32 artifact)
    body = body_params(torch.as_tensor(motion["bone_lengths"]))
    rest = j + body.com.numpy()  # rest pose: every body frame has the world's axes
    expected = (body.mass.numpy()[:, None] * rest).sum(0) / body.mass.sum().item()
    assert com[0] == pytest.approx(expected, abs=1e-5)


# --- plate mass, acceleration -----------------------------------------------------------------


def _cubic_com(frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) a centre of mass whose height is a cubic in time, and its exact vertical
    acceleration (central second differences are exact for cubics)."""
    t = np.arange(frames) / FPS
    z = 1.0 + 0.3 * t - 0.8 * t**2 + 0.5 * t**3
    return np.stack([0.4 * t, np.zeros(frames), z], axis=-1), -1.6 + 3.0 * t


def test_com_acceleration_is_exact_for_a_cubic_with_nan_ends():
    com, acc = _cubic_com(40)
    a = grf.com_acceleration(com, FPS)
    assert np.isnan(a[[0, -1]]).all()
    assert a[1:-1, 2] == pytest.approx(acc[1:-1], abs=1e-8)
    assert a[1:-1, 0] == pytest.approx(0.0, abs=1e-8)
    # a low-pass keeps a slow cubic (up to its edge handling)
    lp = grf.com_acceleration(com, FPS, 6.0)
    assert lp[10:-10, 2] == pytest.approx(acc[10:-10], abs=0.05)


def test_plate_mass_is_recovered_exactly():
    com, acc = _cubic_com(60)
    mass = 83.7
    force = mass * (G + acc)
    a = grf.com_acceleration(com, FPS)[:, 2]
    valid = np.isfinite(a)
    assert grf.plate_mass_kg(force, a, valid) == pytest.approx(mass, rel=1e-10)
    # frames outside `valid` do not count, whatever they hold
    corrupt = force.copy()
    corrupt[5:15] = 0.0
    valid[5:15] = False
    assert grf.plate_mass_kg(corrupt, a, valid) == pytest.approx(mass, rel=1e-10)
    assert np.isnan(grf.plate_mass_kg(force, a, np.zeros(60, bool)))


# --- valid frames -----------------------------------------------------------------------------


def test_valid_frames_exclude_a_foot_on_unmeasured_ground():
    fz = np.array([[0.0, 0.0], [300, 400], [500, 10], [600, 0], [np.nan, 700], [15, 0]])
    on_ground = np.array(
        [[0, 0], [1, 1], [1, 1], [1, 0], [0, 1], [0, 0]],
        dtype=bool,
    )
    valid = grf.valid_frames(fz, on_ground, 20.0)
    # 0: nothing measured; 1: both feet loaded; 2: the right foot stands but the plates
    # measure 10 N under it: excluded; 3: the unloaded foot is in the air: kept; 4: NaN;
    # 5: total 15 N, not above 20
    assert valid.tolist() == [False, True, False, True, False, False]


def test_foot_ground_contact_low_and_slow():
    frames = 5
    pts = np.zeros((frames, 8, 3))
    pts[:, :4, 2] = 0.02  # left foot still, 2 cm up: contact
    pts[:, 4:, 2] = np.array([0.02, 0.02, 0.2, 0.2, 0.2])[:, None]  # right lifts to 20 cm
    pts[:, 4:, 0] = 0.0
    on = grf.foot_ground_contact(pts, FPS, height_m=0.1, speed_mps=1.0)
    assert on[:, 0].all()
    # right: heights 2, 2, 20, 20, 20 cm; speeds (central differences x 50 fps): 0, 4.5,
    # 4.5, 0, 0 m/s -> only frame 0 is low and slow
    assert on[:, 1].tolist() == [True, False, False, False, False]
    # a fast foot on the ground is not in contact
    slide = np.zeros((frames, 8, 3))
    slide[:, :, 0] = np.arange(frames)[:, None] * 0.05  # 2.5 m/s
    assert not grf.foot_ground_contact(slide, FPS, 0.1, 1.0).any()


# --- the kinematic baseline -------------------------------------------------------------------


def _feet_points(left_xy, right_xy, frames: int) -> np.ndarray:
    """(T, 8, 3) contact points: each foot a 0.2 x 0.1 m rectangle centred at its xy."""
    corners = np.array([[0.05, -0.1], [-0.05, -0.1], [0.05, 0.1], [-0.05, 0.1]])
    pts = np.zeros((frames, 8, 3))
    pts[:, :4, :2] = np.asarray(left_xy) + corners
    pts[:, 4:, :2] = np.asarray(right_xy) + corners
    return pts


def test_baseline_split_by_hand():
    feet = grf.foot_centers_xy(_feet_points([0.0, 0.0], [0.3, 0.0], 4))
    assert feet[0] == pytest.approx(np.array([[0.0, 0.0], [0.3, 0.0]]))
    com = np.array([[0.1, 0.0], [0.1, 0.0], [0.1, 0.0], [0.15, 0.2]])
    on = np.array([[1, 1], [1, 0], [0, 0], [1, 1]], dtype=bool)
    w = grf.baseline_split(com, feet, on)
    # d_left 0.1, d_right 0.2: the left foot, nearer, carries 0.2 / 0.3
    assert w[0] == pytest.approx([2 / 3, 1 / 3])
    assert w[1] == pytest.approx([1.0, 0.0])
    assert w[2] == pytest.approx([0.0, 0.0])
    assert w[3] == pytest.approx([0.5, 0.5])  # equidistant


def test_baseline_total_is_g_plus_a_and_zero_in_free_fall():
    frames = 30
    com, acc = _cubic_com(frames)
    pts = _feet_points([0.0, -0.1], [0.2, -0.1], frames)
    both = np.ones((frames, 2), bool)
    base = grf.kinematic_baseline(com, pts, both, FPS)
    assert base[1:-1].sum(axis=1) == pytest.approx(1.0 + acc[1:-1] / G, abs=1e-8)
    assert np.isnan(base[[0, -1]]).all()
    # ballistic: z = z0 + v t - g t^2 / 2 -> no force, even with the feet "in contact"
    t = np.arange(frames) / FPS
    fall = np.zeros((frames, 3))
    fall[:, 2] = 1.0 + 1.5 * t - 0.5 * G * t**2
    free = grf.kinematic_baseline(fall, pts, both, FPS)
    assert free[1:-1] == pytest.approx(0.0, abs=1e-8)


# --- metrics ----------------------------------------------------------------------------------


def test_rmse_and_stance_agreement_by_hand():
    est = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0], [0.2, 0.0]])
    meas = np.array([[1.0, 0.0], [0.3, 0.7], [0.0, 0.0], [0.0, 0.3]])
    valid = np.array([True, True, False, True])
    detected = np.array([[1, 0], [1, 1], [0, 1], [1, 0]], dtype=bool)
    measured = np.array([[1, 0], [1, 1], [0, 0], [0, 1]], dtype=bool)
    m = grf_metrics.force_metrics(est, meas, valid, detected, measured)
    assert m["frames"] == 3
    # left errors 0, 0.2, 0.2 -> sqrt(0.08 / 3); right 0, -0.2, -0.3 -> sqrt(0.13 / 3)
    assert m["grf_rmse_left_bw"] == pytest.approx(np.sqrt(0.08 / 3))
    assert m["grf_rmse_right_bw"] == pytest.approx(np.sqrt(0.13 / 3))
    assert m["grf_rmse_feet_bw"] == pytest.approx(np.sqrt(0.21 / 6))
    # totals: 1 vs 1, 1 vs 1, 0.2 vs 0.3
    assert m["total_rmse_bw"] == pytest.approx(np.sqrt(0.01 / 3))
    assert (m["peak_left_bw"], m["peak_right_bw"]) == (1.0, 0.5)  # frame 2 is not valid
    # foot-frames (valid): L 1/1 tp, R 0/0 tn, L 1/1 tp, R 1/1 tp, L 1/0 fp, R 0/1 fn
    assert [m[k] for k in grf_metrics.STANCE_NAMES] == [3, 1, 1, 1]
    assert m["stance_accuracy"] == pytest.approx(4 / 6)
    assert m["stance_precision"] == pytest.approx(3 / 4)
    assert m["stance_recall"] == pytest.approx(3 / 4)
    none = grf_metrics.force_metrics(est, meas, valid, None, measured)
    assert np.isnan(none["stance_accuracy"]) and np.isnan(none["stance_tp"])


def test_physics_stance_uses_the_largest_point():
    c = np.zeros((2, 8))
    c[0, 1] = 0.6  # one left point above 0.5
    c[1, 4:] = 0.4  # all right points below
    assert grf.physics_stance(c).tolist() == [[True, False], [False, False]]


# --- one synthetic chunk ----------------------------------------------------------------------


def _write_chunk(tmp_path, frames=40, off_plate=(10, 15)):
    """A person standing still on two plates (half the weight each), the right foot off the
    plates (on unmeasured ground: 0 N) in frames ``off_plate``; a physics fit with the
    weight spread evenly over its 8 points; the kinematic fit = the ground truth."""
    motion = _standing(frames)
    mass, phys_mass = 80.0, 72.0
    force = np.zeros((frames, 2, 3))
    force[..., 2] = mass * G / 2
    a, b = off_plate
    force[a:b, 1, 2] = 0.0
    force[a:b, 0, 2] = mass * G  # what the left plate sees is not the whole load here
    meta = {"dataset": "d", "subject": "s", "sequence": "q", "chunk": "c00", "action": "stand"}
    meta["split"] = "val"
    ingest = tmp_path / "ingest.h5"
    write_artifact(
        ingest,
        "ingest",
        FPS,
        {**motion_datasets(motion), "grf/force": (force, "N")},
        attrs=meta,
    )
    kinfit = tmp_path / "kinfit.h5"
    write_artifact(kinfit, "kinfit", FPS, motion_datasets(motion), attrs=meta)
    forces = np.zeros((frames, 8, 3))
    forces[..., 2] = phys_mass * G / 8
    c = np.full((frames, 8), 0.9)
    physfit = tmp_path / "physfit.h5"
    write_artifact(
        physfit,
        "physfit",
        FPS,
        {**motion_datasets(motion), "contact/forces": (forces, "N"), "contact/c": (c, "1")},
        attrs={**meta, "body_mass_kg": phys_mass},
        float64=("contact/forces",),
    )
    return ingest, kinfit, physfit, mass


def test_compare_chunk_on_a_standing_person(tmp_path):
    ingest, kinfit, physfit, mass = _write_chunk(tmp_path)
    chunk = grf.compare_chunk(ingest, kinfit, physfit, {"physfit_no_dynamics": physfit})
    # frames 0 and 39 have no acceleration; 10..14 have a foot off the plates
    expected = np.ones(40, bool)
    expected[[0, 39]] = False
    expected[10:15] = False
    assert chunk.valid.tolist() == expected.tolist()
    assert chunk.plate_mass_kg == pytest.approx(mass, rel=1e-6)
    rows = chunk.rows.set_index("method")
    assert list(rows.index) == [
        "physfit",
        "physfit_no_dynamics",
        "baseline_kinfit",
        "baseline_gt",
        "measured",
    ]
    assert (rows["frames"] == 33).all()
    for method in ("physfit", "baseline_kinfit", "baseline_gt"):
        r = rows.loc[method]
        # everyone says half a body weight per foot, as measured
        assert r["grf_rmse_feet_bw"] == pytest.approx(0.0, abs=1e-6), method
        assert r["total_rmse_bw"] == pytest.approx(0.0, abs=1e-6), method
        assert r["peak_left_bw"] == pytest.approx(0.5, abs=1e-6), method
        assert r["stance_accuracy"] == 1.0, method
    assert rows.loc["physfit", "mass_kg"] == pytest.approx(72.0)
    assert rows.loc["measured", "peak_right_bw"] == pytest.approx(0.5, abs=1e-6)
    assert np.isnan(rows.loc["measured", "grf_rmse_feet_bw"])
    assert rows.loc["baseline_gt", "split"] == "val"

    fig = grf_figure(chunk)
    png = save_figure(fig, tmp_path / "plots" / "grf.png")
    assert png.exists() and png.stat().st_size > 10_000
    shaded = [p for p in fig.axes[0].patches if p.get_gid() == "invalid"]
    assert len(shaded) == 3  # frame 0, frames 10-14, frame 39


def test_table_pools_chunks(tmp_path):
    ingest, kinfit, physfit, _ = _write_chunk(tmp_path)
    one = grf.compare_chunk(ingest, kinfit, physfit).rows
    two = one.copy()
    two["chunk"] = "c01"
    two["frames"] = 11
    two.loc[two["method"] == "physfit", "grf_rmse_left_bw"] = 0.3
    summary = grf.summarize_chunks(pd.concat([one, two], ignore_index=True))
    phys = summary.set_index("method").loc["physfit"]
    assert phys["frames"] == 44 and phys["chunks"] == 2
    # pooled RMSE: sqrt((33 * 0^2 + 11 * 0.3^2) / 44)
    assert phys["grf_rmse_left_bw"] == pytest.approx(np.sqrt(11 * 0.09 / 44), abs=1e-6)
    assert phys["stance_accuracy"] == 1.0
    text = grf.grf_markdown(summary, "d", FPS)
    assert "## split `val` (2 chunk(s))" in text
    assert "| method | frames | grf_rmse_left_bw" in text
    assert text.index("| physfit |") < text.index("| baseline_kinfit |")


# --- rules ------------------------------------------------------------------------------------


@pytest.mark.workflow
def test_the_plan_compares_only_chunks_with_forces(tmp_path):
    """Dry run of the workflow on the bundled trial twice in one dataset, once with and once
    without its force file: one grf_compare job, one table and its report page."""
    sheet = tmp_path / "samples.tsv"
    sheet.write_text(
        "subject\tsequence\taction\tfile\tsplit\tforces\n"
        "addbio\twalk\twalking\tjoints_smpl24.trc\tval\tgrf_walk.mot\n"
        "addbio\tnoplates\twalking\tjoints_smpl24.trc\tval\t\n"
    )
    cmu = REPO / "resources/cmu"
    overlay = {
        "results": str(tmp_path / "results"),
        "datasets": {
            "cmu": {"fit": False, "root": str(cmu), "sheet": str(cmu / "samples.tsv")},
            "plates": {
                "format": "trc",
                "root": str(REPO / "resources/grf"),
                "sheet": str(sheet),
                "up_axis": "y",
                "layout": "physmotion24",
            },
        },
        "synthesis": {"enabled": False},
    }
    (tmp_path / "overlay.yaml").write_text(yaml.safe_dump(overlay))
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "--directory"]
    cmd += [str(tmp_path), "--configfile", str(tmp_path / "overlay.yaml"), "--dry-run"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    counts = dict(re.findall(r"^(grf_\w+)\s+(\d+)$", proc.stdout, re.M))
    assert counts == {"grf_compare": "1", "grf_table": "1", "grf_report_table": "1"}
    assert "plates/addbio/walk/c00/plots/grf.png" in proc.stdout
    assert "plates/addbio/noplates/c00/physfit.h5" in proc.stdout  # fitted, not compared
    assert "noplates/c00/grf.tsv" not in proc.stdout
