"""The optional C speedups of the receive path (`_speedups.c`, built by `pip install` where a C compiler is).

Each is None where the module is not built; the runtime then takes its Python path, with
the same results (tests/test_speedups.py), only slower. `BUILT` says which path runs;
`swarmrt bench` records it beside its figures.
"""

from __future__ import annotations

try:
    from swarmrt.runtime import _speedups
except ImportError:
    _speedups = None

BUILT: bool = _speedups is not None
put_lane = _speedups.put_lane if _speedups is not None else None
next_change = _speedups.next_change if _speedups is not None else None
