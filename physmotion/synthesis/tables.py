"""The synthesis table: the paper's Table 5 analogue (section 4.3; docs/synthesis.md "Metrics").

Rows: the zero-velocity baseline, then per training source (ground truth, kinematic fit,
physics fit, in that order; others after) DLow and the cVAE's random samples. Columns: APD,
ADE, FDE, MMADE, MMFDE in metres, as the mean ± sample standard deviation over seeds, with the
number of seeds and of ground-truth val windows behind each figure.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from physmotion.io.tables import format_value, markdown_table
from physmotion.report.style import STAGE_LABELS
from physmotion.synthesis.metrics import METRIC_NAMES, MULTIMODAL_THRESHOLD
from physmotion.synthesis.windows import FPS, FUTURE, HISTORY, SOURCE_STAGES

BASELINE = "zero_velocity"
"""The ``method`` of the zero-velocity baseline rows (their ``source`` is ignored)."""
METHOD_ORDER: tuple[str, ...] = (BASELINE, "dlow", "cvae")
METHOD_LABELS: dict[str, str] = {
    BASELINE: "zero velocity",
    "dlow": "DLow",
    "cvae": "cVAE (random samples)",
}
SOURCE_ORDER: tuple[str, ...] = tuple(SOURCE_STAGES)
"""``gt``, ``kinfit``, ``physfit``: the table's order of training sources."""
METRIC_LABELS: dict[str, str] = {m: m.upper() for m in METRIC_NAMES}
DIGITS = 3


def _order(values: Sequence[str], first: Sequence[str]) -> list[str]:
    """The distinct ``values``: those in ``first`` in its order, then the others as they come."""
    seen = list(dict.fromkeys(values))
    return [v for v in first if v in seen] + [v for v in seen if v not in first]


def _mean_std(values: np.ndarray) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; NaN for one value)."""
    v = np.asarray(values, dtype=float)
    std = float(v.std(ddof=1)) if len(v) > 1 else float("nan")
    return float(v.mean()), std


def summarize_seeds(results: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """One row per (source, method) in table order: ``source method seeds seed_list windows``
    and per metric its mean and ``<metric>_std`` over the seeds."""
    df = pd.DataFrame([dict(r) for r in results])
    missing = [c for c in ("method", "seed", "windows", *METRIC_NAMES) if c not in df]
    if df.empty or missing:
        raise ValueError(f"synthesis results: no rows or missing field(s) {', '.join(missing)}")
    if "source" not in df:
        df["source"] = ""
    df["source"] = df["source"].fillna("").astype(str)
    df.loc[df["method"] == BASELINE, "source"] = ""  # the baseline is trained on nothing
    rows = []
    keys = [("", BASELINE)] if (df["method"] == BASELINE).any() else []
    for source in _order(df.loc[df["method"] != BASELINE, "source"].tolist(), SOURCE_ORDER):
        methods = df.loc[(df["source"] == source) & (df["method"] != BASELINE), "method"]
        keys += [(source, m) for m in _order(methods.tolist(), METHOD_ORDER)]
    for source, method in keys:
        g = df[(df["source"] == source) & (df["method"] == method)]
        windows = sorted(set(g["windows"].astype(int)))
        if len(windows) != 1:
            raise ValueError(
                f"synthesis results {source or '-'}/{method}: seeds evaluated on different "
                f"numbers of windows {windows}; their metrics cannot be averaged"
            )
        seeds = sorted(set(g["seed"].tolist()), key=str)
        if len(seeds) != len(g):
            raise ValueError(f"synthesis results {source or '-'}/{method}: a seed appears twice")
        row: dict[str, Any] = {
            "source": source,
            "method": method,
            "seeds": len(g),
            "seed_list": ",".join(str(s) for s in seeds),
            "windows": windows[0],
        }
        for m in METRIC_NAMES:
            row[m], row[f"{m}_std"] = _mean_std(g[m].to_numpy())
        rows.append(row)
    return pd.DataFrame(rows)


def _cell(mean: float, std: float) -> str:
    if np.isnan(std):
        return format_value(mean, DIGITS)
    return f"{format_value(mean, DIGITS)} ± {format_value(std, DIGITS)}"


def _source_label(source: str) -> str:
    if not source:
        return "-"
    return f"{STAGE_LABELS.get(source, source)} (`{source}`)"


def synthesis_table(
    results: Sequence[Mapping[str, Any]],
    *,
    dataset: str = "",
    fps: float = FPS,
    history: int = HISTORY,
    future: int = FUTURE,
    samples: int | None = None,
    threshold: float = MULTIMODAL_THRESHOLD,
) -> tuple[pd.DataFrame, str]:
    """(the TSV table, its Markdown) from one result dict per (source, method, seed).

    Each result holds ``source method seed apd ade fde mmade mmfde windows`` (metres; as
    physmotion.synthesis.metrics.evaluate_samples returns plus the three keys). ``samples``:
    the samples per window (K), stated in the text.
    """
    table = summarize_seeds(results)
    windows = sorted(set(table["windows"]))
    where = f"dataset `{dataset}`, " if dataset else ""
    per_window = f"{samples} samples per window, " if samples else ""
    count = f"{windows[0]} windows" if len(windows) == 1 else "the windows of each row"
    lines = [f"# Motion synthesis (DLow protocol): {where}{fps:g} fps", ""]
    lines.append(
        f"Evaluated on the ground-truth `val` split, {count} of {history} history + {future} "
        f"future frames ({history / fps:g} s + {future / fps:g} s at {fps:g} fps), whatever "
        f"the training data; {per_window}metres over the 14 pelvis-relative joints "
        "(window columns 0..41, canonical heading). APD: mean pairwise distance of the "
        "samples (higher = more diverse); ADE / FDE: best-of-K mean / final pose error; MMADE "
        "/ MMFDE: the same against the multimodal ground truth (futures of the val windows "
        f"whose last history pose lies within {threshold:g} m). Mean ± standard deviation "
        "over `seeds` training seeds (sample std; a single seed: its value). The zero-velocity "
        "baseline holds the last history pose."
    )
    shown = pd.DataFrame(
        {
            "training data": [_source_label(s) for s in table["source"]],
            "method": [METHOD_LABELS.get(m, m) for m in table["method"]],
            "seeds": table["seeds"],
            "windows": table["windows"],
            **{
                METRIC_LABELS[m]: [
                    _cell(a, b) for a, b in zip(table[m], table[f"{m}_std"], strict=True)
                ]
                for m in METRIC_NAMES
            },
        }
    )
    digits = {"seeds": 0, "windows": 0, **dict.fromkeys(METRIC_LABELS.values(), DIGITS)}
    lines += ["", *markdown_table(shown, list(shown.columns), digits)]
    return table, "\n".join(lines) + "\n"
