"""The kinematic fit's settings, the ``kinfit`` config section: defaults and checks.

The kinematic fit runs with them; the physics fit takes its kinematic terms' options from them
(those the kinematic fit ran with, read from ``kinfit.h5``; for ``physfit.init: smooth`` the
config's section), with its own weights over ``weights`` (``physfit.kinematic_weights``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from physmotion.errors import InputError, check_values
from physmotion.fitting.ground_prior import (
    DEPTH_INIT_MAX_CHANGE,
    GATE_LOWER_M,
    GATE_SPAN_S,
    GATE_SPEED,
    GROUND_POINTS,
    GROUND_POINTS_DEFAULT,
    GROUND_SIGMA_M,
)
from physmotion.fitting.kinematic_loss import TERMS
from physmotion.fitting.losses import DEFAULT_WEIGHTS, GM_SIGMA_PX
from physmotion.fitting.splines import KNOT_EVERY

KINFIT_WEIGHT_KEYS: tuple[str, ...] = tuple(f"w_{t}" for t in TERMS)
"""The keys of ``kinfit.weights``: one per term of ``L_kin``."""

TUNED_WEIGHTS: dict[str, float] = {"w_beta": 0.5, "w_pacc": 1e-3, "w_ground": 1000.0}
"""Where the kinematic fit's weights differ from Table 6 (``losses.DEFAULT_WEIGHTS``), tuned
on the ``train`` chunks of the default run (docs/kinfit.md): ``w_pacc`` 0.15 -> 1e-3 (with SI
accelerations the paper's value dominates the data terms and shrinks the body), ``w_beta``
5e-3 -> 0.5 (the shape prior is centred on the detected body and holds the size against the
3D term's shrinkage). ``w_ground`` 1000, a ground prior not in the paper
(``ground_prior.ground_contact_loss`` with ``GROUND_POINTS_DEFAULT``): monocular depth is ambiguous
up to the body's size, and without it the fit's root drifts off on 2 of 13 chunks (root error
worse than smooth's; docs/kinfit.md "Ground prior gated by the detections")."""

WORLD_3D_WEIGHT = 100.0
"""``w_world3d``, the world-frame 3D term of 3D detections without a camera (backend
``trajectory``; absent elsewhere, so the weight changes nothing for other detections): with
it, 1 cm of error on every one of 24 keypoints costs 0.24, as much as joint accelerations of
about 15 m/s^2 cost the ``pacc`` prior; chosen by that reasoning, not tuned (there is one
force-plate trial)."""

DEFAULT_CONFIG: dict[str, Any] = {
    "iterations": 250,
    "history_size": 100,
    "lr": 1.0,
    "tolerance_grad": 1e-7,
    "tolerance_change": 1e-9,
    "knot_every": KNOT_EVERY,
    "base": "spline",
    "body": "shape_space",
    "beta_init": "detections",
    "beta_init_max_std": 3.0,
    "beta_prior_center": "detections",
    "min_confidence": 0.3,
    "sigma_px": GM_SIGMA_PX,
    "gmm_approximation": "exact",
    "progress": True,
    "log_every": 50,
    "ground_sigma_m": GROUND_SIGMA_M,
    "ground_points": GROUND_POINTS_DEFAULT,
    "ground_gate_speed": GATE_SPEED,
    "ground_gate_span_s": GATE_SPAN_S,
    "ground_gate_lower_m": GATE_LOWER_M,
    "depth_init": "input",
    "depth_init_max_change": DEPTH_INIT_MAX_CHANGE,
    "weights": {k: DEFAULT_WEIGHTS[k] for k in KINFIT_WEIGHT_KEYS if k in DEFAULT_WEIGHTS}
    | TUNED_WEIGHTS
    | {"w_world3d": WORLD_3D_WEIGHT},
}
"""Defaults of the ``kinfit`` config section (the same values as config.yaml)."""

_BASES = ("smooth", "spline")
_BETA_INITS = ("detections", "zero")
_BODIES = ("shape_space", "detected")
"""``kinfit.body``: the learned shape space, or one body: the input motion's proportions with a
free size (:func:`physmotion.body.shape.personal_shape_space`; for metric 3D detections, e.g. a TRC,
whose subject the shape space cannot reproduce)."""
_BETA_CENTERS = ("detections", "mean")


def resolve_config(config: Mapping[str, Any] | None) -> dict[str, Any]:
    """``DEFAULT_CONFIG`` updated by ``config`` (weights merged key by key), checked.

    Raises:
        InputError: an unknown key or weight, or a value out of range, naming ``kinfit.<key>``.
    """
    cfg = {**DEFAULT_CONFIG, "weights": dict(DEFAULT_CONFIG["weights"])}
    for key, value in (config or {}).items():
        if key not in DEFAULT_CONFIG:
            raise InputError(
                f"config kinfit.{key}: unknown key (known: {', '.join(sorted(DEFAULT_CONFIG))})"
            )
        if key == "weights":
            for wk, wv in (value or {}).items():
                if wk not in KINFIT_WEIGHT_KEYS:
                    raise InputError(
                        f"config kinfit.weights.{wk}: unknown weight "
                        f"(known: {', '.join(KINFIT_WEIGHT_KEYS)})"
                    )
                if not (isinstance(wv, (int, float)) and math.isfinite(wv) and wv >= 0):
                    raise InputError(f"config kinfit.weights.{wk} must be >= 0, got {wv!r}")
                cfg["weights"][wk] = float(wv)
        else:
            cfg[key] = value
    checks = {
        "iterations": lambda v: int(v) >= 0,
        "history_size": lambda v: int(v) >= 1,
        "lr": lambda v: float(v) > 0,
        "knot_every": lambda v: int(v) >= 1,
        "base": lambda v: v in _BASES,
        "body": lambda v: v in _BODIES,
        "beta_init": lambda v: v in _BETA_INITS,
        "beta_init_max_std": lambda v: float(v) >= 0,
        "beta_prior_center": lambda v: v in _BETA_CENTERS,
        "min_confidence": lambda v: 0.0 <= float(v) <= 1.0,
        "sigma_px": lambda v: float(v) > 0,
        "ground_sigma_m": lambda v: float(v) > 0,
        "ground_points": lambda v: v in GROUND_POINTS,
        "ground_gate_speed": lambda v: float(v) > 0,
        "ground_gate_span_s": lambda v: float(v) > 0,
        "ground_gate_lower_m": lambda v: float(v) >= 0,
        "depth_init": lambda v: v in ("input", "ground", "best"),
        "depth_init_max_change": lambda v: float(v) > 0,
        "gmm_approximation": lambda v: v in ("exact", "max"),
        "tolerance_grad": lambda v: float(v) >= 0,
        "tolerance_change": lambda v: float(v) >= 0,
    }
    check_values(cfg, checks, "kinfit")
    return cfg
