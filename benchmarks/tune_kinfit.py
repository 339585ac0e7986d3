"""The kinematic fit's tuning tables, from one command (docs/kinfit.md "Tuning on the benchmark").

Runs the ``kinfit`` stage function with every setting of a settings file
(``benchmarks/kinfit_settings.yaml``: a name and a ``kinfit`` override of config.yaml per
setting) on the ``train`` chunks of a finished tuning run (``config/benchmark_tune.yaml``, both
detection presets), and prints one Markdown row per setting and preset: frame-weighted MPJPE, root
error and e_smooth of the smoothed input and of the fit, and the chunks where the fit is not
better than its input (MPJPE or root error). ``--split val`` confirms chosen settings on a finished
benchmark run's val chunks (``config/benchmark.yaml``); the ``test`` split is refused: nothing is
ever chosen on it, the benchmark run reports it once.

    snakemake --cores 2 --configfile config/benchmark_tune.yaml        # the inputs (minutes)
    python benchmarks/tune_kinfit.py [--settings benchmarks/kinfit_settings.yaml] [--only NAME,...]
        [--results results/benchmark] [--split train] [--jobs 2] [--iterations N]
        [--per-chunk NAME] [--json rows.json]
"""

from __future__ import annotations

import os

# One BLAS thread per process, as Snakemake gives a `threads: 1` job.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import yaml  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from kinfit_tuning import run_chunk  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
METRICS = ("mpjpe_mm", "root_err_mm", "e_smooth_mm")
FAIL_METRICS = ("mpjpe_mm", "root_err_mm")


def read_settings(path: Path, only: list[str] | None = None) -> list[tuple[str, dict]]:
    """(name, kinfit override) of every setting in the file, in order (``only``: these names)."""
    entries = yaml.safe_load(path.read_text()) or []
    out = []
    for entry in entries:
        if not isinstance(entry, dict) or "name" not in entry:
            sys.exit(f"{path}: every entry needs a `name` (and an optional `kinfit` override)")
        out.append((str(entry["name"]), dict(entry.get("kinfit") or {})))
    if only:
        unknown = sorted(set(only) - {n for n, _ in out})
        if unknown:
            sys.exit(f"{path}: no setting named {', '.join(unknown)}")
        out = [(n, c) for n, c in out if n in only]
    return out


def chunk_dirs(results: Path, split: str) -> list[Path]:
    """The chunk folders of every dataset of a run under ``results`` whose split is ``split``."""
    from physmotion.io.artifacts import Artifact

    dirs = sorted(p.parent for p in results.glob("*/*/*/c*/smooth.h5"))
    return [d for d in dirs if Artifact(d / "ingest.h5").attrs.get("split") == split]


def merged(base: dict, override: dict) -> dict:
    """``base`` with ``override`` applied key by key (nested mappings too), as Snakemake merges."""
    out = dict(base)
    for key, value in override.items():
        out[key] = (
            merged(out[key], value)
            if isinstance(value, dict) and isinstance(out.get(key), dict)
            else value
        )
    return out


def summary_row(name: str, dataset: str, rows: list[dict]) -> str:
    w = np.array([r["frames"] for r in rows], dtype=float)
    cells = []
    for m in METRICS:
        before = np.average([r["smooth"][m] for r in rows], weights=w)
        after = np.average([r["kinfit"][m] for r in rows], weights=w)
        cells.append(f"{before:.1f} -> {after:.1f}")
    gain = 1 - np.average([r["kinfit"]["mpjpe_mm"] for r in rows], weights=w) / np.average(
        [r["smooth"]["mpjpe_mm"] for r in rows], weights=w
    )
    fails = [
        f"{r['chunk'].split('/', 1)[1]} {'+'.join(m.split('_')[0] for m in worse)}"
        for r in rows
        if (worse := [m for m in FAIL_METRICS if r["kinfit"][m] >= r["smooth"][m]])
    ]
    return (
        f"| {name} | {dataset} | {len(rows)} | {int(w.sum())} | {' | '.join(cells)} | "
        f"{100 * gain:.1f} % | {len(fails)}: {', '.join(fails) or '-'} |"
    )


def per_chunk_table(rows: list[dict]) -> list[str]:
    lines = [
        "| chunk | frames | MPJPE smooth -> kinfit | root smooth -> kinfit | worse |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        worse = [m for m in FAIL_METRICS if r["kinfit"][m] >= r["smooth"][m]]
        lines.append(
            f"| {r['chunk']} | {r['frames']} | {r['smooth']['mpjpe_mm']:.1f} -> "
            f"{r['kinfit']['mpjpe_mm']:.1f} | {r['smooth']['root_err_mm']:.1f} -> "
            f"{r['kinfit']['root_err_mm']:.1f} | {', '.join(worse) or '-'} |"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--settings", default=str(REPO / "benchmarks" / "kinfit_settings.yaml"))
    ap.add_argument("--only", default="", help="comma-separated setting names")
    ap.add_argument("--results", default=str(REPO / "results" / "benchmark"))
    ap.add_argument("--split", default="train", choices=["train", "val"])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=None, help="override (quick checks)")
    ap.add_argument("--per-chunk", default="", help="also print the per-chunk table of these")
    ap.add_argument("--json", default="", help="write every row here")
    a = ap.parse_args()
    settings = read_settings(Path(a.settings), [s for s in a.only.split(",") if s] or None)
    dirs = chunk_dirs(Path(a.results), a.split)
    if not dirs:
        sys.exit(f"{a.results}: no {a.split} chunk with a smooth.h5 (run the profile first)")
    base = yaml.safe_load((REPO / "config.yaml").read_text())["kinfit"]
    jobs = []
    for name, override in settings:
        cfg = merged(base, override)
        if a.iterations is not None:
            cfg["iterations"] = a.iterations
        jobs += [(name, d, cfg) for d in dirs]
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(a.jobs) as pool:
        mapped = pool.map(
            run_chunk, [str(d) for _, d, _ in jobs], [c for _, _, c in jobs], [tmp] * len(jobs)
        )
        results = []
        for (name, _, _), r in zip(jobs, mapped, strict=True):  # progress on stderr
            results.append(r)
            print(f"[{len(results)}/{len(jobs)}] {name} {r['chunk']}", file=sys.stderr)
    rows = [{**r, "setting": n, "dataset": Path(d).parents[2].name} for (n, d, _), r in
            zip(jobs, results, strict=True)]  # fmt: skip
    print(f"split {a.split}, {len(dirs)} chunks, results {a.results}\n")
    print(
        "| setting | dataset | chunks | frames | MPJPE smooth -> kinfit | root error | "
        "e_smooth | MPJPE gain | not better than smooth |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    datasets = sorted({r["dataset"] for r in rows})
    for name, _ in settings:
        for ds in datasets:
            sel = [r for r in rows if r["setting"] == name and r["dataset"] == ds]
            if sel:
                print(summary_row(name, ds, sel))
    for name in [s for s in a.per_chunk.split(",") if s]:
        print(f"\nper chunk: {name}\n")
        print("\n".join(per_chunk_table([r for r in rows if r["setting"] == name])))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
