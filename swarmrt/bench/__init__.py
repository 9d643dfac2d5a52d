"""`swarmrt bench`: speed measurements, printed as a table and returned as JSON rows.

Each section module (runtime, control, physics, hub, security, viz, mocap, live-scale in live_scale.py) exposes
`run(quick: bool = False) -> list[dict]`; a row has benchmark, n, metric, value,
unit and target. Medians over repeats, all measured in the same run.
"""

from __future__ import annotations

import importlib
import sys
import time
from typing import Any, TextIO

from swarmrt.bench import machine

SECTIONS = ("runtime", "control", "physics", "hub", "security", "viz", "mocap", "live-scale")


def print_table(rows: list[dict[str, Any]], file: TextIO | None = None) -> None:
    file = file or sys.stdout
    headers = ("benchmark", "n", "metric", "value", "unit", "target")
    cells = [[f"{row[h]:.4g}" if isinstance(row[h], float) else str(row[h]) for h in headers] for row in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h) for i, h in enumerate(headers)]
    line = "  ".join(h.ljust(w) for h, w in zip(headers, widths))
    print(line, file=file)
    print("-" * len(line), file=file)
    for c in cells:
        print("  ".join(v.ljust(w) for v, w in zip(c, widths)), file=file, flush=True)


def run_all(quick: bool = False, only: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the sections (all that are installed, or `only`), print the table, return the rows."""
    unknown = set(only or ()) - set(SECTIONS)
    if unknown:
        # `swarmrt bench --only` refuses these as it parses (its choices are SECTIONS).
        raise ValueError(f"unknown bench section(s) {', '.join(sorted(unknown))}; choose from {', '.join(SECTIONS)}")
    # What the figures were measured on, how busy and how fast it was: wall-clock rates move with both, ratios do not.
    rows = machine.rows("start")
    for name in only or SECTIONS:
        try:
            module = f"swarmrt.bench.{name.replace('-', '_')}"
            section = importlib.import_module(module)
        except ModuleNotFoundError as error:
            if error.name != module:
                raise
            continue
        started = time.perf_counter()
        print(f"== {name}", file=sys.stderr, flush=True)
        section_rows = section.run(quick=quick)
        print(f"   ({time.perf_counter() - started:.1f} s)", file=sys.stderr, flush=True)
        rows.extend(section_rows)
    rows.extend(machine.rows("end"))
    print_table(rows)
    return rows
