"""Glue shared by the stage scripts in ``scripts/``: logging, threads, error reporting."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from typing import Any

import torch


def run_stage(snakemake: Any, main: Callable[[Any, logging.Logger], None]) -> None:
    """Run one stage script: log to the rule's log file and stderr, set torch threads.

    A failure is logged with its message (which names the file and field) and re-raised, so
    Snakemake marks the job failed; artifacts are written atomically, so nothing is left.
    """
    log = logging.getLogger(f"physmotion.{snakemake.rule}")
    log.setLevel(logging.INFO)
    log.propagate = False
    for old in list(log.handlers):  # a second call in one process must not log twice
        log.removeHandler(old)
        old.close()
    fmt = logging.Formatter("%(asctime)s %(name)s %(levelname)s: %(message)s")
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if len(snakemake.log) > 0:
        handlers.append(logging.FileHandler(snakemake.log[0], mode="w"))
    for h in handlers:
        h.setFormatter(fmt)
        log.addHandler(h)
    torch.set_num_threads(max(1, int(snakemake.threads)))
    try:
        main(snakemake, log)
    except Exception as exc:
        log.error("%s: %s", type(exc).__name__, exc)
        raise
