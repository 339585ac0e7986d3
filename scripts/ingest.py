"""ingest: one motion-capture file -> one chunk of canonical-skeleton motion (ingest.h5)."""

from physmotion.datasets.ingest import write_ingest_chunk
from physmotion.io.artifacts import METADATA_KEYS
from physmotion.workflow.stage import run_stage


def main(snakemake, log):
    opts = snakemake.params.options
    attrs = write_ingest_chunk(
        snakemake.output[0],
        snakemake.input.motion,
        skeleton_options=opts["skeleton_options"],
        ingest_config=opts["ingest"],
        fps=float(opts["fps"]),
        ground_offset_m=float(opts["ground_offset_m"]),
        chunk_start=int(opts["chunk_start"]),
        chunk_stop=int(opts["chunk_stop"]),
        min_frames=int(opts["min_frames"]),
        metadata={k: opts[k] for k in METADATA_KEYS},
        forces_path=getattr(snakemake.input, "forces", None) or None,
    )
    log.info(
        "%s: frames %d-%d of %d at %g fps (source %g fps, skeleton %s); retargeting error "
        "%.1f mm mean (worst joint %s); ground shift %+.3f m",
        snakemake.input.motion,
        attrs["chunk_start"],
        attrs["chunk_stop"],
        attrs["sequence_frames"],
        float(opts["fps"]),
        attrs["source_fps"],
        attrs["source_skeleton"],
        attrs["retarget_error_mm"],
        attrs["retarget_worst_joint"],
        attrs["ground_shift_m"],
    )


run_stage(snakemake, main)
