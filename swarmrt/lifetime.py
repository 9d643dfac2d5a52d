"""Processes that must not outlive the process that started them (Linux: the parent-death signal)."""

from __future__ import annotations

import ctypes
import sys

_PR_SET_PDEATHSIG = 1  # prctl option: the signal this process gets when its parent thread ends


def signal_on_parent_death(signum: int) -> bool:
    """Ask the kernel to send `signum` to this process when the thread that started it ends.

    Call it in the child (after the fork, or as a Popen `preexec_fn`); False where the platform has
    no such signal (not Linux). A caller must still check that its parent had not ended already."""
    if not sys.platform.startswith("linux"):
        return False
    return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signum) == 0
