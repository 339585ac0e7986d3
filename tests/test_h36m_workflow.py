"""The Human3.6M protocol through the workflow, on fixtures in the real file formats: the whole
DAG of config/h36m.yaml planned from an archive with every take of S9 and S11, and a tiny run
(two takes, short fits) through the physics fit and the 25 fps evaluation."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from h36m_fixtures import OTHER_TAKES, PROTOCOL_TAKES, h36m_positions, write_cdf, write_npz

from physmotion.cameras.h36m import h36m_camera
from physmotion.datasets.h36m import CDF_DIR, NPZ_FILE
from physmotion.io.artifacts import Artifact

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.workflow


def _snakemake(tmp, *args, timeout=600):
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "--directory",
           str(tmp), "--cores", "2", *args]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_dry_run_plans_the_whole_protocol(tmp_path):
    walk = h36m_positions("walk")
    data = {
        subject: {t: walk[5 * i : 5 * i + 130] for i, t in enumerate(takes + OTHER_TAKES[subject])}
        for subject, takes in PROTOCOL_TAKES.items()
    }
    write_npz(tmp_path / NPZ_FILE, data)
    # config/h36m.yaml as it is, the bundled CMU data (the priors) found from elsewhere
    cmu = tmp_path / "cmu.yaml"
    cmu.write_text(
        yaml.safe_dump(
            {
                "datasets": {
                    "cmu": {
                        "root": str(REPO / "resources" / "cmu"),
                        "sheet": str(REPO / "resources" / "cmu" / "samples.tsv"),
                    }
                }
            }
        )
    )
    configs = ("--configfile", str(REPO / "config" / "h36m.yaml"), str(cmu))
    proc = _snakemake(tmp_path, "-n", *configs, "--config", f"h36m_root={tmp_path}")
    assert proc.returncode == 0, proc.stderr[-4000:]
    counts = dict(re.findall(r"^(\w+)\s+(\d+)$", proc.stdout, flags=re.M))
    takes = 20 + 19  # S9: 10 actions x 2 takes; S11: Directions has one take in the archive
    for rule in ("keypoints", "ik", "smooth", "kinfit", "physfit", "evaluate", "plots", "render"):
        assert int(counts[rule]) == takes, rule
    assert int(counts["ingest"]) == takes + 8  # + the bundled CMU train takes (the priors)
    assert int(counts["dlow_train"]) == 3  # gt, kinfit, physfit
    # without the data: the start-up error says which files to put where
    proc = _snakemake(tmp_path, "-n", *configs, "--config", f"h36m_root={tmp_path / 'nothing'}")
    assert proc.returncode != 0
    assert "data_3d_h36m.npz" in proc.stderr and "D3_Positions" in proc.stderr


def test_tiny_run_goes_through_the_physics_fit(tmp_path):
    walk, direct = h36m_positions("walk"), h36m_positions("direct")
    root = tmp_path / "h36m"
    write_cdf(root / "S9" / CDF_DIR / "Walking 1.cdf", walk[:120])
    write_cdf(root / "S11" / CDF_DIR / "Walking 1.cdf", direct[300:420])
    mocap = tmp_path / "mocap.tsv"  # one train take for the priors only (fit: false)
    mocap.write_text(
        "subject\tsequence\taction\tfile\tsplit\tskeleton\n"
        "s16\t16_35\trunning\tdaz_retarget_24fps/16_35.bvh.gz\ttrain\tdaz\n"
    )
    cfg = yaml.safe_load((REPO / "config" / "h36m.yaml").read_text())
    cfg["results"] = str(tmp_path / "results")
    cfg["datasets"] = {
        "cmu": {"enabled": False},
        "mocap": {
            "format": "bvh",
            "root": str(REPO / "resources" / "cmu"),
            "sheet": str(mocap),
            "fit": False,
            "skeletons": {
                "daz": {"joint_map": "daz", "length_unit_m": 0.01, "drop_first_frame": True}
            },
        },
        "h36m": {**cfg["datasets"]["h36m"], "actions": ["Walking"]},
    }
    cfg["shape_space"] = {"datasets": ["mocap"]}
    cfg["pose_prior"] = {"datasets": ["mocap"]}
    cfg["kinfit"] = {"iterations": 20, "progress": False}
    cfg["physfit"] = {"iterations": 10, "force_warmup_iterations": 5, "progress": False}
    cfg["ablations"] = []
    cfg["render"] = {"enabled": False}
    cfg["export"] = {"enabled": False}
    cfg["synthesis"] = {"enabled": False}
    overlay = tmp_path / "h36m_tiny.yaml"
    overlay.write_text(yaml.safe_dump(cfg))
    proc = _snakemake(tmp_path, "--configfile", str(overlay), "--config", f"h36m_root={root}")
    assert proc.returncode == 0, proc.stderr[-4000:]
    results = tmp_path / "results" / "h36m"
    for subject in ("S9", "S11"):
        chunk = results / subject / "Walking_1" / "c00"
        ingest = Artifact(chunk / "ingest.h5")
        assert ingest.attrs["source_format"] == "h36m" and ingest.read("joints").shape[0] == 120
        # the keypoints saw the subject through its real first camera, in the ingest's frame
        cam = h36m_camera(
            REPO / "resources" / "h36m" / "cameras.json", subject, "54138969",
            float(ingest.attrs["ground_shift_m"]),
        )  # fmt: skip
        np.testing.assert_allclose(Artifact(chunk / "keypoints.h5").read("camera/t"), cam.t)
        assert Artifact(chunk / "physfit.h5").read("contact/forces").shape == (120, 8, 3)
        metrics = pd.read_csv(chunk / "metrics.tsv", sep="\t")
        assert {"gt", "kinfit", "physfit"} <= set(metrics["stage"])
        assert set(metrics["fps"]) == {50, 25}
        assert metrics.loc[metrics["stage"] == "physfit", "mpjpe_mm"].notna().all()
    assert (results / "tables" / "estimation.md").is_file()
