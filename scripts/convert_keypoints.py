"""Convert our own keypoints.h5 artifact into a detections file (docs/detections.md).

A command-line tool, not a workflow stage: the file it writes is what backend ``precomputed``
reads, so it doubles as a worked example of the schema and as a way to run the fits on
detections that another tool has edited.

    python scripts/convert_keypoints.py results/cmu/s16/16_35/c00/keypoints.h5 \\
        --format jsonl -o detections/16_35.jsonl
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from physmotion.errors import InputError
from physmotion.io.artifacts import ArtifactError
from physmotion.keypoints.detections_file import detections_from_artifact, write_detections

SUFFIX = {"h5": ".h5", "npz": ".npz", "jsonl": ".jsonl"}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("keypoints", type=Path, help="a keypoints.h5 artifact")
    parser.add_argument("--format", choices=sorted(SUFFIX), default="h5", help="default: h5")
    parser.add_argument(
        "-o", "--output", type=Path, help="the file to write (default: beside the input)"
    )
    parser.add_argument(
        "--first-frame",
        type=int,
        help="the sequence frame of the artifact's frame 0 (default: its chunk_start, else 0)",
    )
    parser.add_argument(
        "--frames", type=int, help="the sequence's frame count (default: first frame + frames)"
    )
    parser.add_argument("--no-3d", action="store_true", help="leave keypoints3d out (2D only)")
    parser.add_argument(
        "--no-extrinsics", action="store_true", help="leave the camera's R and t out (K only)"
    )
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = args.output or args.keypoints.with_name(
        args.keypoints.stem + ".detections" + SUFFIX[args.format]
    )
    try:
        fields = detections_from_artifact(args.keypoints, args.first_frame, args.frames)
        drop = {"keypoints3d"} if args.no_3d else set()
        drop |= {"R", "t"} if args.no_extrinsics else set()
        written = write_detections(
            out, {k: v for k, v in fields.items() if k not in drop}, args.format
        )
    except (InputError, ArtifactError) as exc:
        print(f"convert_keypoints: {exc}", file=sys.stderr)
        return 1
    print(f"{written}: {len(fields['keypoints2d'])} frames at {fields['fps']:g} fps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
