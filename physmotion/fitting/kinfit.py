"""The kinematic fit (paper sections 3.2-3.3.3, Table 2, supplementary A; Table 3 "Ours (kin)").

One chunk's smoothed motion (``smooth.h5``) is refined against its detections
(``keypoints.h5``) by minimising, with torch L-BFGS in float64, ``L_kin = L_pose + L_smooth``
(``physmotion.fitting.kinematic_loss``) over the spline offsets, the shape ``beta`` and the
detector scale ``s`` of the motion model (``physmotion.fitting.motion_model``). The physics fit
later adds ``L_physics`` to the same model. This module is the stage; the parts it shares with
the physics fit are the fitting core:

* ``physmotion.fitting.inputs``: the detections, the start motion, their checks;
* ``physmotion.fitting.starting_point``: the initial body (``beta_init``), the base motion moved
  for it (``base``), ``s0`` (:func:`~physmotion.fitting.starting_point.prepare_fit`);
* ``physmotion.fitting.kinematic_loss`` and ``physmotion.fitting.kinematic_settings`` (the
  ``kinfit`` config section, :data:`DEFAULT_CONFIG`);
* ``physmotion.fitting.lbfgs``: the optimiser loop, keeping the best iterate.

See docs/kinfit.md for the measurements behind the defaults.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from physmotion.body.shape import ShapeSpace
from physmotion.errors import InputError
from physmotion.fitting.inputs import Detections, InitialMotion, check_fit_inputs, read_fit_inputs
from physmotion.fitting.kinematic_loss import TERMS
from physmotion.fitting.kinematic_settings import DEFAULT_CONFIG, resolve_config
from physmotion.fitting.lbfgs import OptimResult, loss_datasets, run_lbfgs
from physmotion.fitting.losses import TERM_UNITS
from physmotion.fitting.motion_model import FITTED_FLOAT64, fitted_motion_datasets, motion_arrays
from physmotion.fitting.pose_prior import PosePrior
from physmotion.fitting.starting_point import PRIOR_CENTER, FitSetup, prepare_fit, prior_center
from physmotion.io.artifacts import camera_datasets, sequence_attrs, write_artifact

__all__ = ["DEFAULT_CONFIG", "KinfitResult", "fit_kinematics", "make_kinfit_artifact"]

_LOG = logging.getLogger(__name__)


@dataclass
class KinfitResult:
    """The fitted motion (float64 numpy) and the fit's record.

    Attributes:
        beta_prior_center: (B,) the shape prior's centre the fit used (0: the mean body).
    """

    motion: dict[str, np.ndarray]
    beta: np.ndarray
    scale: float
    splines: dict[str, tuple[np.ndarray, np.ndarray]]
    knots: np.ndarray
    base_root_pos: np.ndarray
    optim: OptimResult
    info: dict[str, Any]
    beta_prior_center: np.ndarray


def fit_kinematics(
    init: InitialMotion,
    det: Detections,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    fps: float,
    config: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
    desc: str = "kinfit",
) -> KinfitResult:
    """Fit one chunk (module docstring). ``config``: the ``kinfit`` section (see
    :data:`DEFAULT_CONFIG`).

    Raises:
        InputError: detections with no counted keypoint, mismatched frame counts, a
            non-finite initial loss, or a non-finite result (nothing is returned then).
    """
    log = log or _LOG
    cfg = resolve_config(config)
    check_fit_inputs(init, det, float(cfg["min_confidence"]), desc, min_frames=2)
    starts = ["input", "ground"] if cfg["depth_init"] == "best" else [str(cfg["depth_init"])]
    fits = []
    for start in starts:
        setup = prepare_fit(
            init, det, shape_space, pose_prior, fps, {**cfg, "depth_init": start}, log, desc
        )
        fits.append((setup, _run(setup, cfg, desc, log)))
    # depth_init best: the start whose fit ends at the lower loss
    setup, result = min(fits, key=lambda f: f[1].history["total"][f[1].best_iteration])
    if len(fits) > 1:
        log.info(
            "%s: depth_init best: final losses %s; kept the %s start",
            desc,
            ", ".join(f"{f[1].history['total'][f[1].best_iteration]:.6g}" for f in fits),
            starts[fits.index((setup, result))],
        )
    model, loss = setup.model, setup.loss
    with torch.no_grad():
        m = model()
    motion = motion_arrays(m)
    beta = model.beta.detach().numpy().copy()
    scale = float(model.scale.detach())
    bad = [k for k, v in motion.items() if not np.isfinite(v).all()]
    if bad or not np.isfinite(beta).all() or not math.isfinite(scale):
        raise InputError(f"{desc}: the fit produced non-finite values ({', '.join(bad)})")
    log.info(
        "%s: %s; mean bone %.4f m, s %.4f",
        desc,
        result.summary(),
        float(m.bone_lengths.mean()),
        scale,
    )
    return KinfitResult(
        motion=motion,
        beta=beta,
        scale=scale,
        splines=model.spline_arrays(),
        knots=model.root_offset.knots.numpy().astype(np.int64),
        base_root_pos=setup.base.root_pos.numpy(),
        optim=result,
        info=setup.info,
        beta_prior_center=prior_center(loss),
    )


def _run(setup: FitSetup, cfg: Mapping[str, Any], desc: str, log: logging.Logger) -> OptimResult:
    model, loss = setup.model, setup.loss
    return run_lbfgs(
        model,
        lambda: loss(model),
        int(cfg["iterations"]),
        term_names=TERMS,
        history_size=int(cfg["history_size"]),
        lr=float(cfg["lr"]),
        tolerance_grad=float(cfg["tolerance_grad"]),
        tolerance_change=float(cfg["tolerance_change"]),
        progress=bool(cfg["progress"]),
        desc=desc,
        log=log,
        log_every=int(cfg["log_every"]),
    )


# ---------------------------------------------------------------------------------------------
# The stage
# ---------------------------------------------------------------------------------------------

_SPLINE_UNITS = {
    "root_pos": ("m", "m/frame"),
    "yaw": ("rad", "rad/frame"),
    "root_xy": ("rad: axis-angle about the root's x, y", "rad/frame"),
    "joints": ("rad: axis-angle, right-multiplied", "rad/frame"),
}


def kinfit_datasets(res: KinfitResult) -> dict[str, tuple[np.ndarray, str]]:
    """The fit's datasets of ``kinfit.h5`` but the camera's and ``shape/personal_mean``."""
    datasets = {
        **fitted_motion_datasets(res.motion, res.beta, res.scale),
        "spline/knots": (res.knots, "frame"),
        "spline/base_root_pos": (res.base_root_pos, "m"),
    }
    for name, (values, tangents) in res.splines.items():
        vu, tu = _SPLINE_UNITS[name]
        datasets[f"spline/{name}/knot_values"] = (values, vu)
        datasets[f"spline/{name}/tangents"] = (tangents, tu)
    datasets.update(loss_datasets(res.optim.history, TERM_UNITS))
    # what the physics fit reads instead of recomputing it (docs/artifacts.md)
    datasets[PRIOR_CENTER] = (res.beta_prior_center, "1: the shape prior's centre (0: mean body)")
    return datasets


def make_kinfit_artifact(
    smooth_path: str | os.PathLike,
    keypoints_path: str | os.PathLike,
    shape_space_path: str | os.PathLike,
    pose_prior_path: str | os.PathLike | None,
    out_path: str | os.PathLike,
    kinfit_config: Mapping[str, Any] | None = None,
    fps: float | None = None,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
) -> KinfitResult:
    """The ``kinfit`` stage: ``smooth.h5`` + ``keypoints.h5`` + priors -> ``kinfit.h5``.

    Writes the motion datasets (``joints``, ``root_pos``, ``root_quat``, ``local_quat``,
    ``global_quat``, ``bone_lengths``), ``root/yaw_delta`` and ``root/xy_quat`` (as the smooth
    stage, so a later fit can start from this one), ``shape/beta``, ``scale``,
    ``shape/beta_prior_center`` (the shape prior's centre, read by the physics fit),
    ``spline/knots`` and ``spline/<name>/knot_values|tangents`` (offsets from
    ``spline/base_root_pos`` and the input's rotations), ``loss/<term>`` and ``loss/total``
    (weighted, per iteration, entry 0 the start), ``camera/*``; root attributes
    ``iterations``, ``evaluations``, ``best_iteration``, ``stop_reason``, ``fit_seconds``.
    """
    log = log or _LOG
    cfg = resolve_config(kinfit_config)
    inp = read_fit_inputs(
        smooth_path,
        keypoints_path,
        shape_space_path,
        pose_prior_path,
        "kinfit",
        fps,
        log,
        body=str(cfg["body"]),
    )
    res = fit_kinematics(
        inp.motion, inp.det, inp.shape_space, inp.pose_prior, inp.fps, cfg, log, inp.desc
    )
    datasets = kinfit_datasets(res)
    datasets.update(camera_datasets(inp.camera_source))
    if cfg["body"] == "detected":  # the one-body space beta is relative to (for physfit)
        datasets["shape/personal_mean"] = (inp.shape_space.mean, "m: kinfit.body detected")
    spline_keys = [k for k in datasets if k.startswith("spline/") and k != "spline/knots"]
    write_artifact(
        out_path,
        stage="kinfit",
        fps=inp.fps,
        datasets=datasets,
        config=cfg,
        inputs=[str(p) for p in (smooth_path, keypoints_path, shape_space_path, pose_prior_path)],
        attrs={
            **sequence_attrs(inp.source, metadata),
            **res.optim.attrs(),
            "spline_base": cfg["base"],
            "size_ratio_init": res.info["size_ratio_init"],
            "scale_init": res.info["scale_init"],
        },
        float64=[
            *FITTED_FLOAT64,
            PRIOR_CENTER,
            *spline_keys,
            *(f"loss/{n}" for n in res.optim.history),
        ],
    )
    return res
