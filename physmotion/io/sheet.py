"""Sample sheets (SPEC.md "Datasets and the sample sheet"): one row per sequence."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pandas as pd

from physmotion.errors import InputError

REQUIRED_COLUMNS = ("subject", "sequence", "action", "file", "split")
SPLITS = ("train", "val", "test")
"""``train``: priors and every tuned setting learn from it; ``val``: settings are confirmed on
it; ``test``: reported once, nothing is ever chosen on it (docs/datasets.md "Splits")."""
SYNTH_SPLITS = ("train", "val")
"""The synthesis splits (``synth_split``); a ``test`` row without one takes no part in synthesis."""
SPLIT_ORDER = ("val", "test", "train")
"""The order of the splits in tables and reports: the headline splits first."""


def split_order_key(split: str) -> tuple[int, str]:
    """Sort key putting splits in :data:`SPLIT_ORDER` (unknown ones last, alphabetically)."""
    return (SPLIT_ORDER.index(split) if split in SPLIT_ORDER else len(SPLIT_ORDER), split)


PATH_COLUMNS = ("detections", "forces")
"""Optional columns naming a per-sequence file relative to the root (a detections file,
docs/detections.md; a ground-reaction .mot, docs/forces.md); the resolved path is added as
``<column>_path`` ("" where the field is empty)."""


def sanitize(name: str) -> str:
    """Names used in paths and wildcards: ``[A-Za-z0-9_]`` only."""
    clean = re.sub(r"[^A-Za-z0-9_]+", "_", str(name).strip()).strip("_")
    return clean or "_"


def read_sheet(sheet: str | os.PathLike, root: str | os.PathLike) -> pd.DataFrame:
    """Read and check a sample sheet; adds the resolved ``path`` of every row's file.

    Every problem raises InputError naming the sheet, the line and the column.
    """
    sheet = Path(sheet)
    root = Path(root)
    if not sheet.is_file():
        raise InputError(f"{sheet}: sample sheet not found (check the dataset's `sheet` key)")
    try:
        df = pd.read_csv(sheet, sep="\t", dtype=str, keep_default_na=False, comment="#")
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(f"{sheet}: not a readable tab-separated sheet ({exc})") from exc
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise InputError(
            f"{sheet}: missing column(s) {', '.join(missing)}; a sheet needs the tab-separated "
            f"columns {', '.join(REQUIRED_COLUMNS)} (has: {', '.join(df.columns)})"
        )
    if df.empty:
        raise InputError(f"{sheet}: the sheet has no rows")
    df = df.copy()
    for col in df.columns:
        df[col] = df[col].str.strip()
    df["line"] = range(2, len(df) + 2)  # line numbers as a user sees them (header = line 1)
    for _, row in df.iterrows():
        where = f"{sheet}, line {row['line']}"
        for col in REQUIRED_COLUMNS:
            if row[col] == "":
                raise InputError(f"{where}: empty `{col}`")
        if row["split"] not in SPLITS:
            raise InputError(f"{where}: split '{row['split']}' must be one of {', '.join(SPLITS)}")
        if "synth_split" in df.columns and row["synth_split"] not in ("", *SYNTH_SPLITS):
            raise InputError(f"{where}: synth_split '{row['synth_split']}' must be train or val")
        path = root / row["file"]
        if not path.is_file():
            raise InputError(
                f"{where}: file '{row['file']}' not found under the dataset root '{root}' "
                f"(looked for {path})"
            )
    for col in PATH_COLUMNS:  # optional per-sequence files, relative to root like `file`
        if col not in df.columns:
            continue
        for _, row in df.iterrows():
            if row[col] and not (root / row[col]).is_file():
                raise InputError(
                    f"{sheet}, line {row['line']}: {col} file '{row[col]}' not found under the "
                    f"dataset root '{root}' (looked for {root / row[col]})"
                )
        df[f"{col}_path"] = [str(root / f) if f else "" for f in df[col]]
    df["subject"] = df["subject"].map(sanitize)
    df["sequence"] = df["sequence"].map(sanitize)
    df["path"] = [str(root / f) for f in df["file"]]
    dup = df.duplicated(["subject", "sequence"], keep=False)
    if dup.any():
        lines = ", ".join(str(v) for v in df.loc[dup, "line"])
        raise InputError(f"{sheet}: duplicate subject/sequence (after sanitising) on lines {lines}")
    splits = df.groupby("subject")["split"].nunique()
    mixed = splits[splits > 1]
    if not mixed.empty:
        raise InputError(
            f"{sheet}: subject(s) {', '.join(mixed.index)} appear in more than one split; "
            "`split` marks whole subjects (use `synth_split` to split takes for synthesis)"
        )
    return df.reset_index(drop=True)
