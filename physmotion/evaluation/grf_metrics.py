"""How a vertical ground reaction force estimate is scored against force plates (docs/forces.md
"Evaluation against force plates"): RMSE in body weights per foot, pooled and in total, the
peaks, and the agreement of the detected stance with the measured one.

Arrays only (numpy float64, (T, 2) per foot, left then right); reading a chunk's artifacts
and choosing the scored frames is physmotion.evaluation.force_plates'.
"""

from __future__ import annotations

import numpy as np

METRIC_COLUMNS: tuple[str, ...] = (
    "grf_rmse_left_bw",
    "grf_rmse_right_bw",
    "grf_rmse_feet_bw",
    "total_rmse_bw",
    "peak_left_bw",
    "peak_right_bw",
    "stance_accuracy",
    "stance_precision",
    "stance_recall",
)
"""The metric columns of a ``grf.tsv`` row, in table order (then the stance counts)."""
STANCE_NAMES: tuple[str, ...] = ("stance_tp", "stance_fp", "stance_fn", "stance_tn")
"""The stance frame counts of a row (true/false positives/negatives, both feet pooled)."""


def rmse(estimate: np.ndarray, reference: np.ndarray, valid: np.ndarray) -> float:
    """Root mean square of ``estimate - reference`` over the ``valid`` frames (axis 0; every
    other axis pooled). NaN without a valid frame."""
    e = np.asarray(estimate, dtype=np.float64)[np.asarray(valid, dtype=bool)]
    r = np.asarray(reference, dtype=np.float64)[np.asarray(valid, dtype=bool)]
    if e.size == 0:
        return float("nan")
    return float(np.sqrt(np.mean((e - r) ** 2)))


def stance_counts(detected: np.ndarray, measured: np.ndarray, valid: np.ndarray) -> dict[str, int]:
    """True/false positives/negatives of a (T, 2) stance detection against the measured stance
    (T, 2) over the ``valid`` frames, both feet pooled (positive = stance)."""
    v = np.asarray(valid, dtype=bool)
    d = np.asarray(detected, dtype=bool)[v]
    m = np.asarray(measured, dtype=bool)[v]
    return {
        "stance_tp": int((d & m).sum()),
        "stance_fp": int((d & ~m).sum()),
        "stance_fn": int((~d & m).sum()),
        "stance_tn": int((~d & ~m).sum()),
    }


def stance_scores(tp: float, fp: float, fn: float, tn: float) -> dict[str, float]:
    """Accuracy, precision and recall of stance detection from its counts (NaN where the
    denominator is 0)."""

    def ratio(a: float, b: float) -> float:
        return float(a) / float(b) if b > 0 else float("nan")

    return {
        "stance_accuracy": ratio(tp + tn, tp + fp + fn + tn),
        "stance_precision": ratio(tp, tp + fp),
        "stance_recall": ratio(tp, tp + fn),
    }


def _peak(x: np.ndarray, valid: np.ndarray) -> float:
    v = np.asarray(x, dtype=np.float64)[np.asarray(valid, dtype=bool)]
    return float(np.nanmax(v)) if np.isfinite(v).any() else float("nan")


def force_metrics(
    estimate_bw: np.ndarray,
    measured_bw: np.ndarray,
    valid: np.ndarray,
    detected_stance: np.ndarray | None,
    measured_stance: np.ndarray,
) -> dict[str, float]:
    """The metrics of one method over the ``valid`` frames: vertical GRF RMSE (BW) of the left
    foot, the right foot, both feet pooled (``grf_rmse_feet_bw`` = sqrt of the mean of the two
    squares) and the total; the method's peak per foot (BW); stance counts and scores of
    ``detected_stance`` against ``measured_stance`` (both (T, 2) bool; None: NaN)."""
    est = np.asarray(estimate_bw, dtype=np.float64)
    ref = np.asarray(measured_bw, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    out = {
        "frames": int(v.sum()),
        "grf_rmse_left_bw": rmse(est[:, 0], ref[:, 0], v),
        "grf_rmse_right_bw": rmse(est[:, 1], ref[:, 1], v),
        "grf_rmse_feet_bw": rmse(est, ref, v),
        "total_rmse_bw": rmse(est.sum(axis=1), ref.sum(axis=1), v),
        "peak_left_bw": _peak(est[:, 0], v),
        "peak_right_bw": _peak(est[:, 1], v),
    }
    if detected_stance is None:
        counts = dict.fromkeys(STANCE_NAMES, float("nan"))
        out.update(counts)
        out.update(stance_scores(0, 0, 0, 0))
    else:
        counts = stance_counts(detected_stance, measured_stance, v)
        out.update(counts)
        out.update(stance_scores(*(counts[k] for k in STANCE_NAMES)))
    return out
