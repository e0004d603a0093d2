"""The encoder: frames streamed to ffmpeg (libx264), which encodes in its own process."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

#: ``veryfast`` keeps the encoder from competing with software GL for the CPUs.
X264_PARAMS = ("-preset", "veryfast", "-crf", "23", "-movflags", "+faststart")


@contextlib.contextmanager
def h264_writer(path: str | Path, width: int, height: int, fps: float) -> Iterator:
    """A generator taking ``(height, width, 3)`` uint8 frames (``.send(frame)``) into an H.264 mp4.

    Leaving the block waits for ffmpeg to finish the file.
    """
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(
        str(path),
        (width, height),
        fps=float(fps),
        codec="libx264",
        quality=None,
        macro_block_size=2,
        ffmpeg_log_level="error",
        output_params=list(X264_PARAMS),
    )
    writer.send(None)
    try:
        yield writer
    finally:
        writer.close()  # waits for ffmpeg to finish the file


def send(writer, frame: np.ndarray) -> None:
    """One frame to the encoder (contiguous, as ffmpeg's pipe wants)."""
    writer.send(np.ascontiguousarray(frame))
