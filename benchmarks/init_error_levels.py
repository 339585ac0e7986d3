"""Initialisation error levels of the simulated detections, per noise preset, over seeds.

Runs the workflow's own stage functions (ingest -> keypoints -> ik -> smooth -> evaluate) on
every sequence of the bundled sample sheet for each preset and several seeds, and prints the
frame-weighted MPJPE, root error and e_smooth of the raw IK and the smoothed init, with their
range over seeds. This is how the `hmr` defaults were checked against the target (raw IK MPJPE
70-90 mm, e_smooth >= 8 mm; paper Table 3, HMR 78.9 / 204.2 / 11.2).

    python benchmarks/init_error_levels.py [--seeds 4] [--presets hmr blazepose] [--split val]
        [--sequences N]   # only the first N sequences of the sheet (a quick check)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import pandas as pd
import torch
import yaml

from physmotion.body.ik import make_ik_artifact
from physmotion.datasets.ingest import sequence_frame_count, write_ingest_chunk
from physmotion.evaluation.estimation import evaluate_chunk
from physmotion.fitting.smoothing import make_smooth_artifact
from physmotion.io.sheet import read_sheet
from physmotion.keypoints.simulated_stage import make_keypoints_artifact
from physmotion.workflow.config import dataset_skeleton_options

REPO = Path(__file__).resolve().parents[1]
METRICS = ("mpjpe_mm", "root_err_mm", "e_smooth_mm", "sigma_smooth_mm")


def ingest_sheet(
    config: dict, tmp: Path, split: str | None = None, sequences: int | None = None
) -> list[tuple[Path, dict]]:
    """Every sequence of the default sheet (of ``split``; its first ``sequences``) ingested
    whole as chunk c00 into ``tmp``: (ingest.h5, metadata) per sequence (also
    benchmarks/calibrate_keypoints.py)."""
    ds = config["datasets"]["cmu"]
    sheet = read_sheet(REPO / ds["sheet"], REPO / ds["root"])
    if split:
        sheet = sheet[sheet["split"] == split]
    if sequences is not None:
        sheet = sheet.head(sequences)
    out = []
    for _, seq in sheet.iterrows():
        opts = dataset_skeleton_options(ds, seq["skeleton"])
        n = sequence_frame_count(seq["path"], opts, config["fps"])
        meta = {k: seq[k] for k in ("subject", "sequence", "action", "split")}
        meta.update(dataset="cmu", chunk="c00")
        gt = tmp / f"{seq['sequence']}_ingest.h5"
        write_ingest_chunk(
            gt, seq["path"], opts, config["ingest"], config["fps"], 0.0, 0, n,
            config["min_frames"], meta,
        )  # fmt: skip
        out.append((gt, meta))
    return out


def run(
    presets: list[str], seeds: int, split: str | None, sequences: int | None = None
) -> pd.DataFrame:
    config = yaml.safe_load((REPO / "config.yaml").read_text())
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for gt, meta in ingest_sheet(config, tmp, split, sequences):
            for preset in presets:
                for seed in range(seeds):
                    kp_cfg = {**config["keypoints"], "preset": preset, "seed": seed}
                    kp, ik, sm = (tmp / f"{meta['sequence']}_{s}.h5" for s in ("kp", "ik", "sm"))
                    make_keypoints_artifact(gt, kp, kp_cfg, metadata=meta)
                    make_ik_artifact(kp, ik, config["ik"], metadata=meta)
                    make_smooth_artifact(ik, sm, config["smooth"], metadata=meta)
                    table = evaluate_chunk(gt, {"ik": ik, "smooth": sm}, {"extra_fps": []})
                    table["preset"], table["seed"] = preset, seed
                    rows.append(table)
    return pd.concat(rows, ignore_index=True)


def summarize(per_seq: pd.DataFrame) -> pd.DataFrame:
    def weighted(g: pd.DataFrame) -> pd.Series:
        w = g["frames"]
        return pd.Series({m: (g[m] * w).sum() / w.sum() for m in METRICS} | {"frames": w.sum()})

    per_seed = per_seq.groupby(["preset", "stage", "seed"]).apply(weighted, include_groups=False)
    agg = per_seed.groupby(["preset", "stage"]).agg(["mean", "min", "max"])
    out = pd.DataFrame(index=agg.index)
    for m in METRICS:
        out[m] = [f"{a:.1f} ({b:.1f}-{c:.1f})" for a, b, c in agg[m].itertuples(index=False)]
    out["frames"] = agg[("frames", "mean")].astype(int)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--presets", nargs="+", default=["hmr", "blazepose"])
    ap.add_argument("--split", choices=["train", "val"], default=None)
    ap.add_argument("--sequences", type=int, default=None, help="only the sheet's first N")
    args = ap.parse_args()
    torch.set_num_threads(2)
    t0 = time.perf_counter()
    per_seq = run(args.presets, args.seeds, args.split, args.sequences)
    print(
        f"# init error levels, split {args.split or 'all'}, {args.seeds} seeds, 50 fps "
        "(mean over seeds, range in brackets; mm)"
    )
    print(summarize(per_seq).to_markdown())
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
