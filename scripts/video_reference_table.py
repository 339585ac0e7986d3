"""video_reference_table: every monocular fit of the reference views vs the triangulation.

``snakemake.input``: ``references`` (reference.h5 per subject) and ``chunks`` (each chunk's
keypoints.h5 and its ``stages`` artifacts); ``snakemake.output``: ``md`` and ``tsv``;
``snakemake.params.options``: ``dataset``, ``stages``, ``views`` (docs/video.md "Reference").
"""

import logging
from pathlib import Path
from typing import Any

import pandas as pd

from physmotion.evaluation import plausibility as pl
from physmotion.evaluation.feet import lowest_point_heights
from physmotion.evaluation.video_reference import (
    evaluate_against_reference,
    flip_detection_scores,
    read_reference,
)
from physmotion.io.artifacts import Artifact
from physmotion.io.atomic import atomic_text
from physmotion.io.tables import markdown_table
from physmotion.workflow.stage import run_stage

MOTION = ("root_pos", "root_quat", "local_quat", "bone_lengths")
COLUMNS = [
    "view",
    "stage",
    "mpjpe_mm",
    "root_err_mm",
    "stance_foot_height_mean_mm",
    "stance_foot_height_max_mm",
    "stance_foot_within_target",
    "flip_precision",
    "flip_recall",
]


def chunk_rows(chunk: Path, stages: list[str], references: dict[str, Any]) -> list[dict]:
    kp = Artifact(chunk / "keypoints.h5")
    subject, view = str(kp.attrs["subject"]), str(kp.attrs["sequence"])
    ref = references[subject]
    views = list(ref.views)
    if view not in views:
        return []
    start_s = int(kp.attrs.get("chunk_start", 0)) / kp.fps
    # the monocular flip detector (video rate) against the triangulation's labels of this view
    frames = kp.read("video/frames").astype(int)
    inside = frames < ref.flips.shape[0]
    precision, recall = flip_detection_scores(
        kp.read("video/flipped")[inside], ref.flips[frames[inside], views.index(view)]
    )
    rows = []
    for stage in stages:
        art = Artifact(chunk / f"{stage}.h5")
        soles = lowest_point_heights(
            pl.contact_points_from_motion(**{n: art.read(n) for n in MOTION})
        )
        m = evaluate_against_reference(
            art.read("joints"), art.fps, ref, start_s=start_s, foot_heights=soles
        )
        rows.append(
            {"view": view, "stage": stage, **m, "flip_precision": precision, "flip_recall": recall}
        )
    return rows


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    references = {}
    for path in snakemake.input.references:
        ref = read_reference(path)
        references[Path(path).parent.parent.name] = ref
    chunk_dirs = sorted({Path(p).parent for p in snakemake.input.chunks})
    rows = [r for c in chunk_dirs for r in chunk_rows(c, list(opts["stages"]), references)]
    table = pd.DataFrame(rows)
    with atomic_text(snakemake.output.tsv) as fh:
        table.to_csv(fh, sep="\t", index=False)
    fmt = {c: 1 for c in COLUMNS} | {
        "stance_foot_within_target": 2,
        "flip_precision": 2,
        "flip_recall": 2,
    }
    text = [
        f"# Monocular fits vs the multi-view reference: dataset {opts['dataset']}",
        "",
        "Each view fitted alone; the reference triangulates BlazePose on all of "
        f'{", ".join(opts["views"])} with the calibration (docs/video.md "Reference"). '
        "Errors in mm, world frame; the stance foot height is the sole's (lowest contact "
        "point's) height above the calibrated floor while the reference has that foot in "
        "stance; within_target: the share of those frames within 3 cm of the floor. Flip "
        "precision/recall: the monocular left/right flip detector against the flips the "
        "triangulation finds in that view (n/a: none to find or none found).",
        "",
        *markdown_table(table, COLUMNS, fmt),
        "",
    ]
    with atomic_text(snakemake.output.md) as fh:
        fh.write("\n".join(text))
    log.info("%d rows -> %s", len(table), snakemake.output.md)


run_stage(snakemake, main)
