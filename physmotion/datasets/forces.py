"""Ground reaction forces in OpenSim ``.mot`` files: per foot on our frames, and back
(docs/forces.md).

**Columns we read** (case-insensitive; ``<a>`` is x, y or z in the file's axes):

* per foot: ``ground_force_r_v<a>`` (force, N), ``ground_force_r_p<a>`` (centre of pressure),
  ``ground_torque_r_<a>`` (free torque, N m) for the right foot, ``_l_`` for the left
  (AddBiomechanics, OpenSim's examples); or ``r_ground_force_v<a>``, ``r_ground_force_p<a>``,
  ``r_ground_torque_<a>`` (OpenCap; also ``right``/``left`` in place of ``r``/``l``).
* per plate: ``ground_force_v<a>``, ``ground_force_p<a>``, ``ground_torque_<a>`` (the first
  plate), ``1_ground_force_v<a>``, ``2_ground_force_v<a>``, ... (OpenSim's gait examples), or
  ``ground_force_1_v<a>``, ...; each plate is given to a foot per frame (below).

Force and centre-of-pressure columns are required per group, the torque columns are optional
(zero where absent). Other columns are ignored; a ``ground_force`` / ``ground_torque`` column
of another naming, an incomplete group, or a mix of per-foot and per-plate groups is an
InputError naming the file and the column. A per-foot file with only one foot leaves the other
NaN (not measured).

**Frames.** ``F_world = C @ F_file``, ``p_world = C @ (p_file * cop_unit_m) + [0, 0,
ground_shift_m]``, ``tau_world = C @ tau_file`` (torques read as N m) with ``C =
physmotion.datasets.retarget.axis_conversion(up_axis)`` (OpenSim: y up), the same map the motion of
the sequence goes through, so the forces sit under the ingested feet.

**Resampling to our frames** (``times_s``, the source clock's time of each output frame):
frame ``k`` stands for the interval between the midpoints to its neighbours (``[t - dt/2, t +
dt/2]`` on a uniform grid; the first and last extend half a step outward), clipped to the
file's time span. Over that interval the frame gets the *mean wrench* of the samples: the mean
force ``(1 / |I|) * integral F dt`` and the mean moment about the world origin of ``p x F +
tau``, each integral computed exactly from the cumulative trapezoid rule of the source samples
(the integral of their piecewise-linear interpolant, evaluated at the interval ends). So the
force impulse over the covered span is kept exactly (``sum_k F_k |I_k| = integral F dt``), and
so is the angular impulse. The mean wrench is then reduced to a point on the ground and a
torque about the vertical (:func:`reduce_wrench`). For a file whose CoPs lie on one plane and
whose torques are vertical (a force plate's), the centre of pressure comes out as the
vertical-force-weighted mean of the samples' CoP over the interval, and the free torque as the
mean free torque plus the vertical moment that the CoP's travel within the interval adds.
Frames whose time lies outside the file's span are NaN (the caller treats them as not
measured). Where a foot's mean vertical force is below ``MIN_LOAD_N``, its CoP is NaN and its
torque 0; the force is kept.

**Plates to feet.** For a per-plate file each plate is reduced on its own; at every frame a
plate carrying at least ``MIN_LOAD_N`` goes to the foot whose position (``foot_positions``, the
world (left, right) foot centres on our frames) is nearer to the plate's CoP in the ground
plane (x, y), and the wrenches of the plates of one foot are summed (moments about the origin)
and reduced again. Plates under ``MIN_LOAD_N`` go to no foot (their force, at most 1 N, is
dropped). Where a loaded plate has no foot position to go to (both NaN), the frame is NaN.

**Our forces out** (:func:`contact_foot_forces`, :func:`foot_forces_table`): the 4 contact
forces of a foot at their contact points reduce exactly to their sum, applied at the centre of
pressure on the ground plane z = 0, plus a free torque about the vertical; written per foot in
the OpenSim frame with the columns above (``_l_`` and ``_r_``), CoP and torque 0 where the foot
carries less than ``MIN_LOAD_N``, as OpenSim's own files do.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from physmotion.datasets.retarget import axis_conversion
from physmotion.errors import InputError
from physmotion.io.mot import Mot, read_mot

FEET = ("left", "right")
"""Foot order of every (T, 2, 3) array: index 0 left, 1 right (as physmotion.body.contacts)."""
SIDES = {"l": 0, "left": 0, "r": 1, "right": 1}
"""Side tags of per-foot columns -> foot index."""
MIN_LOAD_N = 1.0
"""A foot (or plate) carries load where its vertical force is at least this (N): below it the
centre of pressure is undefined (NaN on read, 0 when written) and the free torque 0."""
AXES = "xyz"

_FORCE_RE = re.compile(
    r"^(?:(?P<pre>[a-z0-9]+)_)?ground_force_(?:(?P<mid>[a-z0-9]+)_)?(?P<kind>[vp])(?P<axis>[xyz])$"
)
_TORQUE_RE = re.compile(
    r"^(?:(?P<pre>[a-z0-9]+)_)?ground_torque_(?:(?P<mid>[a-z0-9]+)_)?(?P<axis>[xyz])$"
)
_NAMING = (
    "per foot ground_force_r_vx / _px / ground_torque_r_x (or r_ground_force_vx ...; l for the "
    "left foot), per plate ground_force_vx, 1_ground_force_vx, 2_ground_force_vx ... with _px "
    "and ground_torque_x"
)


@dataclass(frozen=True)
class FootForces:
    """Ground reactions per foot on our frames, world frame (z up, m), feet (left, right).

    Attributes:
        force: (T, 2, 3) N. cop: (T, 2, 3) m, centre of pressure (NaN where the foot carries
            less than MIN_LOAD_N). torque: (T, 2, 3) N m, free torque about the vertical at
            the CoP. All NaN on frames the source does not cover.
        per_foot: True where the file had per-foot columns, False where it was per plate.
        source_rate_hz: the file's sample rate (median step).
    """

    force: np.ndarray
    cop: np.ndarray
    torque: np.ndarray
    per_foot: bool
    source_rate_hz: float


@dataclass(frozen=True)
class ForceGroup:
    """The columns of one foot or plate of a .mot file (indices into ``Mot.columns``).

    Attributes:
        label: how the file names it (``ground_force_r``, ``1_ground_force``, ...).
        foot: 0 left, 1 right for a per-foot group; None for a plate.
        force, cop: (3,) column indices (x, y, z in the file's axes). torque: (3,) or None.
    """

    label: str
    foot: int | None
    force: tuple[int, int, int]
    cop: tuple[int, int, int]
    torque: tuple[int, int, int] | None


# --- columns ----------------------------------------------------------------------------------


def _tag(m: re.Match) -> tuple[str | None, str | None]:
    return m.group("pre"), m.group("mid")


def _label(tag: tuple[str | None, str | None], what: str) -> str:
    pre, mid = tag
    return f"{pre + '_' if pre else ''}{what}{'_' + mid if mid else ''}"


def _three(cols: dict[str, int], kind: str) -> tuple[int, int, int]:
    return cols[f"{kind}x"], cols[f"{kind}y"], cols[f"{kind}z"]


def force_groups(columns: Sequence[str], where: str = ".mot") -> list[ForceGroup]:
    """The feet or plates of a .mot file's columns (module docstring), in file order."""
    found: dict[tuple[str | None, str | None], dict[str, int]] = {}
    for i, col in enumerate(columns):
        low = col.strip().lower()
        m = _FORCE_RE.match(low)
        key = None
        if m:
            key = f"{m.group('kind')}{m.group('axis')}"
        else:
            m = _TORQUE_RE.match(low)
            if m:
                key = f"t{m.group('axis')}"
        if m is None or key is None:
            if "ground_force" in low or "ground_torque" in low:
                raise InputError(f"{where}: column '{col}' is not a naming we read ({_NAMING})")
            continue
        pre, mid = _tag(m)
        if pre and mid:
            raise InputError(f"{where}: column '{col}' is not a naming we read ({_NAMING})")
        tag = pre or mid
        if tag is not None and tag not in SIDES and not tag.isdigit():
            raise InputError(
                f"{where}: column '{col}': '{tag}' is neither a foot (r, l) nor a plate "
                f"number ({_NAMING})"
            )
        group = found.setdefault((pre, mid), {})
        if key in group:
            raise InputError(f"{where}: column '{col}' appears twice (case-insensitive)")
        group[key] = i

    groups: list[ForceGroup] = []
    for tag, cols in found.items():
        label = _label(tag, "ground_force")
        need = [f"{k}{a}" for k in "vp" for a in AXES]
        missing = [k for k in need if k not in cols]
        if missing:
            names = ", ".join(f"{label}_{k}" for k in missing)
            raise InputError(f"{where}: {label} has no column(s) {names}")
        torque_keys = [f"t{a}" for a in AXES]
        have_t = [k in cols for k in torque_keys]
        if any(have_t) and not all(have_t):
            names = ", ".join(
                _label(tag, "ground_torque") + f"_{a}"
                for a, h in zip(AXES, have_t, strict=True)
                if not h
            )
            raise InputError(f"{where}: {label} has some torque columns but not {names}")
        side = tag[0] or tag[1]
        groups.append(
            ForceGroup(
                label=label,
                foot=SIDES.get(side) if side is not None else None,
                force=_three(cols, "v"),
                cop=_three(cols, "p"),
                torque=_three(cols, "t") if all(have_t) else None,
            )
        )
    if not groups:
        raise InputError(f"{where}: no ground reaction columns ({_NAMING})")
    per_foot = [g.foot is not None for g in groups]
    if any(per_foot) and not all(per_foot):
        raise InputError(
            f"{where}: mixes per-foot and per-plate columns "
            f"({', '.join(g.label for g in groups)}); use one naming"
        )
    feet = [g.foot for g in groups if g.foot is not None]
    if len(set(feet)) != len(feet):
        raise InputError(
            f"{where}: more than one group of columns for one foot "
            f"({', '.join(g.label for g in groups)})"
        )
    return groups


# --- resampling -------------------------------------------------------------------------------


def frame_intervals(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (T,) of each output frame's interval: midpoints to the neighbours, the ends
    extended by half their step (``[t - dt/2, t + dt/2]`` on a uniform grid)."""
    t = np.asarray(times_s, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2 or not np.isfinite(t).all() or (np.diff(t) <= 0).any():
        raise ValueError("times_s must be (T,) with T >= 2, finite and strictly increasing")
    mid = 0.5 * (t[1:] + t[:-1])
    lo = np.concatenate([[t[0] - (mid[0] - t[0])], mid])
    hi = np.concatenate([mid, [t[-1] + (t[-1] - mid[-1])]])
    return lo, hi


def _integral_at(t: np.ndarray, v: np.ndarray, cum: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The trapezoid integral of samples ``v`` (N, C) from t[0] to each x (in [t0, tN])."""
    k = np.clip(np.searchsorted(t, x, side="right") - 1, 0, t.shape[0] - 2)
    s = (x - t[k])[:, None]
    h = (t[k + 1] - t[k])[:, None]
    slope = (v[k + 1] - v[k]) / h
    return cum[k] + v[k] * s + 0.5 * slope * s * s


def interval_means(
    t_src: np.ndarray, values: np.ndarray, times_s: np.ndarray, tol_s: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the samples over each output frame's interval (:func:`frame_intervals`, clipped
    to the source span), exact for their piecewise-linear interpolant (cumulative trapezoid).

    Args:
        t_src: (N,) increasing sample times, N >= 2. values: (N, ...) samples.
        times_s: (T,) output frame times on the same clock.

    Returns:
        means (T, ...), NaN for frames whose time is outside ``[t_src[0], t_src[-1]]``
        (``tol_s`` of slack); covered (T,) the length (s) of each clipped interval, 0 outside.
        ``sum(means * covered)`` is the integral over the covered part of the span.
    """
    t = np.asarray(t_src, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2 or (np.diff(t) <= 0).any() or v.shape[0] != t.shape[0]:
        raise ValueError("t_src must be (N,) increasing with N >= 2 and values (N, ...)")
    shape = v.shape[1:]
    v = v.reshape(t.shape[0], -1)
    cum = np.concatenate(
        [np.zeros((1, v.shape[1])), np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t)[:, None], axis=0)]
    )
    times = np.asarray(times_s, dtype=np.float64)
    lo, hi = frame_intervals(times)
    inside = (times >= t[0] - tol_s) & (times <= t[-1] + tol_s)
    a = np.clip(lo, t[0], t[-1])
    b = np.clip(hi, t[0], t[-1])
    covered = np.where(inside, b - a, 0.0)
    integral = _integral_at(t, v, cum, b) - _integral_at(t, v, cum, a)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = integral / covered[:, None]
    means[~inside | (covered <= 0)] = np.nan
    return means.reshape((times.shape[0], *shape)), covered


def reduce_wrench(
    force: np.ndarray,
    moment: np.ndarray,
    height: np.ndarray | float,
    min_load_n: float = MIN_LOAD_N,
) -> tuple[np.ndarray, np.ndarray]:
    """Centre of pressure and free torque of wrenches (world frame, z up).

    Finds the point ``p = (px, py, h)`` on the plane z = ``height`` and the torque ``(0, 0,
    tz)`` with ``p x F + (0, 0, tz) = M`` (``M`` the moment about the origin): ``px = (h Fx -
    My) / Fz``, ``py = (Mx + h Fy) / Fz``, ``tz = Mz - (px Fy - py Fx)``: three
    equations, three unknowns, so F at p plus the torque is exactly the original wrench (the
    same moment about every point).

    Args:
        force, moment: (..., 3) N and N m about the world origin. height: (...) or scalar, m.

    Returns:
        cop (..., 3) NaN where ``Fz < min_load_n``; torque (..., 3) zero there (NaN where the
        force is NaN).
    """
    f = np.asarray(force, dtype=np.float64)
    m = np.asarray(moment, dtype=np.float64)
    h = np.broadcast_to(np.asarray(height, dtype=np.float64), f.shape[:-1])
    fz = f[..., 2]
    loaded = np.nan_to_num(fz, nan=-np.inf) >= min_load_n
    safe = np.where(loaded, fz, 1.0)
    px = (h * f[..., 0] - m[..., 1]) / safe
    py = (m[..., 0] + h * f[..., 1]) / safe
    tz = m[..., 2] - (px * f[..., 1] - py * f[..., 0])
    cop = np.stack([px, py, h], axis=-1)
    cop[~loaded] = np.nan
    torque = np.zeros_like(f)
    torque[..., 2] = np.where(loaded, tz, 0.0)
    torque[~np.isfinite(f).all(axis=-1)] = np.nan
    return cop, torque


def _group_world(
    mot: Mot, g: ForceGroup, conv: np.ndarray, cop_unit_m: float, shift_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) force, CoP and torque samples of one group in the world frame."""
    f = mot.data[:, list(g.force)]
    p = mot.data[:, list(g.cop)]
    tau = mot.data[:, list(g.torque)] if g.torque is not None else np.zeros_like(f)
    for arr, idx in ((f, g.force), (tau, g.torque)):
        bad = ~np.isfinite(arr)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise InputError(
                f"{mot.path}: column '{mot.columns[idx[c]]}' is not finite at t = "
                f"{mot.times[r]:.6g} s"
            )
    unloaded = ~(f != 0).any(axis=1)
    bad = ~np.isfinite(p).all(axis=1) & ~unloaded
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{mot.path}: {g.label}: the centre of pressure is not finite at t = "
            f"{mot.times[r]:.6g} s where the force is not zero"
        )
    p = np.where(unloaded[:, None] | ~np.isfinite(p), 0.0, p)  # junk CoP where F = 0
    return (
        f @ conv.T,
        (p * cop_unit_m) @ conv.T + np.array([0.0, 0.0, shift_m]),
        tau @ conv.T,
    )


def _mean_wrench(
    t: np.ndarray, f: np.ndarray, p: np.ndarray, tau: np.ndarray, times_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, 3) mean force, (T, 3) mean moment about the origin, (T,) Fz-weighted CoP height."""
    samples = np.concatenate([f, np.cross(p, f) + tau, (f[:, 2] * p[:, 2])[:, None]], axis=1)
    means, _ = interval_means(t, samples, times_s)
    fm, mm = means[:, :3], means[:, 3:6]
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.where(np.abs(fm[:, 2]) > 0, means[:, 6] / fm[:, 2], 0.0)
    return fm, mm, h


def measured_foot_forces(
    path: str | os.PathLike,
    times_s: np.ndarray,
    foot_positions: np.ndarray,
    up_axis: str = "y",
    ground_shift_m: float = 0.0,
    cop_unit_m: float = 1.0,
) -> FootForces:
    """A .mot ground-reaction file per foot on our frames, in our world frame (module
    docstring: columns, frames, resampling, plates to feet).

    Args:
        path: the .mot file. times_s: (T,) the file clock's time of each output frame.
        foot_positions: (T, 2, 3) world (left, right) foot centres, for plate assignment.
        up_axis: the file's up axis (OpenSim: y). ground_shift_m: the world z shift the
            sequence's motion got. cop_unit_m: metres per unit of the CoP columns.
    """
    mot = read_mot(path)
    times = np.asarray(times_s, dtype=np.float64)
    frame_intervals(times)  # checks times_s
    feet_pos = np.asarray(foot_positions, dtype=np.float64)
    n = times.shape[0]
    if feet_pos.shape != (n, 2, 3):
        raise ValueError(f"foot_positions of shape {feet_pos.shape}, expected ({n}, 2, 3)")
    if mot.n_rows < 2:
        raise InputError(f"{mot.path}: {mot.n_rows} data row(s); resampling needs at least 2")
    groups = force_groups(mot.columns, mot.path)
    conv = axis_conversion(up_axis)
    t = mot.times
    rate = float(1.0 / np.median(np.diff(t)))
    wrenches = [
        _mean_wrench(
            t, *_group_world(mot, g, conv, float(cop_unit_m), float(ground_shift_m)), times
        )
        for g in groups
    ]

    force = np.full((n, 2, 3), np.nan)
    moment = np.full((n, 2, 3), np.nan)
    height = np.zeros((n, 2))
    per_foot = groups[0].foot is not None
    if per_foot:
        for g, (fm, mm, h) in zip(groups, wrenches, strict=True):
            force[:, g.foot], moment[:, g.foot], height[:, g.foot] = fm, mm, h
    else:
        force, moment, height = _assign_plates(wrenches, feet_pos)
    cop, torque = reduce_wrench(force, moment, height)
    return FootForces(force=force, cop=cop, torque=torque, per_foot=per_foot, source_rate_hz=rate)


def _assign_plates(
    wrenches: list[tuple[np.ndarray, np.ndarray, np.ndarray]], feet_pos: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-foot (T, 2, 3) force, moment and (T, 2) CoP height from per-plate mean wrenches:
    each loaded plate to the nearer foot (in x, y) of its CoP, per frame."""
    n = feet_pos.shape[0]
    force = np.zeros((n, 2, 3))
    moment = np.zeros((n, 2, 3))
    fz_h = np.zeros((n, 2))
    covered = np.ones(n, dtype=bool)
    unknown = np.zeros(n, dtype=bool)
    for fm, mm, h in wrenches:
        covered &= np.isfinite(fm).all(axis=1)
        cop, _ = reduce_wrench(fm, mm, h)
        loaded = np.isfinite(cop).all(axis=1)
        d = np.linalg.norm(cop[:, None, :2] - feet_pos[:, :, :2], axis=2)  # (T, 2)
        d = np.where(np.isfinite(d), d, np.inf)
        foot = np.argmin(d, axis=1)
        unknown |= loaded & ~np.isfinite(d.min(axis=1))
        for k in (0, 1):
            sel = loaded & (foot == k) & np.isfinite(d.min(axis=1))
            force[sel, k] += fm[sel]
            moment[sel, k] += mm[sel]
            fz_h[sel, k] += fm[sel, 2] * h[sel]
    with np.errstate(invalid="ignore", divide="ignore"):
        height = np.where(force[..., 2] > 0, fz_h / force[..., 2], 0.0)
    bad = ~covered | unknown
    force[bad] = np.nan
    moment[bad] = np.nan
    return force, moment, height


# --- our forces out ---------------------------------------------------------------------------


def contact_foot_forces(
    forces: np.ndarray, points: np.ndarray, fps: float, ground_z_m: float = 0.0
) -> FootForces:
    """The 8 contact forces (T, 8, 3) N at their points (T, 8, 3) m (world, left foot's 4
    first: physmotion.body.contacts.CONTACT_NAMES) as one resultant per foot: the sum of its 4
    forces at the centre of pressure on the plane z = ``ground_z_m`` and a free torque about
    the vertical (:func:`reduce_wrench`; the moment about any point is kept exactly)."""
    f = np.asarray(forces, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if f.ndim != 3 or f.shape[1:] != (8, 3) or p.shape != f.shape:
        raise ValueError(f"contact forces {f.shape} and points {p.shape}, expected (T, 8, 3)")
    t = f.shape[0]
    force = f.reshape(t, 2, 4, 3).sum(axis=2)
    moment = np.cross(p, f).reshape(t, 2, 4, 3).sum(axis=2)
    cop, torque = reduce_wrench(force, moment, ground_z_m)
    return FootForces(force=force, cop=cop, torque=torque, per_foot=True, source_rate_hz=float(fps))


def foot_force_columns(foot: int) -> list[str]:
    """The 9 .mot columns of one foot (0 left, 1 right): ``ground_force_l_vx ... _pz``,
    ``ground_torque_l_x ... _z``."""
    s = "lr"[foot]
    return (
        [f"ground_force_{s}_v{a}" for a in AXES]
        + [f"ground_force_{s}_p{a}" for a in AXES]
        + [f"ground_torque_{s}_{a}" for a in AXES]
    )


def foot_forces_table(
    feet: FootForces,
    times_s: np.ndarray,
    up_axis: str = "y",
    ground_shift_m: float = 0.0,
) -> tuple[list[str], np.ndarray]:
    """Columns and (T, 19) rows of a per-foot .mot of ``feet`` in a source frame: ``time``,
    then the left foot's 9 columns, then the right's (:func:`foot_force_columns`).

    The inverse of the world map of :func:`measured_foot_forces` with metres:
    ``F_file = C^T F``, ``p_file = C^T (p - [0, 0, ground_shift_m])``, ``tau_file = C^T tau``;
    CoP and torque 0 where the foot carries less than MIN_LOAD_N (CoP NaN)."""
    conv = axis_conversion(up_axis)
    times = np.asarray(times_s, dtype=np.float64)
    n = times.shape[0]
    if any(x.shape != (n, 2, 3) for x in (feet.force, feet.cop, feet.torque)):
        raise ValueError(f"{n} times for foot forces of shape {feet.force.shape}")
    shift = np.array([0.0, 0.0, float(ground_shift_m)])
    cols = ["time"]
    blocks = [times[:, None]]
    for k in (0, 1):
        cols += foot_force_columns(k)
        unloaded = ~np.isfinite(feet.cop[:, k]).all(axis=1)
        f = feet.force[:, k] @ conv  # row-vector form of C^T @ v
        p = np.where(unloaded[:, None], 0.0, (feet.cop[:, k] - shift) @ conv)
        tau = np.where(unloaded[:, None], 0.0, feet.torque[:, k] @ conv)
        blocks += [f, p, tau]
    return cols, np.concatenate(blocks, axis=1)
