"""Processes that must not outlive the process that started them (Linux: the parent-death signal)."""

from __future__ import annotations

import ctypes
import sys

_PR_SET_PDEATHSIG = 1  # prctl option: the signal this process gets when its parent thread ends
# Resolved here, in the parent: a Popen preexec_fn runs between fork and exec, where a dlopen could wait for
# ever on the loader's lock if another thread of the parent held it at the fork.
_prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None


def signal_on_parent_death(signum: int) -> bool:
    """Ask the kernel to send `signum` to this process when the thread that started it ends.

    Call it in the child (after the fork, or as a Popen `preexec_fn`); False where the platform has
    no such signal (not Linux). A caller must still check that its parent had not ended already."""
    if _prctl is None:
        return False
    return _prctl(_PR_SET_PDEATHSIG, signum) == 0
