"""The benchmark's figures (docs/kinfit.md "The benchmark's val and test"; README).

Reads the per-chunk tables of a finished benchmark run (``config/benchmark.yaml``:
``results/benchmark/{bench_hmr,bench_blazepose}/tables/estimation_by_chunk.tsv``) and prints,
per preset and split, the frame-weighted MPJPE, root error and e_smooth of the smoothed input,
the kinematic and the physics fit, the kinematic fit's gain, the chunks where a fit is not
better than its smoothed input (MPJPE or root error), and the per-chunk table of one split.

    python benchmarks/benchmark_report.py [--results results/benchmark] [--per-chunk test]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
DATASETS = ("bench_hmr", "bench_blazepose")
STAGES = ("smooth", "kinfit", "physfit")
METRICS = ("mpjpe_mm", "root_err_mm", "e_smooth_mm")
FAIL_METRICS = ("mpjpe_mm", "root_err_mm")


def per_chunk(results: Path, dataset: str, fps: float = 50.0) -> pd.DataFrame:
    """One row per chunk: frames and every stage's metrics at the working rate."""
    path = results / dataset / "tables" / "estimation_by_chunk.tsv"
    if not path.is_file():
        sys.exit(f"{path}: missing (run snakemake --configfile config/benchmark.yaml first)")
    table = pd.read_csv(path, sep="\t", comment="#")
    if "fps" in table:
        table = table[np.isclose(table["fps"].astype(float), fps)]
    table = table[table["stage"].isin(STAGES)].copy()
    table["chunk_name"] = table["subject"] + "/" + table["sequence"] + "/" + table["chunk"]
    wide = table.pivot_table(
        index=["split", "action", "chunk_name"], columns="stage", values=list(METRICS)
    )
    frames = table.groupby("chunk_name")["frames"].max()
    wide.columns = [f"{stage}_{metric}" for metric, stage in wide.columns]
    wide = wide.reset_index()
    wide["frames"] = wide["chunk_name"].map(frames)
    return wide


def weighted(rows: pd.DataFrame, column: str) -> float:
    return float(np.average(rows[column], weights=rows["frames"]))


def fails(rows: pd.DataFrame, stage: str) -> list[str]:
    out = []
    for _, r in rows.iterrows():
        worse = [m.split("_")[0] for m in FAIL_METRICS if r[f"{stage}_{m}"] >= r[f"smooth_{m}"]]
        if worse:
            out.append(f"{r['chunk_name']} {'+'.join(worse)}")
    return out


def summary(tables: dict[str, pd.DataFrame]) -> list[str]:
    lines = [
        "| preset | split | chunks | frames | MPJPE smooth / kinfit / physfit | kinfit gain | "
        "root error smooth / kinfit / physfit | e_smooth smooth / kinfit / physfit | "
        "kinfit not better | physfit not better |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for dataset, table in tables.items():
        for split in ("val", "test"):
            rows = table[table["split"] == split]
            if rows.empty:
                continue
            cells = [
                " / ".join(f"{weighted(rows, f'{s}_{m}'):.1f}" for s in STAGES) for m in METRICS
            ]
            gain = 1 - weighted(rows, "kinfit_mpjpe_mm") / weighted(rows, "smooth_mpjpe_mm")
            kf, pf = fails(rows, "kinfit"), fails(rows, "physfit")
            lines.append(
                f"| {dataset.removeprefix('bench_')} | {split} | {len(rows)} | "
                f"{int(rows['frames'].sum())} | {cells[0]} | {100 * gain:.1f} % | {cells[1]} | "
                f"{cells[2]} | {len(kf)}: {', '.join(kf) or '-'} | {len(pf)}: "
                f"{', '.join(pf) or '-'} |"
            )
    return lines


def chunk_table(tables: dict[str, pd.DataFrame], split: str) -> list[str]:
    lines = [
        "| preset | chunk | action | frames | MPJPE smooth / kinfit / physfit | "
        "root smooth / kinfit / physfit | kinfit not better |",
        "|---|---|---|---|---|---|---|",
    ]
    for dataset, table in tables.items():
        for _, r in table[table["split"] == split].iterrows():
            mp = " / ".join(f"{r[f'{s}_mpjpe_mm']:.1f}" for s in STAGES)
            ro = " / ".join(f"{r[f'{s}_root_err_mm']:.1f}" for s in STAGES)
            worse = [m.split("_")[0] for m in FAIL_METRICS if r[f"kinfit_{m}"] >= r[f"smooth_{m}"]]
            lines.append(
                f"| {dataset.removeprefix('bench_')} | {r['chunk_name']} | {r['action']} | "
                f"{int(r['frames'])} | {mp} | {ro} | {', '.join(worse) or '-'} |"
            )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=REPO / "results" / "benchmark")
    ap.add_argument("--datasets", nargs="+", default=list(DATASETS))
    ap.add_argument("--per-chunk", default="test", help="the split of the per-chunk table")
    a = ap.parse_args()
    tables = {d: per_chunk(a.results, d) for d in a.datasets}
    print("\n".join(summary(tables)))
    if a.per_chunk:
        print(f"\nper chunk, split {a.per_chunk}:\n")
        print("\n".join(chunk_table(tables, a.per_chunk)))


if __name__ == "__main__":
    main()
