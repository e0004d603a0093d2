"""``auvform view``: find or build a run's recording, open it, or screenshot it headless.

Every viewer started here listens on 127.0.0.1 only. A headless screenshot
needs a Vulkan driver (a GPU's, or Mesa's lavapipe, Debian
``mesa-vulkan-drivers``); without one the viewer panics, so its absence is
checked first and reported in one line.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

from auvform_mj.outputs import runfolder
from auvform_mj.outputs.rerun.live import (
    BIND,
    _check_display,
    _ensure_viewer_on_path,
    viewer_command,
    wait_listening,
)
from auvform_mj.outputs.rerun.senders import RRD, build_recording

VULKAN_PACKAGE = "mesa-vulkan-drivers"


class ScreenshotError(RuntimeError):
    """No headless screenshot could be taken; ``str()`` is one line for users."""


def resolve_recording(target: Path, rebuild: bool = False) -> Path:
    """The ``.rrd`` of ``target`` (a run folder or an ``.rrd`` file).

    In a run folder, ``run.rrd`` is (re)built from ``timeseries.npz`` when it
    is missing, older than ``timeseries.npz`` (a later run without
    ``--rerun save`` overwrote the arrays) or ``rebuild`` is set.

    Raises:
        FileNotFoundError: nothing to open or build.
        ValueError: the run folder breaks its contract (``runfolder.RunFolderError``, one line
            naming the file: truncated, tampered, non-finite, of different runs).
    """
    target = Path(target)
    if target.is_dir():
        rrd, npz = target / RRD, target / runfolder.TIMESERIES
        if not npz.is_file():
            if rrd.is_file() and not rebuild:
                return rrd
            raise FileNotFoundError(f"{target}: no {runfolder.TIMESERIES} to build {RRD} from")
        if rebuild or not rrd.is_file() or rrd.stat().st_mtime < npz.stat().st_mtime:
            return build_recording(target)
        return rrd
    if target.is_file() and target.suffix == ".rrd":
        return target
    raise FileNotFoundError(f"{target}: not a run folder or an .rrd file")


def open_viewer(rrd: Path) -> subprocess.Popen:
    """Start the Rerun viewer on ``rrd``, detached, with this interpreter's ``rerun``, on 127.0.0.1.

    Raises:
        ViewerError: no display to show it on.
    """
    _check_display("auvform view", "open the .rrd where there is a display, or use --no-spawn or --screenshot PNG")
    return subprocess.Popen(viewer_command(str(rrd)), start_new_session=True, stdin=subprocess.DEVNULL)


def vulkan_icd_dirs() -> list[Path]:
    """Where the Vulkan loader looks for driver manifests (ICD ``*.json``) on Linux."""
    home = Path.home()
    config = [os.environ.get("XDG_CONFIG_HOME") or str(home / ".config")]
    config += (os.environ.get("XDG_CONFIG_DIRS") or "/etc/xdg").split(os.pathsep)
    data = [os.environ.get("XDG_DATA_HOME") or str(home / ".local/share")]
    data += (os.environ.get("XDG_DATA_DIRS") or "/usr/local/share:/usr/share").split(os.pathsep)
    dirs = [Path(d) / "vulkan" / "icd.d" for d in [*config, "/etc", *data] if d]
    return list(dict.fromkeys(dirs))


def vulkan_drivers() -> list[Path]:
    """The Vulkan driver manifests the loader would find (``VK_DRIVER_FILES`` /
    ``VK_ICD_FILENAMES`` replace the search, ``VK_ADD_DRIVER_FILES`` adds to it)."""

    def files(var: str) -> list[Path]:
        return [Path(p) for p in os.environ.get(var, "").split(os.pathsep) if p]

    explicit = files("VK_DRIVER_FILES") or files("VK_ICD_FILENAMES")
    if explicit:
        return [p for p in explicit if p.is_file()]
    found = [p for d in vulkan_icd_dirs() if d.is_dir() for p in sorted(d.glob("*.json"))]
    return found + [p for p in files("VK_ADD_DRIVER_FILES") if p.is_file()]


def check_screenshot_support() -> None:
    """Refuse a headless screenshot where the viewer would panic for want of a graphics adapter.

    On Linux the viewer renders through Vulkan: a GPU driver or Mesa's lavapipe
    must be installed. ``WGPU_BACKEND`` set by the user skips the check (they
    chose the backend). Other systems have Metal or DirectX.

    Raises:
        ScreenshotError: no Vulkan driver, in one line.
    """
    if not sys.platform.startswith("linux") or os.environ.get("WGPU_BACKEND"):
        return
    if not vulkan_drivers():
        raise ScreenshotError(
            "view --screenshot: no Vulkan driver found (no ICD manifest in /usr/share/vulkan/icd.d or the other "
            f"loader paths); install a GPU driver or Mesa's lavapipe (apt-get install {VULKAN_PACKAGE})"
        )


def _write(data: bytes, f: Any) -> None:
    f.write(data)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((BIND, 0))
        return int(s.getsockname()[1])


def _first_error(log: Path) -> str:
    """The line of a viewer's log that says why it stopped (a panic), or its last line."""
    lines = [x.strip() for x in log.read_text(errors="replace").splitlines() if x.strip()]
    for x in lines:
        if "panicked" in x or "Error" in x or "error:" in x:
            return x[:200]
    return lines[-1][:200] if lines else "no output"


def screenshot(rrd: Path, png: Path, max_size: int = 1600, settle_s: float = 5.0) -> Path:
    """Render the layout of ``rrd`` in a headless viewer and save a PNG.

    The viewer is started here, on a free port of 127.0.0.1, with its output
    kept in a log rather than the terminal; it is stopped at the end.

    Args:
        rrd: the recording, shown in its default layout.
        png: output file; the image is scaled so its longer side is ``max_size`` px.
        settle_s: time given to the viewer to load and paint, s.

    Raises:
        ScreenshotError: no Vulkan driver (checked first), or the viewer failed;
            one line each.
    """
    check_screenshot_support()
    from rerun.experimental import ViewerClient

    _ensure_viewer_on_path()
    png = Path(png)
    port = _free_port()
    env = dict(os.environ, RERUN_APP_ONLY="true")
    with tempfile.TemporaryDirectory(prefix="auvform_viewer_") as tmp:
        log = Path(tmp) / "viewer.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(
                viewer_command("--headless", "--port", str(port), "--hide-welcome-screen"),
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
            )
        try:
            if not wait_listening(proc, port):
                raise ScreenshotError(f"headless Rerun viewer did not start: {_first_error(log)}")
            try:
                viewer = ViewerClient(f"rerun+http://{BIND}:{port}/proxy")
                viewer.open(str(Path(rrd).resolve()))
                time.sleep(settle_s)  # let the viewer load the chunks and paint
                data = viewer.take_screenshot(max_size=max_size)
            except (RuntimeError, TimeoutError, ConnectionError) as exc:
                why = _first_error(log) if proc.poll() is not None else str(exc).splitlines()[0]
                raise ScreenshotError(f"headless screenshot failed: {why}") from None
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    png.parent.mkdir(parents=True, exist_ok=True)
    runfolder.atomic_write(png, partial(_write, data), binary=True)
    return png
