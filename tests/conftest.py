"""Shared test helpers: the repository's paths and the bundled dataset's settings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
RESOURCES = REPO / "resources" / "cmu"


def run_benchmark(name: str, *args: str, timeout: float = 900) -> str:
    """Runs ``benchmarks/<name>`` with this interpreter; its stdout (fails on a non-zero exit)."""
    proc = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / name), *args],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=timeout,
        check=False,
    )
    assert proc.returncode == 0, f"{name} {args}:\n{proc.stderr[-3000:]}"
    return proc.stdout


def default_config() -> dict:
    """The default run's config.yaml."""
    return yaml.safe_load((REPO / "config.yaml").read_text())


def bundled_skeleton_options() -> dict[str, dict]:
    """Source-skeleton option sets of the bundled dataset (daz, cmu_mb, cmu_max)."""
    return default_config()["datasets"]["cmu"]["skeletons"]
