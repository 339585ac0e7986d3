"""The workflow on real video: the bundled Pose2Sim views through BlazePose, the fits, plots,
the overlay MP4 and the multi-view reference table (short fits; about a minute)."""

import subprocess
import sys
from pathlib import Path

import cv2
import pandas as pd
import pytest
import yaml

from physmotion.io.artifacts import Artifact

REPO = Path(__file__).resolve().parents[1]
VIDEO = REPO / "resources" / "video"
VIEWS = ("cam01", "cam02", "cam03")
pytestmark = pytest.mark.workflow


@pytest.fixture(scope="module")
def video_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("video_wf")
    mocap = tmp / "mocap.tsv"  # one train take for the priors only (fit: false)
    mocap.write_text(
        "subject\tsequence\taction\tfile\tsplit\tskeleton\n"
        "s16\t16_35\trunning\tdaz_retarget_24fps/16_35.bvh.gz\ttrain\tdaz\n"
    )
    sheet = tmp / "video.tsv"
    sheet.write_text(
        "subject\tsequence\taction\tfile\tsplit\tcamera\n"
        + "".join(
            f"p2s\t{v}\tbalancing\tpose2sim_demo_singleperson_{v}.mp4\tval\tint_{v}_img\n"
            for v in VIEWS
        )
    )
    with open(REPO / "config" / "video.yaml") as fh:
        cfg = yaml.safe_load(fh)
    cfg["results"] = str(tmp / "results")
    cfg["datasets"] = {
        "cmu": {"enabled": False},
        "mocap": {
            "format": "bvh",
            "root": str(REPO / "resources/cmu"),
            "sheet": str(mocap),
            "fit": False,
            "skeletons": {
                "daz": {"joint_map": "daz", "length_unit_m": 0.01, "drop_first_frame": True}
            },
        },
        "video": {
            **cfg["datasets"]["video"],
            "root": str(VIDEO),
            "sheet": str(sheet),
            "calibration": str(VIDEO / "pose2sim_demo_singleperson_Calib_scene.toml"),
        },
    }
    cfg["shape_space"] = {"datasets": ["mocap"]}
    cfg["pose_prior"] = {"datasets": ["mocap"]}
    cfg["kinfit"] |= {"iterations": 20, "progress": False}
    cfg["physfit"] = {"iterations": 10, "force_warmup_iterations": 5, "progress": False}
    cfg["export"] = {"enabled": False}
    overlay = tmp / "video.yaml"
    overlay.write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "--directory",
           str(tmp), "--cores", "2", "--configfile", str(overlay)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return tmp / "results"


def test_every_view_is_fitted_without_ground_truth(video_run):
    for view in VIEWS:
        chunk = video_run / "video" / "p2s" / view / "c00"
        assert not (chunk / "ingest.h5").exists()
        kp = Artifact(chunk / "keypoints.h5")
        assert kp.attrs["video_fps"] == pytest.approx(60.0)
        assert kp.read("keypoints2d").shape == (83, 24, 2)  # 99/60 s at 50 fps
        phys = Artifact(chunk / "physfit.h5")
        assert phys.read("contact/forces").shape == (83, 8, 3)
        assert (chunk / "plots" / "jitter.png").stat().st_size > 10_000
        metrics = pd.read_csv(chunk / "metrics.tsv", sep="\t")
        assert {"ik", "smooth", "kinfit", "physfit"} <= set(metrics["stage"])
    flipped = Artifact(video_run / "video/p2s/cam02/c00/keypoints.h5").read("video/flipped")
    assert flipped.sum() >= 20  # BlazePose's flip stretch, found


def test_overlay_mp4_shows_the_video_behind_the_fit(video_run):
    cap = cv2.VideoCapture(str(video_run / "video/p2s/cam03/c00/render.mp4"))
    ok, frame = cap.read()
    cap.release()
    assert ok
    h, w = frame.shape[:2]
    panel = frame[int(0.15 * h) : int(0.85 * h), int(0.70 * w) : int(0.98 * w)]
    # a video frame behind the skeleton: many distinct colours, not a white plot background
    assert panel.std() > 30 and (panel.reshape(-1, 3) < 200).all(axis=1).mean() > 0.5


def test_reference_table_scores_every_view_and_stage(video_run):
    table = pd.read_csv(video_run / "video/tables/reference.tsv", sep="\t")
    assert len(table) == 3 * 4
    assert set(table["view"]) == set(VIEWS)
    cam02 = table[table["view"] == "cam02"].iloc[0]
    assert cam02["flip_precision"] >= 0.8 and cam02["flip_recall"] >= 0.9
    assert (table["mpjpe_mm"] < 250).all()
    assert (video_run / "video/p2s/reference/reference.h5").is_file()
