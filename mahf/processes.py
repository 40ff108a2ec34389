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


def die_with_parent(parent: int) -> None:
    """Ask Linux to end this process when its parent, the process ``parent`` (its pid, taken
    by the parent before it started this one), ends (``PR_SET_PDEATHSIG``): a killed or
    interrupted parent leaves no workers behind. Nothing elsewhere.

    The parent is named, not guessed: in a container the parent may be pid 1 itself, which
    is also the pid an orphan is handed to."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent is already gone (before the request took hold)
        os._exit(1)
