"""Bad input to the live commands: one line naming the option, exit status 2, before any socket opens."""

from __future__ import annotations

import pytest
import zenoh

from swarmrt.drivers.live import cli as live_cli


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fake-khepera", "--key-file", "KEY", "--arena", "0", "2"], "--arena: a width and a height in m, both > 0; got 0 2"),
        (["fake-khepera", "--key-file", "KEY", "--robots", "0"], "--robots: at least 1, got 0"),
        (["fake-khepera", "--key-file", "KEY", "--port", "70000"], "--port: 70000 .. 70000 are not UDP ports"),
        (["hub", "--robots", "0"], "--robots 0: Input should be greater than or equal to 1"),
        (["launch", "gossip", "--robots", "10", "--remote", "7-"],
         "--remote 7-: expected robot ids and ranges separated by commas, e.g. 7-9 or 3,5,8-9; got '7-'"),
        (["launch", "gossip", "--robots", "10", "--remote", "3,x"],
         "--remote 3,x: expected robot ids and ranges separated by commas, e.g. 7-9 or 3,5,8-9; got 'x'"),
        (["launch", "gossip", "--robots", "10", "--remote", "8-12"], "--remote 8-12: robots 10-12 are not in this launch of 10 robots (ids 0-9)"),
        (["launch", "gossip", "--robots", "10", "--remote", "10"], "--remote 10: robot 10 is not in this launch of 10 robots (ids 0-9)"),
        (["launch", "gossip", "--robots", "10", "--remote", "3,2-4"], "--remote 3,2-4: robot 3 is named twice"),
        (["launch", "gossip", "--robots", "10", "--remote", "9-7"], "--remote 9-7: the range 9-7 runs backwards (write 7-9)"),
        (["launch", "gossip", "--robots", "10", "--remote", "7-9", "--remote-timeout", "0"], "--remote-timeout 0: a time in s, > 0"),
        (["launch", "gossip", "--remote-timeout", "60"], "--remote-timeout 60: it is for --remote robots, and none are given"),
        (["launch", "gossip", "--robots-file", "lab.toml", "--remote", "1"],
         "--remote: not with --robots-file: a mixed launch runs every robot of lab.toml on this machine (a real robot's "
         "process holds its key and reaches its bridge from here); leave --remote out"),
    ],
)
def test_a_bad_option_is_named(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(zenoh, "open", lambda *a, **k: pytest.fail("opened a session"))
    key = tmp_path / "robot.key"
    key.write_text("ab" * 32 + "\n")
    key.chmod(0o600)
    assert live_cli.main([str(key) if arg == "KEY" else arg for arg in argv]) == 2
    err = capsys.readouterr().err
    assert err == f"swarmrt: error: {message}\n"


def test_a_usage_error_of_a_live_command_is_one_line(capsys):
    with pytest.raises(SystemExit) as exit_:
        live_cli.main(["robot", "--id", "x", "gossip"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "swarmrt robot: error: argument --id: invalid int value: 'x' (see swarmrt robot --help)" in err
