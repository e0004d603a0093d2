"""Benchmark: offscreen video frames per second, end to end, against the GL floor measured in the same run.

For each frame size, in one process (these machines are noisy: compare the
ratios, which are taken seconds apart, and read the load average beside each
number):

1. ``render_video`` of the run, end to end (frames drawn, overlays composited,
   encoded by ffmpeg, the mp4 finished): frames per second of the frame loop,
   the file size, and ffmpeg's CPU time per frame (its rusage);
2. the floor: the same frames' scenes rendered and read back (``mjr_render`` +
   ``mjr_readPixels``, nothing else), as frames per second; the ratio
   video fps / floor fps says how close the whole pipeline comes to it;
3. a stage breakdown, one frame at a time, no encoder: ``prepare`` (state,
   ``mj_forward``, ``mjv_updateScene``, decorations), ``draw`` (``mjr_render`` and
   the per-frame text, as issued), ``read`` (``mjr_readPixels``, which waits for
   software GL to finish the frame), ``overlay`` (sprites, scale bar, hull labels).

The run is paper case 1, simulated for ``--seconds`` (30 frames a second, from
t = 0) unless ``--run`` names a run folder.

Usage: ``python bench/render.py [--seconds 10|100] [--sizes 1280x720,640x480] [--camera top] [--run FOLDER]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from auvform_mj.config import scenario
from auvform_mj.outputs import runfolder
from auvform_mj.outputs.render import RenderOptions, Replay, encoder, frame_times, render_video
from auvform_mj.outputs.render.replay import SPLIT_FRAMES
from auvform_mj.sim import metrics
from auvform_mj.sim.simulate import simulate


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f}"


def make_run(seconds: float, folder: Path) -> Path:
    scn = scenario.load("paper_case1", {"scenario.duration": seconds})
    run = simulate(scn)
    arrays = run.arrays()
    return runfolder.write_run(folder / "paper_case1", scn, arrays, metrics.compute(arrays, scn, run.bounds))


def end_to_end(run: Path, opts: RenderOptions, out: Path, parts: int) -> tuple[float, float, float]:
    """Frames per second of ``render_video``, the file size in MB and the CPU ms a frame of its child
    processes (ffmpeg alone when ``parts`` is 1; with 2, also the second half's renderer)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    res = render_video(run, opts, out=out, parts=parts)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return res.fps, out.stat().st_size / 1e6, 1e3 * cpu / res.frames


def stages(run: Path, opts: RenderOptions) -> tuple[float, dict[str, float]]:
    """The floor in frames per second, and the mean ms a frame of each stage."""
    with Replay(run, opts) as rp:
        mj = rp.mj
        times = [float(t) for t in frame_times(opts, rp.t_end)]
        buf = np.empty((opts.height, opts.width, 3), dtype=np.uint8)
        rp.make_current()
        floor = 0.0
        for t in times:  # the floor: the scene of each frame, rendered and read back
            rp._prepare(t)
            t0 = time.perf_counter()
            mj.mjr_render(rp.viewport, rp.scene, rp.con)
            mj.mjr_readPixels(buf, None, rp.viewport, rp.con)
            floor += time.perf_counter() - t0
        acc = dict.fromkeys(("prepare", "draw", "read", "overlay"), 0.0)
        for t in times:
            t0 = time.perf_counter()
            state = rp._prepare(t)
            t1 = time.perf_counter()
            rp._draw(state)
            t2 = time.perf_counter()
            img = rp._read(buf)
            t3 = time.perf_counter()
            rp._composite(img, state)
            t4 = time.perf_counter()
            for k, dt in zip(acc, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                acc[k] += dt
    n = len(times)
    return n / floor, {k: 1e3 * v / n for k, v in acc.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of paper case 1 to render (100: all of it)")
    ap.add_argument("--sizes", default="1280x720,640x480", help="comma-separated WIDTHxHEIGHT")
    ap.add_argument("--camera", default="top")
    ap.add_argument("--run", type=Path, help="a run folder to render instead of simulating paper case 1")
    ap.add_argument("--preset", help="x264 preset instead of the shipped one (e.g. veryfast)")
    ap.add_argument("--crf", help="x264 CRF instead of the shipped one")
    ap.add_argument(
        "--parts",
        type=int,
        choices=(1, 2),
        help="processes drawing the video (default: render_video's choice, 2 from SPLIT_FRAMES frames; "
        "--preset and --crf force 1, since a second process reads the shipped settings)",
    )
    args = ap.parse_args()
    params = list(encoder.X264_PARAMS)
    for flag, value in (("-preset", args.preset), ("-crf", args.crf)):
        if value:
            params[params.index(flag) + 1] = value
    encoder.X264_PARAMS = tuple(params)
    print(f"x264: {' '.join(encoder.X264_PARAMS)}; LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', 'unset')}")
    with tempfile.TemporaryDirectory(prefix="bench_render_") as tmp:
        run = args.run or make_run(args.seconds, Path(tmp))
        for size in args.sizes.split(","):
            w, h = (int(x) for x in size.lower().split("x"))
            opts = RenderOptions(width=w, height=h, camera=args.camera, end=args.seconds)
            frames = round(args.seconds * opts.fps)
            parts = 1 if (args.preset or args.crf) else args.parts or (2 if frames >= SPLIT_FRAMES else 1)
            fps, mb, child_ms = end_to_end(run, opts, Path(tmp) / f"video_{w}x{h}.mp4", parts)
            at = load()
            floor, ms = stages(run, opts)
            who = "ffmpeg" if parts == 1 else "the second half and both ffmpegs"
            print(
                f"{w}x{h} {args.camera}, {frames} frames, {parts} process(es): video {fps:.1f} frames/s ({at}), "
                f"{mb:.2f} MB, {who} {child_ms:.1f} ms CPU/frame; floor (one process, render + readback) "
                f"{floor:.1f} frames/s ({load()}); video/floor {fps / floor:.2f}"
            )
            print("  stages, ms/frame: " + ", ".join(f"{k} {v:.2f}" for k, v in ms.items()))


if __name__ == "__main__":
    main()
