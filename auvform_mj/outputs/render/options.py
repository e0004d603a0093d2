"""What to render, checked before anything is simulated or drawn, and where it goes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The video ``auvform run --video`` writes into its run folder.
VIDEO = "video.mp4"
#: The built-in cameras: ``top`` follows the formation from above, ``top_fixed``
#: looks down on the whole rendered range from one place, ``chase`` follows obliquely.
CAMERAS = ("top", "top_fixed", "chase")
#: The cameras that look straight down (x right, y up, as in Fig. 2).
TOP_VIEWS = ("top", "top_fixed")


class RenderError(ValueError):
    """Bad render options (time range, size, camera): one line for the user."""


@dataclass(frozen=True)
class RenderOptions:
    """What to render.

    Attributes:
        fps: frames per second of the video.
        width, height: frame size in pixels (even numbers: H.264 with 4:2:0 chroma).
        camera: one of :data:`CAMERAS` or the name of a camera in the model.
        start, end: time range, s (``end=None``: the last recorded sample).
            Frames sit at ``start + k / fps`` for ``k = 0 .. round((end - start) fps) - 1``.
        trail_s: trail length, s.
    """

    fps: float = 30.0
    width: int = 1280
    height: int = 720
    camera: str = "top"
    start: float = 0.0
    end: float | None = None
    trail_s: float = 30.0


def check_size(w: int, h: int) -> None:
    """Raises :class:`RenderError` unless ``w x h`` are even pixel counts in 16..8192."""
    if not (isinstance(w, int) and isinstance(h, int) and 16 <= w <= 8192 and 16 <= h <= 8192) or w % 2 or h % 2:
        raise RenderError(f"size {w}x{h}: width and height must be even numbers of pixels, 16 to 8192")


def check_options(options: RenderOptions, duration: float | None = None) -> None:
    """Reject bad options before anything is simulated or rendered.

    Args:
        options: the render options.
        duration: the run's length, s, when known (checks ``start``/``end``).

    Raises:
        RenderError: the first problem, in one line.
    """
    check_size(options.width, options.height)
    if options.camera not in CAMERAS:
        from auvform_mj.config.resources import models_dir
        from auvform_mj.outputs.render.gl import mujoco

        spec = mujoco().MjSpec.from_file(str(models_dir() / "scene.xml"))
        names = [c.name for c in spec.cameras]
        if options.camera not in names:
            raise RenderError(f"camera {options.camera!r}: expected one of {', '.join([*CAMERAS, *names])}")
    frame_times(options, duration if duration is not None else max(options.start, options.end or 0.0) + 1.0)


def frame_times(options: RenderOptions, t_end: float) -> np.ndarray:
    """Frame times, s: ``start + k / fps`` for ``k = 0 .. round((end - start) fps) - 1``.

    Raises:
        RenderError: ``fps`` not positive, or the range empty or outside ``[0, t_end]``.
    """
    fps, start = options.fps, options.start
    end = t_end if options.end is None else options.end
    if not (math.isfinite(fps) and 0 < fps <= 1000):
        raise RenderError(f"--fps {fps:g}: expected a number of frames per second in (0, 1000]")
    if not (math.isfinite(start) and start >= 0):
        raise RenderError(f"--start {start:g}: expected a time >= 0 s")
    if not math.isfinite(end) or end > t_end + 1e-9:
        raise RenderError(f"--end {end:g}: the run ends at {t_end:g} s")
    n = round((end - start) * fps)
    if n < 1:
        raise RenderError(f"--start {start:g} / --end {end:g}: no frame in that range at {fps:g} fps")
    return start + np.arange(n) / fps


def video_name(options: RenderOptions, t_end: float) -> str:
    """The file ``auvform render`` writes by default, named after camera, size and range.

    ``video_chase_640x480_0-10s.mp4`` for the chase camera at 640x480 from 0 to
    10 s; ``t_end`` (the run's last sample, s) stands in for an open ``end``.
    A rendering of other options never takes the name of another's file, nor
    the run's own :data:`VIDEO`.
    """
    end = t_end if options.end is None else options.end
    return f"video_{options.camera}_{options.width}x{options.height}_{options.start:g}-{end:g}s.mp4"


def default_video_path(folder: Path, options: RenderOptions) -> Path:
    """``<folder>/`` :func:`video_name`, the run's end read from its ``timeseries.npz``.

    Raises:
        FileNotFoundError: not a run folder.
        RunFolderError: the folder breaks its contract, or recorded too little for a video
            (:func:`~auvform_mj.outputs.runfolder.read_run`).
    """
    from auvform_mj.outputs import runfolder

    folder = Path(folder)
    if options.end is not None:
        return folder / video_name(options, options.end)
    t_end = float(runfolder.read_run(folder, min_samples=2, need="a video").t[-1])
    return folder / video_name(options, t_end)
