"""Cluster resource requests per rule: the measured job time and memory model (docs/cluster.md).

Every rule's ``resources`` (``mem_mb``, ``runtime`` in minutes) come from :func:`request`. The
per-rule numbers are least-squares fits to the Snakemake benchmark files of the default and
full runs on a 2-core machine (``benchmarks/cluster_resources.py`` refits them and checks
every measured job against its request): CPU seconds ``cpu_s + cpu_s_per_k * work / 1000``
and peak resident memory ``rss_mb + rss_mb_per_k * frames / 1000``, where ``work`` is the
chunk's frames (the fits: frames times their iterations relative to the default's; render:
the video frames it draws). CPU time rather than wall time: on a dedicated cluster core the
wall time is the CPU time, while the measured wall times include waiting for the shared cores.

A request adds margins: ``runtime = ceil((STARTUP_S + TIME_MARGIN * cpu) / 60)`` minutes and
``mem_mb = max(MEM_FLOOR_MB, MEM_MARGIN * rss)`` rounded up to 100 MB, both times the
attempt (a job that ran out of time or memory is resubmitted with twice, three times ... as
much; ``--restart-times``), the runtime capped at MAX_RUNTIME_MIN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Model:
    """Fitted cost of one rule's job: CPU seconds and peak RSS (MB), per 1000 work frames."""

    cpu_s: float
    cpu_s_per_k: float = 0.0
    rss_mb: float = 0.0
    rss_mb_per_k: float = 0.0


TIME_MARGIN = 3.0  # the fits' largest measured/predicted CPU time is 1.9 (physfit)
STARTUP_S = 60.0  # interpreter and torch import on a cold node, the job step's start-up
MEM_MARGIN = 1.5  # the fits' largest measured/predicted RSS is 1.15 (render)
MEM_FLOOR_MB = 1000  # the Python + torch process alone is 250-350 MB
MAX_RUNTIME_MIN = 24 * 60  # a common partition limit; dlow_train resumes from checkpoints

# Default fit lengths the measured kinfit/physfit jobs ran (config.yaml): their work is
# frames x (iterations / these).
KINFIT_ITERATIONS = 250
PHYSFIT_ITERATIONS = 600  # physfit.iterations 500 + force_warmup_iterations 100
RENDER_FPS = 25  # render.fps of the measured renders

MODELS: dict[str, Model] = {
    # per chunk: work = frames (kinfit, physfit*: x iterations; render: video frames)
    "ingest": Model(2.5, 0.1, 320, 11),
    "keypoints": Model(2.4, 0.1, 300, 7),  # backend simulated
    # pose model on video frames: only 83-frame chunks measured (6-10 s, 560-600 MB); the
    # slope is their time above the simulated backend's intercept
    "keypoints_video": Model(2.4, 96, 600, 50),
    "ik": Model(1.7, 0.1, 255, 10),
    "smooth": Model(2.5, 0.1, 315, 5),
    "kinfit": Model(4.5, 12.0, 335, 90),
    "physfit": Model(4.3, 37.6, 335, 119),
    "physfit_no_dynamics": Model(4.3, 30.4, 335, 119),
    "evaluate": Model(2.4, 0.55, 310, 34),
    "plots": Model(4.2, 0.3, 350, 3),
    "render": Model(3.6, 11.2, 520, 20),
    "export": Model(1.7, 0.1, 265, 6),
    # not benchmarked: one 119-frame chunk by hand (2.5 s imports, 0.35 s work, 380 MB)
    "grf_compare": Model(4.2, 3.0, 380, 5),
    # per dataset or run (largest measured job; pose_prior per 1000 train frames)
    "shape_space": Model(1.7, 0.0, 240),
    "pose_prior": Model(2.9, 1.66, 310, 12.5),
    "estimation_tables": Model(3.0, 0.0, 320),
    "report_tables": Model(2.8, 0.0, 305),
    "grf_table": Model(3.0, 0.0, 320),  # not benchmarked: as estimation_tables
    "grf_report_table": Model(2.8, 0.0, 305),  # not benchmarked: as report_tables
    "synthesis_dataset": Model(4.9, 0.0, 940),
    # per 1000 training windows drawn (vae_epochs x vae_samples_per_epoch + dlow_epochs x
    # dlow_samples_per_epoch) on one CPU thread; a GPU is faster (not measured here)
    "dlow_train": Model(0.0, 9.0, 1320),
    "synthesis_evaluate": Model(40.3, 0.0, 1180),
    "synthesis_onnx": Model(19.6, 0.0, 1250),
    "synthesis_plot": Model(6.0, 0.0, 820),
    "synthesis_table": Model(3.5, 0.0, 345),
    "video_reference": Model(12.9, 0.0, 670),
    # not benchmarked (no benchmark file): like the other table and conversion jobs
    "video_reference_table": Model(10.0, 0.0, 700),
    "blazepose_onnx": Model(30.0, 0.0, 1000),
}


def work_frames(
    rule: str,
    frames: float,
    kinfit_iterations: float | None = None,
    physfit_iterations: float | None = None,
    force_warmup_iterations: float | None = None,
    render_frames: float | None = None,
    render_fps: float | None = None,
) -> float:
    """What a per-chunk rule's time scales with: frames, times the fit's iterations relative
    to the measured default (kinfit, physfit and its ablation), or the frames a render draws
    (``render_frames``: the chunk's, capped at render.max_seconds) at ``render_fps``."""
    if rule == "kinfit" and kinfit_iterations is not None:
        return frames * float(kinfit_iterations) / KINFIT_ITERATIONS
    if rule.startswith("physfit") and physfit_iterations is not None:
        its = float(physfit_iterations) + float(force_warmup_iterations or 0)
        return frames * its / PHYSFIT_ITERATIONS
    if rule == "render":
        drawn = frames if render_frames is None else render_frames
        return drawn * (float(render_fps) / RENDER_FPS if render_fps else 1.0)
    return float(frames)


def request(rule: str, frames: float = 0, work: float | None = None, attempt: int = 1) -> dict:
    """``{"mem_mb": ..., "runtime": ...}`` (MB, minutes) for one job of ``rule`` (a key of
    MODELS) on a chunk of ``frames`` frames (``work``: its work frames, default ``frames``),
    grown with the ``attempt`` (1 for the first submission)."""
    m = MODELS[rule]
    work = float(frames if work is None else work)
    cpu = m.cpu_s + m.cpu_s_per_k * work / 1000.0
    rss = m.rss_mb + m.rss_mb_per_k * float(frames) / 1000.0
    attempt = max(1, int(attempt))
    runtime = math.ceil((STARTUP_S + TIME_MARGIN * cpu) / 60.0) * attempt
    mem = max(MEM_FLOOR_MB, 100 * math.ceil(MEM_MARGIN * rss / 100.0)) * attempt
    return {"mem_mb": int(mem), "runtime": int(min(runtime, MAX_RUNTIME_MIN))}
