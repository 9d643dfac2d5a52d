"""The optional C speedups of the receive path (`_speedups.c`, built by `pip install` where a C compiler is: setup.py).

Each is None where the module is not built; the runtime then takes its Python path, with
the same results (tests/test_speedups.py), only slower. `BUILT` says which path runs;
`swarmrt bench` records it beside its figures.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

try:
    from swarmrt.runtime import _speedups
except ImportError:
    _speedups = None

BUILT: bool = _speedups is not None
put_lane = _speedups.put_lane if _speedups is not None else None
next_change = _speedups.next_change if _speedups is not None else None


@contextmanager
def python_path() -> Iterator[None]:
    """Within it the runtime takes its Python path even where the speedups are built (to compare the two)."""
    from swarmrt.runtime import messages, stigmergy  # they import this module: only at call time

    saved = messages.put_lane, stigmergy.next_change
    messages.put_lane, stigmergy.next_change = None, stigmergy.next_change_in_python
    try:
        yield
    finally:
        messages.put_lane, stigmergy.next_change = saved
