"""Smoke tests of the scripts in benchmarks/ at tiny sizes: a move or a rename in the library
must not break them silently. They check that each runs and prints its table, not its numbers
(the timings are the benchmarks' own business; tests/test_workflow.py runs the two that need a
finished workflow run)."""

from __future__ import annotations

from conftest import run_benchmark


def test_rnea_benchmark_runs():
    out = run_benchmark("rnea.py", "--frames", "4", "--repeats", "1", "--threads", "1")
    assert "root_residual" in out and "pinocchio" in out


def test_fit_benchmark_runs_on_a_tiny_chunk(tmp_path):
    out = run_benchmark(
        "fit.py",
        *("--frames", "40", "--threads", "1", "--keep", str(tmp_path)),
        *("--kinfit-iterations", "2", "--physfit-iterations", "2", "--warmup-iterations", "1"),
    )
    assert "| kinfit " in out and "| physfit " in out
    assert (tmp_path / "physfit.h5").is_file() or any(tmp_path.rglob("physfit.h5"))


def test_init_error_levels_benchmark_runs_on_one_sequence():
    out = run_benchmark(
        "init_error_levels.py", "--seeds", "1", "--presets", "hmr", "--sequences", "1"
    )
    assert "mpjpe_mm" in out and "smooth" in out


def test_calibrate_keypoints_benchmark_runs_on_one_sequence():
    out = run_benchmark(
        "calibrate_keypoints.py", "--presets", "blazepose", "--sequences", "1", "--no-kinfit"
    )
    assert "calibration (" in out and "smooth_mpjpe" in out and "flip_pct" in out
