"""Offscreen video of a recorded run: replay the recorded states, never simulate.

A run folder holds what the loop produced (``timeseries.npz``) and the resolved
scenario it came from (``scenario.toml``). Rendering rebuilds the *same* MuJoCo
model with :func:`auvform_mj.sim.plant.build_spec`, writes the recorded pose
``eta`` (linearly interpolated to each frame time) into ``qpos`` and calls
``mj_forward``; no ``mj_step`` runs, so the video cannot change the dynamics.

What a frame shows (extra geoms in the ``mjvScene`` and composited text; the
model's physics is untouched):

- the hulls in one colour per vehicle (the hull material, recoloured; the
  palette is :data:`auvform_mj.outputs.style.VEHICLE_COLOURS`, shared with the
  figures and Rerun);
- the leader marked by a gold beacon on a mast, and a label beside every hull,
  placed clear of all hulls with a leader line back to its own;
- each vehicle's desired pose ``eta_d`` as a translucent ghost hull, fading
  out as the vehicle reaches it;
- trails (the last :attr:`RenderOptions.trail_s` seconds of the path);
- formation edges, leader to follower coloured by the follower's
  formation-shape error (:func:`.decorations.shape_errors`: green on its
  place around the leader's actual position, red far off), follower to
  follower grey;
- the sea floor (:func:`auvform_mj.outputs.style.seafloor_z`, 4 m below in
  ``models/scene.xml``) with a 1 m grid, water fog, and in oblique views a
  shadow and a plumb line under each hull as depth cues; in the top views a
  heading arrow ahead of each hull and a scale bar;
- an overlay: scenario, time, the formation-shape error (the number the
  edges' colours show) and the tracking error against the moving reference,
  hull clearance, the active faults by vehicle with units (switching at the
  step the loop applies them) and a legend of colours, the leader's beacon
  included.

Cameras (:data:`CAMERAS`): ``top`` looks straight down (x to the right, y up,
as in Fig. 2) and zooms to keep every vehicle and its ghost in frame, clear of
the overlay; ``top_fixed`` looks straight down from one place framing the whole
rendered range, so the motion shows against a still floor; ``chase`` looks
obliquely along the formation's direction of travel from behind and above.
Any camera named in the model (``overview`` in ``models/scene.xml``) works too.

Modules: :mod:`.gl` (the OpenGL context), :mod:`.camera` (camera paths),
:mod:`.decorations` (scene geoms), :mod:`.overlay` (text and marks),
:mod:`.encoder` (ffmpeg), :mod:`.options` (what to render), :mod:`.replay`
(the frame loop and the writers).

Speed: software GL (llvmpipe) on two cores. No shadows, reflections or
multisampling (``models/scene.xml``); an untextured floor of few quads with
grid lines; pixel-wide lines rather than capsules for trails and edges (a
capsule costs ~100x a line); text that rarely changes drawn once and
composited with NumPy; frames stream to ffmpeg, which encodes in its own
process. See ``renders/README.md`` for measured frame rates.
"""

from auvform_mj.outputs.render.decorations import edge_rgba
from auvform_mj.outputs.render.gl import GL_PACKAGES, OSMESA_PACKAGE, GLUnavailable, open_gl
from auvform_mj.outputs.render.options import (
    CAMERAS,
    TOP_VIEWS,
    VIDEO,
    RenderError,
    RenderOptions,
    check_options,
    default_video_path,
    frame_times,
    video_name,
)
from auvform_mj.outputs.render.overlay import FaultText, active_faults
from auvform_mj.outputs.render.replay import RenderResult, Replay, ReplayState, render_still, render_video

__all__ = [
    "CAMERAS",
    "GL_PACKAGES",
    "OSMESA_PACKAGE",
    "TOP_VIEWS",
    "VIDEO",
    "FaultText",
    "GLUnavailable",
    "RenderError",
    "RenderOptions",
    "RenderResult",
    "Replay",
    "ReplayState",
    "active_faults",
    "check_options",
    "default_video_path",
    "edge_rgba",
    "frame_times",
    "open_gl",
    "render_still",
    "render_video",
    "video_name",
]
