"""Config validation with one-line errors that name the offending key."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import jsonschema
import yaml

from physmotion.errors import InputError


class ConfigError(InputError):
    """The workflow config does not match workflow/schemas/config.schema.yaml."""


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


EVALUATE_EXTRA_FPS: tuple[float, ...] = (25.0,)
"""Default of ``evaluate.extra_fps``: the rates evaluated besides the working fps (the paper
compares with PhysCap at 25 fps)."""


def evaluation_rates(
    fps: float, extra_fps: Sequence[float] | None = None
) -> list[tuple[float, int]]:
    """``(rate, step)`` pairs the evaluation scores every chunk at: the working ``fps`` (step
    1) first, then every rate of ``extra_fps`` (``evaluate.extra_fps``; None: the default
    EVALUATE_EXTRA_FPS) by descending rate, duplicates dropped. A rate is every ``step``-th
    frame of the artifacts, so ``fps / rate`` must be an integer >= 1 (ConfigError otherwise,
    naming the key and the rates that would do).
    """
    fps = float(fps)
    extra = EVALUATE_EXTRA_FPS if extra_fps is None else extra_fps
    steps = {1}
    for rate in extra:
        ratio = fps / float(rate) if float(rate) > 0 else 0.0
        step = round(ratio)
        if step < 1 or abs(ratio - step) > 1e-6 * step:
            options = ", ".join(f"{fps / k:.4g}" for k in range(2, 6))
            raise ConfigError(
                f"config: evaluate.extra_fps = {rate!r}: not the working fps {fps:g} divided by "
                f"an integer (a rate keeps every k-th frame); use {fps:g} / k for an integer "
                f"k >= 2, e.g. {options}"
            )
        steps.add(step)
    return [(fps / step, step) for step in sorted(steps)]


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
