"""Backend ``precomputed`` through the workflow: a take's simulated keypoints, converted to a
JSON-lines detections file by scripts/convert_keypoints.py, fitted as a second dataset; its
chunk runs through ik, smooth, kinfit, physfit and the evaluation against the ground truth and
gives the simulated dataset's figures exactly (the same detections, the same fits)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from physmotion.io.artifacts import Artifact

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.workflow
TAKE = "daz_retarget_24fps/16_35.bvh.gz"  # 65 frames at 50 fps: one chunk
HEADER = "subject\tsequence\taction\tfile\tsplit\tskeleton"


def _snakemake(tmp: Path, config: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "--directory",
           str(tmp), "--cores", "1", *args, "--configfile", str(config)]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


def _config(tmp: Path, name: str, datasets: dict) -> Path:
    daz = {"daz": {"joint_map": "daz", "length_unit_m": 0.01, "drop_first_frame": True}}
    cfg = {
        "results": str(tmp / "results"),
        "datasets": {"cmu": {"enabled": False}}
        | {
            n: {"format": "bvh", "root": str(tmp / "root"), "skeletons": daz, **d}
            for n, d in datasets.items()
        },
        "shape_space": {"datasets": ["sim"]},
        "pose_prior": {"datasets": ["sim"]},
        # short fits, no extras: the test is about the keypoints' origin
        "kinfit": {"iterations": 20, "progress": False},
        "physfit": {"iterations": 10, "force_warmup_iterations": 5, "progress": False},
        "ablations": [],
        "render": {"enabled": False},
        "export": {"enabled": False},
        "synthesis": {"enabled": False},
    }
    path = tmp / name
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("precomputed")
    root = tmp / "root"
    (root / "daz_retarget_24fps").mkdir(parents=True)
    (root / TAKE).symlink_to(REPO / "resources" / "cmu" / TAKE)
    row = f"s16\t16_35\trunning\t{TAKE}\ttrain\tdaz"
    (root / "sim.tsv").write_text(f"{HEADER}\n{row}\n")
    (root / "pre.tsv").write_text(f"{HEADER}\tdetections\n{row}\tdetections/16_35.jsonl\n")
    sim = {"sheet": str(root / "sim.tsv")}
    pre = {"sheet": str(root / "pre.tsv"), "backend": "precomputed"}
    # 1. the simulated detections of the take
    first = _config(tmp, "sim.yaml", {"sim": sim})
    chunk = tmp / "results" / "sim" / "s16" / "16_35" / "c00"
    proc = _snakemake(tmp, first, str(chunk / "keypoints.h5"))
    assert proc.returncode == 0, proc.stderr[-4000:]
    # 2. converted into a detections file, the sheet's `detections` column
    out = root / "detections" / "16_35.jsonl"
    cmd = [sys.executable, str(REPO / "scripts" / "convert_keypoints.py"),
           str(chunk / "keypoints.h5"), "--format", "jsonl", "-o", str(out)]  # fmt: skip
    conv = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert conv.returncode == 0, conv.stderr
    # 3. both datasets through the whole workflow
    both = _config(tmp, "both.yaml", {"sim": sim, "pre": pre})
    proc = _snakemake(tmp, both)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return tmp, both


def test_the_file_backed_chunk_reaches_the_evaluation_with_the_same_figures(runs):
    tmp, _ = runs
    res = tmp / "results"
    sim, pre = (res / d / "s16" / "16_35" / "c00" for d in ("sim", "pre"))
    a, b = Artifact(sim / "keypoints.h5"), Artifact(pre / "keypoints.h5")
    assert b.attrs["backend"] == "precomputed" and b.attrs["layout"] == "physmotion24"
    for name in ("keypoints2d", "keypoints3d", "confidence", "camera/K", "camera/R", "camera/t"):
        np.testing.assert_array_equal(b.read(name), a.read(name), err_msg=name)
    for stage in ("ik", "smooth", "kinfit", "physfit"):
        assert (pre / f"{stage}.h5").is_file(), stage
    m_sim, m_pre = (pd.read_csv(c / "metrics.tsv", sep="\t") for c in (sim, pre))
    assert {"gt", "ik", "smooth", "kinfit", "physfit"} <= set(m_pre["stage"])
    fitted = m_pre[m_pre["stage"] != "gt"]
    assert fitted["mpjpe_mm"].notna().all() and (fitted["mpjpe_mm"] < 200).all()
    cols = ["mpjpe_mm", "root_err_mm", "e_smooth_mm", "foot_skate_mm"]
    np.testing.assert_allclose(m_pre[cols].to_numpy(), m_sim[cols].to_numpy(), rtol=1e-6)
    assert (res / "pre" / "tables" / "estimation.md").is_file()


def test_simulator_settings_do_not_rerun_the_file_backed_chunk(runs):
    tmp, both = runs
    proc = _snakemake(tmp, both, "-n", "--config", "keypoints={preset: blazepose}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = proc.stdout + proc.stderr
    assert "sim/s16/16_35/c00/keypoints.h5" in jobs
    assert "pre/s16/16_35/c00/keypoints.h5" not in jobs


def test_a_sequence_without_a_detections_file_stops_the_run_at_start_up(runs):
    tmp, _ = runs
    root = tmp / "root"
    (root / "none.tsv").write_text(
        f"{HEADER}\tdetections\ns16\t16_35\trunning\t{TAKE}\ttrain\tdaz\t\n"
    )
    sim = {"sheet": str(root / "sim.tsv")}
    bad = _config(tmp, "bad.yaml", {"sim": sim, "pre": {"sheet": str(root / "none.tsv"),
                                                       "backend": "precomputed"}})  # fmt: skip
    proc = _snakemake(tmp, bad, "-n")
    assert proc.returncode != 0
    assert "no detections file for s16/16_35" in proc.stderr and "none.tsv" in proc.stderr
