"""Config validation with one-line errors that name the offending key."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import jsonschema
import yaml

from physmotion.errors import ConfigError


def load_schema(path: str | os.PathLike) -> dict:
    with open(path) as f:
        return yaml.safe_load(f)


def _key_path(error: jsonschema.ValidationError) -> str:
    parts = [str(p) for p in error.absolute_path]
    return ".".join(parts) if parts else "<top level>"


def _describe(error: jsonschema.ValidationError) -> str:
    where = _key_path(error)
    if error.validator == "additionalProperties":
        allowed = sorted(error.schema.get("properties", {}))
        extra = (
            sorted(set(error.instance) - set(allowed)) if isinstance(error.instance, dict) else []
        )
        names = ", ".join(f"{where}.{k}" if where != "<top level>" else k for k in extra)
        hint = f"; allowed keys: {', '.join(allowed)}" if allowed else ""
        return f"unknown key {names}{hint}"
    if error.validator == "required":
        return f"{where}: {error.message}"
    if error.validator in ("type", "enum"):
        return f"{where} = {error.instance!r}: {error.message}"
    return f"{where}: {error.message}"


def validate_config(config: Mapping[str, Any], schema: Mapping[str, Any]) -> None:
    """Raise ConfigError with a one-line message for the most relevant schema violation."""
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(config), key=lambda e: (len(e.absolute_path), e.path))
    if not errors:
        return
    best = jsonschema.exceptions.best_match(errors)
    raise ConfigError(f"config: {_describe(best)}")


def dataset_skeleton_options(dataset: Mapping[str, Any], skeleton_name: str | None) -> dict:
    """The resolved source-skeleton option set a sequence of ``dataset`` uses."""
    skeletons = dataset.get("skeletons", {})
    name = skeleton_name or dataset.get("skeleton")
    if name is None:
        if len(skeletons) == 1:
            name = next(iter(skeletons))
        else:
            raise ConfigError(
                "config: the dataset has several `skeletons`; give the sheet a `skeleton` column "
                "or the dataset a default `skeleton` key"
            )
    if name not in skeletons:
        raise ConfigError(
            f"config: skeleton option set '{name}' is not defined under the dataset's `skeletons`"
            f" (defined: {', '.join(sorted(skeletons)) or 'none'})"
        )
    opts = {"length_unit_m": 0.01, "up_axis": "y", "drop_first_frame": False}
    opts.update(skeletons[name])
    opts["name"] = name
    return opts


def dataset_keypoints_section(
    section: Mapping[str, Any], dataset: Mapping[str, Any]
) -> dict[str, Any]:
    """The ``keypoints`` section that a dataset's simulated chunks use: the dataset's own
    ``preset`` instead of ``keypoints.preset`` and its ``noise`` overrides applied over
    ``keypoints.noise``, where it gives them (docs/datasets.md "Splits"), so one run can hold
    several presets."""
    out = dict(section)
    if "preset" in dataset:
        out["preset"] = dataset["preset"]
    if "noise" in dataset:
        out["noise"] = {**(section.get("noise") or {}), **(dataset.get("noise") or {})}
    return out
