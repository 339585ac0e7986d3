"""Calibration of the simulated detections against real detectors (docs/keypoints.md).

Runs the workflow's stage functions (ingest -> keypoints -> flip repair -> ik -> smooth ->
kinfit) on the sequences of the bundled sample sheet (all splits) for each preset and seed and
prints, per preset, the calibration table: the targets beside the reproduced figures, per
sequence and frame-weighted over the sequences (and the seeds).

* the keypoints are the stage's ``keypoints.h5``, whose whole-body left/right flips the stage
  finds and repairs (``keypoints.repair_flips``, ``physmotion.keypoints.flips`` as the video
  path does; ``flips/repaired``) before the ik stage;
* ``hmr`` is fitted with the ``kinfit:`` section of config.yaml; ``blazepose`` with
  config/video.yaml's kinfit settings on top (the BlazePose targets are its real video views).

Detection figures: 2D error (px, visible keypoints, against the exact projection), raw 3D MPJPE
(camera frame against ``R (joints - pelvis)`` after one least-squares scale per sequence, the
14 non-pelvis evaluation joints), the lag-1 autocorrelation of that 3D error (per joint and
axis, pooled), the fraction of flipped frames (simulated, and left after the repair).

    python benchmarks/calibrate_keypoints.py [--presets hmr blazepose] [--seeds 1]
        [--sequences N] [--kinfit-iterations N] [--no-kinfit] [--priors results/priors]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import copy  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

from physmotion.body import skeleton  # noqa: E402
from physmotion.body.ik import make_ik_artifact  # noqa: E402
from physmotion.evaluation.metrics import estimation_metrics  # noqa: E402
from physmotion.fitting.kinfit import make_kinfit_artifact  # noqa: E402
from physmotion.fitting.smoothing import make_smooth_artifact  # noqa: E402
from physmotion.io.artifacts import Artifact  # noqa: E402
from physmotion.keypoints.simulated_stage import make_keypoints_artifact  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from init_error_levels import ingest_sheet  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
_EVAL3D = [j for j in skeleton.EVAL_JOINTS if j != 0]

#: Targets per preset: (figure, target text). hmr: paper Table 3 (HMR 78.9 -> kinematic fit
#: 73.6); blazepose: our three real BlazePose video views (docs/video.md; mean and per view).
TARGETS: dict[str, dict[str, str]] = {
    "hmr": {
        "smooth_mpjpe": "79 +- 5",
        "ik_mpjpe": "(paper HMR 78.9)",
        "kinfit_mpjpe": "paper 73.6",
        "gain_pct": "5-20 (paper 7)",
        "smooth_root": "",
        "kinfit_root": "",
        "flip_pct": "",
    },
    "blazepose": {
        "smooth_mpjpe": "~124 (117/124.5/130.2)",
        "ik_mpjpe": "",
        "kinfit_mpjpe": "~112 (104.3/109.7/123.9)",
        "gain_pct": "~10 (5-12)",
        "smooth_root": "~270 (268/224/314)",
        "kinfit_root": "~150 (84/240/128)",
        "flip_pct": "~9 (json 7)",
    },
}


def kinfit_config(config: dict, preset: str) -> dict:
    """config.yaml's kinfit section; for blazepose with config/video.yaml's on top."""
    cfg = copy.deepcopy(config["kinfit"])
    if preset == "blazepose":
        video = yaml.safe_load((REPO / "config" / "video.yaml").read_text())["kinfit"]
        for key, value in video.items():
            if key == "weights":
                cfg["weights"].update(value)
            else:
                cfg[key] = value
    cfg["progress"] = False
    return cfg


def flip_figures(path: Path) -> dict[str, float]:
    """The stage's flip repair (``flips/repaired``) against the simulated flips (``noise/flip``)."""
    art = Artifact(path)
    truth, repaired = art.read("noise/flip").astype(bool), art.read("flips/repaired").astype(bool)
    return {
        "flip_pct": 100.0 * truth.mean(),
        "detected_pct": 100.0 * repaired.mean(),
        "residual_flip_pct": 100.0 * (truth != repaired).mean(),
    }


def detection_figures(path: Path) -> dict[str, float]:
    """2D px error, raw 3D MPJPE (one LSQ scale) and the lag-1 autocorrelation of its error."""
    art = Artifact(path)
    k2, c2 = art.read("keypoints2d"), art.read("noise/clean2d")
    conf, vis = art.read("confidence"), art.read("noise/visible")
    k3, c3 = art.read("keypoints3d")[:, _EVAL3D], art.read("noise/clean3d")[:, _EVAL3D]
    err2 = np.linalg.norm(k2 - c2, axis=-1)[vis & (conf > 0)]
    s = float((k3 * c3).sum() / max((k3 * k3).sum(), 1e-12))
    e3 = s * k3 - c3
    d = e3 - e3.mean(axis=0)
    lag1 = float((d[1:] * d[:-1]).sum() / max((d * d).sum(), 1e-12))
    return {
        "err2d_px": float(err2.mean()),
        "raw3d_mpjpe": 1000.0 * float(np.linalg.norm(e3, axis=-1).mean()),
        "lag1_3d": lag1,
    }


def run_one(
    config: dict, gt: Path, meta: dict, preset: str, seed: int, args: argparse.Namespace
) -> dict:
    tmp = gt.parent
    name = f"{meta['sequence']}_{preset}_{seed}"
    kp, ik, sm, kf = (tmp / f"{name}_{s}.h5" for s in ("kp", "ik", "sm", "kf"))
    kp_cfg = {**config["keypoints"], "preset": preset, "seed": seed}
    if args.noise:
        kp_cfg["noise"] = yaml.safe_load(args.noise)
    make_keypoints_artifact(gt, kp, kp_cfg, metadata=meta)
    row = {"preset": preset, "seed": seed, "sequence": meta["sequence"]}
    row |= flip_figures(kp)
    row |= detection_figures(kp)
    make_ik_artifact(kp, ik, config["ik"], metadata=meta)
    make_smooth_artifact(ik, sm, config["smooth"], metadata=meta)
    gt_joints = Artifact(gt).read("joints")
    row["frames"] = gt_joints.shape[0]
    stages = {"ik": ik, "smooth": sm}
    if not args.no_kinfit:
        cfg = kinfit_config(config, preset)
        if args.kinfit_iterations is not None:
            cfg["iterations"] = args.kinfit_iterations
        t0 = time.perf_counter()
        make_kinfit_artifact(
            sm, kp, args.priors / "shape_space.h5", args.priors / "pose_prior.h5", kf, cfg,
            metadata=meta,
        )  # fmt: skip
        row["kinfit_s"] = time.perf_counter() - t0
        stages["kinfit"] = kf
    for stage, path in stages.items():
        m = estimation_metrics(Artifact(path).read("joints"), gt_joints)
        row[f"{stage}_mpjpe"] = m["mpjpe_mm"]
        row[f"{stage}_root"] = m["root_err_mm"]
    if "kinfit_mpjpe" in row:
        row["gain_pct"] = 100.0 * (1.0 - row["kinfit_mpjpe"] / row["smooth_mpjpe"])
    for p in (kp, ik, sm, kf):
        p.unlink(missing_ok=True)
    return row


COLUMNS = (
    "ik_mpjpe", "smooth_mpjpe", "kinfit_mpjpe", "gain_pct", "smooth_root", "kinfit_root",
    "err2d_px", "raw3d_mpjpe", "lag1_3d", "flip_pct", "detected_pct", "residual_flip_pct",
)  # fmt: skip


def weighted_mean(rows: pd.DataFrame) -> pd.Series:
    w = rows["frames"].to_numpy(dtype=float)
    cols = [c for c in COLUMNS if c in rows]
    out = pd.Series({c: float(np.average(rows[c], weights=w)) for c in cols})
    if "kinfit_mpjpe" in rows:  # the gain of the means, not the mean of the gains
        out["gain_pct"] = 100.0 * (1.0 - out["kinfit_mpjpe"] / out["smooth_mpjpe"])
    out["frames"] = int(w.sum())
    return out


def report(table: pd.DataFrame) -> None:
    for preset, rows in table.groupby("preset", sort=False):
        per_seq = rows.groupby("sequence", sort=False).apply(weighted_mean, include_groups=False)
        per_seed = rows.groupby("seed").apply(weighted_mean, include_groups=False)
        mean = weighted_mean(rows)
        n_seq = rows["sequence"].nunique()
        print(f"\n## {preset}: {n_seq} sequences, seeds {sorted(rows['seed'].unique())}")
        print(per_seq.round(2).to_markdown())
        print(f"\nper seed:\n{per_seed.round(2).to_markdown()}")
        print(f"\ncalibration ({int(mean['frames'] / rows['seed'].nunique())} frames x "
              f"{rows['seed'].nunique()} seeds, frame-weighted):")  # fmt: skip
        lines = ["| figure | target | reproduced |", "|---|---|---|"]
        for c in COLUMNS:
            if c in mean:
                lines.append(f"| {c} | {TARGETS[preset].get(c, '')} | {mean[c]:.2f} |")
        print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["hmr", "blazepose"])
    ap.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1")
    ap.add_argument("--sequences", type=int, default=None, help="only the sheet's first N")
    ap.add_argument("--kinfit-iterations", type=int, default=None)
    ap.add_argument("--no-kinfit", action="store_true")
    ap.add_argument("--priors", type=Path, default=REPO / "results" / "priors")
    ap.add_argument("--noise", default="", help="keypoints.noise overrides (YAML/JSON mapping)")
    ap.add_argument("--csv", default="", help="write the per-run rows here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    logging.basicConfig(level=logging.WARNING)
    if not args.no_kinfit:
        for f in ("shape_space.h5", "pose_prior.h5"):
            if not (args.priors / f).exists():
                ap.error(f"{args.priors / f} missing (build the priors or pass --priors)")
    config = yaml.safe_load((REPO / "config.yaml").read_text())
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for gt, meta in ingest_sheet(config, Path(tmp), sequences=args.sequences):
            for preset in args.presets:
                for seed in range(args.seeds):
                    rows.append(run_one(config, gt, meta, preset, seed, args))
                    r = rows[-1]
                    print(
                        f"{preset} {seed} {r['sequence']}: smooth {r['smooth_mpjpe']:.1f} "
                        f"kinfit {r.get('kinfit_mpjpe', float('nan')):.1f} mm",
                        flush=True,
                    )
    table = pd.DataFrame(rows)
    if args.csv:
        table.to_csv(args.csv, index=False)
    report(table)
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
