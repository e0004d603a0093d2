"""The encoder: frames streamed to ffmpeg (libx264), which encodes in its own process.

A writer thread feeds ffmpeg's pipe, so the renderer draws the next frame
while the last one is written (the GL calls stay on the thread that owns the
context; the pipe write releases the GIL). Frames travel in a small pool of
preallocated buffers, bottom row first as OpenGL reads them: ffmpeg flips
them (``vflip``, a change of stride, not a copy), so no frame is copied in
Python.
"""

from __future__ import annotations

import os
import queue
import subprocess
import tempfile
import threading
from fractions import Fraction
from pathlib import Path

import numpy as np

#: ``superfast`` at CRF 27: on 150 frames of paper case 1 (1280x720, top view) it
#: needs 7.3 ms of CPU a frame where ``veryfast`` at CRF 23 (the earlier setting)
#: needed 11.2 (the encoder shares the two cores with software GL), for a PSNR of
#: 46.3 dB against 45.5 and files 1.34 times the size. ``-tune zerolatency`` (no
#: B-frames, no lookahead, sliced threads) takes another 16 % off (5.9 against
#: 7.0 ms on another 150 frames) at the same size and PSNR (47.07 against 47.14 dB);
#: renders/README.md has the tables.
X264_PARAMS: tuple[str, ...] = ("-preset", "superfast", "-tune", "zerolatency", "-crf", "27", "-movflags", "+faststart")
#: Buffers in flight: one being drawn, one queued, one in the pipe.
POOL = 3


class EncoderError(OSError):
    """ffmpeg failed (or exited early); the message has its exit status and first lines of output."""


class H264Writer:
    """An H.264 mp4 written by an ffmpeg child process fed from a thread.

    Use :meth:`buffer` to get a free ``(height, width, 3)`` uint8 frame buffer
    (bottom row first), fill it, and hand it over with :meth:`submit`.
    :meth:`close` waits for ffmpeg to finish the file and raises
    :class:`EncoderError` if it failed; leaving a ``with`` block on an
    exception stops ffmpeg instead.

    Args:
        path: the mp4 file; width, height: frame size, px; fps: frames per second.
    """

    def __init__(self, path: str | Path, width: int, height: int, fps: float):
        import imageio_ffmpeg

        self.shape = (height, width, 3)
        rate = Fraction(float(fps)).limit_denominator()
        cmd = [
            imageio_ffmpeg.get_ffmpeg_exe(),
            "-y",
            "-v",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
            f"{width}x{height}",
            "-r",
            str(rate),
            "-i",
            "-",
            "-an",
            "-vf",
            "vflip",
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
            *X264_PARAMS,
            str(path),
        ]
        self._log = tempfile.TemporaryFile()  # ffmpeg's messages, for the error (a file never fills up)
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._log)
        self._free: queue.Queue = queue.Queue()
        for _ in range(POOL):
            self._free.put(np.empty(self.shape, dtype=np.uint8))
        self._full: queue.Queue = queue.Queue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._pump, name="ffmpeg-writer", daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        stdin = self._proc.stdin
        assert stdin is not None
        while True:
            buf = self._full.get()
            if buf is None:
                break
            try:
                if self._error is None:
                    stdin.write(memoryview(buf).cast("B"))
            except BaseException as exc:  # a broken pipe: ffmpeg died; say why in close()
                self._error = exc
            self._free.put(buf)

    def _check(self) -> None:
        if self._error is not None:
            self._finish()
            raise self._failure()

    def buffer(self) -> np.ndarray:
        """A free frame buffer ``(height, width, 3)`` uint8, bottom row first (waits for one)."""
        self._check()
        return self._free.get()

    def submit(self, buf: np.ndarray) -> None:
        """Queue a filled buffer from :meth:`buffer` for the encoder."""
        self._full.put(buf)

    def _finish(self) -> int:
        """Stop the writer thread, close the pipe and wait for ffmpeg; its exit status."""
        if self._thread.is_alive():
            self._full.put(None)
            self._thread.join()
        stdin = self._proc.stdin
        if stdin is not None and not stdin.closed:
            try:
                stdin.close()
            except BrokenPipeError as exc:  # the last bytes did not reach ffmpeg
                self._error = self._error or exc
        return self._proc.wait()

    def _failure(self) -> EncoderError:
        self._log.seek(0)
        lines = self._log.read().decode(errors="replace").strip().splitlines()
        said = "; ".join(lines[:2]) if lines else "no message"  # the cause comes first
        return EncoderError(f"ffmpeg (libx264) failed with exit status {self._proc.returncode}: {said}")

    def close(self) -> None:
        """Wait for every frame to be encoded and the file finished; raises :class:`EncoderError` on failure."""
        try:
            rc = self._finish()
            if rc != 0 or self._error is not None:
                raise self._failure()
        finally:
            self._log.close()

    def abort(self) -> None:
        """Stop ffmpeg without finishing the file (after an error in the renderer)."""
        self._error = self._error or RuntimeError("aborted")
        if self._proc.poll() is None:
            self._proc.kill()
        self._finish()
        self._log.close()

    def __enter__(self) -> H264Writer:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def concat(parts: list[Path], path: str | Path) -> None:
    """Join mp4 files of the same encoding into ``path`` without re-encoding (ffmpeg's concat demuxer).

    Raises :class:`EncoderError` with ffmpeg's first lines if it fails.
    """
    import imageio_ffmpeg

    with tempfile.NamedTemporaryFile("w", suffix=".txt", dir=Path(parts[0]).parent, delete=False) as listing:
        for part in parts:
            listing.write(f"file '{Path(part).resolve()}'\n")
    try:
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-y", "-v", "error", "-f", "concat", "-safe", "0"]
        cmd += ["-i", listing.name, "-c", "copy", "-movflags", "+faststart", "-f", "mp4", str(path)]
        done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    finally:
        os.unlink(listing.name)
    if done.returncode != 0:
        lines = done.stderr.decode(errors="replace").strip().splitlines()
        said = "; ".join(lines[:2]) if lines else "no message"
        raise EncoderError(f"ffmpeg (concat) failed with exit status {done.returncode}: {said}")
