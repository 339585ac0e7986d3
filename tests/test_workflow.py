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

from physmotion.io.artifacts import Artifact
from physmotion.kinematics import forward_kinematics_np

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
    }
    path = tmp / name
    path.write_text(yaml.safe_dump(cfg))
    return path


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


def test_tables_agree_with_a_plain_numpy_recomputation(tiny_run):
    """One chunk's table figures recomputed from the artifacts with numpy alone (not with
    physmotion.metrics), and the dataset table's frame-weighted means from the chunk rows."""
    tmp, _ = tiny_run
    res = tmp / "results/tiny"
    chunk = res / "s02/02_01/c00"
    gt = Artifact(chunk / "ingest.h5").read("joints")
    rows = pd.read_csv(chunk / "metrics.tsv", sep="\t").set_index("stage")
    ev = [0, 1, 2, 4, 5, 7, 8, 12, 15, 16, 17, 18, 19, 20, 21]  # SPEC's 15 evaluation joints
    feet = [7, 8, 10, 11]
    for stage in ("smooth", "kinfit", "physfit"):
        pred = Artifact(chunk / f"{stage}.h5").read("joints").astype(np.float64)
        g = gt.astype(np.float64)
        rel_p, rel_g = pred[:, ev] - pred[:, :1], g[:, ev] - g[:, :1]
        mpjpe = np.sqrt(((rel_p - rel_g) ** 2).sum(-1)).mean() * 1000
        root = np.sqrt(((pred[:, 0] - g[:, 0]) ** 2).sum(-1)).mean() * 1000
        speed_p = np.sqrt((np.diff(pred[:, ev], axis=0) ** 2).sum(-1))
        speed_g = np.sqrt((np.diff(g[:, ev], axis=0) ** 2).sum(-1))
        e_smooth = np.abs(speed_p - speed_g).mean() * 1000
        foot_z = np.abs(pred[:, feet, 2] - g[:, feet, 2]).mean() * 1000
        row = rows.loc[stage]
        for name, value in (
            ("mpjpe_mm", mpjpe),
            ("root_err_mm", root),
            ("e_smooth_mm", e_smooth),
            ("foot_z_err_mm", foot_z),
        ):
            assert row[name] == pytest.approx(value, abs=2e-3), (stage, name)
    # The dataset table: frame-weighted means of the chunk rows, per split.
    by_chunk = pd.read_csv(res / "tables/estimation_by_chunk.tsv", sep="\t")
    table = pd.read_csv(res / "tables/estimation.tsv", sep="\t")
    sub = by_chunk[(by_chunk["split"] == "val") & (by_chunk["stage"] == "physfit")]
    expected = np.average(sub["root_err_mm"], weights=sub["frames"])
    got = table[(table["split"] == "val") & (table["action"] == "all")]
    got = got[got["stage"] == "physfit"]["root_err_mm"].item()
    assert got == pytest.approx(expected, rel=1e-6)
