"""The conda env file installs exactly the pip pins."""

from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def _pins(lines):
    return sorted(ln.strip() for ln in lines if ln.strip() and not ln.strip().startswith("#"))


def test_conda_env_pins_match_pip_pins():
    pip_pins = _pins((REPO / "envs/requirements.txt").read_text().splitlines())
    env = yaml.safe_load((REPO / "envs/physmotion.yaml").read_text())
    pip_section = next(d for d in env["dependencies"] if isinstance(d, dict))["pip"]
    assert _pins(pip_section) == pip_pins
    assert "python=3.11" in env["dependencies"]
    assert all("==" in p for p in pip_pins)  # every dependency pinned
