"""Child processes of this package (sweep workers, a split render's second half): they die with their parent."""

from __future__ import annotations

import sys

PR_SET_PDEATHSIG = 1


def die_with_parent() -> bool:
    """Ask the kernel to kill this process (SIGKILL) when its parent dies (Linux ``prctl``); ``False``
    where that cannot be asked (another platform, or a C library without ``prctl``)."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        return False
    return True
