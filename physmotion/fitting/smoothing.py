"""Temporal smoothing of the initial motion (paper section 3.2).

"Given the 3D body pose in all video frames represented as local rotations, we first remove
the high-frequency noise by smoothing the motion using a Butterworth low-pass filter [...] We
apply the same smoothing procedure to the global root as well."

* :func:`butter_lowpass`: zero-phase Butterworth low-pass (forward-backward second-order
  sections, so the effective magnitude response is ``|H|^2`` and there is no lag), odd
  (point-symmetric) padding at both ends, which keeps the value and slope of each end frame.
* :func:`smooth_motion`: joint rotations as sign-continuous unit quaternions, filtered
  component-wise and renormalised; root position filtered; root orientation split into the
  heading yaw and a tilt ``theta_root_xy`` (section 3.2's root parameterisation), the yaw
  unwrapped, filtered and stored as per-frame deltas so that
  ``theta_root_t = yaw(sum_{tau <= t} dyaw_tau) * theta_root_xy_t``.

See docs/ik-and-smoothing.md for the choices and the deviations from the paper.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from scipy import signal

from physmotion.body.kinematics import forward_kinematics_np
from physmotion.body.rotations import (
    quat_from_yaw,
    quat_make_continuous,
    quat_mul,
    quat_normalize,
    split_yaw,
)
from physmotion.errors import InputError
from physmotion.io.artifacts import (
    Artifact,
    artifact_fps,
    camera_datasets,
    motion_datasets,
    sequence_attrs,
    write_artifact,
)

DEFAULT_ORDER = 4
DEFAULT_CUTOFF_HZ = 6.0
DEFAULT_FPS = 50.0

_LOG = logging.getLogger(__name__)


def butter_lowpass(
    x: np.ndarray,
    fps: float = DEFAULT_FPS,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    order: int = DEFAULT_ORDER,
    axis: int = 0,
) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``x`` along ``axis`` (time), float64.

    ``scipy.signal.sosfiltfilt`` with odd padding (point reflection about each end frame) of
    ``ceil(6 fps / cutoff_hz)`` frames (50 at 50 fps / 6 Hz: many time constants of the
    filter, so its start-up transient has died out before the first real frame), capped at
    ``n - 2`` so that short chunks (the workflow's minimum is 50 frames) still filter.
    Constants and linear ramps pass unchanged, ends included. Odd padding keeps each end
    frame's value (and slope): the end frames are not smoothed, and content above the cut-off
    leaves a decaying ripple over about 0.4 s at each end (docs/ik-and-smoothing.md).

    Raises:
        InputError: for a cut-off not in (0, fps / 2) or an order below 1.
    """
    x = np.asarray(x, dtype=np.float64)
    if not 0.0 < cutoff_hz < 0.5 * fps:
        raise InputError(
            f"smooth.cutoff_hz must be in (0, fps/2 = {0.5 * fps:g}) Hz, got {cutoff_hz}"
        )
    if int(order) != order or order < 1:
        raise InputError(f"smooth.order must be an integer >= 1, got {order}")
    n = x.shape[axis]
    if n < 3:
        return x.copy()
    sos = signal.butter(int(order), cutoff_hz, btype="lowpass", fs=fps, output="sos")
    padlen = min(n - 2, max(3 * (2 * len(sos) + 1), math.ceil(6.0 * fps / cutoff_hz)))
    y = signal.sosfiltfilt(sos, x, axis=axis, padtype="odd", padlen=padlen)
    return np.ascontiguousarray(y)


def filter_quaternions(
    q: np.ndarray,
    fps: float = DEFAULT_FPS,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    order: int = DEFAULT_ORDER,
) -> np.ndarray:
    """Low-pass unit quaternions (T, ..., 4) over time: sign-continuous, filtered, renormalised.

    Sign continuity removes the double-cover jumps (``q`` and ``-q`` are one rotation), so the
    components are smooth functions of time wherever the rotation is, with no singularity at
    any angle (unlike the exponential map at 2 pi). For per-frame changes far below 90 degrees
    the renormalised component-wise average is a close approximation of the rotational mean.
    """
    qc = quat_make_continuous(torch.as_tensor(np.asarray(q, dtype=np.float64)), dim=0)
    filtered = butter_lowpass(qc.numpy(), fps, cutoff_hz, order, axis=0)
    return quat_normalize(torch.as_tensor(filtered)).numpy()


def yaw_deltas(yaw: np.ndarray) -> np.ndarray:
    """Per-frame yaw offsets (section 3.2): ``[yaw_0, yaw_1 - yaw_0, ...]`` of unwrapped yaw.

    ``np.cumsum(yaw_deltas(yaw)) == np.unwrap(yaw)``.
    """
    unwrapped = np.unwrap(np.asarray(yaw, dtype=np.float64))
    return np.concatenate([unwrapped[:1], np.diff(unwrapped)])


def smooth_motion(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    local_quat: np.ndarray,
    fps: float = DEFAULT_FPS,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    order: int = DEFAULT_ORDER,
) -> dict[str, np.ndarray]:
    """Butterworth-smoothed motion (paper section 3.2), vectorised over time.

    * ``local_quat`` (T, 23, 4): :func:`filter_quaternions`.
    * ``root_pos`` (T, 3): :func:`butter_lowpass`.
    * ``root_quat`` (T, 4): split ``q = yaw(psi) * q_xy`` (``rotations.split_yaw``, heading of
      the body's forward axis); ``psi`` unwrapped and filtered, ``q_xy`` filtered as a
      quaternion; recomposed, then split again so that the stored pair is exactly consistent:
      ``root_quat = yaw(cumsum(yaw_delta)) * xy_quat`` with ``xy_quat`` of zero heading.

    Returns:
        dict of float64 arrays ``root_pos`` (T, 3), ``root_quat`` (T, 4), ``local_quat``
        (T, 23, 4), ``yaw`` (T,) unwrapped heading (rad), ``yaw_delta`` (T,) (``yaw_delta[0]``
        is the initial yaw), ``xy_quat`` (T, 4).
    """
    root_pos = np.asarray(root_pos, dtype=np.float64)
    pos = butter_lowpass(root_pos, fps, cutoff_hz, order, axis=0)
    local = filter_quaternions(local_quat, fps, cutoff_hz, order)

    yaw, q_xy = split_yaw(torch.as_tensor(np.asarray(root_quat, dtype=np.float64)))
    yaw_f = butter_lowpass(np.unwrap(yaw.numpy()), fps, cutoff_hz, order)
    xy_f = torch.as_tensor(filter_quaternions(q_xy.numpy(), fps, cutoff_hz, order))
    root = quat_normalize(quat_mul(quat_from_yaw(torch.as_tensor(yaw_f)), xy_f))
    root = quat_make_continuous(root, dim=0)
    # Re-split: the filtered tilt may carry a tiny heading; fold it into the yaw.
    yaw2, xy2 = split_yaw(root)
    yaw2 = yaw2.numpy()
    yaw2 = yaw_f + (yaw2 - yaw_f + np.pi) % (2.0 * np.pi) - np.pi
    return {
        "root_pos": pos,
        "root_quat": root.numpy(),
        "local_quat": local,
        "yaw": yaw2,
        "yaw_delta": np.concatenate([yaw2[:1], np.diff(yaw2)]),
        "xy_quat": quat_make_continuous(xy2, dim=0).numpy(),
    }


def make_smooth_artifact(
    ik_path: str | os.PathLike,
    out_path: str | os.PathLike,
    smooth_config: Mapping[str, Any] | None = None,
    fps: float | None = None,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
) -> dict[str, np.ndarray]:
    """The ``smooth`` stage: ``ik.h5`` -> ``smooth.h5`` (see :func:`smooth_motion`).

    Config keys (section ``smooth``): ``order`` (default 4), ``cutoff_hz`` (default 6.0).
    The input artifact's ``fps`` is authoritative (a different ``fps`` argument is logged).
    ``joints`` and ``global_quat`` are recomputed by forward kinematics of the smoothed
    rotations with the input's ``bone_lengths``; ``camera/*`` and the sequence metadata are
    copied.
    """
    log = log or _LOG
    cfg = dict(smooth_config or {})
    order = cfg.get("order", DEFAULT_ORDER)
    cutoff = float(cfg.get("cutoff_hz", DEFAULT_CUTOFF_HZ))
    art = Artifact(ik_path)
    in_fps = artifact_fps(art, fps, log)
    bone_lengths = art.read("bone_lengths")
    out = smooth_motion(
        art.read("root_pos"), art.read("root_quat"), art.read("local_quat"), in_fps, cutoff, order
    )
    joints, global_quat = forward_kinematics_np(
        out["root_pos"], out["root_quat"], out["local_quat"], bone_lengths
    )
    out["joints"] = joints
    out["global_quat"] = global_quat
    log.info(
        "smooth: %d frames, Butterworth order %s, cut-off %g Hz at %g fps",
        joints.shape[0],
        order,
        cutoff,
        in_fps,
    )
    datasets = {
        **motion_datasets(
            {**out, "joints": joints, "global_quat": global_quat, "bone_lengths": bone_lengths}
        ),
        "root/yaw_delta": (out["yaw_delta"], "rad"),
        "root/xy_quat": (out["xy_quat"], "1"),
    }
    datasets.update(camera_datasets(art))
    write_artifact(
        out_path,
        stage="smooth",
        fps=in_fps,
        datasets=datasets,
        config={**cfg, "order": order, "cutoff_hz": cutoff},
        inputs=[str(ik_path)],
        attrs=sequence_attrs(art, metadata),
        float64=["root/yaw_delta"],
    )
    return out
