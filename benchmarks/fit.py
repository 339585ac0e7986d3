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

**``--profile STAGE``** runs the pipeline with ``--profile-iterations`` iterations for kinfit
and physfit (physfit: a 5-iteration warm-up), the chosen stage under cProfile, and prints its
top functions by own time and the cumulative time of physmotion's functions; then, on the same
chunk, the cost of one evaluation of the stage's loss split by pieces: forward only and
forward + backward, each piece as its marginal cost over the motion model alone (the fastest
of ``--repeats`` calls: on a shared machine the minimum estimates the cost without
contention); and torch.profiler's table of the tensor ops (forward and backward) that one
evaluation spends its time in. pyinstrument is not used (not a project requirement).
"""

from __future__ import annotations

import argparse
import cProfile
import datetime
import io
import math
import multiprocessing as mp
import os
import platform
import pstats
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
GOAL_S = 60.0
DEFAULT_BVH = REPO.parent / "shared/data/cmu_mocap/daz_retarget_24fps_more/40_02.bvh"
DEFAULT_SKELETON = "daz"
PROFILE_WARMUP_ITERATIONS = 5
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
        from physmotion.keypoints.simulated import make_keypoints_artifact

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
        out["profile"] = _profile_tables(profiler, int(task.get("top", 25)))
        out["breakdown"], out["ops"] = _breakdown(
            task["stage"], task["kwargs"], int(task["repeats"]), int(task.get("top", 25))
        )
    return out


def run_stage(task: dict[str, Any]) -> dict[str, Any]:
    """``_worker(task)`` in a fresh spawned process (its peak memory is its own)."""
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as ex:
        return ex.submit(_worker, task).result()


# ---------------------------------------------------------------------------------------------
# Profile and per-piece costs of one evaluation
# ---------------------------------------------------------------------------------------------


def _short(key: tuple[str, int, str]) -> str:
    file, line, name = key
    if file == "~":
        return name  # a builtin or C function
    p = Path(file)
    parts = p.parts
    if "physmotion" in parts:
        rel = "/".join(parts[parts.index("physmotion") :])
    elif "torch" in parts:
        rel = "/".join(parts[len(parts) - 1 - parts[::-1].index("torch") :])
    else:
        rel = p.name
    return f"{rel}:{line}({name})"


def _profile_tables(profiler: cProfile.Profile, top: int) -> str:
    stats = pstats.Stats(profiler, stream=io.StringIO())
    total = max(stats.total_tt, 1e-12)  # type: ignore[attr-defined]
    rows = [
        (key, nc, tt, ct)
        for key, (_cc, nc, tt, ct, _callers) in stats.stats.items()  # type: ignore[attr-defined]
    ]
    buf = io.StringIO()
    buf.write(f"cProfile: {total:.1f} s profiled in all\n\n")
    buf.write("top functions by own time (tottime):\n\n")
    buf.write(f"| {'function':<72} | {'calls':>8} | {'own s':>7} | {'own %':>5} | {'cum s':>7} |\n")
    buf.write(f"|{'-' * 74}|{'-' * 10}|{'-' * 9}|{'-' * 7}|{'-' * 9}|\n")
    for key, nc, tt, ct in sorted(rows, key=lambda r: -r[2])[:top]:
        buf.write(
            f"| {_short(key)[:72]:<72} | {nc:8d} | {tt:7.2f} | {100 * tt / total:5.1f} | "
            f"{ct:7.2f} |\n"
        )
    buf.write("\nphysmotion functions by cumulative time (cumtime, includes what they call):\n\n")
    buf.write(f"| {'function':<72} | {'calls':>8} | {'cum s':>7} | {'cum %':>5} |\n")
    buf.write(f"|{'-' * 74}|{'-' * 10}|{'-' * 9}|{'-' * 7}|\n")
    ours = [r for r in rows if "physmotion" in Path(r[0][0]).parts]
    for key, nc, _tt, ct in sorted(ours, key=lambda r: -r[3])[:top]:
        buf.write(f"| {_short(key)[:72]:<72} | {nc:8d} | {ct:7.2f} | {100 * ct / total:5.1f} |\n")
    return buf.getvalue()


def _op_table(fn, params, top: int, calls: int = 2) -> str:
    """torch.profiler's ops by own (self) CPU time over ``calls`` forward + backward calls
    of ``fn`` (a markdown table): which tensor ops the evaluation's time goes to, backward
    ops included (their names end in ``Backward0``)."""
    from torch.profiler import ProfilerActivity, profile

    def once() -> None:
        for p in params:
            p.grad = None
        fn().backward()

    once()  # warm-up
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            once()
    events = [e for e in prof.key_averages() if e.key != "ProfilerStep*"]
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    rows = [
        [
            e.key[:48],
            str(e.count // calls),
            f"{e.self_cpu_time_total / 1e3 / calls:.1f}",
            f"{100 * e.self_cpu_time_total / total:.1f}",
        ]
        for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:top]
    ]
    head = (
        f"torch ops of one evaluation (forward + backward), {total / 1e3 / calls:.0f} ms of own "
        f"op time per evaluation (profiler overhead included), {len(events)} distinct ops, "
        f"{sum(e.count for e in events) // calls} op calls:\n\n"
    )
    return head + markdown_table(["op", "calls", "own ms", "own %"], rows)


def _min_ms(fn, repeats: int) -> float:
    """The fastest of ``repeats`` timed calls of ``fn`` after one warm-up call (ms): on a shared
    machine the minimum estimates the cost without contention, the median does not."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)


def _motion_scalar(m) -> Any:
    """A scalar through every output of the motion model (so backward reaches every input)."""
    return m.joints.sum() + m.local_quat.sum() + m.root_quat.sum() + m.bone_lengths.sum()


def _load_fit_inputs(kw: dict[str, Any]):
    """The stage's inputs, read as make_kinfit_artifact / make_physfit_artifact read them."""
    from physmotion.fitting.inputs import read_fit_inputs
    from physmotion.fitting.starting_point import KinfitChoices

    src_path = kw["smooth_path"] if "smooth_path" in kw else kw["start_path"]
    inp = read_fit_inputs(
        src_path, kw["keypoints_path"], kw["shape_space_path"], kw["pose_prior_path"], "fit"
    )
    extra = {}
    if "start_path" in kw:  # physfit init: kinfit, with what the kinematic fit chose
        extra = {"kinfit": KinfitChoices.read(inp.source)}
    return inp.motion, inp.det, inp.shape_space, inp.pose_prior, inp.fps, extra


Row = tuple[str, float, float | None, float, float | None]


def _breakdown(stage: str, kw: dict[str, Any], repeats: int, top: int) -> tuple[list[Row], str]:
    """One evaluation of the stage's loss on this chunk, split by pieces: rows (piece,
    forward ms, its marginal ms, forward + backward ms, its marginal ms), each the fastest of
    ``repeats`` calls (:func:`_min_ms`); and the torch ops of one evaluation
    (:func:`_op_table`).

    The models are built from the stage's inputs with the library's own classes, as
    ``fit_kinematics`` / ``fit_physics`` build them (physfit: ``init: kinfit``, the contact
    forces at their initial values). A marginal is (the motion model + the piece) minus the
    motion model alone.
    """
    import logging

    import torch

    from physmotion.body.mass import body_params, contact_points_world
    from physmotion.dynamics.finite_differences import finite_differences
    from physmotion.dynamics.rnea import root_residual
    from physmotion.fitting import physics_losses as pl
    from physmotion.fitting.kinematic_settings import resolve_config as kin_resolve
    from physmotion.fitting.losses import smoothness_terms
    from physmotion.fitting.physfit import prepare_physics
    from physmotion.fitting.starting_point import prepare_fit

    init, det, space, prior, fps, extra = _load_fit_inputs(kw)
    log = logging.getLogger("physmotion.benchmark")
    if stage == "physfit":
        prob = prepare_physics(
            init,
            det,
            space,
            prior,
            fps,
            kw.get("physfit_config"),
            None if extra else kw.get("kinfit_config"),
            **extra,
            log=log,
            desc="breakdown",
        )
        kin_model, kin_loss = prob.model.kin, prob.loss.kin_loss
    else:
        kin_cfg = kin_resolve(kw.get("kinfit_config"))
        setup = prepare_fit(init, det, space, prior, fps, kin_cfg, log, "breakdown")
        kin_model, kin_loss = setup.model, setup.loss
    kin_params = list(kin_model.parameters())
    rows: list[Row] = []

    def measure(name: str, fn, params, base: tuple[float, float] | None = None):
        def forward() -> None:
            with torch.no_grad():
                fn()

        def forward_backward() -> None:
            for p in params:
                p.grad = None
            fn().backward()

        f, b = _min_ms(forward, repeats), _min_ms(forward_backward, repeats)
        if base is None:
            rows.append((name, f, None, b, None))
        else:
            rows.append((name, f, f - base[0], b, b - base[1]))
        return f, b

    def motion_only():
        return _motion_scalar(kin_model())

    def kin_term(name: str):
        def fn():
            m = kin_model()
            return _motion_scalar(m) + kin_loss.terms(m, kin_model.scale, kin_model.beta)[name]

        return fn

    def smoothness():
        m = kin_model()
        s = smoothness_terms(m.local_quat, m.joints, fps)
        return _motion_scalar(m) + s["thetaacc"] + s["pacc"]

    threads = torch.get_num_threads()

    def one_thread(fn):
        def run():
            torch.set_num_threads(1)
            try:
                return fn()
            finally:
                torch.set_num_threads(threads)

        return run

    if stage == "kinfit":
        measure("evaluation (as the fit runs it)", lambda: kin_loss(kin_model)[0], kin_params)
        if threads > 1:
            measure(
                "evaluation, 1 torch thread", one_thread(lambda: kin_loss(kin_model)[0]), kin_params
            )
        base = measure("motion model: splines + forward kinematics", motion_only, kin_params)
        for name in ("2d", "3d", "gmm"):
            measure(f"  + term {name}", kin_term(name), kin_params, base)
        measure("  + terms thetaacc + pacc", smoothness, kin_params, base)
        return rows, _op_table(lambda: kin_loss(kin_model)[0], kin_params, top)

    model, loss = prob.model, prob.loss
    forces = model.forces
    all_params, force_params = list(model.parameters()), list(forces.parameters())
    measure("evaluation, joint fit (as run)", lambda: loss(model)[0], all_params)
    if threads > 1:
        measure(
            "evaluation, joint fit, 1 torch thread", one_thread(lambda: loss(model)[0]), all_params
        )

    # The force warm-up: the motion's parameters are held (requires_grad False), as
    # fit_physics does; "cached" computes everything that depends on the motion alone once.
    for p in kin_params:
        p.requires_grad_(False)
    measure("evaluation, force warm-up, uncached", lambda: loss(model)[0], force_params)
    warmup_cached = loss.held_motion(model)
    measure(
        "evaluation, force warm-up, motion cached (as run)",
        lambda: warmup_cached()[0],
        force_params,
    )
    for p in kin_params:
        p.requires_grad_(True)

    def body_points():
        m = kin_model()
        body = body_params(m.bone_lengths)
        return _motion_scalar(m) + contact_points_world(m.joints, m.global_quat, body).sum()

    def fd_only():
        m = kin_model()
        d = finite_differences(m.root_pos, m.root_quat, m.local_quat, fps)
        return _motion_scalar(m) + d.v.sum() + d.a.sum()

    def dynamics():
        m = kin_model()
        body = body_params(m.bone_lengths)
        d = finite_differences(m.root_pos, m.root_quat, m.local_quat, fps)
        f = forces() * pl.force_unit(body.mass.sum())
        r = root_residual(
            d.root_pos, d.root_quat, d.local_quat, d.v, d.a, f[1:-1], body, validate=False
        ).per_kg
        return _motion_scalar(m) + pl.dynamics_loss(r)

    def contacts_pen():
        m = kin_model()
        body = body_params(m.bone_lengths)
        pts = contact_points_world(m.joints, m.global_quat, body)
        ct = pl.contact_terms(pts, pl.contact_variable(forces()), fps)
        return _motion_scalar(m) + ct["e"] + ct["edot"] + pl.penetration_loss(pts)

    def force_terms():
        scaled = forces()
        return pl.friction_loss(scaled) + pl.force_cap_loss(scaled)

    base = measure("motion model: splines + forward kinematics", motion_only, all_params)
    for name in ("2d", "3d", "gmm"):
        measure(f"  + term {name}", kin_term(name), all_params, base)
    measure("  + terms thetaacc + pacc", smoothness, all_params, base)
    measure("  + body model + contact points", body_points, all_params, base)
    measure("  + finite differences (v, a)", fd_only, all_params, base)
    measure("  + dynamics: body, FD, forces, root residual", dynamics, all_params, base)
    measure("  + contact terms e, edot, pen (+ forces)", contacts_pen, all_params, base)
    measure("forces spline + friction + cap alone", force_terms, force_params)
    return rows, _op_table(lambda: loss(model)[0], all_params, top)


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


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table, the first column left-aligned, the others right-aligned."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        pairs = enumerate(zip(cells, widths, strict=True))
        out = [c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in pairs]
        return "| " + " | ".join(out) + " |"

    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), rule, *(line(r) for r in rows)])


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
                _fmt(lbfgs_s, ".1f"),
                _fmt(r["wall_s"], ".1f"),
                _fmt(1e3 * lbfgs_s / evs if runs and evs else None, ".1f"),
                _fmt(r["cpu_s"], ".1f"),
                _fmt(r["peak_rss_mb"], ".0f"),
                _fmt(plus, ".0f"),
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
                        _fmt(x["seconds"], ".1f"),
                        "-",
                        _fmt(1e3 * x["seconds"] / max(x["evaluations"], 1), ".1f"),
                        *["-"] * 3,
                        "",
                    ]
                )
    return rows


STAGE_HEADER = [
    "stage", "frames", "iterations", "evaluations", "L-BFGS s", "wall s", "ms / eval", "CPU s",
    "peak RSS MB", "+ RSS MB", "load 1 min",
]  # fmt: skip


def main() -> None:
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
    args = ap.parse_args()
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(args.threads)  # the stage processes inherit it

    cfg = yaml.safe_load((REPO / "config.yaml").read_text())
    fps = float(cfg["fps"])
    from physmotion.datasets.ingest import sequence_frame_count
    from physmotion.workflow.config import dataset_skeleton_options

    bvh, skel_name, note = choose_sequence(args, cfg)
    skel = dataset_skeleton_options(cfg["datasets"]["cmu"], skel_name)
    seq_frames = sequence_frame_count(bvh, skel, fps)
    frames = min(args.frames, seq_frames)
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

    version = git_version()
    load0 = os.getloadavg()
    started = datetime.datetime.now().astimezone()
    tmp_ctx = tempfile.TemporaryDirectory(prefix="physmotion_fit_") if not args.keep else None
    root = Path(args.keep) if args.keep else Path(tmp_ctx.name)  # type: ignore[union-attr]
    chunk = root / "chunk"
    chunk.mkdir(parents=True, exist_ok=True)
    name = bvh.name.split(".")[0]
    meta = dict(METADATA, subject="s" + name.split("_")[0], sequence=name)
    art = {s: str(chunk / f"{s}.h5") for s in ("ingest", "keypoints", "ik", "smooth")}
    art |= {"kinfit": str(chunk / "kinfit.h5"), "physfit": str(chunk / "physfit.h5")}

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
        "skeleton_options": skel,
        "ingest_config": cfg["ingest"],
        "fps": fps,
        "ground_offset_m": float(cfg["datasets"]["cmu"].get("ground_offset_m", 0.0)),
        "chunk_start": 0,
        "chunk_stop": frames,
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

    results: dict[str, dict[str, Any]] = {}
    loads: dict[str, tuple[float, float]] = {}
    try:
        for stage, kw in tasks:
            print(f"# running {stage} ...", file=sys.stderr, flush=True)
            task = {"stage": stage, "kwargs": kw, "threads": args.threads}
            if args.profile == stage:
                task |= {"profile": True, "repeats": args.repeats, "top": args.top}
            before = os.getloadavg()[0]
            results[stage] = run_stage(task)
            loads[stage] = (before, os.getloadavg()[0])
    finally:
        if tmp_ctx is not None:
            tmp_ctx.cleanup()
    load1 = os.getloadavg()

    import torch

    title = "profile run (fewer iterations: not the benchmark)" if args.profile else "benchmark"
    cpu = platform.processor() or platform.machine()
    short = "" if frames == args.frames else f" (fewer than the {args.frames} asked for)"
    threads = f"{args.threads} torch thread" + ("s" if args.threads != 1 else "")
    print(f"# fit {title}: one {frames}-frame chunk at {fps:g} fps, {threads}")
    print(
        f"# {started:%Y-%m-%d %H:%M %Z}; physmotion git {version}; torch {torch.__version__}; "
        f"{cpu}, {os.cpu_count()} CPUs"
    )
    print(f"# sequence: {bvh} ({note}), skeleton {skel_name}, {seq_frames} frames at {fps:g} fps;")
    print(f"#   frames 0-{frames} used{short}")
    print(f"# priors: {priors_note}")
    print(
        f"# kinfit {kin_cfg['iterations']} iterations; physfit "
        f"{phys_cfg['force_warmup_iterations']} force warm-up + {phys_cfg['iterations']} "
        "iterations (L-BFGS history 100, strong Wolfe, float64)"
    )
    print(
        f"# load average (1, 5, 15 min) before: {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}; "
        f"after: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} (with this run's own threads)"
    )
    print()
    print(markdown_table(STAGE_HEADER, stage_rows(tasks, results, loads, frames)))
    print()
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
        f"goal: kinfit + physfit on one {frames}-frame chunk, {threads}: "
        f"{total:.1f} s wall (L-BFGS loops {loops:.1f} s) = {total / GOAL_S:.2f} x the "
        f"{GOAL_S:.0f} s goal: {verdict}" + ("" if goal_config else " (not the goal's setting)")
    )
    if args.profile:
        r = results[args.profile]
        print()
        print(f"## {args.profile} under cProfile (the iterations of the table above)")
        print()
        print(r["profile"])
        print(
            f"## one {args.profile} loss evaluation on this chunk by pieces (ms, fastest of "
            f"{args.repeats}, {threads} unless said)"
        )
        print()
        header = ["piece", "fwd", "fwd marginal", "fwd+bwd", "fwd+bwd marginal"]
        rows = [
            [n, _fmt(f, ".1f"), _fmt(fm, ".1f"), _fmt(b, ".1f"), _fmt(bm, ".1f")]
            for n, f, fm, b, bm in r["breakdown"]
        ]
        print(markdown_table(header, rows))
        print()
        print("'+' rows: marginal = (motion model + the piece) - (motion model alone); fwd: no")
        print("autograd; fwd+bwd: forward and backward through a scalar of the piece's outputs.")
        print()
        print(f"## {args.profile}: {r['ops']}")


if __name__ == "__main__":
    main()
