"""keypoints: ingest.h5 -> keypoints.h5 (backend ``simulated``; ``trajectory``: a TRC's own 3D
points), or a video -> keypoints.h5 (backends ``blazepose``, ``onnx``; paper section 3.1), or
a detections file -> keypoints.h5 (backend ``precomputed``).

``snakemake.params.options``: the ``keypoints`` config section, ``fps`` and the chunk's
metadata (dataset, subject, sequence, action, split, chunk); for video chunks also ``format``
(``video``), the dataset's ``backend``/``calibration``/``focal_px`` (``dataset_config``), the
sheet's ``camera`` and the chunk's ``chunk_start``/``chunk_stop`` (frames at ``fps``), as
``workflow/rules/keypoints.smk`` passes them.
"""

from physmotion.io.artifacts import METADATA_KEYS
from physmotion.workflow.stage import run_stage


def main(snakemake, log):
    opts = snakemake.params.options
    metadata = {k: opts[k] for k in METADATA_KEYS if k in opts}
    if opts.get("backend") == "precomputed":  # a detections file (docs/detections.md)
        from physmotion.keypoints.precomputed import make_precomputed_keypoints_artifact

        make_precomputed_keypoints_artifact(
            snakemake.input.detections,
            snakemake.output[0],
            float(opts["fps"]),
            ingest_path=snakemake.input.get("ingest") or None,  # with ground truth
            video_path=snakemake.input.get("video") or None,  # else the video
            start=int(opts["chunk_start"]),
            stop=int(opts["chunk_stop"]),
            metadata=metadata,
            log=log,
            repair_flips=bool(opts.get("repair_flips", True)),
        )
        return
    if opts.get("format") == "video":
        from physmotion.keypoints.video import make_video_keypoints_artifact

        make_video_keypoints_artifact(
            snakemake.input.video,
            snakemake.output[0],
            opts.get("keypoints") or {},
            opts["dataset_config"],
            opts.get("camera") or "",
            fps=float(opts["fps"]),
            start=int(opts["chunk_start"]),
            stop=int(opts["chunk_stop"]),
            metadata=metadata,
            log=log,
        )
        return
    if opts.get("backend") == "trajectory":
        from physmotion.keypoints.trajectory import make_trajectory_keypoints_artifact

        make_trajectory_keypoints_artifact(
            snakemake.input.ingest,
            snakemake.output[0],
            opts.get("keypoints") or {},
            fps=opts.get("fps"),
            metadata=metadata,
            log=log,
        )
        return
    from physmotion.keypoints.simulated_stage import make_keypoints_artifact

    make_keypoints_artifact(
        snakemake.input[0],  # ingest.h5
        snakemake.output[0],
        opts.get("keypoints") or {},
        fps=opts.get("fps"),
        metadata=metadata,
        log=log,
    )


run_stage(snakemake, main)
