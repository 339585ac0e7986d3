"""Per-chunk plots (physmotion.report.plots): figure contents on synthetic arrays, the PNG writer on
synthetic artifacts, and the rule's plot names."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
from conftest import REPO
from matplotlib.figure import Figure

from physmotion.body import kinematics, skeleton
from physmotion.evaluation import feet
from physmotion.evaluation import plausibility as pl
from physmotion.evaluation.metrics import e_smooth_mm
from physmotion.io.artifacts import ArtifactError, motion_datasets, write_artifact
from physmotion.report import plots, style

FPS = 50.0
UNITS = re.compile(r"[(\[].+[)\]]")
"""An axis label names its units in parentheses or brackets."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _labelled(ax) -> None:
    for label in (ax.get_xlabel(), ax.get_ylabel()):
        assert label and UNITS.search(label), f"axis label without units: {label!r}"


def _spans(ax) -> list[tuple[float, float]]:
    """x-extents (data units) of the shaded contact spans of ``ax``, left to right."""
    rects = [p for p in ax.patches if p.get_gid() == "contact"]
    return sorted((r.get_x(), r.get_x() + r.get_width()) for r in rects)


def _assert_spans(ax, runs, frames) -> None:
    """The shaded spans are the label runs ``(start, stop)``: half a frame either side of
    frames start..stop-1, clipped to 0..(frames-1)/fps."""
    expected = [(max(a - 0.5, 0) / FPS, min(b - 0.5, frames - 1) / FPS) for a, b in runs]
    got = _spans(ax)
    assert len(got) == len(expected), (got, expected)
    assert np.allclose(np.reshape(got, (-1, 2)), np.reshape(expected, (-1, 2)))


# --- helpers ----------------------------------------------------------------------------------


def test_label_runs_and_extents():
    mask = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1], dtype=bool)
    assert style.label_runs(mask) == [(0, 2), (4, 5), (6, 9)]
    assert style.label_runs(np.zeros(4, bool)) == []
    assert style.label_runs(np.ones(3, bool)) == [(0, 3)]
    assert style.run_extent_s(0, 2, 9, FPS) == (0.0, 1.5 / FPS)
    assert style.run_extent_s(6, 9, 9, FPS) == (5.5 / FPS, 8 / FPS)


def test_foot_reductions():
    lab = np.zeros((3, 8), bool)
    lab[0, 2] = True  # one left point
    lab[1, 7] = True  # one right point
    assert feet.foot_contact(lab).tolist() == [[True, False], [False, True], [False, False]]
    forces = np.zeros((2, 8, 3))
    forces[:, :4, 2] = 10.0
    forces[:, 4:, 2] = [1.0, 2.0, 3.0, 4.0]
    forces[:, :, 0] = 99.0  # tangential components do not count
    assert feet.foot_vertical_forces(forces).tolist() == [[40.0, 10.0], [40.0, 10.0]]
    points = np.zeros((1, 8, 3))
    points[0, :, 2] = [0.3, 0.1, 0.2, 0.4, -0.02, 0.0, 0.5, 0.5]
    assert feet.lowest_point_heights(points).tolist() == [[0.1, -0.02]]
    with pytest.raises(ValueError, match="expected"):
        feet.foot_vertical_forces(np.zeros((2, 4, 3)))


def test_per_joint_e_smooth():
    rng = np.random.default_rng(0)
    gt = np.cumsum(rng.normal(size=(30, 24, 3)) * 0.01, axis=0)
    assert np.allclose(
        plots.per_joint_e_smooth(gt + np.array([0.1, -0.2, 0.05]), gt), 0.0, atol=1e-9
    )
    pred = gt + rng.normal(size=gt.shape) * 0.005
    e = plots.per_joint_e_smooth(pred, gt)
    assert e.shape == (15,)
    assert e.mean() == pytest.approx(e_smooth_mm(pred, gt))


# --- figures ----------------------------------------------------------------------------------


def test_contact_force_figure_shades_gt_contact_and_marks_body_weight():
    t, mass = 60, 70.0
    labels = np.zeros((t, 8), bool)
    left_runs = [(0, 12), (30, 41), (55, 60)]
    right_runs = [(5, 6), (20, 50)]
    for a, b in left_runs:
        labels[a:b, [0, 3]] = True  # two of the left foot's points
    for a, b in right_runs:
        labels[a:b, 6] = True  # one of the right foot's points is enough
    forces = np.zeros((t, 8, 3))
    forces[:, :4, 2] = np.linspace(0, 200, t)[:, None]
    forces[:, 4:, 2] = 50.0
    fig = plots.contact_force_figure(forces, labels, FPS, mass, title="toy/s1/q1/c00")
    assert isinstance(fig, Figure)
    assert "toy/s1/q1/c00" in fig.get_suptitle()
    assert len(fig.axes) == 2
    weight = mass * pl.GRAVITY
    for ax, runs, expected_force in zip(
        fig.axes, (left_runs, right_runs), (np.linspace(0, 800, t), np.full(t, 200.0)), strict=True
    ):
        _labelled(ax)
        assert len(ax.lines) == 2  # the foot's force and the body weight
        force, bw = ax.lines
        assert np.allclose(force.get_ydata(), expected_force)
        assert np.allclose(force.get_xdata(), np.arange(t) / FPS)
        assert np.allclose(bw.get_ydata(), weight)
        _assert_spans(ax, runs, t)
        (sec,) = ax.child_axes  # the right axis reads multiples of m g
        assert "body weight" in sec.get_ylabel()
        assert ax.get_legend() is not None


def test_foot_height_figure_lines_and_ground():
    t = 40
    h = {
        "gt": np.full((t, 2), 0.01),
        "kinfit": np.full((t, 2), 0.05),
        "physfit": np.linspace(-0.01, 0.02, 2 * t).reshape(t, 2),
    }
    labels = np.zeros((t, 8), bool)
    labels[10:20, 4:] = True
    fig = plots.foot_height_figure(h, FPS, labels, ground_z=0.0, title="toy/s1/q1/c00")
    assert len(fig.axes) == 2
    for i, ax in enumerate(fig.axes):
        _labelled(ax)
        assert len(ax.lines) == 4  # three stages + the ground line
        assert np.allclose(ax.lines[2].get_ydata(), h["physfit"][:, i] * 100.0)  # cm
        assert np.allclose(ax.lines[3].get_ydata(), 0.0)
        assert ax.lines[3].get_label() == "ground"
        _assert_spans(ax, [(10, 20)] if i else [], t)


def test_root_trajectory_figure_equal_aspect_and_starts():
    t = 30
    roots = {}
    for k, stage in enumerate(("gt", "smooth", "kinfit", "physfit")):
        r = np.zeros((t, 3))
        r[:, 0] = np.linspace(0, 2, t) + 0.05 * k
        r[:, 1] = 0.1 * np.sin(np.linspace(0, 3, t))
        r[:, 2] = 0.9
        roots[stage] = r
    fig = plots.root_trajectory_figure(roots, title="toy/s1/q1/c00")
    (ax,) = fig.axes
    _labelled(ax)
    assert len(ax.lines) == 4
    assert ax.get_aspect() == 1.0
    starts = [c.get_offsets()[0].tolist() for c in ax.collections if len(c.get_offsets())]
    for r in roots.values():
        assert r[0, :2].tolist() in starts
    assert "start" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_jitter_figure_bars():
    rng = np.random.default_rng(1)
    errors = {s: rng.uniform(1, 10, 15) for s in ("smooth", "kinfit", "physfit")}
    fig = plots.jitter_figure(errors, title="toy/s1/q1/c00")
    (ax,) = fig.axes
    _labelled(ax)
    assert len(ax.patches) == 45
    heights = np.array([p.get_height() for p in ax.patches]).reshape(3, 15)
    assert np.allclose(heights, np.stack(list(errors.values())))
    names = [t.get_text() for t in ax.get_xticklabels()]
    assert names[0] == "pelvis" and names[-1] == "right wrist" and len(names) == 15


def test_loss_figure_log_panels():
    n = 20
    losses = {
        "kinfit": {"total": np.linspace(10, 1, n), "2d": np.linspace(9, 0.9, n),
                   "gmm": np.linspace(0.1, -0.1, n)},
        "physfit": {"total": np.linspace(5, 1, n), "dynamics": np.linspace(4, 0.1, n),
                    "cap": np.zeros(n), "e": np.full(n, 0.5)},
    }  # fmt: skip
    fig = plots.loss_figure(losses, title="toy/s1/q1/c00")
    assert len(fig.axes) == 2
    for ax, terms in zip(fig.axes, losses.values(), strict=True):
        _labelled(ax)
        assert ax.get_yscale() == "log"
        assert len(ax.lines) == len(terms)
        assert ax.lines[0].get_label() == "total"
    labels = [ln.get_label() for ln in fig.axes[0].lines]
    assert "|gmm| (negative)" in labels
    assert np.allclose(fig.axes[0].lines[labels.index("|gmm| (negative)")].get_ydata(),
                       np.abs(losses["kinfit"]["gmm"]))  # fmt: skip
    assert "cap (0)" in [ln.get_label() for ln in fig.axes[1].lines]
    with pytest.raises(ValueError, match="total"):
        plots.loss_figure({"kinfit": {"2d": np.ones(3)}})


# --- artifacts -> PNGs ------------------------------------------------------------------------

META = {"dataset": "toy", "subject": "s1", "sequence": "q1", "action": "walking",
        "split": "val", "chunk": "c00"}  # fmt: skip


def _motion(t: int, dx: float = 0.0) -> dict[str, np.ndarray]:
    """The rest pose gliding along x, foot soles on the ground; offset by ``dx``."""
    bones = skeleton.TEMPLATE_BONE_LENGTHS.copy()
    rp = np.zeros((t, 3))
    rq = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1))
    lq = np.tile([1.0, 0.0, 0.0, 0.0], (t, skeleton.NUM_JOINTS - 1, 1))
    rp[:, 2] = -pl.contact_points_from_motion(rp, rq, lq, bones)[..., 2].min()
    rp[:, 0] = np.linspace(0.0, 0.1, t) + dx  # 5 cm/s: every point stays in GT contact
    return {"root_pos": rp, "root_quat": rq, "local_quat": lq, "bone_lengths": bones}


def _write(path, stage, m, extra=None, attrs=None):
    joints, glob = kinematics.forward_kinematics_np(
        m["root_pos"], m["root_quat"], m["local_quat"], m["bone_lengths"]
    )
    datasets = motion_datasets({**m, "joints": joints, "global_quat": glob})
    datasets.update(extra or {})
    write_artifact(path, stage, FPS, datasets, config={"ground_offset_m": 0.0},
                   attrs={**META, **(attrs or {})})  # fmt: skip


def _chunk(tmp_path, t=40, forces=True):
    _write(tmp_path / "ingest.h5", "ingest", _motion(t))
    _write(tmp_path / "smooth.h5", "smooth", _motion(t, 0.02))
    it = np.arange(11.0)
    kin_loss = {"loss/total": (10 / (1 + it), "1"), "loss/2d": (8 / (1 + it), "1"),
                "loss/gmm": (-0.01 + 0 * it, "1")}  # fmt: skip
    _write(tmp_path / "kinfit.h5", "kinfit", _motion(t, 0.01), kin_loss)
    extra = {"loss/total": (5 / (1 + it), "1"), "loss/dynamics": (4 / (1 + it), "1")}
    mass = 70.0
    if forces:
        f = np.zeros((t, 8, 3))
        f[..., 2] = mass * pl.GRAVITY / 8
        extra["contact/forces"] = (f, "N")
    _write(tmp_path / "physfit.h5", "physfit", _motion(t, 0.005), extra, {"body_mass_kg": mass})
    return [tmp_path / f"{s}.h5" for s in ("ingest", "smooth", "kinfit", "physfit")]


def test_chunk_plots_writes_five_pngs_atomically(tmp_path):
    paths = _chunk(tmp_path)
    out = tmp_path / "plots"
    written = plots.chunk_plots(*paths, out, {"contact_height_m": 0.03})
    assert list(written) == list(plots.PLOT_NAMES)
    assert sorted(os.listdir(out)) == sorted(f"{n}.png" for n in plots.PLOT_NAMES)  # no temps
    for name, path in written.items():
        assert path == out / f"{name}.png"
        data = path.read_bytes()
        assert len(data) > 1000 and data[:8] == PNG_SIGNATURE, name


def test_chunk_figures_titles_and_contact_phases(tmp_path):
    figs = plots.chunk_figures(*_chunk(tmp_path, t=40))
    for fig in figs.values():
        assert "toy/s1/q1/c00 (walking, val)" in fig.get_suptitle()
    force_ax = figs["contact_forces"].axes[0]
    assert np.allclose(force_ax.lines[1].get_ydata(), 70.0 * pl.GRAVITY)  # body_mass_kg attr
    assert np.allclose(force_ax.lines[0].get_ydata(), 70.0 * pl.GRAVITY / 2)  # 4 of 8 points
    _assert_spans(force_ax, [(0, 40)], 40)  # every point in contact throughout


def test_missing_dataset_names_file_and_dataset(tmp_path):
    paths = _chunk(tmp_path, forces=False)
    out = tmp_path / "plots"
    with pytest.raises(ArtifactError, match=r"physfit\.h5: no dataset 'contact/forces'"):
        plots.chunk_plots(*paths, out)
    assert not out.exists() or not os.listdir(out)  # nothing written, no temporary files
    with pytest.raises(ArtifactError, match=r"nowhere\.h5: artifact not found"):
        plots.chunk_plots(paths[0], tmp_path / "nowhere.h5", *paths[2:], out)


# --- the rule ----------------------------------------------------------------------------------


def test_rule_plot_names_match_the_library():
    text = (REPO / "workflow/rules/report.smk").read_text()
    block = text.split("PLOTS = {", 1)[1].split("}", 1)[0]
    assert re.findall(r'"(\w+)":', block) == list(plots.PLOT_NAMES)
    for name in plots.PLOT_NAMES:
        assert (REPO / f"workflow/report/{name}.rst").is_file(), name
