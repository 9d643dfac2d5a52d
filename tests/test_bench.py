"""`swarmrt bench --quick` runs every section and writes well-formed rows (speed itself is not asserted here)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from swarmrt.bench import SECTIONS, run_all
from swarmrt.cli import main

KEYS = {"benchmark", "n", "metric", "value", "unit", "target"}


def test_quick_bench_writes_a_row_set_per_section(tmp_path: Path, capsys) -> None:
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--only", "runtime", "--only", "control", "--only", "physics", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert rows and all(set(row) == KEYS for row in rows)
    measured = [row for row in rows if row["benchmark"] != "machine" and row["metric"] != "recording on vs off"]
    assert all(isinstance(row["value"], float | int) and row["value"] > 0 for row in measured)
    sections = {row["benchmark"].split(".")[0] for row in rows}
    assert {"lockstep", "control", "physics"} <= sections
    # What it ran on, how loaded and how fast one core was, before and after (both move the rates).
    machine = {row["metric"]: row["value"] for row in rows if row["benchmark"] == "machine"}
    assert machine["cores"] >= 1 and {"load average (1 min) at start", "load average (1 min) at end"} <= set(machine)
    assert machine["yardstick at start: one core, Python"] > 0 and machine["yardstick at end: one core, Python"] > 0
    printed = capsys.readouterr().out
    assert "robot-steps/s" in printed and "real-time factor" in printed


def test_unknown_section_is_refused(capsys) -> None:
    # A usage error like any other: one line naming the section and every valid one, exit status 2.
    with pytest.raises(SystemExit) as stop:
        main(["bench", "--only", "runtime", "--only", "warp-drive"])
    assert stop.value.code == 2
    captured = capsys.readouterr()
    [line] = captured.err.splitlines()
    assert line.startswith("swarmrt bench: error: argument --only: invalid choice: 'warp-drive'") and line.endswith("(see swarmrt bench --help)")
    assert all(repr(name) in line for name in SECTIONS) and "runtime" in SECTIONS
    assert captured.out == ""  # refused before any section ran
    with pytest.raises(ValueError, match="unknown bench section.s. warp-drive; choose from runtime, control"):
        run_all(only=["warp-drive"])


def test_live_scale_counts_each_threads_growth_between_two_readings() -> None:
    # A thread that started between the readings counts from 0; one that ended is left out; a
    # process whose threads could not all be read no longer takes the rest of its role with it.
    from swarmrt.bench.live_scale import _cpu_between

    before = {("robot python", 10): 2.0, ("robot zenoh", 11): 1.0, ("hub", 20): 5.0, ("robot python", 12): 3.0}
    after = {("robot python", 10): 2.5, ("robot zenoh", 11): 1.25, ("hub", 20): 5.5, ("robot zenoh", 13): 0.25}
    assert _cpu_between(before, after) == {"robot python": 0.5, "robot zenoh": 0.5, "hub": 0.5}


def test_live_scale_tells_zenohs_threads_from_a_named_processs_own() -> None:
    # A forked robot's Python threads go by its name ("swarmrt robot3"), not "python": Zenoh's are told by theirs.
    from swarmrt.bench.live_scale import thread_group
    from swarmrt.drivers.live.session import free_loopback_port, open_router

    assert [thread_group(name) for name in ("rx-0", "tx-1", "net-0", "acc-0", "app-12")] == ["zenoh"] * 5
    assert [thread_group(name) for name in ("swarmrt robot3", "swarmrt hub", "python", "rx-", "app-1x")] == ["python"] * 5
    with open_router([f"tcp/127.0.0.1:{free_loopback_port()}"], []):  # this process's own Zenoh runtime threads
        names = [Path(f"/proc/self/task/{task}/comm").read_text().strip() for task in os.listdir("/proc/self/task")]
    groups = [thread_group(name) for name in names]
    assert groups.count("zenoh") >= 3 and "python" in groups, names


def test_machine_rows_are_asked_for_at_the_start_or_the_end() -> None:
    from swarmrt.bench import machine

    assert [row["metric"] for row in machine.rows("end")] == ["load average (1 min) at end", "yardstick at end: one core, Python"]
    try:
        machine.rows("middle")
    except ValueError as error:
        assert "middle" in str(error)
    else:
        raise AssertionError("an unknown moment must be refused")
