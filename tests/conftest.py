"""Shared test helpers: the repository's paths and the bundled dataset's settings."""

from __future__ import annotations

from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
RESOURCES = REPO / "resources" / "cmu"


def default_config() -> dict:
    """The default run's config.yaml."""
    return yaml.safe_load((REPO / "config.yaml").read_text())


def bundled_skeleton_options() -> dict[str, dict]:
    """Source-skeleton option sets of the bundled dataset (daz, cmu_mb, cmu_max)."""
    return default_config()["datasets"]["cmu"]["skeletons"]
