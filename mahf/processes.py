"""Process plumbing shared by every side (the standard library only): the cores a process may
use, counted once, and a child that ends with its parent."""

from __future__ import annotations

import os
import sys


def usable_cores() -> int:
    """The cores this process may run on (its affinity; the CPU count off Linux), at least 1:
    the one count the engine's default workers and the service's computations share out."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def die_with_parent() -> None:
    """Ask Linux to end this process when its parent ends (``PR_SET_PDEATHSIG``): a killed
    or interrupted parent leaves no workers behind. Nothing elsewhere."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() == 1:  # the parent is already gone
        os._exit(1)
