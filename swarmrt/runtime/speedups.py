"""The optional C speedups of the receive path (`_speedups.c`, built by `pip install` where a C compiler is: setup.py).

Each is None where the module is not built; the runtime then takes its Python path, with
the same results (tests/test_speedups.py), only slower. `BUILT` says which path runs;
`swarmrt bench` records it beside its figures.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any

try:
    from swarmrt.runtime import _speedups
except ImportError:
    _speedups = None

BUILT: bool = _speedups is not None
put_lane = _speedups.put_lane if _speedups is not None else None
store_newer = _speedups.store_newer if _speedups is not None else None
queue_relays = _speedups.queue_relays if _speedups is not None else None
take_fitting = _speedups.take_fitting if _speedups is not None else None
put_columns = _speedups.put_columns if _speedups is not None else None
message_bytes = _speedups.message_bytes if _speedups is not None else None
EntryReader = _speedups.EntryReader if _speedups is not None else None


def _python_twins() -> list[tuple[ModuleType, str, Any]]:
    """(module, name, its Python path) of every name the runtime binds to a C speedup at import."""
    from swarmrt.runtime import messages, outbox, stigmergy  # they import this module: only at call time

    return [
        (messages, "put_lane", None),  # None: the decoder's message-by-message path
        (messages, "message_bytes", None),  # None: decoded packets carry no wire bytes; relays encode again
        (stigmergy, "store_newer", stigmergy.store_newer_in_python),
        (stigmergy, "EntryReader", None),  # None: stigmergies keep their `entry` method
        (outbox, "queue_relays", outbox.queue_relays_in_python),
        (outbox, "take_fitting", outbox.take_fitting_in_python),
        (outbox, "put_columns", outbox.put_columns_in_python),
    ]


@contextmanager
def python_path() -> Iterator[None]:
    """Within it the runtime takes its Python path even where the speedups are built (to compare the two);
    stigmergies made within it read entries in Python too."""
    twins = _python_twins()
    saved = [getattr(module, name) for module, name, _ in twins]
    for module, name, python in twins:
        setattr(module, name, python)
    try:
        yield
    finally:
        for (module, name, _), value in zip(twins, saved):
            setattr(module, name, value)
