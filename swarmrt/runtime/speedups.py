"""The optional C speedups of the receive path and the out-queue (`_speedups.c`, built by `pip install` where a C compiler is: setup.py).

A runtime module binds each at import with `bind(__name__, name, python)`: the C function
where the module is built, else its Python path (`python`, or None where the caller has a
path of its own), with the same results (tests/test_speedups.py), only slower. `BUILT` says
which path runs; `swarmrt bench` records it beside its figures. `python_path()` switches every
binding made to its Python path, so this module imports none of the modules that use it.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType
from typing import Any

compiled: ModuleType | None  # the C module itself, where built
try:
    from swarmrt.runtime import _speedups as compiled
except ImportError:
    compiled = None
BUILT: bool = compiled is not None

# (module name, attribute, Python path) of every binding made, in the order made
_bindings: list[tuple[str, str, Any]] = []


def bind(module: str, name: str, python: Any) -> Any:
    """What module `module` binds to `name` at import: the C speedup `name` where built, else `python`."""
    if compiled is not None and not hasattr(compiled, name):
        raise AttributeError(f"swarmrt.runtime._speedups has no {name!r}: rebuild it (pip install -e .)")
    _bindings.append((module, name, python))
    return getattr(compiled, name) if compiled is not None else python


def bindings() -> list[tuple[ModuleType, str, Any]]:
    """(module, attribute, its Python path) of every binding made so far."""
    return [(sys.modules[module], name, python) for module, name, python in _bindings]


@contextmanager
def python_path() -> Iterator[None]:
    """Within it the runtime takes its Python path even where the speedups are built (to compare the two);
    stigmergies and out-queues made within it read entries, put, broadcast and relay in Python too (they bind those once)."""
    bound = bindings()
    saved = [getattr(module, name) for module, name, _ in bound]
    for module, name, python in bound:
        setattr(module, name, python)
    try:
        yield
    finally:
        for (module, name, _), value in zip(bound, saved):
            setattr(module, name, value)
