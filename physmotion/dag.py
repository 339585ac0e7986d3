"""What the Snakemake DAG is built from: one row per chunk of every enabled dataset.

Chunk counts come from the motion files' headers (frame count and rate), so the DAG is known
before any job runs and stays incremental without a checkpoint.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pandas as pd

from physmotion.chunking import chunk_bounds, chunk_name
from physmotion.config import dataset_skeleton_options
from physmotion.errors import InputError
from physmotion.io.sheet import read_sheet


def enabled_datasets(config: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    return {n: d for n, d in config["datasets"].items() if d.get("enabled", True)}


def fitted_datasets(config: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """The enabled datasets whose chunks are fitted (not ``fit: false``, priors only)."""
    return {n: d for n, d in enabled_datasets(config).items() if d.get("fit", True)}


def sequence_frames(path: str, fmt: str, options: Mapping[str, Any], fps: float) -> int:
    """Number of frames the ingest stage will produce for one sequence at ``fps``."""
    if fmt == "bvh":
        from physmotion.ingest import sequence_frame_count

        return sequence_frame_count(path, options, fps)
    if fmt == "video":
        from physmotion.video_keypoints import video_frame_count

        return video_frame_count(path, fps)
    raise InputError(f"dataset format '{fmt}' is not supported")


def _synth_split(seq: pd.Series) -> str:
    value = seq.get("synth_split")
    return str(value) if isinstance(value, str) and value else str(seq["split"])


def build_chunk_table(config: Mapping[str, Any]) -> pd.DataFrame:
    """One row per chunk: dataset, subject, sequence, chunk, start, stop, and the sheet row."""
    rows = []
    fps = float(config["fps"])
    for name, ds in enabled_datasets(config).items():
        sheet = read_sheet(ds["sheet"], ds["root"])
        for _, seq in sheet.iterrows():
            if ds["format"] == "video":
                options = {}
            else:
                options = dataset_skeleton_options(ds, seq.get("skeleton") or None)
            n = sequence_frames(seq["path"], ds["format"], options, fps)
            if n < int(config["min_frames"]):
                raise InputError(
                    f"{seq['path']}: sequence {seq['subject']}/{seq['sequence']} has {n} frames "
                    f"at {fps:g} fps, fewer than min_frames = {config['min_frames']} "
                    f"(sheet {ds['sheet']}, line {seq['line']}): remove the row or lower min_frames"
                )
            for i, (start, stop) in enumerate(chunk_bounds(n, int(config["chunk_frames"]))):
                rows.append(
                    {
                        "dataset": name,
                        "subject": seq["subject"],
                        "sequence": seq["sequence"],
                        "chunk": chunk_name(i),
                        "start": start,
                        "stop": stop,
                        "sequence_frames": n,
                        "action": seq["action"],
                        "split": seq["split"],
                        # synthesis split where the sheet gives one (SPEC), else the split
                        "synth_split": _synth_split(seq),
                        "path": seq["path"],
                        "format": ds["format"],
                        "skeleton_options": options,
                        "ground_offset_m": float(ds.get("ground_offset_m", 0.0)),
                        # fit: false = only the priors learn from the dataset (no fit targets)
                        "fit": bool(ds.get("fit", True)),
                        "camera": str(seq.get("camera") or ""),
                    }
                )
    table = pd.DataFrame(rows)
    if table.empty:
        raise InputError("config: no enabled dataset has any sequence")
    return table.set_index(["dataset", "subject", "sequence", "chunk"], drop=False)
