"""The bundled motion capture (resources/cmu, resources/cmu_full) and the full profile's overlay.

Checks the copies independently of how they were made: every sheet parses with the workflow's
own reader, its files exist, whole subjects are train or val, every skeleton it names is an
option set of the config that runs it, and every decompressed file hashes to the sha256 its
SOURCES.md records.
"""

from __future__ import annotations

import copy
import gzip
import hashlib
import re
from pathlib import Path

import pytest
import yaml
from conftest import REPO, default_config
from snakemake.utils import update_config

from physmotion.io.sheet import read_sheet
from physmotion.workflow.config import load_schema, validate_config
from physmotion.workflow.dag import build_chunk_table

BUNDLES = ("cmu", "cmu_full")
FULL_OVERLAY = REPO / "config" / "full.yaml"


def full_config() -> dict:
    """config.yaml with config/full.yaml merged in as `snakemake --configfile` does."""
    config = copy.deepcopy(default_config())
    update_config(config, yaml.safe_load(FULL_OVERLAY.read_text()))
    return config


def bundle_dataset(name: str) -> dict:
    """The dataset entry that runs a bundle: `cmu` in config.yaml, `cmu_full` in the overlay."""
    return (default_config() if name == "cmu" else full_config())["datasets"][name]


def sources_sha256(bundle: Path) -> dict[str, str]:
    """file -> sha256 (or its leading hex digits) of the per-file table in SOURCES.md."""
    out = {}
    for line in (bundle / "SOURCES.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("|") and cells[0].endswith(".bvh.gz"):
            digest = re.fullmatch(r"([0-9a-f]{16,64})…?", cells[-1])
            assert digest, f"SOURCES.md row of {cells[0]}: last cell is not a sha256: {cells[-1]}"
            out[cells[0]] = digest.group(1)
    return out


@pytest.mark.parametrize("name", BUNDLES)
def test_sheet_parses_and_files_exist(name):
    ds = bundle_dataset(name)
    sheet = read_sheet(REPO / ds["sheet"], REPO / ds["root"])
    assert Path(ds["root"]) == Path("resources") / name
    for path in sheet["path"]:
        assert Path(path).is_file(), path
    train = set(sheet.loc[sheet["split"] == "train", "subject"])
    val = set(sheet.loc[sheet["split"] == "val", "subject"])
    assert train and val and not train & val
    if "synth_split" in sheet.columns:
        assert set(sheet["synth_split"]) <= {"train", "val"}


@pytest.mark.parametrize("name", BUNDLES)
def test_every_skeleton_is_an_option_set(name):
    ds = bundle_dataset(name)
    sheet = read_sheet(REPO / ds["sheet"], REPO / ds["root"])
    full_skeletons = full_config()["datasets"]["cmu_full"]["skeletons"]
    for skeleton in set(sheet["skeleton"]):
        assert skeleton in ds["skeletons"], (name, skeleton)
        assert skeleton in full_skeletons, (name, skeleton)


def test_full_profile_uses_the_default_skeleton_options():
    full = full_config()["datasets"]["cmu_full"]["skeletons"]
    assert full == default_config()["datasets"]["cmu"]["skeletons"]


@pytest.mark.parametrize("name", BUNDLES)
def test_files_match_recorded_sha256(name):
    bundle = REPO / "resources" / name
    recorded = sources_sha256(bundle)
    ds = bundle_dataset(name)
    sheet = read_sheet(REPO / ds["sheet"], REPO / ds["root"])
    on_disk = {str(p.relative_to(bundle)) for p in bundle.rglob("*.bvh.gz")}
    assert set(recorded) == set(sheet["file"]) == on_disk
    for file, digest in recorded.items():
        data = gzip.decompress((bundle / file).read_bytes())
        assert hashlib.sha256(data).hexdigest().startswith(digest), file
    if name == "cmu_full":
        assert all(len(d) == 64 for d in recorded.values())


def test_full_overlay_is_valid_and_runs_only_the_full_library():
    config = full_config()
    validate_config(config, load_schema(REPO / "workflow/schemas/config.schema.yaml"))
    datasets = config["datasets"]
    assert datasets["cmu"]["enabled"] is False
    assert datasets["cmu"]["root"] == "resources/cmu"  # the overlay merges, it does not replace
    assert datasets["cmu_full"]["enabled"] is True
    assert config["shape_space"]["datasets"] == ["cmu_full"]
    assert config["pose_prior"]["datasets"] == ["cmu_full"]
    # Its own results folder: {results}/priors/ would otherwise be the default run's priors.
    assert config["results"] != default_config()["results"]
    assert config["ablations"] == []
    assert config["render"]["enabled"] is False and config["export"]["enabled"] is False


def test_full_profile_chunks():
    config = full_config()
    chunks = build_chunk_table(config).reset_index(drop=True)
    sheet = read_sheet(REPO / "resources/cmu_full/samples.tsv", REPO / "resources/cmu_full")
    assert set(chunks["dataset"]) == {"cmu_full"}
    assert len(chunks.drop_duplicates(["subject", "sequence"])) == len(sheet)
    frames = chunks["stop"] - chunks["start"]
    assert frames.max() <= config["chunk_frames"] and frames.min() >= config["min_frames"]
    per_sequence = chunks.assign(frames=frames).groupby(["subject", "sequence"])
    assert (per_sequence["frames"].sum() == per_sequence["sequence_frames"].first()).all()
