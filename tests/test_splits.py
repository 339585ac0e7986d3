"""The test split, per-dataset fitting splits and presets, and the benchmark's sheet.

The benchmark's constraints (issue 21) are checked on the sheet itself against the default
sheet and the BVH headers' frame counts, not against anything the workflow computed.
"""

from __future__ import annotations

import gzip
import math

import pandas as pd
from conftest import REPO

from physmotion.evaluation.estimation import estimation_markdown, summarize
from physmotion.io.sheet import read_sheet
from physmotion.workflow.config import dataset_keypoints_section
from physmotion.workflow.dag import build_chunk_table

FULL = REPO / "resources" / "cmu_full"
DEFAULT_SUBJECTS = {"s02", "s07", "s09", "s13", "s16", "s18", "s39", "s113", "s131"}


def _seconds(path) -> float:
    """Duration of a BVH (.gz) from its header: Frames x Frame Time."""
    with gzip.open(path, "rt") as fh:
        for line in fh:
            if line.startswith("Frames:"):
                frames = int(line.split()[1])
            elif line.startswith("Frame Time:"):
                return frames * float(line.split()[2])
    raise AssertionError(path)


def test_the_benchmark_sheet_holds_out_enough_subjects_and_actions():
    sheet = read_sheet(FULL / "benchmark.tsv", FULL)
    default = set(read_sheet(REPO / "resources/cmu/samples.tsv", REPO / "resources/cmu")["subject"])
    assert default == DEFAULT_SUBJECTS
    held = sheet[sheet["split"].isin(["val", "test"])]
    train = set(sheet.loc[sheet["split"] == "train", "subject"])
    assert not set(held["subject"]) & (DEFAULT_SUBJECTS | train)
    assert held["subject"].nunique() >= 15
    chunks = {"val": 0, "test": 0}
    for _, row in held.iterrows():
        chunks[row["split"]] += math.ceil(_seconds(row["path"]) * 50 / 1000)  # <= 20 s each
    assert sum(chunks.values()) >= 40
    assert abs(chunks["val"] - chunks["test"]) <= 2  # half val, half test
    for split in ("val", "test"):
        assert sheet.loc[sheet["split"] == split, "action"].nunique() >= 8
    tune = read_sheet(FULL / "benchmark_tune.tsv", FULL)
    assert set(tune["split"]) == {"train"} and set(tune["subject"]) <= train


def _tiny_config(tmp_path, **dataset):
    src = REPO / "resources" / "cmu" / "daz_retarget_24fps"
    rows = [("s1", "a", "walking", "16_15.bvh.gz", "train"),
            ("s2", "b", "running", "16_35.bvh.gz", "val"),
            ("s3", "c", "jumping", "16_01.bvh.gz", "test")]  # fmt: skip
    sheet = tmp_path / "sheet.tsv"
    sheet.write_text(
        "subject\tsequence\taction\tfile\tsplit\n" + "".join("\t".join(r) + "\n" for r in rows)
    )
    daz = {"joint_map": "daz", "length_unit_m": 0.01, "up_axis": "y", "drop_first_frame": True}
    ds = {"format": "bvh", "root": str(src), "sheet": str(sheet), "skeleton": "daz",
          "skeletons": {"daz": daz}, **dataset}  # fmt: skip
    return {"fps": 50, "chunk_frames": 2000, "min_frames": 50, "datasets": {"d": ds}}


def test_fit_splits_names_the_fitted_chunks(tmp_path):
    every = build_chunk_table(_tiny_config(tmp_path))
    assert list(every["fit"]) == [True, True, True]
    held = build_chunk_table(_tiny_config(tmp_path, fit_splits=["val", "test"]))
    assert dict(zip(held["split"], held["fit"], strict=True)) == {
        "train": False, "val": True, "test": True
    }  # fmt: skip


def test_tables_list_val_then_test_then_train():
    per_chunk = pd.DataFrame(
        [
            {"split": s, "action": "walking", "stage": "kinfit", "frames": 100, "mpjpe_mm": m}
            for s, m in (("train", 50.0), ("test", 70.0), ("val", 60.0))
        ]
    )
    summary = summarize(per_chunk, ["kinfit"])
    assert list(dict.fromkeys(summary["split"])) == ["val", "test", "train"]
    text = estimation_markdown(summary, "d", 50.0)
    assert text.index("split `val`") < text.index("split `test`") < text.index("split `train`")


def test_a_dataset_preset_and_noise_replace_the_sections():
    section = {"backend": "simulated", "preset": "hmr", "noise": {"white_2d_h": 0.01}}
    assert dataset_keypoints_section(section, {"format": "bvh"}) == section
    out = dataset_keypoints_section(section, {"preset": "blazepose", "noise": {"flip_rate_hz": 0}})
    assert out["preset"] == "blazepose"
    assert out["noise"] == {"white_2d_h": 0.01, "flip_rate_hz": 0}
    assert section["preset"] == "hmr"  # the config itself is not changed
