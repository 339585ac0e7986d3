"""Kinematic-fit weight tuning on the `train` chunks of the default run (docs/kinfit.md).

Runs ``physmotion.fitting.kinfit.make_kinfit_artifact`` on the chosen chunks of an existing default
run (``results/``: ``smooth.h5``, ``keypoints.h5``, the priors) with a config override, in
parallel processes (one torch thread each), and prints MPJPE, root error and e_smooth of the
smooth stage and of the fit against ground truth, per chunk and frame-weighted over the chunks.
Only ``train`` chunks are accepted unless ``--allow-val`` is given (val is the headline split:
weights must not be tuned on it).

    python benchmarks/kinfit_tuning.py '{"weights": {"w_pacc": 0.001}}' [--iterations 250] [--loso]

``--loso`` scores each train chunk with a pose prior refitted without that chunk's subject
(the shipped prior saw every train subject, so tuning ``w_gmm`` against it is in-sample).
"""

from __future__ import annotations

import os

# One BLAS thread, as Snakemake gives a `threads: 1` job (OMP_NUM_THREADS etc.): with more, the
# least-squares spline fit's round-off differs and 250 iterations amplify it to about 1 mm.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def loso_prior(root: Path, subject: str, out: Path) -> Path:
    """The pose prior refitted (stage defaults) without ``subject``'s train chunks."""
    from physmotion.fitting.pose_prior import make_pose_prior_artifact
    from physmotion.io.artifacts import Artifact

    paths = [
        p
        for p in sorted(root.glob("*/*/c*/ingest.h5"))
        if Artifact(p).attrs.get("split") == "train" and p.parents[2].name != subject
    ]
    make_pose_prior_artifact(paths, out)
    return out


def _one(args: tuple[str, dict, str, bool]) -> dict:
    import torch

    from physmotion.evaluation.metrics import estimation_metrics
    from physmotion.fitting.kinfit import make_kinfit_artifact
    from physmotion.io.artifacts import Artifact

    torch.set_num_threads(1)
    chunk_dir, cfg, out_dir, loso = args
    d = Path(chunk_dir)
    priors = d.parents[3] / "priors"
    name = d.relative_to(d.parents[3]).as_posix().replace("/", "_")
    out = Path(out_dir) / (name + ".h5")
    prior = priors / "pose_prior.h5"
    if loso:
        prior = loso_prior(d.parents[2], d.parents[1].name, Path(out_dir) / f"prior_{name}.h5")
    t0 = time.perf_counter()
    res = make_kinfit_artifact(
        d / "smooth.h5",
        d / "keypoints.h5",
        priors / "shape_space.h5",
        prior,
        out,
        {**cfg, "progress": False},
    )
    seconds = time.perf_counter() - t0
    gt = Artifact(d / "ingest.h5").read("joints")
    smooth_joints = Artifact(d / "smooth.h5").read("joints")
    smooth = estimation_metrics(smooth_joints, gt)
    fit = estimation_metrics(res.motion["joints"], gt)
    kp = Artifact(d / "keypoints.h5")
    R, t = kp.read("camera/R"), kp.read("camera/t")
    return {
        "chunk": str(d.relative_to(d.parents[3])),
        "split": Artifact(d / "ingest.h5").attrs.get("split"),
        "frames": gt.shape[0],
        "seconds": seconds,
        "iterations": res.optim.iterations,
        "evaluations": res.optim.evaluations,
        "smooth": smooth,
        "kinfit": fit,
        "beta": res.beta.tolist(),
        "scale": res.scale,
        "bone_mean": float(res.motion["bone_lengths"].mean()),
        "gt_bone_mean": float(Artifact(d / "ingest.h5").read("bone_lengths").mean()),
        "depth_smooth": depth_ratio(smooth_joints, gt, R, t),
        "depth_kinfit": depth_ratio(res.motion["joints"], gt, R, t),
        "size_init": float(res.info["size_ratio_init"]),
    }


def run_chunk(chunk_dir: str, cfg: dict, out_dir: str, loso: bool = False) -> dict:
    """One chunk folder fitted with the kinfit config ``cfg`` and scored (tune_kinfit.py)."""
    return _one((chunk_dir, cfg, out_dir, loso))


def depth_ratio(joints: np.ndarray, gt: np.ndarray, R: np.ndarray, t: np.ndarray) -> float:
    """Mean camera-frame depth of the root over the ground truth's (1: right distance)."""
    z = joints[:, 0] @ R[2] + t[2]
    z_gt = gt[:, 0] @ R[2] + t[2]
    return float(np.mean(z / z_gt))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", nargs="?", default="{}", help="kinfit config override (JSON)")
    ap.add_argument("--results", default=str(REPO / "results" / "cmu"))
    ap.add_argument("--chunks", default="", help="comma-separated subject/sequence[/chunk]")
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--allow-val", action="store_true")
    ap.add_argument(
        "--loso",
        action="store_true",
        help="score each train chunk with a pose prior fitted without its subject",
    )
    ap.add_argument("--json", default="", help="write the per-chunk rows here")
    a = ap.parse_args()
    cfg = json.loads(a.config)
    if a.iterations is not None:
        cfg["iterations"] = a.iterations
    root = Path(a.results)
    from physmotion.io.artifacts import Artifact

    dirs = sorted(p.parent for p in root.glob("*/*/c*/smooth.h5"))
    if a.chunks:
        wanted = a.chunks.split(",")
        dirs = [d for d in dirs if any(str(d.relative_to(root)).startswith(w) for w in wanted)]
    splits = {d: Artifact(d / "ingest.h5").attrs.get("split") for d in dirs}
    if not a.allow_val:
        dirs = [d for d in dirs if splits[d] == "train"]
    if not dirs:
        sys.exit("no chunk selected")
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(_one, [(str(d), cfg, tmp, a.loso) for d in dirs]))
    metrics = ("mpjpe_mm", "root_err_mm", "e_smooth_mm", "foot_z_err_mm")
    print(f"config {json.dumps(cfg)}" + (" (leave-one-subject-out pose prior)" if a.loso else ""))
    print(f"{'chunk':24s} {'frames':>6s} " + " ".join(f"{m:>19s}" for m in metrics) + "   s/it")
    for r in rows:
        cells = " ".join(f"{r['smooth'][m]:8.2f} -> {r['kinfit'][m]:7.2f}" for m in metrics)
        worse = [m for m in metrics if r["kinfit"][m] >= r["smooth"][m]]
        print(
            f"{r['chunk']:24s} {r['frames']:6d} {cells}  {r['seconds']:5.1f}s "
            f"{r['iterations']}/{r['evaluations']} bone {r['bone_mean']:.4f} "
            f"(gt {r['gt_bone_mean']:.4f}) s {r['scale']:.3f} depth {r['depth_smooth']:.3f}"
            f" -> {r['depth_kinfit']:.3f}" + (f"  WORSE: {','.join(worse)}" if worse else "")
        )
    for split in sorted({r["split"] for r in rows}):
        sel = [r for r in rows if r["split"] == split]
        w = np.array([r["frames"] for r in sel], dtype=float)
        cells = " ".join(
            f"{np.average([r['smooth'][m] for r in sel], weights=w):8.2f} -> "
            f"{np.average([r['kinfit'][m] for r in sel], weights=w):7.2f}"
            for m in metrics
        )
        seconds = sum(r["seconds"] for r in sel)
        print(f"{'all ' + split:24s} {int(w.sum()):6d} {cells}  {seconds:5.1f}s")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
