"""synthesize: sample DLow futures for history windows with an exported ONNX model.

Runs on onnxruntime alone (no torch). The windows come from an HDF5 file: a dataset
(``--dataset``; default ``windows``, else ``val/windows`` as in the synthesis dataset
artifact) of shape (N, history + future, D) float32 whose attributes (or the file's) give the
``history`` and ``future`` frame counts; with ``--history-only`` it holds just the
(N, history, D) histories. Example::

    python scripts/synthesize.py --model dlow.onnx --windows dataset.h5 --dataset val/windows \\
        --index 3 7 --seed 0 --samples-out samples.npz

writes ``samples`` (n, nk, F, D), ``history`` (n, H, D), ``index`` (n,), ``seed`` and, where the
file has futures, ``future`` (n, F, D) to an ``.npz`` or ``.h5`` file (atomically).
See docs/synthesis.md "ONNX export and sampling".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np

from physmotion.errors import InputError
from physmotion.io.atomic import atomic_path
from physmotion.synthesis.runtime import OnnxDLow

DEFAULT_DATASETS = ("windows", "val/windows")
OUT_SUFFIXES = ".npz, .h5 or .hdf5"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", required=True, type=Path, help="exported DLow .onnx")
    parser.add_argument("--windows", required=True, type=Path, help="HDF5 file of windows")
    parser.add_argument(
        "--dataset", help=f"dataset in --windows (default: {' or '.join(DEFAULT_DATASETS)})"
    )
    parser.add_argument(
        "--index", type=int, nargs="+", help="window indices to sample for (default: all)"
    )
    parser.add_argument(
        "--history-only", action="store_true", help="the dataset holds (N, history, D) only"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the latent noise")
    parser.add_argument("--samples-out", required=True, type=Path, help="output file (.npz or .h5)")
    return parser.parse_args(argv)


def _frame_count(f: h5py.File, ds: h5py.Dataset, key: str, path: Path, name: str) -> int:
    """Attribute ``key`` of the dataset, else of the file, as a positive int."""
    for owner in (ds, f):
        if key in owner.attrs:
            value = owner.attrs[key]
            try:
                count = int(value)
            except (TypeError, ValueError):
                count = -1
            if count <= 0 or count != value:
                raise InputError(f"{path}: attribute '{key}' of '{name}' is {value!r}, not >= 1")
            return count
    raise InputError(f"{path}: dataset '{name}' (or the file) has no attribute '{key}'")


def _datasets(f: h5py.File) -> list[str]:
    names: list[str] = []
    f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
    return names


def read_windows(
    path: Path, name: str | None, history_only: bool, index: list[int] | None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, str, str]:
    """``(history, future or None, index, units, dataset name)`` of the selected windows of ``path``
    (dataset ``name``, or the first of ``DEFAULT_DATASETS`` there)."""
    if not path.is_file():
        raise InputError(f"{path}: windows file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file ({exc})") from exc
    with f:
        names = _datasets(f)
        if name is None:
            name = next((n for n in DEFAULT_DATASETS if n in names), DEFAULT_DATASETS[0])
        if name not in names:
            raise InputError(f"{path}: no dataset '{name}' (has {', '.join(names) or 'none'})")
        ds = f[name]
        h = _frame_count(f, ds, "history", path, name)
        frames = h if history_only else h + _frame_count(f, ds, "future", path, name)
        if ds.ndim != 3 or ds.shape[1] != frames:
            what = "history" if history_only else "history + future"
            raise InputError(
                f"{path}: dataset '{name}' has shape {ds.shape}, expected (N, {frames}, D) "
                f"({what} frames from its attributes)"
            )
        n = ds.shape[0]
        idx = np.arange(n) if index is None else np.asarray(index, dtype=np.int64)
        bad = idx[(idx < 0) | (idx >= n)]
        if bad.size or idx.size == 0:
            raise InputError(
                f"--index {' '.join(map(str, bad)) or '(none)'}: outside 0..{n - 1}, "
                f"the windows of '{name}' in {path}"
            )
        windows = ds[()][idx].astype(np.float32)
        units = ds.attrs.get("units", "")
        units = units.decode() if isinstance(units, bytes) else str(units)
    if not np.isfinite(windows).all():
        raise InputError(f"{path}: dataset '{name}' has NaN or infinite values in the selection")
    future = None if history_only else windows[:, h:]
    return windows[:, :h], future, idx, units, name


def check_out_path(path: Path) -> None:
    """Raise unless ``path`` has a suffix :func:`write_samples` writes."""
    if path.suffix.lower() not in (".npz", ".h5", ".hdf5"):
        raise InputError(f"--samples-out {path}: unknown suffix '{path.suffix}' ({OUT_SUFFIXES})")


def write_samples(path: Path, arrays: dict[str, np.ndarray], units: str) -> None:
    """Write ``arrays`` to ``path`` (``.npz`` or ``.h5``), atomically."""
    check_out_path(path)
    if path.suffix.lower() == ".npz":
        with atomic_path(path, suffix=".tmp.npz") as tmp, open(tmp, "wb") as out:
            np.savez(out, **arrays)
    else:
        with atomic_path(path, suffix=".tmp.h5") as tmp, h5py.File(tmp, "w") as out:
            for key, arr in arrays.items():
                ds = out.create_dataset(key, data=arr)
                if key in ("samples", "history", "future"):
                    ds.attrs["units"] = units


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        check_out_path(args.samples_out)  # before any work
        model = OnnxDLow(args.model)
        history, future, index, units, name = read_windows(
            args.windows, args.dataset, args.history_only, args.index
        )
        if history.shape[1:] != (model.history, model.features):
            raise InputError(
                f"{args.windows}: dataset '{name}' has {history.shape[1]} history "
                f"frames of {history.shape[2]} features; {args.model} takes "
                f"{model.history} of {model.features}"
            )
        samples = model.sample(history, args.seed)
        arrays = {"samples": samples, "history": history, "index": index}
        arrays["seed"] = np.asarray(args.seed)
        if future is not None:
            arrays["future"] = future
        write_samples(args.samples_out, arrays, units)
    except InputError as exc:
        print(f"synthesize: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"synthesize: {samples.shape[1]} futures of {samples.shape[2]} frames for "
        f"{samples.shape[0]} histories -> {args.samples_out}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
