"""The cluster resource model (docs/cluster.md "Resources"): measured job cost per rule.

Reads the Snakemake benchmark files of finished runs ({results}/benchmarks/**/<rule>.tsv:
``cpu_time`` and wall ``s`` in seconds, peak resident memory ``max_rss`` in MB) and, for the
per-chunk rules, the chunk's frames and fit iterations from its artifacts next to them; fits
``cpu_time = a + b * work`` and ``max_rss = c + d * frames`` by least squares per rule (work:
physmotion.workflow.cluster.work_frames, frames times the fit's iterations relative to the
default's) and prints, per rule, the largest measurements, the fit, and the largest ratios of
measured to requested (physmotion.workflow.cluster.request): CPU time / runtime, wall time / runtime
and RSS / mem_mb (below 1: the request covers every measured job).

    python benchmarks/cluster_resources.py [results folder ...]
    # default: results, results/full, results/video, results/video_onnx
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import h5py
import numpy as np
import pandas as pd

from physmotion.synthesis.settings import default_schedule
from physmotion.workflow import cluster

ROOT = Path(__file__).resolve().parents[1]
# the default and full runs, and the video demo (the pose model on video: keypoints_video)
DEFAULT_RESULTS = ("results", "results/full", "results/video", "results/video_onnx")


def _attrs(chunk_dir: Path) -> dict:
    """frames of the chunk, whether its keypoints come from video, the fits' iterations."""
    out: dict = {}
    for name in ("ingest", "keypoints", "smooth"):
        path = chunk_dir / f"{name}.h5"
        if path.exists():
            with h5py.File(path, "r") as f:
                out.setdefault("frames", int(f.attrs["frames"]))
                if name == "keypoints":
                    out["video"] = "video_path" in f.attrs
    for stage in ("kinfit", "physfit"):
        path = chunk_dir / f"{stage}.h5"
        if path.exists():
            with h5py.File(path, "r") as f:
                conf = json.loads(f.attrs["config"])
                conf = conf.get(stage, conf)  # physfit.h5 keeps both sections
                out[f"{stage}_iterations"] = int(conf["iterations"])
                if stage == "physfit":
                    out["force_warmup_iterations"] = int(conf.get("force_warmup_iterations", 0))
    return out


def collect(results_dirs: list[Path]) -> pd.DataFrame:
    rows = []
    for res in results_dirs:
        bench = res / "benchmarks"
        for tsv in sorted(bench.rglob("*.tsv")):
            rel = tsv.relative_to(bench)
            try:
                table = pd.read_csv(tsv, sep="\t")
            except (pd.errors.EmptyDataError, pd.errors.ParserError):
                continue
            if table.empty:
                continue
            row = {
                "results": str(res),
                "rule": tsv.stem,
                "path": str(rel.parent),
                "s": float(table["s"].max()),
                "max_rss": float(pd.to_numeric(table["max_rss"], errors="coerce").max()),
                "cpu_time": float(pd.to_numeric(table["cpu_time"], errors="coerce").max()),
                "mean_load": float(pd.to_numeric(table["mean_load"], errors="coerce").max()),
            }
            parts = rel.parts
            if len(parts) == 5 and parts[3].startswith("c"):  # dataset/subject/sequence/chunk
                row |= _attrs(res.joinpath(*parts[:4]))
            rows.append(row)
    return pd.DataFrame(rows)


def _train_frames(results: Path) -> int:
    with h5py.File(results / "priors/pose_prior.h5", "r") as f:
        return int(f.attrs["train_frames"])


def _default_windows() -> int:
    t = default_schedule()
    return t.vae_epochs * t.vae_samples_per_epoch + t.dlow_epochs * t.dlow_samples_per_epoch


def _rule_key(row) -> str:
    if row["rule"] == "keypoints" and row.get("video") is True:
        return "keypoints_video"
    return row["rule"]


def _work(row) -> float:
    """The measured job's work frames (physmotion.workflow.cluster.work_frames; renders: 20 s
    cap)."""
    its = {k: row.get(k) for k in ("kinfit_iterations", "physfit_iterations")}
    its = {k: (None if pd.isna(v) else v) for k, v in its.items()}
    return cluster.work_frames(
        row["rule"],
        row["frames"],
        kinfit_iterations=its["kinfit_iterations"],
        physfit_iterations=its["physfit_iterations"],
        force_warmup_iterations=row.get("force_warmup_iterations"),
        render_frames=min(row["frames"], 20 * 50),
    )


def fit(df: pd.DataFrame) -> pd.DataFrame:
    """Per rule: jobs, largest CPU time and RSS, the least-squares fit against the work
    frames (per-chunk rules), and the largest measured/requested ratios of the model's
    requests (runtime against CPU and wall time, mem_mb against RSS): below 1 = covered."""
    out = []
    df = df.copy()
    df["key"] = df.apply(_rule_key, axis=1)
    for key, sub in sorted(df.groupby("key"), key=lambda kv: kv[0]):
        if key not in cluster.MODELS:
            continue
        sub = sub.dropna(subset=["cpu_time"])
        entry = {
            "rule": key,
            "jobs": len(sub),
            "max_cpu_s": sub["cpu_time"].max(),
            "max_wall_s": sub["s"].max(),
            "max_rss_mb": sub["max_rss"].max(),
        }
        per_chunk = "frames" in sub and sub["frames"].notna().all()
        if per_chunk:
            work = sub.apply(_work, axis=1).to_numpy(float)
            frames = sub["frames"].to_numpy(float)
            entry["max_frames"] = int(frames.max())
            if len(sub) >= 3 and np.ptp(work) > 0:
                b, a = np.polyfit(work, sub["cpu_time"].to_numpy(float), 1)
                d, c = np.polyfit(frames, sub["max_rss"].to_numpy(float), 1)
                entry |= {
                    "fit_cpu_s": a,
                    "fit_cpu_s_per_k": 1000 * b,
                    "fit_rss_mb": c,
                    "fit_rss_mb_per_k": 1000 * d,
                }
            reqs = [cluster.request(key, f, work=w) for f, w in zip(frames, work, strict=True)]
        elif key == "pose_prior":  # per train frame: the run's, from its prior
            reqs = [cluster.request(key, _train_frames(Path(r))) for r in sub["results"]]
        elif key == "dlow_train":  # every measured training ran the default schedule
            reqs = [cluster.request(key, 0, work=_default_windows())] * len(sub)
        else:
            reqs = [cluster.request(key, 0)] * len(sub)
        runtime_s = np.array([60 * q["runtime"] for q in reqs])
        mem = np.array([q["mem_mb"] for q in reqs])
        entry["cpu/runtime"] = float(np.max(sub["cpu_time"].to_numpy() / runtime_s))
        entry["wall/runtime"] = float(np.max(sub["s"].to_numpy() / runtime_s))
        entry["rss/mem_mb"] = float(np.max(sub["max_rss"].to_numpy() / mem))
        out.append(entry)
    return pd.DataFrame(out).set_index("rule")


def main(argv: list[str]) -> None:
    dirs = [Path(a) for a in argv] or [ROOT / d for d in DEFAULT_RESULTS]
    df = collect(dirs)
    pd.set_option("display.width", 200)
    pd.set_option("display.max_columns", 20)
    print(fit(df).round(3).to_string())


if __name__ == "__main__":
    main(sys.argv[1:])
