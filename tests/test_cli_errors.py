"""Errors are part of the interface: every bad input is one line on stderr naming what is wrong, and exit status 2."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from swarmrt.bundled import SCRIPTS
from swarmrt.cli import main
from swarmrt.recorder import Packets, run_summary

GOSSIP = str(SCRIPTS.path("gossip"))
ROOT = Path(__file__).resolve().parent.parent


def one_line(capsys: pytest.CaptureFixture[str]) -> str:
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    return lines[0]


# -- an option's bad value is named as the option typed, not as a --set --------------------------

@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["sim", GOSSIP, "--robots", "0"], "swarmrt: error: --robots 0: Input should be greater than or equal to 1"),
        (["sim", GOSSIP, "--duration", "0"], "swarmrt: error: --duration 0: Input should be greater than 0"),
        (["sim", GOSSIP, "--duration", "-1"], "swarmrt: error: --duration -1: Input should be greater than 0"),
        (["launch", GOSSIP, "--robots", "0"], "swarmrt: error: --robots 0: Input should be greater than or equal to 1"),
        (["demo", "--duration", "-2.5"], "swarmrt: error: --duration -2.5: Input should be greater than 0"),
    ],
)
def test_a_bad_run_option_names_the_option(argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert one_line(capsys) == expected


def test_a_bad_set_is_still_a_set_and_good_options_still_apply(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", GOSSIP, "--set", "run.robots=0"]) == 2
    assert one_line(capsys) == "swarmrt: error: --set: `run.robots`: Input should be greater than or equal to 1"
    assert main(["sim", GOSSIP, "--robots", "3", "--duration", "0.3", "--seed", "4"]) == 0
    assert "3 robots, 0.3 s simulated" in capsys.readouterr().out
    assert main(["sim", GOSSIP, "--robots", "1", "--duration", "0.3"]) == 0
    assert ": 1 robot, 0.3 s simulated" in capsys.readouterr().out


def test_a_live_process_names_its_option_too() -> None:
    # `swarmrt world` has its own --robots (drivers/live/cli.py); the same check covers it.
    result = subprocess.run([sys.executable, "-m", "swarmrt.cli", "world", "--robots", "0"], capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert result.stderr.strip() == "swarmrt: error: --robots 0: Input should be greater than or equal to 1"


# -- argparse's errors: one line naming the subcommand and its --help --------------------------------

@pytest.mark.parametrize(
    ("argv", "prog", "message"),
    [
        (["sim", GOSSIP, "--frobnicate"], "swarmrt sim", "unrecognized arguments: --frobnicate"),
        (["sim", GOSSIP, "--robots", "2", "extra", "--frob=1"], "swarmrt sim", "unrecognized arguments: extra --frob=1"),
        (["sim", "nonexistent"], "swarmrt sim", "argument script: nonexistent: no built-in example script of that name"),
        (["sim", GOSSIP, "--robots", "three"], "swarmrt sim", "argument --robots: invalid int value: 'three'"),
        (["launch", GOSSIP, "--frobnicate"], "swarmrt launch", "unrecognized arguments: --frobnicate"),
        (["keys", "init"], "swarmrt keys init", "the following arguments are required: dir, --robots"),
        (["keys", "init", "keysdir", "--robots", "2", "--frobnicate"], "swarmrt keys init", "unrecognized arguments: --frobnicate"),
        (["keys", "rotate"], "swarmrt keys rotate", "the following arguments are required: dir, ROLE"),
        (["view"], "swarmrt view", "the following arguments are required: rrd"),
        (["sweep", "--workers", "0"], "swarmrt sweep", "argument --workers: expected a positive integer, got 0"),
        (["nosuchcommand"], "swarmrt", "argument command: invalid choice: 'nosuchcommand'"),
        ([], "swarmrt", "the following arguments are required: command"),
    ],
)
def test_a_usage_error_is_one_line_naming_the_subcommand(argv: list[str], prog: str, message: str,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    line = one_line(capsys)
    assert line.startswith(f"{prog}: error: {message}") and line.endswith(f"(see {prog} --help)"), line
    assert "usage:" not in line


def test_help_is_still_the_full_usage(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["sim", "--help"])
    assert stop.value.code == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("usage: swarmrt sim") and "--robots" in captured.out and captured.err == ""


def test_the_console_script_gives_one_line_and_status_2() -> None:
    result = subprocess.run([sys.executable, "-m", "swarmrt.cli", "sim", "random_walk", "--frobnicate"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr == "swarmrt sim: error: unrecognized arguments: --frobnicate (see swarmrt sim --help)\n"


# -- scripts ----------------------------------------------------------------------------------

def test_a_script_that_fails_to_load_is_named_as_typed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "importerr.py").write_text("import no_such_module_here\ndef step(robot):\n    pass\n")
    assert main(["sim", "sub/importerr.py", "--duration", "0.3"]) == 2
    line = one_line(capsys)
    assert line == "swarmrt: error: sub/importerr.py: loading the script raised ModuleNotFoundError: No module named 'no_such_module_here'"
    assert main(["sim", "sub/importerr.py", "--duration", "0.3", "--robots", "4", "--workers", "2"]) == 2
    assert one_line(capsys) == line


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("step = 3\n", "step.py: the script defines `step`, but as int 3, not a function step(robot)"),
        ("step = None\n", "step.py: the script defines `step`, but as NoneType None, not a function step(robot)"),
        ("def init(robot):\n    pass\n", "step.py: the script defines no step(robot) function"),
    ],
)
def test_a_step_that_is_not_a_function_says_so(text: str, expected: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "step.py").write_text(text)
    assert main(["sim", "step.py", "--duration", "0.3"]) == 2
    assert one_line(capsys) == f"swarmrt: error: {expected}"


# -- dev.py -----------------------------------------------------------------------------------

def load_dev(monkeypatch: pytest.MonkeyPatch):
    spec = importlib.util.spec_from_file_location("dev_under_test", ROOT / "dev.py")
    dev = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(dev)
    # This test's environment stands in for .venv: nothing is installed, the installed `swarmrt` runs.
    bin_dir = Path(sys.executable).parent
    if not (bin_dir / "swarmrt").exists():
        pytest.skip(f"no swarmrt console script next to {sys.executable}")
    monkeypatch.setattr(dev, "ensure_environment", lambda: None)
    monkeypatch.setattr(dev, "BIN", bin_dir)
    return dev


def test_dev_py_runs_swarmrt_where_it_was_typed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]) -> None:
    dev = load_dev(monkeypatch)
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "script.py").write_text("def step(robot):\n    pass\n")
    monkeypatch.chdir(sub)
    assert dev.main(["swarmrt", "sim", "script.py", "--robots", "2", "--duration", "0.3"]) == 0
    assert "swarmrt sim script.py: 2 robots, 0.3 s simulated" in capfd.readouterr().out


def test_dev_py_test_still_runs_in_the_repository(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    dev = load_dev(monkeypatch)
    monkeypatch.chdir(tmp_path)
    # A path relative to the repository: found only if pytest runs there.
    assert dev.main(["test", "-q", "--collect-only", "-p", "no:cacheprovider", "tests/test_cli_errors.py::test_help_is_still_the_full_usage"]) == 0


# -- swarmrt view ------------------------------------------------------------------------------

@pytest.fixture
def viewer_calls(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Path, int | None]]:
    """open_in_viewer replaced: what it was asked to open (no viewer is ever started here)."""
    calls: list[tuple[Path, int | None]] = []

    def fake_open(rrd: Path, *, web_port: int | None = None) -> int:
        calls.append((rrd, web_port))
        return 0

    monkeypatch.setattr("swarmrt.viz.processes.open_in_viewer", fake_open)
    return calls


def test_view_without_a_display_points_at_the_web_viewer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, viewer_calls,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    Path("x.rrd").write_bytes(b"RRF2")
    assert main(["view", "x.rrd"]) == 2
    line = one_line(capsys)
    assert line.startswith("swarmrt: error: x.rrd: no display for the native viewer")
    assert line.endswith("swarmrt view x.rrd --web-port PORT") and viewer_calls == []
    # What the line says works: the web viewer needs no display.
    assert main(["view", "x.rrd", "--web-port", "9123"]) == 0
    assert viewer_calls == [(Path("x.rrd"), 9123)]
    monkeypatch.setenv("WAYLAND_DISPLAY", "wayland-0")
    assert main(["view", "x.rrd"]) == 0
    assert viewer_calls[-1] == (Path("x.rrd"), None)


def test_view_of_a_missing_file_names_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, viewer_calls,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["view", "nonexist.rrd"]) == 2
    assert one_line(capsys) == "swarmrt: error: nonexist.rrd: no such recording file"
    Path("out").mkdir()
    assert main(["view", "out", "--web-port", "9123"]) == 2
    assert one_line(capsys) == "swarmrt: error: out: not a file"
    assert viewer_calls == []


# -- the run summary ---------------------------------------------------------------------------

def summary_of(lambda2: list[float], robots: int = 10) -> dict:
    return run_summary(robots=robots, seed=0, steps=len(lambda2), sim_time=1.0, wall_time=1.0, robot_steps_per_s=None,
                       packets=Packets(0, 0, 0, 0, 0), robot_counts={}, failed_robots=[], lambda2=lambda2)


def test_lambda2_round_off_is_zero_in_the_summary() -> None:
    summary = summary_of([0.4, 0.0, 1.119e-16])
    assert summary["lambda2_final"] == 0.0 and summary["lambda2_min"] == 0.0
    summary = summary_of([2e-16, 4.11e-17])
    assert summary["lambda2_final"] == 0.0 and summary["lambda2_min"] == 0.0
    # A connected swarm's small lambda2 is kept, to the bit.
    summary = summary_of([0.4, 3e-9, 0.123456789])
    assert summary["lambda2_final"] == 0.123456789 and summary["lambda2_min"] == 3e-9
    assert summary_of([])["lambda2_final"] is None


def test_a_disconnected_sim_reports_lambda2_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Two pairs of robots 5 m apart, standing still: the eigensolver gives this swarm's lambda2 as
    # 2.3e-16 at every step (metrics.csv keeps it); the summary says 0.
    config = tmp_path / "apart.toml"
    config.write_text('[world]\nlayout = "explicit"\npositions = [[0.51, 0.216, 0], [0.033, 0.013, 0], [5.651, 0.73, 0], [5.485, 0.584, 0]]\n')
    script = tmp_path / "still.py"
    script.write_text("def step(robot):\n    pass\n")
    assert main(["sim", str(script), "--config", str(config), "--robots", "4", "--duration", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "  lambda2_final              0\n" in out and "  lambda2_min                0\n" in out


def test_view_refuses_what_is_not_a_recording_and_a_port_out_of_range(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                     viewer_calls, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    Path("notes.rrd").write_text("not a recording\n")
    assert main(["view", "notes.rrd", "--web-port", "9123"]) == 2
    assert one_line(capsys).startswith("swarmrt: error: notes.rrd: not a Rerun recording")
    Path("x.rrd").write_bytes(b"RRF2")
    with pytest.raises(SystemExit) as stop:
        main(["view", "x.rrd", "--web-port", "99999"])
    assert stop.value.code == 2
    assert one_line(capsys) == ("swarmrt view: error: argument --web-port: a TCP port is a number 1-65535, got 99999 "
                                "(see swarmrt view --help)")
    assert viewer_calls == []


def test_view_on_a_taken_web_port_says_so_before_starting_rerun(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    started = []
    monkeypatch.setattr("subprocess.Popen", lambda *a, **k: started.append(a))
    Path(tmp_path / "x.rrd").write_bytes(b"RRF2")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", str(tmp_path / "x.rrd"), "--web-port", str(port)]) == 2
    assert one_line(capsys) == f"swarmrt: error: --web-port {port}: 127.0.0.1:{port} is not free (Address already in use); choose another port"
    assert started == []
