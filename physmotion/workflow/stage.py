"""Glue shared by the stage scripts in ``scripts/``: logging, threads, error reporting."""

from __future__ import annotations

import contextlib
import io
import logging
import sys
from collections.abc import Callable, Iterator
from typing import Any, TextIO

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


class _LineWriter(io.TextIOBase):
    """A text stream that writes every carriage-return refresh of a progress bar as its own
    line to ``stream`` (a terminal redraws the line; a log file gets them one under another)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        for part in text.replace("\r", "\n").split("\n"):
            if part.strip():
                self.stream.write(part.rstrip() + "\n")
        return len(text)

    def flush(self) -> None:
        self.stream.flush()


@contextlib.contextmanager
def stderr_to_log_file(log: logging.Logger) -> Iterator[None]:
    """Send what the block writes to ``sys.stderr`` (tqdm's progress bars) to the log file of
    ``log`` (as :func:`run_stage` set it up), one line per refresh, instead of the terminal,
    where the bars of parallel jobs would interleave; the logger's own lines still go to both.
    Without a log file, a no-op."""
    files = [h for h in log.handlers if isinstance(h, logging.FileHandler)]
    if not files:
        yield
        return
    writer = _LineWriter(files[0].stream)  # the handler's own file object: one file position
    try:
        with contextlib.redirect_stderr(writer):
            yield
    finally:
        writer.flush()
