"""The command line: outputs of `swarmrt sim`, and one clear line with exit status 2 for every bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarmrt.bundled import SCRIPTS
from swarmrt.cli import main
from swarmrt.config import validate

GOSSIP = str(SCRIPTS.path("gossip"))


def test_sim_writes_summary_and_metrics(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["sim", GOSSIP, "--robots", "6", "--duration", "2", "--seed", "3", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["robots"] == 6 and summary["seed"] == 3 and summary["steps"] == 20
    for key in ("sim_time", "wall_time", "robot_steps_per_s", "packets_sent", "packets_delivered", "packets_malformed"):
        assert key in summary
    with open(out / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["time", "robot", "name", "value"]
    swarm_rows = [row for row in rows if row["robot"] == ""]
    assert {row["name"] for row in swarm_rows} >= {"lambda2", "min_distance"}
    assert sum(1 for row in swarm_rows if row["name"] == "lambda2") == 20
    # The gossip demo: by the end every robot knows all 6 keys.
    final = [row for row in rows if row["name"] == "known_keys" and float(row["time"]) == 1.9]
    assert [int(row["value"]) for row in final] == [6] * 6
    assert "robots" in capsys.readouterr().out


def test_sim_says_when_robots_stood_still_for_a_world_frame_velocity_without_a_pose(capsys: pytest.CaptureFixture[str]) -> None:
    walk = str(SCRIPTS.path("random_walk"))  # it steers in the world frame
    assert main(["sim", walk, "--robots", "3", "--duration", "2", "--set", "world.positioning=false"]) == 0
    note = capsys.readouterr().err
    assert note.startswith("swarmrt sim: note: 60 robot steps commanded a world-frame set_velocity without a pose")
    assert main(["sim", walk, "--robots", "3", "--duration", "2"]) == 0
    assert "note" not in capsys.readouterr().err


def test_the_pose_note_adds_the_real_robots_stopped_by_their_bridge() -> None:
    from swarmrt.cli_common import pose_note
    from swarmrt.recorder import Recorder

    recorder = Recorder(events_to=None)
    assert pose_note(recorder, {}) is None
    assert pose_note(recorder, {"live_link": {"link_velocity_without_pose": 4}}).startswith("4 robot steps")
    recorder.metrics(0.1, None, {"velocity_without_pose": 2})
    recorder.metrics(0.2, None, {"velocity_without_pose": 5})  # the world's running total
    assert pose_note(recorder, {"live_link": {"link_velocity_without_pose": 4}}).startswith("9 robot steps")


def write(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    ("config_text", "expected"),
    [
        ("[link]\nloss = 0.1\nrnage = 2.0\n", "unknown key `link.rnage`"),
        ("[link]\nloss = 'high'\n", "`link.loss`"),
        ("[link]\nloss = 1.5\n", "`link.loss`"),
        ("[world]\nkind = 'mujoco'\n", "`world.kind`"),
        ("[run]\nrobots = 0\n", "`run.robots`"),
        ("[sim]\nrobots = 3\n", "unknown key `sim`"),
        ("[link\n", "not valid TOML"),
        # No value is converted to another type: a TOML true is not a loss of 1.0, nor "7" a seed.
        ("[link]\nloss = true\n", "`link.loss`: Input should be a valid number"),
        ("[run]\nrobots = true\n", "`run.robots`: Input should be a valid integer"),
        ("[run]\nrate = '10'\n", "`run.rate`: Input should be a valid number"),
        ("[run]\nseed = '7'\n", "`run.seed`: Input should be a valid integer"),
    ],
)
def test_bad_config_names_file_and_key(tmp_path: Path, capsys: pytest.CaptureFixture[str], config_text: str, expected: str) -> None:
    config = write(tmp_path, "bad.toml", config_text)
    assert main(["sim", GOSSIP, "--config", config, "--duration", "0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and config in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_bad_override_names_the_key(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", GOSSIP, "--set", "link.latency=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--set" in err and "`link.latency`" in err and len(err.splitlines()) == 1


def test_an_override_keeps_its_toml_type_and_an_int_is_a_float_where_one_goes(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", GOSSIP, "--set", "link.loss=true"]) == 2
    assert "`link.loss`: Input should be a valid number" in capsys.readouterr().err
    assert validate({"run": {"duration": 2}, "world": {"arena": [1, 2]}}).run.duration == 2.0


@pytest.mark.parametrize(
    ("script_text", "expected"),
    [
        (None, "script not found"),
        ("def init(robot):\n    pass\n", "defines no step(robot)"),
        ("def step(robot)\n    pass\n", "syntax error"),
        ("import no_such_module_here\ndef step(robot):\n    pass\n", "ModuleNotFoundError"),
    ],
)
def test_bad_script_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], script_text: str | None, expected: str) -> None:
    script = str(tmp_path / "controller.py") if script_text is None else write(tmp_path, "controller.py", script_text)
    assert main(["sim", script, "--duration", "0.5"]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and "controller.py" in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_console_script_exit_status(tmp_path: Path) -> None:
    """The installed entry point passes the exit status to the shell."""
    missing = tmp_path / "missing.py"
    result = subprocess.run(
        [sys.executable, "-m", "swarmrt.cli", "sim", str(missing)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert result.stderr.strip() == f"swarmrt: error: {missing}: script not found"


@pytest.mark.slow
def test_a_bundled_name_runs_the_example_and_a_file_of_that_name_wins(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["sim", "gossip", "--robots", "3", "--duration", "0.3"]) == 0
    assert str(SCRIPTS.path("gossip").resolve()) in capsys.readouterr().out
    (tmp_path / "gossip").write_text("def step(robot):\n    robot.log('mine', 1)\n")
    assert main(["sim", "gossip", "--robots", "3", "--duration", "0.3", "--out", "out"]) == 0
    assert "mine" in (tmp_path / "out" / "metrics.csv").read_text()


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["sim", "no_such_example"], "no built-in example script of that name (built-in: connectivity, gossip, random_walk)"),
        (["sim", "gossip", "--config", "no_such_config"], "no built-in run config of that name (built-in: demo)"),
        (["hub", "--config", "no_such_profile"], "no built-in hub profile of that name (built-in: ideal, lab, paper-delay)"),
        (["sweep", "--show", "no_such_spec"], "no built-in sweep spec of that name"),
    ],
)
def test_an_unknown_bundled_name_lists_the_built_ins(argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        status = main(argv)
        raise SystemExit(status)
    assert stop.value.code == 2
    assert expected in capsys.readouterr().err


def test_init_copies_an_editable_start_and_never_overwrites(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "mine"
    assert main(["init", str(target)]) == 0
    assert (target / "connectivity.py").read_text() == SCRIPTS.path("connectivity").read_text()
    assert main(["sim", str(target / "connectivity.py"), "--config", str(target / "demo.toml"), "--duration", "0.3"]) == 0
    (target / "demo.toml").write_text("# edited\n")
    capsys.readouterr()
    assert main(["init", str(target)]) == 2
    assert "demo.toml: already there" in capsys.readouterr().err
    assert (target / "demo.toml").read_text() == "# edited\n"


def test_a_launch_that_missed_many_deadlines_says_why_and_what_helps() -> None:
    from swarmrt.drivers.live.cli import overload_note

    config = validate({"run": {"robots": 100, "rate": 10.0}})
    summary = {"live_robot_steps": 20000, "live_deadline_misses": 2940}
    note = overload_note(summary, config)
    assert note is not None and note.startswith("14.7 % of robot steps missed their deadline") and "100 robots at 10 Hz" in note
    assert 'run.clock_phase = "random"' in note
    phased = validate({"run": {"robots": 100, "rate": 10.0, "clock_phase": "random"}})
    assert "clock_phase" not in overload_note(summary, phased)
    assert overload_note({"live_robot_steps": 20000, "live_deadline_misses": 200}, config) is None  # 1 %: quiet
    assert overload_note({"live_robot_steps": 0, "live_deadline_misses": 0}, config) is None
    lost = overload_note({"live_robot_steps": 20000, "live_deadline_misses": 0, "live_packets_lost": 3, "live_deliveries_lost": 40}, config)
    assert lost is not None and lost.startswith("3 packets and 40 deliveries were lost between processes (not by the radio)")
    behind = {"live_robot_steps": 20000, "live_deadline_misses": 0, "packets_delivered": 1000, "live_deliveries_late": 11}
    assert overload_note(behind, config).startswith("the hub released 11 deliveries over 10 ms late")
    assert overload_note(behind | {"live_deliveries_late": 10}, config) is None  # 1 % of the deliveries: quiet
    assert "C speedups" not in overload_note(summary, config, speedups_built=True)
    assert "lacks the runtime's C speedups" in overload_note(summary, config, speedups_built=False)


def test_sim_on_workers_writes_the_same_metrics(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    outs = [tmp_path / "one", tmp_path / "two"]
    for out, workers in zip(outs, ["1", "2"]):
        assert main(["sim", GOSSIP, "--robots", "12", "--duration", "1.5", "--workers", workers, "--out", str(out)]) == 0
    assert (outs[1] / "metrics.csv").read_bytes() == (outs[0] / "metrics.csv").read_bytes()
    summaries = [json.loads((out / "summary.json").read_text()) for out in outs]
    for summary in summaries:
        summary.pop("wall_time"), summary.pop("robot_steps_per_s")
    assert summaries[1] == summaries[0]


def test_sim_refuses_more_workers_than_robots(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", GOSSIP, "--robots", "6", "--duration", "0.3", "--workers", "7"]) == 2
    assert "--workers: 7 workers for 6 robots" in capsys.readouterr().err


@pytest.mark.parametrize("workers", ["0", "two"])
def test_sim_refuses_a_worker_count_that_is_not_a_positive_integer(workers: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["sim", GOSSIP, "--workers", workers])
    assert exit_.value.code == 2 and "--workers" in capsys.readouterr().err
