"""Wall time and peak memory of the kinematic and the physics fit on one 2000-frame chunk.

    python benchmarks/fit.py [--frames 2000] [--threads 2] [--bvh PATH --skeleton NAME]
        [--kinfit-iterations 250] [--physfit-iterations 500] [--warmup-iterations 100]
        [--fit-priors] [--keep DIR]
    python benchmarks/fit.py --profile physfit [--profile-iterations 20] [--frames 2000]

Issue 5's goal: kinfit + physfit of one 2000-frame chunk (40 s at 50 fps, SPEC
``chunk_frames``) with the paper's iteration counts (250 kinematic, 500 physics; physfit also
runs config.yaml's 100 force warm-up iterations first) in at most 60 s on 2 cores.

**The chunk** is real motion capture, one contiguous window of one sequence (never a
concatenation of takes: the joins would be discontinuities that corrupt the dynamics). The
default is CMU 40_02 ("navigate - walk forward, backward, on a diagonal", Daz-retargeted, 24
fps, 2078 frames at 50 fps) from the shared data library ``../shared/data`` beside the
repository; its first ``--frames`` frames are taken. Where that library is absent (a fresh
clone elsewhere), the longest bundled sequence of ``resources/cmu`` is used (18_08, 867 frames
at 50 fps) and the header says so. ``--bvh PATH --skeleton NAME`` picks another file
(``NAME``: an option set of ``datasets.cmu.skeletons`` in config.yaml).

**The stages** are the library functions the workflow's scripts call (ingest, keypoints with
the default simulated preset, ik, smooth, kinfit, physfit), with config.yaml's settings
(progress bars off) and the iteration counts of the options, writing artifacts into a
temporary folder. Priors: ``results/priors/{shape_space,pose_prior}.h5`` if they exist (and
not ``--fit-priors``), else fitted, as the ``shape_space`` and ``pose_prior`` rules do, on the
bundled train sequences, ingested into the temporary folder.

**Measurement.** Each stage runs in its own spawned process with torch on ``--threads``
threads (and the BLAS/OpenMP variables set to the same), so its memory is its own: peak RSS is
the process's ``VmHWM`` (``/proc/self/status``), not ``ru_maxrss``, which a spawned child
inherits from its parent's peak. Columns: ``L-BFGS s`` the optimiser loops' own wall time
(what ``run_lbfgs`` reports, recorded by wrapping it); ``wall s`` the whole stage call
(reading, setup, fit, writing the artifact; not the process start and the imports of torch
and physmotion, printed below the table); ``ms / eval`` = L-BFGS seconds / loss-and-gradient
evaluations; ``CPU s`` user + system time of the stage (CPU / wall below ``--threads`` means
the threads waited: a loaded machine); ``peak RSS`` and ``+ RSS`` (peak over the process's RSS
just before the stage, after imports). Single runs, no repeats: a full run takes minutes. The
load average is printed because the machine may be shared; on 2 cores, another busy process
makes 2 torch threads wait for each other at every op, and the timings are not comparable.

**``--profile STAGE``** (``benchmarks/fit_profile.py``) runs the pipeline with
``--profile-iterations`` iterations for kinfit and physfit (physfit: a 5-iteration warm-up),
the chosen stage under cProfile, and prints its top functions by own time and the cumulative
time of physmotion's functions; then, on the same chunk, the cost of one evaluation of the
stage's loss split by pieces: forward only and forward + backward, each piece as its marginal
cost over the motion model alone (the fastest of ``--repeats`` calls: on a shared machine the
minimum estimates the cost without contention); and torch.profiler's table of the tensor ops
(forward and backward) that one evaluation spends its time in. pyinstrument is not used (not a
project requirement).
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import multiprocessing as mp
import os
import platform
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import yaml
from fit_profile import breakdown, fmt, markdown_table, print_profile, profile_tables

REPO = Path(__file__).resolve().parents[1]
GOAL_S = 60.0
DEFAULT_BVH = REPO.parent / "shared/data/cmu_mocap/daz_retarget_24fps_more/40_02.bvh"
DEFAULT_SKELETON = "daz"
PROFILE_WARMUP_ITERATIONS = 5
STAGES = ("ingest", "keypoints", "ik", "smooth", "kinfit", "physfit")
METADATA = {
    "dataset": "bench",
    "subject": "bench",
    "sequence": "seq",
    "action": "benchmark",
    "split": "val",
    "chunk": "c00",
}


# ---------------------------------------------------------------------------------------------
# The stage process
# ---------------------------------------------------------------------------------------------


def _proc_status_mb(field: str) -> float | None:
    """``VmHWM`` / ``VmRSS`` of this process (MB), None where /proc is not available."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def _peak_rss_mb() -> float:
    hwm = _proc_status_mb("VmHWM")
    if hwm is not None:
        return hwm
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # kB (Linux), bytes (macOS)
    return peak / (1024.0 * 1024.0 if sys.platform == "darwin" else 1024.0)


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _record_lbfgs(records: list[dict[str, Any]]) -> None:
    """Wrap ``run_lbfgs`` where kinfit and physfit look it up, recording each run."""
    from physmotion.fitting import kinfit, lbfgs, physfit

    real = lbfgs.run_lbfgs

    def recorded(model, loss_fn, iterations, **kwargs):
        res = real(model, loss_fn, iterations, **kwargs)
        records.append(
            {
                "desc": kwargs.get("desc", ""),
                "iterations": res.iterations,
                "evaluations": res.evaluations,
                "seconds": res.seconds,
                "stop_reason": res.stop_reason,
            }
        )
        return res

    kinfit.run_lbfgs = recorded
    physfit.run_lbfgs = recorded


def _fit_priors(chunk_cfg: dict[str, Any], out_dir: str) -> None:
    """Ingest the bundled train sequences and fit the shape space and the pose prior on them,
    as the ``shape_space`` and ``pose_prior`` rules do (scripts/shape_space.py, pose_prior.py)."""
    from physmotion.body.shape import make_shape_space_artifact
    from physmotion.datasets.ingest import write_ingest_chunk
    from physmotion.fitting.pose_prior import make_pose_prior_artifact
    from physmotion.workflow.dag import build_chunk_table

    out = Path(out_dir)
    table = build_chunk_table(chunk_cfg)
    rows = table[table["split"] == "train"]
    paths, first_chunks = [], []
    for _, row in rows.iterrows():
        path = out / row["dataset"] / row["subject"] / row["sequence"] / row["chunk"] / "ingest.h5"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_ingest_chunk(
            path,
            row["path"],
            skeleton_options=row["skeleton_options"],
            ingest_config=chunk_cfg["ingest"],
            fps=float(chunk_cfg["fps"]),
            ground_offset_m=float(row["ground_offset_m"]),
            chunk_start=int(row["start"]),
            chunk_stop=int(row["stop"]),
            min_frames=int(chunk_cfg["min_frames"]),
            metadata={k: row[k] for k in METADATA},
        )
        paths.append(path)
        if row["chunk"] == "c00":
            first_chunks.append(path)
    make_shape_space_artifact(
        first_chunks,
        out / "shape_space.h5",
        chunk_cfg["shape_space"],
        ["cmu"],
        float(chunk_cfg["fps"]),
    )
    pp = {k: v for k, v in chunk_cfg["pose_prior"].items() if k != "datasets"}
    make_pose_prior_artifact(paths, out / "pose_prior.h5", pp, fitted_on=["cmu"])


def _call_stage(stage: str, kw: dict[str, Any]) -> None:
    if stage == "ingest":
        from physmotion.datasets.ingest import write_ingest_chunk

        write_ingest_chunk(**kw)
    elif stage == "keypoints":
        from physmotion.keypoints.simulated_stage import make_keypoints_artifact

        make_keypoints_artifact(**kw)
    elif stage == "ik":
        from physmotion.body.ik import make_ik_artifact

        make_ik_artifact(**kw)
    elif stage == "smooth":
        from physmotion.fitting.smoothing import make_smooth_artifact

        make_smooth_artifact(**kw)
    elif stage == "priors":
        _fit_priors(**kw)
    elif stage == "kinfit":
        from physmotion.fitting.kinfit import make_kinfit_artifact

        make_kinfit_artifact(**kw)
    elif stage == "physfit":
        from physmotion.fitting.physfit import make_physfit_artifact

        make_physfit_artifact(**kw)
    else:
        raise ValueError(f"unknown stage {stage!r}")


def _worker(task: dict[str, Any]) -> dict[str, Any]:
    """Run one stage in this (fresh) process; measure it."""
    import logging

    t_import = time.perf_counter()
    import torch

    import_s = time.perf_counter() - t_import
    torch.set_num_threads(int(task["threads"]))
    logging.getLogger("physmotion").setLevel(logging.WARNING)
    records: list[dict[str, Any]] = []
    _record_lbfgs(records)
    rss0 = _proc_status_mb("VmRSS")
    profiler = cProfile.Profile() if task.get("profile") else None
    cpu0, t0 = _cpu_s(), time.perf_counter()
    if profiler is not None:
        profiler.enable()
    _call_stage(task["stage"], task["kwargs"])
    if profiler is not None:
        profiler.disable()
    wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    out: dict[str, Any] = {
        "wall_s": wall,
        "cpu_s": cpu,
        "peak_rss_mb": _peak_rss_mb(),
        "start_rss_mb": rss0,
        "lbfgs": records,
        "import_s": import_s,
    }
    if profiler is not None:
        out["profile"] = profile_tables(profiler, int(task.get("top", 25)))
        out["breakdown"], out["ops"] = breakdown(
            task["stage"], task["kwargs"], int(task["repeats"]), int(task.get("top", 25))
        )
    return out


def run_stage(task: dict[str, Any]) -> dict[str, Any]:
    """``_worker(task)`` in a fresh spawned process (its peak memory is its own)."""
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex:
        return ex.submit(_worker, task).result()


# ---------------------------------------------------------------------------------------------
# The benchmark
# ---------------------------------------------------------------------------------------------


def choose_sequence(args: argparse.Namespace, cfg: dict[str, Any]) -> tuple[Path, str, str]:
    """(BVH path, skeleton option set, note) of the sequence the chunk is cut from."""
    if args.bvh:
        path = Path(args.bvh)
        if not path.exists():
            sys.exit(f"fit.py: --bvh {path}: no such file")
        if not args.skeleton:
            sys.exit("fit.py: --bvh needs --skeleton (an option set of datasets.cmu.skeletons)")
        return path, args.skeleton, "chosen with --bvh"
    if DEFAULT_BVH.exists():
        return DEFAULT_BVH, DEFAULT_SKELETON, "default: the shared data library"
    from physmotion.workflow.dag import build_chunk_table

    table = build_chunk_table(_abs_config(cfg))
    row = table.sort_values("sequence_frames").iloc[-1]
    note = (
        f"fallback: {DEFAULT_BVH} is absent; the longest bundled sequence "
        f"({row['subject']}/{row['sequence']})"
    )
    return Path(row["path"]), str(row["skeleton_options"]["name"]), note


def _abs_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """config.yaml with the cmu dataset's folder and sheet made absolute, only cmu enabled."""
    out = dict(cfg)
    cmu = dict(cfg["datasets"]["cmu"])
    for key in ("root", "sheet"):
        cmu[key] = str(REPO / cmu[key])
    cmu["enabled"] = True
    out["datasets"] = {"cmu": cmu}
    return out


def git_version() -> str:
    """The checkout's commit (``+dirty`` with uncommitted changes), or ``unknown``."""
    import subprocess

    try:
        sha = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("+dirty" if dirty else "")


def stage_rows(
    tasks: list[tuple[str, dict[str, Any]]],
    results: dict[str, dict[str, Any]],
    loads: dict[str, tuple[float, float]],
    frames: int,
) -> list[list[str]]:
    """The benchmark table's rows: one per stage, plus physfit's two L-BFGS runs."""
    rows = []
    for stage, _ in tasks:
        r = results[stage]
        plus = None if r["start_rss_mb"] is None else r["peak_rss_mb"] - r["start_rss_mb"]
        runs = r["lbfgs"] if stage in ("kinfit", "physfit") else []
        evs = sum(x["evaluations"] for x in runs)
        lbfgs_s = sum(x["seconds"] for x in runs) if runs else None
        rows.append(
            [
                "priors (fitted)" if stage == "priors" else stage,
                "-" if stage == "priors" else str(frames),
                "+".join(str(x["iterations"]) for x in runs) or "-",
                "+".join(str(x["evaluations"]) for x in runs) or "-",
                fmt(lbfgs_s, ".1f"),
                fmt(r["wall_s"], ".1f"),
                fmt(1e3 * lbfgs_s / evs if runs and evs else None, ".1f"),
                fmt(r["cpu_s"], ".1f"),
                fmt(r["peak_rss_mb"], ".0f"),
                fmt(plus, ".0f"),
                f"{loads[stage][0]:.2f}-{loads[stage][1]:.2f}",
            ]
        )
        if len(runs) > 1:
            for x, part in zip(runs, ("force warm-up", "joint fit"), strict=False):
                rows.append(
                    [
                        f"  {stage}: {part}",
                        str(frames),
                        str(x["iterations"]),
                        str(x["evaluations"]),
                        fmt(x["seconds"], ".1f"),
                        "-",
                        fmt(1e3 * x["seconds"] / max(x["evaluations"], 1), ".1f"),
                        *["-"] * 3,
                        "",
                    ]
                )
    return rows


STAGE_HEADER = [
    "stage", "frames", "iterations", "evaluations", "L-BFGS s", "wall s", "ms / eval", "CPU s",
    "peak RSS MB", "+ RSS MB", "load 1 min",
]  # fmt: skip


def parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2000, help="chunk length (default 2000)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    ap.add_argument("--bvh", default="", help="motion-capture file to cut the chunk from")
    ap.add_argument("--skeleton", default="", help="its option set in datasets.cmu.skeletons")
    ap.add_argument("--kinfit-iterations", type=int, default=None, help="default: config.yaml")
    ap.add_argument("--physfit-iterations", type=int, default=None, help="default: config.yaml")
    ap.add_argument("--warmup-iterations", type=int, default=None, help="default: config.yaml")
    ap.add_argument("--fit-priors", action="store_true", help="fit the priors even if present")
    ap.add_argument("--keep", default="", help="write the artifacts here instead of a temp dir")
    ap.add_argument("--profile", choices=("kinfit", "physfit"), default=None)
    ap.add_argument("--profile-iterations", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3, help="--profile: per-piece timing repeats")
    ap.add_argument("--top", type=int, default=25, help="--profile: rows of each table")
    return ap.parse_args()


def fit_configs(args: argparse.Namespace, cfg: dict[str, Any]) -> tuple[dict, dict]:
    """The ``kinfit`` and ``physfit`` sections of config.yaml with the options' iterations
    (progress bars off)."""
    kin_cfg = {**cfg["kinfit"], "progress": False}
    phys_cfg = {**cfg["physfit"], "progress": False}
    if args.kinfit_iterations is not None:
        kin_cfg["iterations"] = args.kinfit_iterations
    if args.physfit_iterations is not None:
        phys_cfg["iterations"] = args.physfit_iterations
    if args.warmup_iterations is not None:
        phys_cfg["force_warmup_iterations"] = args.warmup_iterations
    if args.profile:
        kin_cfg["iterations"] = args.profile_iterations
        phys_cfg["iterations"] = args.profile_iterations
        phys_cfg["force_warmup_iterations"] = min(
            PROFILE_WARMUP_ITERATIONS, int(phys_cfg["force_warmup_iterations"])
        )
    return kin_cfg, phys_cfg


def stage_tasks(
    args: argparse.Namespace,
    cfg: dict[str, Any],
    chunk: dict[str, Any],
    root: Path,
    kin_cfg: dict[str, Any],
    phys_cfg: dict[str, Any],
) -> tuple[list[tuple[str, dict[str, Any]]], str]:
    """The stages' (name, keyword arguments) in order, writing into ``root``, and a note on
    where the priors come from. ``chunk``: ``bvh``, ``skel``, ``frames``, ``fps``."""
    bvh, fps = chunk["bvh"], chunk["fps"]
    (root / "chunk").mkdir(parents=True, exist_ok=True)
    name = bvh.name.split(".")[0]
    meta = dict(METADATA, subject="s" + name.split("_")[0], sequence=name)
    art = {s: str(root / "chunk" / f"{s}.h5") for s in STAGES}
    priors = REPO / "results" / "priors"
    have_priors = all((priors / f).exists() for f in ("shape_space.h5", "pose_prior.h5"))
    tasks: list[tuple[str, dict[str, Any]]] = []
    if args.fit_priors or not have_priors:
        priors = root / "priors"
        tasks.append(("priors", {"chunk_cfg": _abs_config(cfg), "out_dir": str(priors)}))
        priors_note = "fitted here on the bundled train sequences (the priors row)"
    else:
        priors_note = "results/priors/*.h5 (an existing run's; --fit-priors refits them)"
    priors_in = {
        "shape_space_path": str(priors / "shape_space.h5"),
        "pose_prior_path": str(priors / "pose_prior.h5"),
    }
    common = {"fps": fps, "metadata": meta}
    ingest = {
        "out_path": art["ingest"],
        "source_path": str(bvh),
        "skeleton_options": chunk["skel"],
        "ingest_config": cfg["ingest"],
        "fps": fps,
        "ground_offset_m": float(cfg["datasets"]["cmu"].get("ground_offset_m", 0.0)),
        "chunk_start": 0,
        "chunk_stop": chunk["frames"],
        "min_frames": int(cfg["min_frames"]),
        "metadata": meta,
    }
    tasks += [
        ("ingest", ingest),
        (
            "keypoints",
            {"ingest_path": art["ingest"], "out_path": art["keypoints"],
             "keypoints_config": cfg["keypoints"], **common},
        ),
        ("ik", {"keypoints_path": art["keypoints"], "out_path": art["ik"],
                "ik_config": cfg["ik"], **common}),
        ("smooth", {"ik_path": art["ik"], "out_path": art["smooth"],
                    "smooth_config": cfg["smooth"], **common}),
        (
            "kinfit",
            {"smooth_path": art["smooth"], "keypoints_path": art["keypoints"], **priors_in,
             "out_path": art["kinfit"], "kinfit_config": kin_cfg, **common},
        ),
        (
            "physfit",
            {"start_path": art["kinfit"], "keypoints_path": art["keypoints"], **priors_in,
             "out_path": art["physfit"], "physfit_config": phys_cfg, "kinfit_config": kin_cfg,
             **common},
        ),
    ]  # fmt: skip
    return tasks, priors_note


def run_tasks(
    args: argparse.Namespace, tasks: list[tuple[str, dict[str, Any]]]
) -> tuple[dict[str, dict[str, Any]], dict[str, tuple[float, float]]]:
    """Each stage in its own process (:func:`run_stage`): the results and the 1-minute load
    average before and after each."""
    results: dict[str, dict[str, Any]] = {}
    loads: dict[str, tuple[float, float]] = {}
    for stage, kw in tasks:
        print(f"# running {stage} ...", file=sys.stderr, flush=True)
        task = {"stage": stage, "kwargs": kw, "threads": args.threads}
        if args.profile == stage:
            task |= {"profile": True, "repeats": args.repeats, "top": args.top}
        before = os.getloadavg()[0]
        results[stage] = run_stage(task)
        loads[stage] = (before, os.getloadavg()[0])
    return results, loads


def print_header(args, chunk, kin_cfg, phys_cfg, started, version, loads) -> None:
    """The report's header: the run, the machine, the chunk, the priors, the loads."""
    import torch

    frames, fps = chunk["frames"], chunk["fps"]
    title = "profile run (fewer iterations: not the benchmark)" if args.profile else "benchmark"
    cpu = platform.processor() or platform.machine()
    short = "" if frames == args.frames else f" (fewer than the {args.frames} asked for)"
    print(f"# fit {title}: one {frames}-frame chunk at {fps:g} fps, {_threads(args)}")
    print(
        f"# {started:%Y-%m-%d %H:%M %Z}; physmotion git {version}; torch {torch.__version__}; "
        f"{cpu}, {os.cpu_count()} CPUs"
    )
    print(
        f"# sequence: {chunk['bvh']} ({chunk['note']}), skeleton {chunk['skel_name']}, "
        f"{chunk['seq_frames']} frames at {fps:g} fps;"
    )
    print(f"#   frames 0-{frames} used{short}")
    print(f"# priors: {chunk['priors_note']}")
    print(
        f"# kinfit {kin_cfg['iterations']} iterations; physfit "
        f"{phys_cfg['force_warmup_iterations']} force warm-up + {phys_cfg['iterations']} "
        "iterations (L-BFGS history 100, strong Wolfe, float64)"
    )
    (l0, l1) = loads
    print(
        f"# load average (1, 5, 15 min) before: {l0[0]:.2f} {l0[1]:.2f} {l0[2]:.2f}; "
        f"after: {l1[0]:.2f} {l1[1]:.2f} {l1[2]:.2f} (with this run's own threads)"
    )


def _threads(args: argparse.Namespace) -> str:
    return f"{args.threads} torch thread" + ("s" if args.threads != 1 else "")


def print_summary(args, results, frames: int) -> None:
    """Below the table: stop reasons, import times, the goal's verdict."""
    stops = "; ".join(
        f"{x['desc'].split(' ')[0]}{' warm-up' if x['desc'].endswith('forces') else ''} "
        f"{x['stop_reason']}"
        for s in ("kinfit", "physfit")
        for x in results[s]["lbfgs"]
    )
    print(f"stop reasons: {stops}")
    imports = [r["import_s"] for r in results.values()]
    print(
        f"not in 'wall s': each stage process's start, importing torch and physmotion "
        f"({min(imports):.1f}-{max(imports):.1f} s here), which a Snakemake job pays too"
    )
    total = results["kinfit"]["wall_s"] + results["physfit"]["wall_s"]
    loops = sum(x["seconds"] for s in ("kinfit", "physfit") for x in results[s]["lbfgs"])
    verdict = "PASS" if total <= GOAL_S else "FAIL"
    goal_config = frames == 2000 and not args.profile
    print(
        f"goal: kinfit + physfit on one {frames}-frame chunk, {_threads(args)}: "
        f"{total:.1f} s wall (L-BFGS loops {loops:.1f} s) = {total / GOAL_S:.2f} x the "
        f"{GOAL_S:.0f} s goal: {verdict}" + ("" if goal_config else " (not the goal's setting)")
    )


def main() -> None:
    args = parse_args()
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(args.threads)  # the stage processes inherit it

    cfg = yaml.safe_load((REPO / "config.yaml").read_text())
    fps = float(cfg["fps"])
    from physmotion.datasets.ingest import sequence_frame_count
    from physmotion.workflow.config import dataset_skeleton_options

    bvh, skel_name, note = choose_sequence(args, cfg)
    skel = dataset_skeleton_options(cfg["datasets"]["cmu"], skel_name)
    seq_frames = sequence_frame_count(bvh, skel, fps)
    chunk = {
        "bvh": bvh, "skel": skel, "skel_name": skel_name, "note": note, "fps": fps,
        "seq_frames": seq_frames, "frames": min(args.frames, seq_frames),
    }  # fmt: skip
    kin_cfg, phys_cfg = fit_configs(args, cfg)

    version = git_version()
    load0 = os.getloadavg()
    started = datetime.datetime.now().astimezone()
    tmp_ctx = tempfile.TemporaryDirectory(prefix="physmotion_fit_") if not args.keep else None
    root = Path(args.keep) if args.keep else Path(tmp_ctx.name)  # type: ignore[union-attr]
    tasks, chunk["priors_note"] = stage_tasks(args, cfg, chunk, root, kin_cfg, phys_cfg)
    try:
        results, loads = run_tasks(args, tasks)
    finally:
        if tmp_ctx is not None:
            tmp_ctx.cleanup()
    load1 = os.getloadavg()

    print_header(args, chunk, kin_cfg, phys_cfg, started, version, (load0, load1))
    print()
    print(markdown_table(STAGE_HEADER, stage_rows(tasks, results, loads, chunk["frames"])))
    print()
    print_summary(args, results, chunk["frames"])
    if args.profile:
        print_profile(args.profile, results[args.profile], args.repeats, _threads(args))


if __name__ == "__main__":
    main()
