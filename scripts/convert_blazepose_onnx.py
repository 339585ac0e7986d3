"""convert_blazepose_onnx: MediaPipe's bundled BlazePose models as ONNX (keypoints backend onnx).

Converts ``pose_detection.tflite`` and ``pose_landmark_full.tflite`` from the installed
mediapipe wheel with our own converter (:mod:`physmotion.keypoints.detectors.tflite_to_onnx`:
float16 and sparse weights folded into float32 initializers, ops translated one by one), checks each
with ``onnx.checker`` and writes ``pose_detection.onnx`` and ``pose_landmark_full.onnx`` into
``--out-dir`` atomically. Example::

    python scripts/convert_blazepose_onnx.py --out-dir results/models

See docs/pose-models.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from physmotion.errors import InputError
from physmotion.keypoints.detectors.tflite_to_onnx import convert_blazepose


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--out-dir", required=True, type=Path, help="folder for the two .onnx files"
    )
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    start = time.perf_counter()
    try:
        written = convert_blazepose(args.out_dir)
    except InputError as exc:
        print(f"convert_blazepose_onnx: error: {exc}", file=sys.stderr)
        return 2
    for path in written.values():
        print(f"convert_blazepose_onnx: -> {path}", file=sys.stderr)
    print(
        f"convert_blazepose_onnx: {len(written)} models in {time.perf_counter() - start:.1f} s",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
