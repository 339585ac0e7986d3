"""Human3.6M as a dataset (format ``h36m``): finding the takes, reading the 3D positions.

Nobody may redistribute Human3.6M; this reads the files a licensee has, under the dataset's
root (docs/datasets.md "Human3.6M"):

* ``npz``: ``<root>/data_3d_h36m.npz``, VideoPose3D's preprocessed archive
  (``data/prepare_data_h36m.py`` there): ``positions_3d``, a pickled dict subject -> take ->
  (T, 32, 3) float32, metres, Human3.6M's world frame (z up), 50 fps. Its take names follow
  VideoPose3D's convention: ``Photo`` for ``TakingPhoto``, ``WalkDog`` for ``WalkingDog``, and
  S11's ``Directions`` (its video is corrupt) left out.
* ``cdf``: the original release, ``<root>/<subject>/MyPoseFeatures/D3_Positions/<take>.cdf``,
  zVariable ``Pose`` of shape (1, T, 96) (32 joints x, y, z), millimetres, read with cdflib.

A *take* is one recording: ``<Action>`` or ``<Action> <n>`` (``Directions 1``, ``Discussion
2``, ``Greeting``); each action has two per subject. Our sample sheet is generated from the
takes found (:func:`discover_sheet`, at DAG-build time), one row per take of the configured
subjects and actions. For synthesis, of a subject's takes of one action the one with the lowest
number (``<Action> 1`` where it exists; S11 has ``Greeting 2`` and ``Greeting``) is ``val``, the
other ``train`` (sheet column ``synth_split``).

The 32 joints become our 24 through the ``h36m32`` layout (:mod:`physmotion.keypoints.layouts`),
then the
positions-only retargeting of :func:`physmotion.datasets.retarget.retarget_positions`.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from physmotion.datasets.retarget import RetargetResult, retarget_positions
from physmotion.errors import InputError
from physmotion.io.sheet import sanitize
from physmotion.keypoints.layouts import get_layout, to_canonical

H36M_FPS = 50.0
NUM_JOINTS = 32
NPZ_FILE = "data_3d_h36m.npz"
NPZ_KEY = "positions_3d"
CDF_DIR = "MyPoseFeatures/D3_Positions"
CDF_VARIABLE = "Pose"
VIDEO_DIR = "Videos"
SOURCES: tuple[str, ...] = ("auto", "npz", "cdf")
LAYOUT = "h36m32"

PROTOCOL_SUBJECTS: tuple[str, ...] = ("S9", "S11")
"""The paper's evaluation subjects (its section 4.1)."""
PROTOCOL_ACTIONS: tuple[str, ...] = (
    "Directions",
    "Discussion",
    "Greeting",
    "Posing",
    "Purchases",
    "TakingPhoto",
    "Waiting",
    "Walking",
    "WalkDog",
    "WalkTogether",
)
"""The paper's actions: everything but sitting, lying, eating, phoning and smoking."""
DEFAULT_EXCLUDE: tuple[str, ...] = ("S11/Directions",)
"""Takes left out by default: S11 ``Directions`` (corrupt video; VideoPose3D drops it too)."""

# The release's other spellings of an action name (VideoPose3D renames them the same way).
_ALIASES = {"Photo": "TakingPhoto", "WalkingDog": "WalkDog"}
_TAKE = re.compile(r"^(?P<action>[A-Za-z]+?)(?: (?P<number>\d+))?$")


def parse_take(take: str) -> tuple[str, int | None]:
    """``'Photo 1'`` -> ``('TakingPhoto', 1)``; ``'Greeting'`` -> ``('Greeting', None)``."""
    m = _TAKE.match(take.strip())
    if m is None:
        raise InputError(f"'{take}' is not a Human3.6M take name (<Action> or <Action> <n>)")
    action = _ALIASES.get(m["action"], m["action"])
    return action, (int(m["number"]) if m["number"] is not None else None)


def _is_action(name: str) -> bool:
    try:
        return parse_take(name) == (name, None)
    except InputError:
        return False


def sequence_name(take: str) -> str:
    """Our sequence name of a take, the same for both sources: ``TakingPhoto_1``."""
    action, number = parse_take(take)
    return sanitize(action if number is None else f"{action} {number}")


def synthesis_splits(takes: Sequence[str]) -> dict[str, str]:
    """take -> ``val`` / ``train``: of each action's takes (of one subject) the one with the
    lowest number is ``val`` (an unnumbered take counts as the highest), the others ``train``."""
    by_action: dict[str, list[tuple[float, str]]] = {}
    for take in takes:
        action, number = parse_take(take)
        by_action.setdefault(action, []).append((np.inf if number is None else number, take))
    out = {}
    for entries in by_action.values():
        entries.sort()
        for i, (_, take) in enumerate(entries):
            out[take] = "val" if i == 0 else "train"
    return out


# ---------------------------------------------------------------------------------------------
# The two file layouts


def _missing_root_message(root: Path) -> str:
    return (
        f"put VideoPose3D's {NPZ_FILE} (positions_3d: subject -> take -> (T, 32, 3) metres) in "
        f"{root}, or the original release's D3_Positions files as "
        f"{root}/S9/{CDF_DIR}/<take>.cdf (and S11 likewise); then run with --config "
        "h36m_root=<that folder> (README 'Reproducing the paper on Human3.6M')"
    )


def detect_source(root: str | os.PathLike, source: str = "auto") -> str:
    """``npz`` or ``cdf``: what ``root`` holds (``auto``: the npz archive where it exists)."""
    root = Path(root)
    if source not in SOURCES:
        raise InputError(f"h36m: source '{source}' must be one of {', '.join(SOURCES)}")
    if not root.is_dir():
        raise InputError(
            f"h36m: the dataset root {root} is not a folder: " + _missing_root_message(root)
        )
    has_npz = (root / NPZ_FILE).is_file()
    has_cdf = any(root.glob(f"S*/{CDF_DIR}"))
    if source == "npz" and not has_npz:
        raise InputError(
            f"h36m: {root / NPZ_FILE} not found (source: npz): " + _missing_root_message(root)
        )
    if source == "cdf" and not has_cdf:
        raise InputError(
            f"h36m: no {root}/S*/{CDF_DIR} folder (source: cdf): " + _missing_root_message(root)
        )
    if source != "auto":
        return source
    if has_npz:
        return "npz"
    if has_cdf:
        return "cdf"
    raise InputError(f"h36m: no Human3.6M files in {root}: " + _missing_root_message(root))


@functools.lru_cache(maxsize=2)
def _npz_positions(path: str, mtime_ns: int, size: int) -> dict[str, dict[str, np.ndarray]]:
    fix = "re-create it with VideoPose3D's data/prepare_data_h36m.py, or use the CDF files"
    try:
        with np.load(path, allow_pickle=True) as archive:
            if NPZ_KEY not in archive.files:
                raise InputError(
                    f"{path}: no `{NPZ_KEY}` array (has: {', '.join(archive.files)}); this is "
                    f"not VideoPose3D's 3D archive ({NPZ_FILE}, not data_2d_*): {fix}"
                )
            data = archive[NPZ_KEY].item()
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(f"{path}: not a readable npz archive ({exc}): {fix}") from None
    if not isinstance(data, Mapping):
        raise InputError(f"{path}: `{NPZ_KEY}` is not a dict subject -> take -> array: {fix}")
    return {str(s): {str(t): a for t, a in takes.items()} for s, takes in data.items()}


def read_npz(path: str | os.PathLike) -> dict[str, dict[str, np.ndarray]]:
    """``positions_3d`` of VideoPose3D's archive: subject -> take -> array (cached per file)."""
    path = os.fspath(path)
    st = os.stat(path)
    return _npz_positions(path, st.st_mtime_ns, st.st_size)


def _check_positions(array: np.ndarray, where: str, fix: str) -> np.ndarray:
    a = np.asarray(array)
    if a.ndim != 3 or a.shape[1:] != (NUM_JOINTS, 3):
        raise InputError(
            f"{where}: positions of shape {a.shape}, expected (frames, {NUM_JOINTS}, 3) (the "
            f"32 Human3.6M joints, metres): {fix}"
        )
    return a


def _cdf_pose_info(path: str) -> tuple[int, int]:
    """(frames, channels) of a D3_Positions file's ``Pose`` variable, from its header."""
    import cdflib

    try:
        cdf = cdflib.CDF(path)
        info = cdf.varinq(CDF_VARIABLE)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(
            f"{path}: not a readable CDF file with a `{CDF_VARIABLE}` variable ({exc}); "
            "re-copy it from the Human3.6M release (MyPoseFeatures/D3_Positions)"
        ) from None
    dims = list(info.Dim_Sizes)
    records = int(info.Last_Rec) + 1
    if len(dims) == 2:  # (1, T, 96) as released: one record of T x 96
        return records * int(dims[0]), int(dims[1])
    if len(dims) == 1:  # one record per frame
        return records, int(dims[0])
    return 0, 0


def _cdf_fix(path: str) -> str:
    return (
        f"{path} must be a D3_Positions file of the Human3.6M release (Pose: 1 x frames x 96, "
        "the 32 joints x, y, z in mm); D3_Angles or D2_Positions files do not belong there"
    )


def _check_cdf_channels(path: str) -> int:
    """The frames of a D3_Positions file; InputError unless ``Pose`` has 96 channels."""
    frames, channels = _cdf_pose_info(path)
    if channels != 3 * NUM_JOINTS:
        raise InputError(
            f"{path}: `{CDF_VARIABLE}` has {channels} channels per frame, expected "
            f"{3 * NUM_JOINTS}: " + _cdf_fix(path)
        )
    return frames


def read_cdf(path: str | os.PathLike) -> np.ndarray:
    """(T, 32, 3) metres from a D3_Positions CDF (``Pose``, millimetres)."""
    import cdflib

    path = os.fspath(path)
    _check_cdf_channels(path)
    pose = np.asarray(cdflib.CDF(path).varget(CDF_VARIABLE), dtype=np.float64)
    return pose.reshape(-1, NUM_JOINTS, 3) / 1000.0


def npz_key(subject: str, take: str) -> str:
    return f"{subject}/{take}"


def read_positions(path: str | os.PathLike, key: str = "") -> np.ndarray:
    """(T, 32, 3) float64 metres, Human3.6M's world frame: take ``key`` (``S9/Directions 1``)
    of an npz archive, or a CDF file (``key`` unused)."""
    path = os.fspath(path)
    if path.endswith(".cdf"):
        positions = read_cdf(path)
        where, fix = path, _cdf_fix(path)
    else:
        subject, _, take = key.partition("/")
        data = read_npz(path)
        if subject not in data or take not in data[subject]:
            raise InputError(
                f"{path}: no take '{take}' of subject {subject} in `{NPZ_KEY}`; the DAG was "
                "built from another version of the file: run the workflow again"
            )
        positions = data[subject][take]
        where = f"{path} [{NPZ_KEY}][{subject}][{take}]"
        fix = f"re-create {NPZ_FILE} with VideoPose3D's data/prepare_data_h36m.py"
    positions = _check_positions(positions, where, fix).astype(np.float64)
    if not np.isfinite(positions).all():
        raise InputError(f"{where}: non-finite positions: {fix}")
    return positions


def frame_count(path: str | os.PathLike, key: str = "") -> int:
    """Frames of a take at 50 fps (a CDF's from its header)."""
    path = os.fspath(path)
    if path.endswith(".cdf"):
        return _check_cdf_channels(path)
    return int(read_positions(path, key).shape[0])


def source_options(take: str = "") -> dict[str, str]:
    """The source options (the ``skeleton_options`` of the chunk table and of the ingest
    stage) of a Human3.6M take: the joint map, the format, and the take's key inside an npz
    archive (``S9/Photo 1``; empty for a CDF file)."""
    return {"joint_map": LAYOUT, "name": LAYOUT, "format": "h36m", "take": take}


def retarget_h36m(path: str | os.PathLike, key: str = "") -> RetargetResult:
    """One take on the canonical skeleton at 50 fps (the 32 joints through the ``h36m32``
    layout, then :func:`physmotion.datasets.retarget.retarget_positions`)."""
    positions = read_positions(path, key)
    layout = get_layout(LAYOUT)
    joints, _ = to_canonical(positions, np.ones(positions.shape[:2]), layout)
    where = f"{os.fspath(path)}" + (f" [{key}]" if key else "")
    return retarget_positions(joints, H36M_FPS, LAYOUT, where)


# ---------------------------------------------------------------------------------------------
# The sample sheet


def _takes(root: Path, source: str, subject: str) -> dict[str, str]:
    """take -> file (relative to root) of one subject; InputError naming what to put where."""
    if source == "npz":
        data = read_npz(root / NPZ_FILE)
        if subject not in data:
            raise InputError(
                f"h36m: subject {subject} is not in {root / NPZ_FILE} (it has: "
                f"{', '.join(sorted(data))}): re-create the archive with VideoPose3D's "
                "data/prepare_data_h36m.py from the full release, or drop the subject from "
                "the dataset's `subjects`"
            )
        return {take: NPZ_FILE for take in data[subject]}
    folder = root / subject / CDF_DIR
    files = sorted(folder.glob("*.cdf")) if folder.is_dir() else []
    if not files:
        raise InputError(
            f"h36m: no D3_Positions files of subject {subject}: put the release's "
            f"{subject}/{CDF_DIR}/*.cdf under {root} (from the archive "
            f"Poses_D3_Positions_{subject}.tgz), or drop the subject from the dataset's `subjects`"
        )
    return {f.stem: str(f.relative_to(root)) for f in files}


def video_file(root: str | os.PathLike, subject: str, take: str, camera: str) -> str:
    """The release's video of a take, relative to root: ``S9/Videos/<take>.<camera>.mp4``
    (TakingPhoto / WalkingDog takes under either spelling); InputError naming the file."""
    action, number = parse_take(take)
    spellings = [action, *(k for k, v in _ALIASES.items() if v == action)]
    names = [s if number is None else f"{s} {number}" for s in spellings]
    for name in names:
        rel = f"{subject}/{VIDEO_DIR}/{name}.{camera}.mp4"
        if (Path(root) / rel).is_file():
            return rel
    raise InputError(
        f"h36m: no video of {subject} '{take}' from camera {camera}: put the release's "
        f"{subject}/{VIDEO_DIR}/{names[0]}.{camera}.mp4 under {root} (archive "
        f"Videos_{subject}.tgz), or drop the dataset's `backend` for simulated detections"
    )


def _takes_of_actions(
    found: Mapping[str, str], actions: Sequence[str], subject: str, exclude: set[str]
) -> list[tuple[str, list[str]]]:
    """(action, the sorted takes of ``found`` (a subject's take -> file) of that canonical
    action, ``subject/take`` in ``exclude`` left out; empty where none is left) per action."""
    by_canonical: dict[str, list[str]] = {}
    for take in found:
        try:
            action, _ = parse_take(take)
        except InputError:
            continue  # e.g. '_ALL' of some releases
        by_canonical.setdefault(action, []).append(take)
    return [
        (action, sorted(t for t in by_canonical.get(action, []) if f"{subject}/{t}" not in exclude))
        for action in actions
    ]


def discover_sheet(dataset: Mapping[str, Any], root: str | os.PathLike) -> pd.DataFrame:
    """The sample sheet of an ``h36m`` dataset, built from the takes found under ``root``.

    Dataset keys: ``source`` (auto | npz | cdf), ``subjects`` (default S9, S11), ``actions``
    (default :data:`PROTOCOL_ACTIONS`), ``exclude`` (``subject/take``; default S11
    ``Directions``), ``train_subjects`` (``split`` train; the others are val), ``camera`` (the
    monocular view's id). Columns: those of :func:`physmotion.io.sheet.read_sheet`'s result
    (``subject sequence action file split path line``) plus ``synth_split``, ``camera`` and
    ``take`` (the npz key ``S9/Directions 1``, empty for CDF files); with a ``backend``
    (keypoints from the videos) also ``video``, the take's video of ``camera``
    (:func:`video_file`).
    """
    if dataset.get("sheet"):
        raise InputError(
            "h36m: a dataset of format h36m generates its sample sheet from the files under its "
            "root; remove its `sheet` key (choose takes with `subjects`, `actions`, `exclude`)"
        )
    root = Path(root)
    source = detect_source(root, str(dataset.get("source", "auto")))
    subjects = [str(s) for s in dataset.get("subjects", PROTOCOL_SUBJECTS)]
    actions = [str(a) for a in dataset.get("actions", PROTOCOL_ACTIONS)]
    unknown = [a for a in actions if not _is_action(a)]
    if unknown:
        raise InputError(
            f"h36m: actions {', '.join(unknown)} are not Human3.6M action names (e.g. "
            f"{', '.join(PROTOCOL_ACTIONS[:3])}; TakingPhoto and WalkDog, not Photo/WalkingDog)"
        )
    exclude = {str(e) for e in dataset.get("exclude", DEFAULT_EXCLUDE)}
    train = {str(s) for s in dataset.get("train_subjects", ())}
    camera = str(dataset.get("camera", "54138969"))
    rows = []
    for subject in subjects:
        found = _takes(root, source, subject)
        for action, takes in _takes_of_actions(found, actions, subject, exclude):
            if not takes:
                where = root / NPZ_FILE if source == "npz" else root / subject / CDF_DIR
                raise InputError(
                    f"h36m: no take of action {action} for subject {subject} in {where} (found: "
                    f"{', '.join(sorted(found)) or 'none'}): add its files, or drop the action "
                    "from the dataset's `actions`"
                )
            splits = synthesis_splits(takes)
            for take in takes:
                rows.append(
                    {
                        "subject": sanitize(subject),
                        "sequence": sequence_name(take),
                        "action": action,
                        "file": found[take],
                        "split": "train" if subject in train else "val",
                        "synth_split": splits[take],
                        "camera": camera,
                        "take": npz_key(subject, take) if source == "npz" else "",
                        "path": str(root / found[take]),
                    }
                )
                if dataset.get("backend") in ("blazepose", "onnx"):  # keypoints from video
                    rows[-1]["video"] = str(root / video_file(root, subject, take, camera))
                if dataset.get("backend") == "precomputed" and dataset.get("detections"):
                    from physmotion.keypoints.precomputed import h36m_detections_path

                    rows[-1]["detections_path"] = h36m_detections_path(
                        str(dataset["detections"]), root, subject, take, sequence_name(take), camera
                    )
    sheet = pd.DataFrame(rows)
    dup = sheet.duplicated(["subject", "sequence"], keep=False)
    if dup.any():
        names = ", ".join(sorted(set(sheet.loc[dup, "subject"] + "/" + sheet.loc[dup, "sequence"])))
        raise InputError(
            f"h36m: takes {names} appear twice under {root} (e.g. 'Photo 1' and 'TakingPhoto 1'); "
            "keep one copy, or list the other in the dataset's `exclude`"
        )
    sheet["line"] = range(1, len(sheet) + 1)
    return sheet
