"""What the Snakemake DAG is built from: one row per chunk of every enabled dataset.

Chunk counts come from the motion files' headers (frame count and rate), so the DAG is known
before any job runs and stays incremental without a checkpoint.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pandas as pd

from physmotion.errors import InputError
from physmotion.io.sheet import SPLITS, read_sheet
from physmotion.workflow.chunking import chunk_bounds, chunk_name
from physmotion.workflow.config import dataset_skeleton_options


def enabled_datasets(config: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    return {n: d for n, d in config["datasets"].items() if d.get("enabled", True)}


def fitted_datasets(config: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """The enabled datasets whose chunks are fitted (not ``fit: false``, priors only; not an
    empty ``fit_splits``)."""
    return {
        n: d
        for n, d in enabled_datasets(config).items()
        if d.get("fit", True) and d.get("fit_splits", SPLITS)
    }


def sequence_frames(path: str, fmt: str, options: Mapping[str, Any], fps: float) -> int:
    """Number of frames the ingest stage will produce for one sequence at ``fps``."""
    if fmt == "bvh":
        from physmotion.datasets.ingest import sequence_frame_count

        return sequence_frame_count(path, options, fps)
    if fmt == "video":
        from physmotion.keypoints.video import video_frame_count

        return video_frame_count(path, fps)
    if fmt == "trc":
        from physmotion.datasets.ingest import sequence_frame_count

        return sequence_frame_count(path, options, fps)
    if fmt == "h36m":
        from physmotion.datasets.h36m import H36M_FPS, frame_count
        from physmotion.signal.resample import resampled_frame_count

        return resampled_frame_count(frame_count(path, options.get("take", "")), H36M_FPS, fps)
    raise InputError(f"dataset format '{fmt}' is not supported")


def _synth_split(seq: pd.Series) -> str:
    value = seq.get("synth_split")
    return str(value) if isinstance(value, str) and value else str(seq["split"])


def dataset_root(name: str, dataset: Mapping[str, Any], config: Mapping[str, Any]) -> str:
    """The dataset's ``root``; for format h36m the top-level ``h36m_root`` where it has none."""
    root = dataset.get("root")
    if root:
        return str(root)
    if dataset.get("format") == "h36m":
        root = config.get("h36m_root")
        if not root:
            raise InputError(
                f"config: dataset {name} (format h36m) needs its Human3.6M folder: run with "
                "--config h36m_root=/path/to/h36m, the folder holding data_3d_h36m.npz or "
                "S9/MyPoseFeatures/D3_Positions/*.cdf (README 'Reproducing the paper on "
                "Human3.6M')"
            )
        return str(root)
    raise InputError(f"config: datasets.{name} has no `root`")


def dataset_sheet(name: str, dataset: Mapping[str, Any], config: Mapping[str, Any]) -> pd.DataFrame:
    """The dataset's checked sample sheet: read from ``sheet``, or generated from the files
    under the root (format h36m, :func:`physmotion.datasets.h36m.discover_sheet`)."""
    root = dataset_root(name, dataset, config)
    if dataset["format"] == "h36m":
        from physmotion.datasets.h36m import discover_sheet

        return discover_sheet(dataset, root)
    if not dataset.get("sheet"):
        raise InputError(f"config: datasets.{name} has no `sheet` (a TSV sample sheet)")
    return read_sheet(dataset["sheet"], root)


TRC_OPTION_KEYS = ("up_axis", "layout", "max_gap_s", "forces_cop_unit_m")
"""Dataset keys of format trc that the ingest stage reads (docs/datasets.md "Format trc")."""


def trc_options(dataset: Mapping[str, Any], path: str) -> dict:
    """The ingest options of one TRC: the dataset's trc keys with their defaults, and
    ``length_unit_m`` resolved (the dataset's, else the file's ``Units``) so the artifact
    records the file's frame (exports write results back in it)."""
    from physmotion.io.trc import trc_units, unit_to_m

    defaults = {"up_axis": "y", "layout": "auto", "max_gap_s": 0.1, "forces_cop_unit_m": 1.0}
    options: dict[str, Any] = {"format": "trc"}
    options |= {k: dataset.get(k, defaults[k]) for k in TRC_OPTION_KEYS}
    unit = dataset.get("length_unit_m")
    options["length_unit_m"] = float(unit) if unit else unit_to_m(trc_units(path), path)
    return options


def _skeleton_options(dataset: Mapping[str, Any], seq: pd.Series) -> dict:
    if dataset["format"] == "video":
        return {}
    if dataset["format"] == "trc":
        return trc_options(dataset, str(seq["path"]))
    if dataset["format"] == "h36m":
        from physmotion.datasets.h36m import source_options

        return source_options(str(seq.get("take") or ""))
    return dataset_skeleton_options(dataset, seq.get("skeleton") or None)


def build_chunk_table(config: Mapping[str, Any]) -> pd.DataFrame:
    """One row per chunk: dataset, subject, sequence, chunk, start, stop, and the sheet row."""
    rows = []
    fps = float(config["fps"])
    for name, ds in enabled_datasets(config).items():
        sheet = dataset_sheet(name, ds, config)
        for _, seq in sheet.iterrows():
            options = _skeleton_options(ds, seq)
            n = sequence_frames(seq["path"], ds["format"], options, fps)
            video = str(seq.get("video") or "")
            if video:  # h36m with keypoints from the video: the frames both cover
                n = min(n, sequence_frames(video, "video", {}, fps))
            if n < int(config["min_frames"]):
                where = (
                    f"sheet {ds['sheet']}, line {seq['line']}"
                    if ds.get("sheet")
                    else f"dataset {name}"
                )
                source = f"{seq['path']} (and {video})" if video else seq["path"]
                raise InputError(
                    f"{source}: sequence {seq['subject']}/{seq['sequence']} has {n} frames "
                    f"at {fps:g} fps, fewer than min_frames = {config['min_frames']} "
                    f"({where}): remove the row or lower min_frames"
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
                        # fit: false = only the priors learn from the dataset (no fit
                        # targets); fit_splits: only chunks of these splits are fitted
                        "fit": bool(ds.get("fit", True))
                        and seq["split"] in ds.get("fit_splits", SPLITS),
                        "camera": str(seq.get("camera") or ""),
                        # h36m with a video backend: the take's video (keypoints), else ""
                        "video": video,
                        # sheet columns `detections` / `forces`: resolved files, else ""
                        "detections": str(seq.get("detections_path") or ""),
                        "forces": str(seq.get("forces_path") or ""),
                    }
                )
    table = pd.DataFrame(rows)
    if table.empty:
        raise InputError("config: no enabled dataset has any sequence")
    return table.set_index(["dataset", "subject", "sequence", "chunk"], drop=False)
