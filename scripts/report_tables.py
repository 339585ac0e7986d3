"""report_tables: tables/estimation.md -> tables/estimation.html (the report's table page)."""

import logging
from pathlib import Path
from typing import Any

from physmotion.io.atomic import atomic_text
from physmotion.io.tables import markdown_tables_html
from physmotion.workflow.stage import run_stage


def main(snakemake: Any, log: logging.Logger) -> None:
    opts = snakemake.params.options
    text = Path(snakemake.input[0]).read_text()
    with atomic_text(snakemake.output[0]) as f:
        f.write(markdown_tables_html(text, f"physmotion tables: dataset {opts['dataset']}"))
    log.info("%s -> %s", snakemake.input[0], snakemake.output[0])


run_stage(snakemake, main)
