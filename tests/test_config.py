"""The config schema rejects bad configs with one-line messages that name the key."""

import copy
from pathlib import Path

import pytest
import yaml

from physmotion.config import ConfigError, dataset_skeleton_options, load_schema, validate_config

REPO = Path(__file__).resolve().parents[1]
SCHEMA = load_schema(REPO / "workflow/schemas/config.schema.yaml")


@pytest.fixture
def config():
    with open(REPO / "config.yaml") as f:
        return yaml.safe_load(f)


def test_default_config_is_valid(config):
    validate_config(config, SCHEMA)


@pytest.mark.parametrize("overlay", sorted((REPO / "config").glob("*.yaml")), ids=lambda p: p.name)
def test_overlays_are_valid(config, overlay):
    with open(overlay) as f:
        over = yaml.safe_load(f) or {}
    merged = _merge(copy.deepcopy(config), over)
    validate_config(merged, SCHEMA)


def _merge(base, over):
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v)
        else:
            base[k] = v
    return base


def test_unknown_key_is_named(config):
    config["keypoints"]["seeed"] = 3
    with pytest.raises(ConfigError) as err:
        validate_config(config, SCHEMA)
    msg = str(err.value)
    assert "keypoints.seeed" in msg and "unknown key" in msg
    assert "\n" not in msg


def test_wrong_type_is_named(config):
    config["smooth"]["cutoff_hz"] = "six"
    with pytest.raises(ConfigError, match=r"smooth\.cutoff_hz = 'six'"):
        validate_config(config, SCHEMA)


def test_wrong_enum_in_a_dataset_is_named(config):
    config["datasets"]["cmu"]["format"] = "fbx"
    with pytest.raises(ConfigError, match=r"datasets\.cmu\.format"):
        validate_config(config, SCHEMA)


def test_missing_required_key(config):
    del config["datasets"]["cmu"]["sheet"]
    with pytest.raises(ConfigError, match="sheet"):
        validate_config(config, SCHEMA)


def test_skeleton_options_resolution(config):
    ds = config["datasets"]["cmu"]
    opts = dataset_skeleton_options(ds, "cmu_mb")
    assert opts["length_unit_m"] == pytest.approx(0.056444)
    assert opts["name"] == "cmu_mb"
    with pytest.raises(ConfigError, match="'nope' is not defined"):
        dataset_skeleton_options(ds, "nope")
    with pytest.raises(ConfigError, match="several"):
        dataset_skeleton_options(ds, None)
