"""H.264 MP4 encoding of rendered frames, and the report's page that plays an MP4.

Frames are piped as raw RGB into the ffmpeg binary that the ``imageio-ffmpeg`` package ships,
encoding **H.264** (libx264, ``yuv420p``, ``+faststart``), which browsers play; OpenCV's
wheels only write MPEG-4 part 2 (``mp4v``), which they do not. Snakemake's report shows MP4
files only as downloads, so ``player_html`` wraps the video into a small HTML page (the MP4
embedded as a data URI) that the report shows inline (docs/report.md "Renders").
"""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from physmotion.io.atomic import atomic_path


def ffmpeg_exe() -> str:
    """The ffmpeg binary of the ``imageio-ffmpeg`` package (with libx264)."""
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def encode_mp4(
    frames: Iterator[np.ndarray],
    path: str | os.PathLike,
    fps: float,
    size: tuple[int, int],
    crf: int = 23,
    threads: int = 1,
) -> Path:
    """Encode (H, W, 3) uint8 RGB frames to an H.264 MP4 at ``path``, atomically.

    libx264, ``yuv420p`` (what browsers decode), ``+faststart`` (the index first, so playback
    starts before the download ends); ``size`` = (width, height), both even.
    """
    import imageio_ffmpeg

    w, h = size
    if w % 2 or h % 2:
        raise ValueError(f"H.264 with yuv420p needs an even frame size, got {w} x {h}")
    with atomic_path(path, suffix=".tmp.mp4") as tmp:
        writer = imageio_ffmpeg.write_frames(
            str(tmp),
            (w, h),
            fps=float(fps),
            codec="libx264",
            pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p",
            quality=None,
            macro_block_size=2,
            ffmpeg_log_level="error",
            output_params=[
                "-crf",
                str(int(crf)),
                "-preset",
                "medium",
                "-threads",
                str(max(1, int(threads))),
                "-movflags",
                "+faststart",
            ],
        )
        writer.send(None)  # start ffmpeg
        try:
            for frame in frames:
                if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
                    raise ValueError(
                        f"frame {frame.shape} {frame.dtype}, expected ({h}, {w}, 3) uint8"
                    )
                writer.send(frame)
        finally:
            writer.close()
    return Path(path)


def player_html(mp4: str | os.PathLike, title: str = "") -> str:
    """A standalone HTML page that plays ``mp4`` (embedded as a data URI) in a ``<video>``."""
    data = base64.b64encode(Path(mp4).read_bytes()).decode("ascii")
    t = html.escape(title or Path(mp4).name)
    return (
        "<!DOCTYPE html>\n"
        f'<html><head><meta charset="utf-8"><title>{t}</title>'
        "<style>body{font-family:sans-serif;margin:1em}video{max-width:100%}</style></head>\n"
        f"<body><p>{t}</p>\n"
        '<video controls loop muted autoplay playsinline preload="auto" '
        f'src="data:video/mp4;base64,{data}"></video>\n'
        "</body></html>\n"
    )
