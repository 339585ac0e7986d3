"""Checks of estimated contact forces (SPEC.md "Metrics"; docs/metrics.md "Force checks").

For stages with estimated forces (the physics fit): the unilateral normal force
(``normal_force_min_N``), the friction cone (``friction_violation_*``, with the contact model's
``FRICTION_MU``), the per-point force cap ``||f|| <= m g`` (``force_cap_violation_*``), load
on feet the ground truth has in swing (``swing_load_frac_bw``) and whether the centre of
pressure lies in the support polygon of the feet on the ground (``cop_inside_support_frac``).
physmotion.evaluation.plausibility.plausibility_metrics gathers them with the motion's own
checks.

Arrays are numpy float64 in SI units, world frame, z up; forces and points (T, 8, 3) and
labels (T, 8) in the order of physmotion.body.contacts (left foot's 4 corners, then the
right's). Every check returns NaN where it does not apply (no frame with forces, ...).
"""

from __future__ import annotations

import numpy as np

from physmotion.body.contacts import FRICTION_MU, per_foot

VIOLATION_TOL_BW = 1e-3
"""Force violations smaller than this fraction of body weight (about 0.7 N) are not counted."""
COP_MIN_LOAD_BW = 0.05
"""The centre of pressure is scored at frames whose total normal force exceeds 5% bw."""
COP_MARGIN_M = 0.01
"""A centre of pressure this close to the support polygon counts as inside."""


def _finite_forces(forces: np.ndarray, *others: np.ndarray) -> tuple[np.ndarray, ...]:
    """The frames of ``forces`` (T, 8, 3) without NaN, and the same frames of ``others``."""
    f = np.asarray(forces, dtype=float)
    keep = np.isfinite(f.reshape(f.shape[0], -1)).all(axis=1)
    return (f[keep], *(np.asarray(o)[keep] for o in others))


def normal_force_min_N(forces: np.ndarray) -> float:
    """Smallest normal (vertical) force over all point-frames, N; must be >= 0."""
    (f,) = _finite_forces(forces)
    return float(f[..., 2].min()) if f.size else float("nan")


def friction_excess_N(forces: np.ndarray, mu: float = FRICTION_MU) -> np.ndarray:
    """(T, 8) ||f_t|| - mu f_n (N): positive outside the friction cone."""
    f = np.asarray(forces, dtype=float)
    return np.linalg.norm(f[..., :2], axis=-1) - mu * f[..., 2]


def friction_violation_frac(
    forces: np.ndarray, mu: float = FRICTION_MU, tol_N: float = 0.0
) -> float:
    """Fraction of the point-frames with ||f_t|| - mu f_n > ``tol_N``."""
    (f,) = _finite_forces(forces)
    return float((friction_excess_N(f, mu) > tol_N).mean()) if f.size else float("nan")


def friction_violation_max_N(forces: np.ndarray, mu: float = FRICTION_MU) -> float:
    """Largest ||f_t|| - mu f_n over the point-frames, N, or 0 if none is outside the cone."""
    (f,) = _finite_forces(forces)
    return float(max(friction_excess_N(f, mu).max(), 0.0)) if f.size else float("nan")


def force_cap_violation_frac(forces: np.ndarray, body_weight_N: float, tol_N: float = 0.0) -> float:
    """Fraction of the point-frames with ||f|| > m g + ``tol_N`` (the per-point cap)."""
    (f,) = _finite_forces(forces)
    if not f.size:
        return float("nan")
    return float((np.linalg.norm(f, axis=-1) - body_weight_N > tol_N).mean())


def force_cap_violation_max_N(forces: np.ndarray, body_weight_N: float) -> float:
    """Largest ||f|| - m g over the point-frames, N, or 0 if every force is under the cap."""
    (f,) = _finite_forces(forces)
    if not f.size:
        return float("nan")
    return float(max((np.linalg.norm(f, axis=-1) - body_weight_N).max(), 0.0))


def swing_feet(labels: np.ndarray) -> np.ndarray:
    """(T, 2) bool: foot (left, right) is in swing, none of its 4 points in GT contact."""
    return ~per_foot(np.asarray(labels, dtype=bool)).any(axis=-1)


def swing_load_frac_bw(forces: np.ndarray, labels: np.ndarray, body_weight_N: float) -> float:
    """Mean over frames of the vertical load on feet the GT has in swing, in body weights.

    Per frame: the sum of max(f_z, 0) over the 4 points of every foot in swing
    (``swing_feet``), divided by m g; the mean over the frames with forces. Ideally 0.
    """
    f, lab = _finite_forces(forces, labels)
    if not f.size:
        return float("nan")
    load = per_foot(np.maximum(f[..., 2], 0.0)).sum(-1)  # (T, 2) per foot
    return float((load * swing_feet(lab)).sum(-1).mean() / body_weight_N)


def center_of_pressure(forces: np.ndarray, points: np.ndarray, min_load_N: float) -> np.ndarray:
    """(T, 2) centre of pressure: the mean of the points' xy weighted by max(f_z, 0).

    NaN at frames whose total normal force is at most ``min_load_N`` (or has NaN).
    """
    f = np.asarray(forces, dtype=float)
    p = np.asarray(points, dtype=float)
    fz = np.maximum(f[..., 2], 0.0)
    total = fz.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cop = (fz[..., None] * p[..., :2]).sum(1) / total[:, None]
    cop[~(total > min_load_N)] = np.nan
    return cop


def convex_hull_2d(xy: np.ndarray) -> np.ndarray:
    """Vertices (counter-clockwise) of the convex hull of (n, 2) points, collinear ones
    dropped (Andrew's monotone chain); 1 or 2 rows for a point or a segment, 0 for none."""
    pts = np.unique(np.asarray(xy, dtype=float).reshape(-1, 2), axis=0)
    if len(pts) <= 2:
        return pts

    def turn(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    def chain(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and turn(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    s = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-30), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + s * ab)))


def distance_to_polygon(p: np.ndarray, hull: np.ndarray) -> float:
    """Distance from the 2D point ``p`` to the convex polygon ``hull`` (0 inside; inf when
    the polygon is empty). ``hull``: vertices counter-clockwise (``convex_hull_2d``)."""
    n = len(hull)
    if n == 0:
        return float("inf")
    if n == 1:
        return float(np.linalg.norm(p - hull[0]))
    if n >= 3:
        edge = np.roll(hull, -1, axis=0) - hull
        rel = p - hull
        if (edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0] >= 0).all():
            return 0.0
    return min(_segment_distance(p, hull[k], hull[(k + 1) % n]) for k in range(n))


def cop_inside_support(
    forces: np.ndarray,
    points: np.ndarray,
    labels: np.ndarray,
    body_weight_N: float,
    *,
    min_load_bw: float = COP_MIN_LOAD_BW,
    margin_m: float = COP_MARGIN_M,
) -> np.ndarray:
    """(T,) per frame: 1.0 if the centre of pressure lies in the support polygon, 0.0 if not,
    NaN where the frame is not scored (total normal force <= ``min_load_bw`` body weights).

    The support polygon is the convex hull of the soles of the feet that the ground truth
    has on the ground: all 4 xy ``points`` (the estimate's own contact points, where the forces
    act) of every foot with at least one point in GT contact (``labels``, e.g.
    ``gt_ground_labels``; a foot is in support unless it is in swing, ``swing_feet``). The
    labels come from the ground truth, independent of the forces; the positions from the
    estimate, so the check is not confused by a global position error. The whole sole counts
    because the foot box's corners are not the foot's true outline: a standing ground truth
    often has its box's toe corners a few cm up while its toes are on the floor. A frame
    without GT contact has no support (outside). Inside means within ``margin_m`` of the
    polygon.
    """
    cop = center_of_pressure(forces, points, min_load_bw * body_weight_N)
    p = np.asarray(points, dtype=float)
    lab = np.repeat(~swing_feet(labels), 4, axis=1)
    out = np.full(cop.shape[0], np.nan)
    for t in np.flatnonzero(np.isfinite(cop).all(-1)):
        hull = convex_hull_2d(p[t, lab[t], :2])
        out[t] = float(distance_to_polygon(cop[t], hull) <= margin_m)
    return out


def cop_inside_support_frac(inside: np.ndarray) -> float:
    """Fraction of the scored frames of ``cop_inside_support``'s (T,) result with the centre of
    pressure inside the support polygon; NaN if no frame is scored."""
    scored = inside[np.isfinite(inside)]
    return float(scored.mean()) if scored.size else float("nan")
