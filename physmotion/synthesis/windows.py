"""Synthesis windows and the per-source window datasets (paper section 4.3; docs/synthesis.md).

A window is ``history + future`` consecutive frames of one chunk (25 + 100 at 50 fps: 0.5 s
of history, 2 s of future, SPEC.md "Metrics"), stored as a (H + F, 45) float32 array:

* columns 0..41: the 14 non-root evaluation joints (``POSE_JOINTS``: ``skeleton.EVAL_JOINTS``
  without the pelvis), x y z each, relative to the pelvis, in metres;
* columns 42..44: the pelvis velocity in m/s, the backward difference times fps. A chunk's
  first frame takes the forward difference (equal to frame 1's backward difference), so a
  window may start at frame 0 and never reads a frame outside its own chunk.

Every window is turned about the vertical z axis so that the pelvis heading at its last history
frame points along +x (positions and velocity alike). The heading is the horizontal direction
the person faces: the hip line (right hip -> left hip) turned -90 degrees about z (the rest
pose faces -y with the left towards +x, docs/architecture.md "Conventions"). Where a person
faced in the world then no longer matters to the model or to the metrics.

``build_dataset`` writes one HDF5 per training source (ground truth ``gt`` = ``ingest.h5``,
``kinfit``, ``physfit``, ...): train windows cut from that source's artifacts of the train
chunks, val windows always from the ground truth of the val chunks, so every source is
evaluated on the same motion.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from physmotion.body import skeleton
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact, ArtifactError, write_artifact

_LOG = logging.getLogger(__name__)

HISTORY = 25
"""History frames of a window (0.5 s at 50 fps, DLow protocol)."""
FUTURE = 100
"""Future frames of a window (2 s at 50 fps)."""
FPS = 50.0
"""The frame rate the window lengths are defined at; artifacts at another rate are refused."""
TRAIN_STRIDE = 5
"""Frames between the starts of consecutive train windows."""
VAL_STRIDE = 25
"""Frames between the starts of consecutive val windows (DLow steps its test windows by the
history length)."""

POSE_JOINTS: tuple[int, ...] = tuple(skeleton.EVAL_JOINTS[1:])
"""The 14 joints of the pose columns: the evaluation skeleton without the pelvis."""
POSE_DIMS = 3 * len(POSE_JOINTS)
"""Columns 0 .. POSE_DIMS - 1 (42) hold the pelvis-relative joints; every metric uses these."""
FEATURE_DIM = POSE_DIMS + 3
"""Columns of a window: the pose, then the pelvis velocity (45)."""
FEATURE_NAMES: tuple[str, ...] = (
    *(f"{skeleton.JOINT_NAMES[j]}_{axis}" for j in POSE_JOINTS for axis in "xyz"),
    "pelvis_velocity_x",
    "pelvis_velocity_y",
    "pelvis_velocity_z",
)
WINDOW_UNITS = (
    "m (columns 0..41: pelvis-relative joints), m/s (columns 42..44: pelvis velocity); "
    "canonical heading (+x at the last history frame)"
)
FEATURE_LAYOUT = (
    "columns 0..41: joints " + " ".join(str(j) for j in POSE_JOINTS) + " (x y z each) minus the "
    "pelvis, m; columns 42..44: pelvis velocity, m/s (backward difference, forward at a chunk's "
    "frame 0); turned about z so the pelvis heading at the last history frame points along +x"
)

STAGE = "dataset"
"""The ``stage`` attribute of a window dataset."""
GT_SOURCE = "gt"
"""The ground-truth source: val windows always come from it."""
SOURCE_STAGES: dict[str, str] = {GT_SOURCE: "ingest", "kinfit": "kinfit", "physfit": "physfit"}
"""Artifact stage of each training source (any other source name is its own stage name)."""
SPLITS = ("train", "val")
_TEXT_COLUMNS = ("path", "dataset", "subject", "sequence", "chunk", "split", "source")
"""The string columns of a dataset's chunk table (``chunks/<column>``)."""


# --- features and windows ---------------------------------------------------------------------


def motion_features(joints: np.ndarray, fps: float) -> np.ndarray:
    """(T, 45) per-frame features of (T, 24, 3) world joints, before any heading rotation.

    Columns 0..41 are the ``POSE_JOINTS`` minus the pelvis (m); 42..44 the pelvis velocity
    (m/s): ``(p_t - p_(t-1)) * fps``, and at frame 0 the forward difference ``(p_1 - p_0) *
    fps``.
    """
    j = np.asarray(joints, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise ValueError(f"joints {j.shape}, expected (T, {skeleton.NUM_JOINTS}, 3)")
    if j.shape[0] < 2:
        raise ValueError(f"joints have {j.shape[0]} frame(s); a velocity needs at least 2")
    pelvis = j[:, 0]
    pose = (j[:, list(POSE_JOINTS)] - pelvis[:, None]).reshape(len(j), POSE_DIMS)
    vel = np.empty_like(pelvis)
    vel[1:] = np.diff(pelvis, axis=0) * float(fps)
    vel[0] = vel[1]  # forward difference at frame 0: windows need no frame before the chunk
    return np.concatenate([pose, vel], axis=1)


def heading_yaw(joints: np.ndarray) -> np.ndarray:
    """Heading (rad, counter-clockwise from +x about z) of (..., 24, 3) joints: the hip line
    right hip -> left hip turned -90 degrees (the rest pose, left = +x, faces -y: yaw -pi/2)."""
    j = np.asarray(joints, dtype=np.float64)
    left = j[..., 1, :2] - j[..., 2, :2]
    # (lx, ly) turned -90 deg is (ly, -lx): the forward direction in the ground plane
    return np.arctan2(-left[..., 0], left[..., 1])


def rotate_features(features: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Turn (..., 45) features by ``angle`` (rad, counter-clockwise about z; shape of the
    leading dimensions of ``features`` or a prefix of them): every joint offset and the
    velocity alike."""
    f = np.asarray(features, dtype=np.float64)
    if f.shape[-1] != FEATURE_DIM:
        raise ValueError(f"features {f.shape}, expected (..., {FEATURE_DIM})")
    a = np.asarray(angle, dtype=np.float64)
    a = a.reshape(a.shape + (1,) * (f.ndim - a.ndim))  # broadcast over frames and vectors
    v = f.reshape(*f.shape[:-1], FEATURE_DIM // 3, 3)  # 14 joint offsets + the velocity
    c, s = np.cos(a), np.sin(a)
    x, y = v[..., 0], v[..., 1]
    out = np.stack([c * x - s * y, s * x + c * y, v[..., 2]], axis=-1)
    return out.reshape(f.shape)


def window_starts(frames: int, length: int, stride: int) -> np.ndarray:
    """(N,) first frames of the windows of ``length`` frames, every ``stride`` frames, that fit
    in ``frames`` (none if the chunk is shorter than a window)."""
    if stride < 1 or length < 1:
        raise ValueError(f"window length {length} and stride {stride} must be >= 1")
    return np.arange(0, max(frames - length + 1, 0), stride, dtype=np.int64)


def extract_windows(
    joints: np.ndarray,
    fps: float,
    history: int = HISTORY,
    future: int = FUTURE,
    stride: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Windows of one chunk: ((N, H + F, 45) float32 in canonical heading, (N,) start frames).

    Window ``n`` holds ``motion_features`` frames ``starts[n] .. starts[n] + H + F - 1`` turned
    by minus the heading of frame ``starts[n] + H - 1``. A chunk shorter than H + F gives N = 0.
    """
    if history < 1 or future < 1:
        raise ValueError(f"history {history} and future {future} must be >= 1")
    j = np.asarray(joints, dtype=np.float64)
    feats = motion_features(j, fps)
    length = history + future
    starts = window_starts(len(feats), length, stride)
    frames = starts[:, None] + np.arange(length)  # (N, H + F) frame index of every row
    yaw = heading_yaw(j[starts + history - 1])
    windows = rotate_features(feats[frames], -yaw)
    return windows.astype(np.float32), starts


# --- per-source datasets ----------------------------------------------------------------------


@dataclass(frozen=True)
class ChunkEntry:
    """One chunk's artifact for a window dataset.

    ``split`` is the synthesis split (the sheet's ``synth_split`` where set, else ``split``);
    ``source`` the motion the artifact holds (``gt`` for ``ingest.h5``, ``kinfit``, ...).
    """

    path: str
    split: str
    source: str
    subject: str
    sequence: str
    chunk: str
    dataset: str = ""

    @property
    def name(self) -> str:
        """``dataset/subject/sequence/chunk`` (without an empty dataset)."""
        parts = (self.dataset, self.subject, self.sequence, self.chunk)
        return "/".join(str(p) for p in parts if p)

    @property
    def key(self) -> tuple[str, str, str, str]:
        return (self.dataset, self.subject, self.sequence, self.chunk)


@dataclass(frozen=True)
class WindowSet:
    """The windows of one split: (N, H + F, 45) ``windows``, (N,) ``starts`` (first frame in
    its chunk) and (N,) ``chunk_index`` (row of the dataset's chunk table)."""

    windows: np.ndarray
    starts: np.ndarray
    chunk_index: np.ndarray

    def __len__(self) -> int:
        return len(self.windows)


@dataclass(frozen=True)
class SynthesisDataset:
    """A window dataset as ``read_dataset`` returns it."""

    train: WindowSet
    val: WindowSet
    chunks: pd.DataFrame
    source: str
    history: int
    future: int
    fps: float


def synthesis_split(table: pd.DataFrame) -> pd.Series:
    """Per row the synthesis split: ``synth_split`` where the column exists and is set, else
    ``split`` (SPEC.md "Datasets and the sample sheet")."""
    split = table["split"].astype(str)
    if "synth_split" not in table:
        return split
    synth = table["synth_split"].fillna("").astype(str).str.strip()
    return synth.where(synth != "", split)


def dataset_entries(
    chunks: pd.DataFrame, source: str, results: str | os.PathLike
) -> list[ChunkEntry]:
    """The entries ``build_dataset`` needs for ``source``, from a chunk table (columns
    ``dataset subject sequence chunk split``, optional ``synth_split``; as
    physmotion.workflow.dag.build_chunk_table): the source's artifact of every train chunk and the
    ground truth (``ingest.h5``) of every val chunk (``test`` chunks take no part), under
    ``results/{dataset}/{subject}/{sequence}/{chunk}/``."""
    splits = synthesis_split(chunks)
    out = []
    for (_, row), split in zip(chunks.iterrows(), splits, strict=True):
        if split not in ("train", "val"):  # test: nothing is trained or chosen on it
            continue
        src = source if split == "train" else GT_SOURCE
        stage = SOURCE_STAGES.get(src, src)
        where = Path(results, row["dataset"], row["subject"], row["sequence"], row["chunk"])
        out.append(
            ChunkEntry(
                path=str(where / f"{stage}.h5"),
                split=split,
                source=src,
                subject=row["subject"],
                sequence=row["sequence"],
                chunk=row["chunk"],
                dataset=row["dataset"],
            )
        )
    return out


def _check_metadata(entry: ChunkEntry, art: Artifact) -> None:
    """An artifact whose own metadata names another chunk is a wiring error: stop on it."""
    for key in ("dataset", "subject", "sequence", "chunk"):
        want = getattr(entry, key)
        have = art.attrs.get(key)
        if want and have is not None and str(have) != str(want):
            raise InputError(
                f"{art.path}: artifact {key} '{have}' but the entry for chunk {entry.name} "
                f"says '{want}': point the entry at that chunk's artifact"
            )


def chunk_windows(
    entry: ChunkEntry,
    history: int = HISTORY,
    future: int = FUTURE,
    stride: int = 1,
    fps: float = FPS,
) -> tuple[np.ndarray, np.ndarray, int]:
    """(windows, starts, frames) of one entry's artifact; InputError naming the file for a
    frame rate other than ``fps`` or a missing ``joints`` dataset."""
    art = Artifact(entry.path)
    if abs(art.fps - fps) > 1e-6:
        raise InputError(
            f"{art.path}: {art.fps:g} fps, but synthesis windows are defined at {fps:g} fps "
            f"(history {history} = {history / fps:g} s, future {future} = {future / fps:g} s): "
            f"run the motion stages at fps: {fps:g}"
        )
    if "joints" not in art:
        raise InputError(
            f"{art.path}: no dataset 'joints' (stage '{art.attrs.get('stage')}'): synthesis "
            "windows are cut from a motion stage's world joints; give the chunk's ingest, "
            "kinfit or physfit artifact"
        )
    _check_metadata(entry, art)
    joints = art.read("joints")
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3) or len(joints) < 2:
        raise ArtifactError(
            f"{art.path}: joints {joints.shape}, expected (T >= 2, {skeleton.NUM_JOINTS}, 3)"
        )
    windows, starts = extract_windows(joints, fps, history, future, stride)
    return windows, starts, int(joints.shape[0])


def _gather(
    entries: Sequence[ChunkEntry],
    first_index: int,
    stride: int,
    history: int,
    future: int,
    fps: float,
) -> tuple[WindowSet, list[dict]]:
    """Windows of ``entries`` in order, and one chunk-table row per entry."""
    windows, starts, index, rows = [], [], [], []
    for i, entry in enumerate(entries):
        w, s, frames = chunk_windows(entry, history, future, stride, fps)
        windows.append(w)
        starts.append(s)
        index.append(np.full(len(s), first_index + i, dtype=np.int64))
        rows.append({**asdict(entry), "frames": frames, "windows": len(s)})
    length = history + future
    empty = np.zeros((0, length, FEATURE_DIM), dtype=np.float32)
    ws = WindowSet(
        windows=np.concatenate(windows) if windows else empty,
        starts=np.concatenate(starts) if starts else np.zeros(0, np.int64),
        chunk_index=np.concatenate(index) if index else np.zeros(0, np.int64),
    )
    return ws, rows


def _select(entries: Iterable[ChunkEntry], source: str) -> tuple[list, list]:
    """The train entries of ``source`` and the val entries of the ground truth."""
    train, val = [], []
    for e in entries:
        if e.split not in SPLITS:
            raise InputError(
                f"{e.path}: chunk {e.name} has split '{e.split}'; synthesis splits are "
                "train or val (sheet columns `synth_split`, `split`)"
            )
        if e.split == "train" and e.source == source:
            train.append(e)
        elif e.split == "val" and e.source == GT_SOURCE:
            val.append(e)
    seen: dict[tuple, ChunkEntry] = {}
    for e in train + val:
        if e.key in seen:
            raise InputError(
                f"chunk {e.name} is given twice ({seen[e.key].path} as {seen[e.key].split}, "
                f"{e.path} as {e.split}): give every chunk once"
            )
        seen[e.key] = e
    return train, val


def _no_windows(split: str, source: str, rows: Sequence[dict], length: int, fps: float) -> str:
    chunks = ", ".join(f"{r['path']} ({r['frames']} frames)" for r in rows) or "none"
    return (
        f"synthesis dataset '{source}': no {split} window: a window needs history + future = "
        f"{length} frames ({length / fps:g} s at {fps:g} fps) of one chunk, and the {split} "
        f"chunks are: {chunks}. Add longer {split} sequences (sheet column `synth_split` or "
        "`split`), or shorten synthesis history/future"
    )


def _strings(values: Iterable[object]) -> np.ndarray:
    """UTF-8 bytes, the string form h5py stores without a special dtype."""
    return np.array([str(v).encode() for v in values])


def _require_entries(
    source: str, count: int, train_entries: Sequence[ChunkEntry], val_entries: Sequence[ChunkEntry]
) -> None:
    """InputError, naming the fix, where ``source`` has no train entry or there is no val
    ground truth among the ``count`` entries."""
    if not train_entries:
        raise InputError(
            f"synthesis dataset '{source}': none of the {count} chunk entries is a "
            f"train chunk of source '{source}': mark some sheet rows train (`synth_split` or "
            "`split`) and give their artifacts of that stage"
        )
    if not val_entries:
        raise InputError(
            f"synthesis dataset '{source}': none of the {count} chunk entries is a val "
            f"chunk's ground truth (source '{GT_SOURCE}', ingest.h5): mark some sheet rows val "
            "(`synth_split` or `split`) and give their ingest.h5"
        )


def _check_windows(
    source: str,
    splits: Mapping[str, tuple[WindowSet, list[dict]]],
    length: int,
    fps: float,
    log: logging.Logger,
) -> None:
    """Log the chunks shorter than a window (``length`` frames) of the ``splits`` (name ->
    windows, chunk-table rows); InputError for a split without any window."""
    rows = [r for _, split_rows in splits.values() for r in split_rows]
    short = [f"{r['path']} ({r['frames']} frames)" for r in rows if r["windows"] == 0]
    if short:
        log.warning(
            "synthesis dataset '%s': %d chunk(s) shorter than a window (%d frames) give no "
            "window: %s",
            source,
            len(short),
            length,
            ", ".join(short),
        )
    for name, (ws, split_rows) in splits.items():
        if len(ws) == 0:
            raise InputError(_no_windows(name, source, split_rows, length, fps))


def _window_datasets(
    train: WindowSet, val: WindowSet, table: pd.DataFrame
) -> dict[str, tuple[np.ndarray, str]]:
    """``write_artifact`` entries of the train and val windows and of the chunk table."""
    datasets: dict[str, tuple[np.ndarray, str]] = {}
    for split, ws in (("train", train), ("val", val)):
        datasets[f"{split}/windows"] = (ws.windows, WINDOW_UNITS)
        datasets[f"{split}/starts"] = (ws.starts, "frame (first frame of the window in its chunk)")
        datasets[f"{split}/chunk_index"] = (ws.chunk_index, "row of chunks/*")
    for col in _TEXT_COLUMNS:
        datasets[f"chunks/{col}"] = (_strings(table[col]), "text (UTF-8)")
    datasets["chunks/frames"] = (table["frames"].to_numpy(np.int64), "frames")
    datasets["chunks/windows"] = (table["windows"].to_numpy(np.int64), "windows")
    return datasets


def build_dataset(
    entries: Sequence[ChunkEntry],
    source: str,
    path: str | os.PathLike,
    *,
    history: int = HISTORY,
    future: int = FUTURE,
    train_stride: int = TRAIN_STRIDE,
    val_stride: int = VAL_STRIDE,
    fps: float = FPS,
    log: logging.Logger | None = None,
) -> pd.DataFrame:
    """Write the window dataset of one training ``source`` to ``path``; return its chunk table.

    Train windows (every ``train_stride`` frames) come from the ``entries`` with split
    ``train`` and this ``source``; val windows (every ``val_stride`` frames) from the entries
    with split ``val`` and source ``gt``, whatever ``source`` is. Other entries are left out,
    so one list may serve every source. Chunks shorter than a window give no window and are
    logged; no train or no val window at all, an artifact at another fps or without
    ``joints``, is an InputError naming the files and the fix.

    The HDF5 (atomic, ``write_artifact``): ``train/windows`` (N, H + F, 45) float32,
    ``train/starts`` (N,), ``train/chunk_index`` (N,) into the chunk table ``chunks/*`` (C,)
    (``path subject sequence chunk dataset split source`` as UTF-8 bytes, ``frames``,
    ``windows``); the same for ``val``; root attributes ``source``, ``history``, ``future``,
    the strides, ``feature_names`` and ``feature_layout`` (docs/synthesis.md).
    """
    log = log or _LOG
    if not source:
        raise ValueError("build_dataset: empty source name")
    train_entries, val_entries = _select(entries, source)
    _require_entries(source, len(entries), train_entries, val_entries)
    train, train_rows = _gather(train_entries, 0, train_stride, history, future, fps)
    val, val_rows = _gather(val_entries, len(train_rows), val_stride, history, future, fps)
    rows = train_rows + val_rows
    splits = {"train": (train, train_rows), "val": (val, val_rows)}
    _check_windows(source, splits, history + future, fps, log)
    table = pd.DataFrame(rows)
    datasets = _window_datasets(train, val, table)
    settings = {
        "source": source,
        "history": history,
        "future": future,
        "train_stride": train_stride,
        "val_stride": val_stride,
        "fps": fps,
    }
    attrs = {
        **settings,
        "val_source": GT_SOURCE,
        "feature_names": list(FEATURE_NAMES),
        "pose_joints": list(POSE_JOINTS),
        "feature_layout": FEATURE_LAYOUT,
        "train_windows": len(train),
        "val_windows": len(val),
    }
    write_artifact(
        path,
        STAGE,
        fps,
        datasets,
        config=settings,
        inputs=[r["path"] for r in rows],
        attrs=attrs,
    )
    log.info(
        "synthesis dataset '%s': %d train windows from %d chunks (stride %d), %d val windows "
        "from %d ground-truth chunks (stride %d) -> %s",
        source,
        len(train),
        len(train_rows),
        train_stride,
        len(val),
        len(val_rows),
        val_stride,
        path,
    )
    return table


def read_dataset(path: str | os.PathLike) -> SynthesisDataset:
    """Read a window dataset written by ``build_dataset``."""
    art = Artifact(path)
    if art.attrs.get("stage") != STAGE:
        raise ArtifactError(
            f"{art.path}: stage '{art.attrs.get('stage')}', not a synthesis window dataset "
            f"(stage '{STAGE}')"
        )
    sets = {
        split: WindowSet(
            windows=art.read(f"{split}/windows", dtype=np.float32),
            starts=art.read(f"{split}/starts"),
            chunk_index=art.read(f"{split}/chunk_index"),
        )
        for split in SPLITS
    }
    table = {}
    for col in _TEXT_COLUMNS:
        table[col] = [
            b.decode() if isinstance(b, bytes) else str(b) for b in art.read(f"chunks/{col}")
        ]
    table["frames"] = art.read("chunks/frames")
    table["windows"] = art.read("chunks/windows")
    return SynthesisDataset(
        train=sets["train"],
        val=sets["val"],
        chunks=pd.DataFrame(table),
        source=str(art.attrs["source"]),
        history=int(art.attrs["history"]),
        future=int(art.attrs["future"]),
        fps=art.fps,
    )
