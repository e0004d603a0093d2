"""Former name of :mod:`auvform_mj.outputs.rerun`, kept so that old imports keep working.

New code imports :mod:`auvform_mj.outputs.rerun`; this alias goes once nothing uses it.
"""

from auvform_mj.outputs.rerun import *  # noqa: F403
from auvform_mj.outputs.rerun import __all__  # noqa: F401
