"""Checked numeric fields of camera calibration files (Pose2Sim TOML, Human3.6M JSON)."""

from __future__ import annotations

from typing import Any

import numpy as np

from physmotion.errors import InputError


def numeric_field(table: Any, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    """``table[key]`` as a float64 array of ``shape``; ``InputError`` naming ``where`` and the
    key if it is missing, not numeric or of another shape."""
    try:
        value = np.asarray(table[key], dtype=np.float64)
    except KeyError:
        raise InputError(f"{where}: missing `{key}`") from None
    except (TypeError, ValueError):
        raise InputError(f"{where}: `{key}` is not numeric") from None
    if value.shape != shape:
        raise InputError(f"{where}: `{key}` has shape {value.shape}, expected {shape}")
    return value
