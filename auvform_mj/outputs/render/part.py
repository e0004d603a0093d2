"""The second half of a split render (:func:`~auvform_mj.outputs.render.replay.render_video`), in its own process.

``python -m auvform_mj.outputs.render.part RUN OPTIONS_JSON FIRST COUNT OUT`` draws
frames ``FIRST .. COUNT - 1`` of the render that ``OPTIONS_JSON`` (a
:class:`~auvform_mj.outputs.render.RenderOptions` as a JSON object) describes
into the mp4 ``OUT``, printing the number of frames done after each. A fresh
interpreter, so that a caller's script is never imported again (as
``multiprocessing``'s spawn would). A render or encoder error is one line
``<Class>: <message>`` on stderr and exit status :data:`USER_ERROR`; anything
else keeps its traceback.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

#: Exit status of a render or encoder error (a bug exits 1 with its traceback).
USER_ERROR = 2


def main(argv: list[str]) -> int:
    from auvform_mj.outputs.render import encoder, gl
    from auvform_mj.outputs.render.options import RenderError, RenderOptions, frame_times
    from auvform_mj.outputs.render.replay import Replay, _render_frames
    from auvform_mj.outputs.runfolder import RunFolderError

    folder, options_json, first, count, out = argv
    options = RenderOptions(**json.loads(options_json))

    def said(k: int) -> None:
        print(k, flush=True)

    try:
        with Replay(Path(folder), options) as rp:
            times = [float(t) for t in frame_times(options, rp.t_end)]
            if len(times) != int(count):  # the parent's list, recomputed: the same function of the same run
                raise RenderError(f"the render has {len(times)} frames here, {count} in the parent")
            _render_frames(rp, options, times[int(first) :], out, said)
    except (RenderError, RunFolderError, encoder.EncoderError, gl.GLUnavailable, FileNotFoundError) as exc:
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return USER_ERROR
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
