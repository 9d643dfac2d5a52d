"""Python's cyclic garbage collector, set for swarms that step.

A step allocates thousands of short-lived tuples (decoded messages, entries, deliveries).
At CPython's default first threshold (700 allocations net of frees) that starts a
collection every few hundred PUTs heard, and every tenth of those scans the older objects
too: in a lockstep run whose robots decode what they hear, a third of the run (docs/scale.md).
Runs raise the first threshold; the runtime's objects are freed by reference counting as
before, only cycles wait longer.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

GEN0_THRESHOLD = 10_000  # allocations net of frees between two young collections during a run


@contextmanager
def fewer_collections() -> Iterator[None]:
    """Within it the young generation is collected every GEN0_THRESHOLD allocations (at least); then as before."""
    first, second, third = gc.get_threshold()
    gc.set_threshold(max(first, GEN0_THRESHOLD), second, third)
    try:
        yield
    finally:
        gc.set_threshold(first, second, third)
