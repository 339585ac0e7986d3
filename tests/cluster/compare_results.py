"""Compare the artifacts of two runs of one config (tests/cluster/run.sh: local and SLURM).

    python tests/cluster/compare_results.py RESULTS_A RESULTS_B [--tol 1e-6]

Every HDF5 artifact (``*.h5``) and table (``*.tsv``) under RESULTS_A must exist under
RESULTS_B and the other way round (benchmarks/ and logs/ aside: timings); HDF5 files must have
the same groups, datasets and attributes, numeric arrays and attributes equal to ``--tol``
(absolute and relative), strings equal once each run's own folder is written as ``<run>``.
Attributes that hold paths (``inputs``, ``source_file``, ``*_path``) and timings
(``*_seconds``) are not compared. Also fails on a stray temporary file (``.*.tmp``, an
interrupted atomic write) in either tree. Prints one line per difference; exit status 1 if any.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np
import pandas as pd

SKIP_DIRS = {"benchmarks", "logs"}
PATH_ATTRS = {"inputs", "source_file"}


def _skip_attr(name: str) -> bool:
    return name in PATH_ATTRS or name.endswith("_path") or name.endswith("_seconds")


def _files(root: Path, pattern: str) -> set[Path]:
    return {
        p.relative_to(root)
        for p in root.rglob(pattern)
        if not (set(p.relative_to(root).parts) & SKIP_DIRS) and not p.name.startswith(".")
    }


def stray_temp_files(root: Path) -> list[Path]:
    """Leftovers of atomic writes (physmotion/io/atomic.py: ``.<name>.<random>.tmp``)."""
    return sorted(p for p in root.rglob(".*") if p.is_file() and p.name.endswith(".tmp"))


def _norm(value, run_dir: str):
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str):
        return value.replace(run_dir, "<run>")
    return value


def _equal(a, b, tol: float) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    if a.dtype.kind in "fciub" and b.dtype.kind in "fciub":
        return bool(np.allclose(a, b, rtol=tol, atol=tol, equal_nan=True))
    return bool(np.array_equal(a, b))


def _compare_values(where: str, a, b, runs: tuple[str, str], tol: float) -> list[str]:
    if isinstance(a, str | bytes) or isinstance(b, str | bytes):
        na, nb = _norm(a, runs[0]), _norm(b, runs[1])
        return [] if na == nb else [f"{where}: {na!r:.120} != {nb!r:.120}"]
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind in "OSU" or b.dtype.kind in "OSU":
        na = [_norm(x, runs[0]) for x in a.ravel().tolist()]
        nb = [_norm(x, runs[1]) for x in b.ravel().tolist()]
        return [] if (a.shape == b.shape and na == nb) else [f"{where}: strings differ"]
    if _equal(a, b, tol):
        return []
    if a.shape != b.shape:
        return [f"{where}: shape {a.shape} != {b.shape}"]
    diff = np.nanmax(np.abs(a.astype(float) - b.astype(float))) if a.size else 0.0
    return [f"{where}: max |difference| {diff:.3g} > {tol:g}"]


def _attrs(where: str, oa, ob, runs, tol) -> list[str]:
    out = []
    ka = {k for k in oa.attrs if not _skip_attr(k)}
    kb = {k for k in ob.attrs if not _skip_attr(k)}
    if ka != kb:
        out.append(f"{where}: attributes {sorted(ka ^ kb)} in one run only")
    for k in sorted(ka & kb):
        out += _compare_values(f"{where} @{k}", oa.attrs[k], ob.attrs[k], runs, tol)
    return out


def compare_h5(pa: Path, pb: Path, runs: tuple[str, str], tol: float) -> list[str]:
    out = []
    with h5py.File(pa, "r") as fa, h5py.File(pb, "r") as fb:
        out += _attrs(f"{pa.name}:/", fa, fb, runs, tol)
        names_a, names_b = [], []
        fa.visit(names_a.append)
        fb.visit(names_b.append)
        if set(names_a) != set(names_b):
            out.append(f"{pa.name}: members {sorted(set(names_a) ^ set(names_b))} in one run only")
        for name in sorted(set(names_a) & set(names_b)):
            oa, ob = fa[name], fb[name]
            where = f"{pa.name}:/{name}"
            if isinstance(oa, h5py.Dataset) != isinstance(ob, h5py.Dataset):
                out.append(f"{where}: dataset in one run, group in the other")
                continue
            out += _attrs(where, oa, ob, runs, tol)
            if isinstance(oa, h5py.Dataset):
                out += _compare_values(where, oa[()], ob[()], runs, tol)
    return out


def compare_tsv(pa: Path, pb: Path, runs: tuple[str, str], tol: float) -> list[str]:
    ta = pd.read_csv(pa, sep="\t")
    tb = pd.read_csv(pb, sep="\t")
    if list(ta.columns) != list(tb.columns) or ta.shape != tb.shape:
        return [f"{pa.name}: columns or shape differ ({ta.shape} vs {tb.shape})"]
    out = []
    for col in ta.columns:
        out += _compare_values(
            f"{pa.name} [{col}]", ta[col].to_numpy(), tb[col].to_numpy(), runs, tol
        )
    return out


def compare_trees(a: Path, b: Path, tol: float = 1e-6) -> tuple[list[str], int]:
    """(differences, number of files compared) between results folders ``a`` and ``b``."""
    runs = (str(a.resolve().parent), str(b.resolve().parent))
    problems = [f"stray temporary file {p}" for p in stray_temp_files(a) + stray_temp_files(b)]
    n = 0
    for pattern, compare in (("*.h5", compare_h5), ("*.tsv", compare_tsv)):
        fa, fb = _files(a, pattern), _files(b, pattern)
        problems += [f"{p}: only in {a}" for p in sorted(fa - fb)]
        problems += [f"{p}: only in {b}" for p in sorted(fb - fa)]
        for rel in sorted(fa & fb):
            n += 1
            problems += [f"{rel}: {d}" for d in compare(a / rel, b / rel, runs, tol)]
    return problems, n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results_a", type=Path)
    ap.add_argument("results_b", type=Path)
    ap.add_argument("--tol", type=float, default=1e-6)
    args = ap.parse_args(argv)
    problems, n = compare_trees(args.results_a, args.results_b, args.tol)
    for p in problems:
        print(p)
    if n == 0:
        print("no artifacts to compare")
        return 1
    print(f"{n} files compared: {'equal' if not problems else f'{len(problems)} differences'}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
