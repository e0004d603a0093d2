"""One look for every output: vehicle colours, the water, the sea floor and its depth.

Figures (:mod:`auvform_mj.outputs.plots`), the video (:mod:`auvform_mj.outputs.render`)
and Rerun recordings (:mod:`auvform_mj.outputs.rerun`) read their colours and
the sea-floor depth from here, so a vehicle has one colour everywhere and the
floor lies at one depth in every picture. Nothing here imports MuJoCo,
matplotlib or Rerun.

Colours are RGB(A) floats in ``[0, 1]`` unless a name ends in ``_RGB8``
(``uint8``, Rerun's convention).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: One colour per vehicle, by position in the scenario (matplotlib's tab10):
#: figures, video hulls and Rerun entities.
VEHICLE_COLOURS = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)

#: The leader's beacon (video) and marker (Rerun): gold, whatever the leader's hull colour.
LEADER_BEACON = (1.0, 0.84, 0.25, 1.0)
#: What old trail segments fade toward in the video (the water seen from above).
WATER = (0.3, 0.42, 0.45)
#: The sea floor: the mean of ``models/scene.xml``'s sand checker.
SAND = (0.53, 0.48, 0.36, 1.0)
#: Grid lines on the floor (a darker sand).
GRID = (0.42, 0.39, 0.29, 1.0)
#: Hull shadows on the floor in oblique views (the sand, darkened).
SHADOW = (0.3, 0.28, 0.21, 1.0)
#: Plumb lines from the hulls to the floor.
PLUMB = (0.75, 0.8, 0.8, 1.0)
#: The follower-follower formation edge (video legend and edge alike).
FOLLOWER_EDGE = (0.8, 0.8, 0.8, 1.0)
#: Reference lines and paths that are not a vehicle (leader reference, tolerances).
REFERENCE = (0.47, 0.47, 0.47)

#: Depth of the sea floor below the vehicles' plane z = 0, m, where the scene
#: has no floor plane to read it from. ``models/scene.xml`` puts its floor at
#: ``z = -4``; :func:`seafloor_z` reads that from the compiled model.
SEAFLOOR_DEPTH = 4.0

#: ``mjtGeom.mjGEOM_PLANE`` (MuJoCo's ABI since 1.0; ``tests/test_rerun.py`` checks it).
_GEOM_PLANE = 0


def vehicle_colour(i: int) -> str:
    """Hex colour of the ``i``-th vehicle (cycles after ten)."""
    return VEHICLE_COLOURS[i % len(VEHICLE_COLOURS)]


def vehicle_rgb(i: int) -> tuple[float, float, float]:
    """The ``i``-th vehicle colour as RGB in ``[0, 1]``."""
    h = vehicle_colour(i).lstrip("#")
    r, g, b = (int(h[k : k + 2], 16) / 255.0 for k in (0, 2, 4))
    return (r, g, b)


def vehicle_rgb8(i: int) -> np.ndarray:
    """The ``i``-th vehicle colour as ``(3,)`` uint8 (Rerun)."""
    return rgb8(vehicle_rgb(i))


def rgb8(colour) -> np.ndarray:
    """An RGB(A) float colour in ``[0, 1]`` as uint8 of the same length."""
    return np.round(np.clip(np.asarray(colour, dtype=float), 0.0, 1.0) * 255.0).astype(np.uint8)


def seafloor_z(model: Any) -> float:
    """Height of the sea floor, m: the first plane geom of the world body of a compiled ``MjModel``.

    Falls back to ``-SEAFLOOR_DEPTH`` for a scene without a floor plane. Reads the
    model's arrays only (``geom_type``, ``geom_bodyid``, ``geom_pos``), so the
    caller's model needs no MuJoCo import here.
    """
    floors = np.nonzero((np.asarray(model.geom_type) == _GEOM_PLANE) & (np.asarray(model.geom_bodyid) == 0))[0]
    return float(model.geom_pos[floors[0], 2]) if len(floors) else -SEAFLOOR_DEPTH
