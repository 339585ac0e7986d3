"""The config schema rejects bad configs with one-line messages that name the key."""

import copy
from pathlib import Path

import pytest
import yaml

from physmotion.evaluation.rates import evaluation_rates
from physmotion.synthesis.settings import paper_schedule, workflow_train_config
from physmotion.workflow.config import (
    ConfigError,
    dataset_skeleton_options,
    load_schema,
    validate_config,
)

REPO = Path(__file__).resolve().parents[1]
SCHEMA = load_schema(REPO / "workflow/schemas/config.schema.yaml")


@pytest.fixture
def config():
    with open(REPO / "config.yaml") as f:
        return yaml.safe_load(f)


def test_default_config_is_valid(config):
    validate_config(config, SCHEMA)
    workflow_train_config(config["synthesis"])  # the start-up check of synthesis.train


# overlays meant to go after another one (their header says which)
STACKED = {"video_onnx.yaml": "video.yaml"}


@pytest.mark.parametrize("overlay", sorted((REPO / "config").glob("*.yaml")), ids=lambda p: p.name)
def test_overlays_are_valid(config, overlay):
    merged = copy.deepcopy(config)
    for name in (STACKED.get(overlay.name), overlay.name):
        if name is None:
            continue
        with open(REPO / "config" / name) as f:
            merged = _merge(merged, yaml.safe_load(f) or {})
    validate_config(merged, SCHEMA)
    train = workflow_train_config(merged["synthesis"])
    if overlay.name == "paper.yaml":
        assert train == paper_schedule()  # DLow's published schedule, device auto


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


def test_evaluation_rates_keep_every_kth_frame_and_reject_other_rates(config):
    assert config["evaluate"]["extra_fps"] == [25]
    assert evaluation_rates(50, [25]) == [(50.0, 1), (25.0, 2)]
    assert evaluation_rates(50, None) == [(50.0, 1), (25.0, 2)]  # the default
    assert evaluation_rates(50, []) == [(50.0, 1)]
    assert evaluation_rates(50, [10, 50, 25, 25]) == [(50.0, 1), (25.0, 2), (10.0, 5)]
    for bad in (30, 100, 0):  # 50 / 30 is no integer step; 100 fps is above the working rate
        with pytest.raises(ConfigError, match=r"^config: evaluate\.extra_fps = ") as err:
            evaluation_rates(50, [bad])
        assert "50 / k for an integer k >= 2, e.g. 25, 16.67, 12.5, 10" in str(err.value)
        assert "\n" not in str(err.value)
    bad = copy.deepcopy(config)
    bad["evaluate"]["extra_fps"] = [-25]
    with pytest.raises(ConfigError, match=r"evaluate\.extra_fps\.0"):
        validate_config(bad, SCHEMA)
