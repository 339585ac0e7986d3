"""The workflow end to end on a tiny config in a temporary folder (runs Snakemake)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import run_benchmark

from physmotion.body.kinematics import forward_kinematics_np
from physmotion.io.artifacts import Artifact

REPO = Path(__file__).resolve().parents[1]
STAGES = ("ingest", "keypoints", "ik", "smooth", "kinfit", "physfit", "physfit_no_dynamics")
pytestmark = pytest.mark.workflow


def _snakemake(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [
        sys.executable,
        "-m",
        "snakemake",
        "-s",
        str(REPO / "Snakefile"),
        "--directory",
        str(workdir),
        "--cores",
        "2",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


def _overlay(tmp: Path, seed: int, sheet_rows: list[str], name: str = "tiny.yaml") -> Path:
    sheet = tmp / "samples.tsv"
    sheet.write_text("subject\tsequence\taction\tfile\tsplit\tskeleton\n" + "".join(sheet_rows))
    cfg = {
        "results": str(tmp / "results"),
        "chunk_frames": 80,
        "datasets": {
            "cmu": {"enabled": False},
            "tiny": {
                "format": "bvh",
                "root": str(REPO / "resources/cmu"),
                "sheet": str(sheet),
                "skeletons": {
                    "daz": {"joint_map": "daz", "length_unit_m": 0.01, "drop_first_frame": True},
                },
            },
        },
        "keypoints": {"seed": seed},
        # short fits keep the test quick
        "kinfit": {"iterations": 20, "progress": False},
        "physfit": {"iterations": 10, "force_warmup_iterations": 5, "progress": False},
        "synthesis": SYNTHESIS,
    }
    path = tmp / name
    path.write_text(yaml.safe_dump(cfg))
    return path


# The tiny chunks (65-71 frames) are shorter than the paper's 25 + 100 frame windows: 10 + 20
# frames give 8 train windows (16_35) and 4 val windows (02_01's two chunks, stride 25), and a
# two-epoch training of each model keeps the synthesis rules to seconds.
SYNTHESIS = {
    "datasets": ["tiny"],
    "history": 10,
    "future": 20,
    "samples": 5,
    "plot_windows": 1,
    "train": {
        "schedule": "default",
        "vae_epochs": 2,
        "vae_epochs_fix": 1,
        "vae_samples_per_epoch": 64,
        "dlow_epochs": 2,
        "dlow_epochs_fix": 1,
        "dlow_samples_per_epoch": 64,
    },
}
SOURCES = ("gt", "kinfit", "physfit")

ROWS = [
    "s16\t16_35\trunning\tdaz_retarget_24fps/16_35.bvh.gz\ttrain\tdaz\n",
    "s02\t02_01\twalking\tdaz_retarget_24fps/02_01.bvh.gz\tval\tdaz\n",
]


def _job_counts(dry_run_output: str) -> dict[str, int]:
    """Rule -> job count from Snakemake's 'Job stats' table."""
    counts = {}
    block = dry_run_output.split("Job stats:", 1)[-1]
    for line in block.splitlines():
        m = re.match(r"^([A-Za-z_]+)\s+(\d+)\s*$", line.strip())
        if m and m.group(1) != "total":
            counts[m.group(1)] = int(m.group(2))
    return counts


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wf")
    overlay = _overlay(tmp, seed=0, sheet_rows=ROWS)
    proc = _snakemake(tmp, "--configfile", str(overlay))
    assert proc.returncode == 0, proc.stderr[-4000:]
    return tmp, overlay


def test_every_chunk_gets_every_artifact(tiny_run):
    tmp, _ = tiny_run
    res = tmp / "results/tiny"
    chunks = sorted(p.relative_to(res) for p in res.glob("*/*/c*"))
    # 16_35: 66 frames -> 1 chunk; 02_01: 142 frames -> 2 chunks of 71 (chunk_frames 80).
    assert [str(c) for c in chunks] == ["s02/02_01/c00", "s02/02_01/c01", "s16/16_35/c00"]
    for c in chunks:
        for stage in STAGES:
            assert (res / c / f"{stage}.h5").is_file(), f"{c}/{stage}.h5"
        assert (res / c / "metrics.tsv").is_file()
    assert (res / "tables/estimation.md").is_file()
    tables = (res / "tables/estimation.md").read_text()
    for stage in ("kinfit", "physfit", "physfit_no_dynamics"):
        assert f"| {stage} |" in tables, stage
    phys = Artifact(res / "s16/16_35/c00/physfit.h5")
    assert phys.attrs["init"] == "kinfit" and phys.attrs["warmup_iterations"] <= 5
    assert (phys.read("contact/forces")[..., 2] >= 0).all()
    fit = Artifact(res / "s16/16_35/c00/kinfit.h5")
    assert 0 < fit.attrs["iterations"] <= 20 and fit.attrs["evaluations"] >= fit.attrs["iterations"]
    assert fit.read("loss/total").shape == (fit.attrs["iterations"] + 1,)
    first, second = (Artifact(res / "s02/02_01" / c / "ingest.h5") for c in ("c00", "c01"))
    assert abs(first.attrs["frames"] - second.attrs["frames"]) <= 1
    # Ground truth is forward kinematics of the stored rotations.
    gt = Artifact(res / "s02/02_01/c00/ingest.h5")
    joints, _ = forward_kinematics_np(
        gt.read("root_pos"), gt.read("root_quat"), gt.read("local_quat"), gt.read("bone_lengths")
    )
    assert abs(joints - gt.read("joints")).max() < 1e-3


def test_second_run_has_nothing_to_do(tiny_run):
    tmp, overlay = tiny_run
    proc = _snakemake(tmp, "--configfile", str(overlay), "--dry-run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Nothing to be done" in proc.stdout + proc.stderr


def test_changing_the_noise_seed_reruns_exactly_keypoints_and_downstream(tiny_run):
    tmp, _ = tiny_run
    overlay = _overlay(tmp, seed=1, sheet_rows=ROWS, name="seed1.yaml")
    proc = _snakemake(tmp, "--configfile", str(overlay), "--dry-run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    counts = _job_counts(proc.stdout + proc.stderr)
    for rule in (*STAGES[1:], "evaluate"):
        assert counts.get(rule) == 3, (rule, counts)
    for rule in ("ingest", "shape_space", "pose_prior"):
        assert rule not in counts, (rule, counts)
    # synthesis: the kinfit and physfit sources' datasets and models, not the ground truth's
    for rule in ("synthesis_dataset", "dlow_train", "synthesis_evaluate", "synthesis_onnx"):
        assert counts.get(rule) == 2, (rule, counts)


def test_a_new_evaluation_rate_reruns_the_evaluation_but_not_the_plots(tiny_run):
    tmp, _ = tiny_run
    overlay = _overlay(tmp, seed=0, sheet_rows=ROWS, name="rates.yaml")
    cfg = yaml.safe_load(overlay.read_text())
    cfg["evaluate"] = {"extra_fps": [25, 10]}
    overlay.write_text(yaml.safe_dump(cfg))
    proc = _snakemake(tmp, "--configfile", str(overlay), "--dry-run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    counts = _job_counts(proc.stdout + proc.stderr)
    assert counts.get("evaluate") == 3, counts
    assert "plots" not in counts and "kinfit" not in counts, counts


def test_bad_sheet_row_stops_before_any_job(tmp_path):
    rows = [*ROWS, "s03\t03_01\twalking\tnowhere/03_01.bvh\tval\tdaz\n"]
    overlay = _overlay(tmp_path, seed=0, sheet_rows=rows)
    proc = _snakemake(tmp_path, "--configfile", str(overlay))
    assert proc.returncode != 0
    assert "line 4: file 'nowhere/03_01.bvh' not found" in proc.stderr + proc.stdout
    assert not (tmp_path / "results").exists()


def test_bad_config_key_is_a_one_line_error(tmp_path):
    overlay = _overlay(tmp_path, seed=0, sheet_rows=ROWS)
    cfg = yaml.safe_load(overlay.read_text())
    cfg["smooth"] = {"cutof_hz": 5}
    overlay.write_text(yaml.safe_dump(cfg))
    proc = _snakemake(tmp_path, "--configfile", str(overlay), "--dry-run")
    assert proc.returncode != 0
    lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if "smooth.cutof_hz" in ln]
    assert lines and "unknown key" in lines[0]


def test_an_evaluation_rate_that_is_no_integer_step_stops_before_any_job(tmp_path):
    overlay = _overlay(tmp_path, seed=0, sheet_rows=ROWS)
    cfg = yaml.safe_load(overlay.read_text())
    cfg["evaluate"] = {"extra_fps": [30]}
    overlay.write_text(yaml.safe_dump(cfg))
    proc = _snakemake(tmp_path, "--configfile", str(overlay), "--dry-run")
    assert proc.returncode != 0
    lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if "evaluate.extra_fps" in ln]
    assert lines and "50 / k for an integer k >= 2" in lines[0], proc.stderr[-2000:]


def test_a_typo_in_synthesis_train_stops_at_start_up(tmp_path):
    overlay = _overlay(tmp_path, seed=0, sheet_rows=ROWS)
    cfg = yaml.safe_load(overlay.read_text())
    cfg["synthesis"]["train"]["vae_epoch"] = 3
    overlay.write_text(yaml.safe_dump(cfg))
    proc = _snakemake(tmp_path, "--configfile", str(overlay), "--dry-run")
    assert proc.returncode != 0
    lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if "synthesis.train" in ln]
    assert lines and "unknown config key(s) vae_epoch " in lines[0], proc.stderr[-2000:]
    assert not (tmp_path / "results").exists()


def test_synthesis_table_has_the_baseline_and_both_methods_per_source(tiny_run):
    tmp, _ = tiny_run
    tables = tmp / "results/synthesis/tables"
    table = pd.read_csv(tables / "synthesis.tsv", sep="\t", keep_default_na=False)
    rows = list(zip(table["source"], table["method"], strict=True))
    expected = [("", "zero_velocity")] + [(s, m) for s in SOURCES for m in ("dlow", "cvae")]
    assert rows == expected
    metrics = table[["apd", "ade", "fde", "mmade", "mmfde"]].to_numpy(float)
    assert np.isfinite(metrics).all() and (metrics[:, 1:] > 0).all()
    assert (table["windows"] == 4).all() and (table["seeds"] == 1).all()
    assert table.loc[0, "apd"] == 0.0  # one sample that stands still
    assert (table.loc[1:, "apd"] > 0).all()  # 5 different samples
    md = (tables / "synthesis.md").read_text()
    assert "| - | zero velocity |" in md and "physics fit (`physfit`)" in md
    assert "<table>" in (tables / "synthesis.html").read_text()
    for source in SOURCES:
        assert (tmp / f"results/synthesis/plots/sampled_futures_{source}.png").stat().st_size > 0
        history = pd.read_csv(tmp / f"results/synthesis/{source}/seed0/train_history.tsv", sep="\t")
        assert list(history["model"]) == ["cvae", "cvae", "dlow", "dlow"]


def test_the_onnx_export_samples_with_the_synthesize_script(tiny_run):
    tmp, _ = tiny_run
    run = tmp / "results/synthesis/physfit"
    out = tmp / "samples.npz"
    cmd = [sys.executable, str(REPO / "scripts/synthesize.py"), "--model"]
    cmd += [str(run / "seed0/dlow.onnx"), "--windows", str(run / "dataset.h5")]
    cmd += ["--dataset", "val/windows", "--index", "0", "3"]
    proc = subprocess.run([*cmd, "--samples-out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with np.load(out) as f:
        assert f["samples"].shape == (2, 5, 20, 45)  # windows, samples, future frames, features
        assert f["history"].shape == (2, 10, 45) and f["future"].shape == (2, 20, 45)
        assert np.isfinite(f["samples"]).all()


def test_tables_agree_with_a_plain_numpy_recomputation(tiny_run):
    """One chunk's table figures recomputed from the artifacts with numpy alone (not with
    physmotion.evaluation.metrics), and the dataset table's frame-weighted means from the chunk
    rows."""
    tmp, _ = tiny_run
    res = tmp / "results/tiny"
    chunk = res / "s02/02_01/c00"
    gt = Artifact(chunk / "ingest.h5").read("joints")
    metrics = pd.read_csv(chunk / "metrics.tsv", sep="\t")
    assert sorted(set(metrics["fps"])) == [25.0, 50.0]  # evaluate.extra_fps: [25]
    ev = [0, 1, 2, 4, 5, 7, 8, 12, 15, 16, 17, 18, 19, 20, 21]  # SPEC's 15 evaluation joints
    feet = [7, 8, 10, 11]
    # 50 fps: every frame; 25 fps: frames 0, 2, 4, ... of estimate and ground truth
    for fps, step in ((50.0, 1), (25.0, 2)):
        rows = metrics[metrics["fps"] == fps].set_index("stage")
        g = gt.astype(np.float64)[::step]
        assert (rows["frames"] == len(g)).all()
        for stage in ("smooth", "kinfit", "physfit"):
            pred = Artifact(chunk / f"{stage}.h5").read("joints").astype(np.float64)[::step]
            rel_p, rel_g = pred[:, ev] - pred[:, :1], g[:, ev] - g[:, :1]
            mpjpe = np.sqrt(((rel_p - rel_g) ** 2).sum(-1)).mean() * 1000
            root = np.sqrt(((pred[:, 0] - g[:, 0]) ** 2).sum(-1)).mean() * 1000
            speed_p = np.sqrt((np.diff(pred[:, ev], axis=0) ** 2).sum(-1))
            speed_g = np.sqrt((np.diff(g[:, ev], axis=0) ** 2).sum(-1))
            e_smooth = np.abs(speed_p - speed_g).mean() * 1000
            foot_z = np.abs(pred[:, feet, 2] - g[:, feet, 2]).mean() * 1000
            dxy = np.diff(pred[:, feet, :2], axis=0) - np.diff(g[:, feet, :2], axis=0)
            foot_vxy = np.sqrt((dxy**2).sum(-1)).mean() * 1000
            row = rows.loc[stage]
            for name, value in (
                ("mpjpe_mm", mpjpe),
                ("root_err_mm", root),
                ("e_smooth_mm", e_smooth),
                ("foot_z_err_mm", foot_z),
                ("foot_vxy_err_mm", foot_vxy),
            ):
                assert row[name] == pytest.approx(value, abs=2e-3), (fps, stage, name)
    # The dataset table: frame-weighted means of the chunk rows, per split and fps.
    by_chunk = pd.read_csv(res / "tables/estimation_by_chunk.tsv", sep="\t")
    table = pd.read_csv(res / "tables/estimation.tsv", sep="\t")
    for fps in (50.0, 25.0):
        sub = by_chunk[
            (by_chunk["split"] == "val")
            & (by_chunk["stage"] == "physfit")
            & (by_chunk["fps"] == fps)
        ]
        assert len(sub) == 2  # the val chunks s02/02_01/c00 and c01
        expected = np.average(sub["root_err_mm"], weights=sub["frames"])
        got = table[(table["split"] == "val") & (table["action"] == "all") & (table["fps"] == fps)]
        got = got[got["stage"] == "physfit"]
        assert got["frames"].item() == sub["frames"].sum()
        assert got["root_err_mm"].item() == pytest.approx(expected, rel=1e-6)
    md = (res / "tables/estimation.md").read_text()
    for fps in (50, 25):
        assert f"## split `val`, action `all`, {fps} fps" in md


def test_a_rerun_dlow_train_job_resumes_from_its_checkpoints(tiny_run):
    """Its checkpoints are no output: they outlive the job, and the re-run job resumes after
    their last epoch. (Last in this file: it re-runs a job of the module's run, then marks the
    run's outputs up to date again with --touch.)"""
    tmp, overlay = tiny_run
    run = tmp / "results/synthesis/gt/seed0"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "cvae_checkpoint.pt",
        "dlow_checkpoint.pt",
    ]
    (run / "models.pt").unlink()
    proc = _snakemake(tmp, str(run / "models.pt"), "--configfile", str(overlay))
    assert proc.returncode == 0, proc.stderr[-3000:]
    log = (tmp / "results/logs/synthesis/gt/seed0/dlow_train.log").read_text()
    assert "resuming cvae training after epoch 2" in log
    assert "resuming dlow training after epoch 2" in log
    assert (run / "models.pt").is_file()
    proc = _snakemake(tmp, "--configfile", str(overlay), "--touch")
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_kinfit_tuning_benchmark_runs_on_a_finished_run(tiny_run):
    # benchmarks/ smoke test (tests/test_benchmarks.py has those that need no run)
    tmp, _ = tiny_run
    out = run_benchmark(
        "kinfit_tuning.py",
        *("--results", str(tmp / "results/tiny"), "--iterations", "2", "--jobs", "1"),
        "--allow-val",
    )
    for chunk in ("s02/02_01/c00", "s16/16_35/c00"):
        assert chunk in out, out[-2000:]


def test_tune_kinfit_benchmark_prints_one_row_per_setting(tiny_run, tmp_path):
    tmp, _ = tiny_run
    settings = tmp_path / "settings.yaml"
    settings.write_text("- name: defaults\n- name: stiff\n  kinfit: {weights: {w_3d: 2.0}}\n")
    out = run_benchmark(
        "tune_kinfit.py",
        *("--results", str(tmp / "results"), "--settings", str(settings)),
        *("--iterations", "2", "--jobs", "1", "--per-chunk", "stiff"),
    )
    assert "| defaults | tiny | 1 |" in out and "| stiff | tiny | 1 |" in out, out[-2000:]
    assert "s16/16_35/c00" in out and "s02/02_01" not in out  # train only


def test_benchmark_report_reads_a_finished_run(tiny_run):
    tmp, _ = tiny_run
    out = run_benchmark(
        "benchmark_report.py",
        *("--results", str(tmp / "results"), "--datasets", "tiny", "--per-chunk", "val"),
    )
    # the tiny run cuts 02_01 (140 frames at 50 fps) into two chunks of 70
    assert "| tiny | val | 2 | 140 |" in out and "s02/02_01/c01" in out, out[-2000:]


def test_cluster_resources_benchmark_reads_a_finished_run(tiny_run):
    tmp, _ = tiny_run
    out = run_benchmark("cluster_resources.py", str(tmp / "results"))
    for rule in ("ingest", "kinfit", "physfit"):
        assert rule in out, out[-2000:]
