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
        (["robot", "--id", "7", "gossip", "--duration", "60"],
         "--duration 60: only with --start; without it this process takes the run's start and duration from its launcher: "
         "leave --duration out (or give --start now or --start EPOCH too)"),
        (["world", "--duration", "60"], "--duration 60: only with --start; without it this process takes the run's start and "
         "duration from its launcher: leave --duration out (or give --start now or --start EPOCH too)"),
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


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory):
    from swarmrt.keys import lab

    return lab.init(tmp_path_factory.mktemp("lab") / "keys", robots=2)  # its hub's certificate names 127.0.0.1 and localhost


_HUB_FILES = ["--tls-ca", "{hub}/ca.crt", "--tls-cert", "{hub}/hub.crt", "--tls-key", "{hub}/hub.key"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--tls-ca", "{hub}/ca.crt"], "--tls-ca needs --secure: an encrypted link still needs its users and access control"),
        (["--mtls"], "--mtls needs --secure: an encrypted link still needs its users and access control"),
        (["--listen", "tls/127.0.0.1:7447"], "--listen tls/127.0.0.1:7447 needs --secure USERS: a TLS hub still needs its users and access control"),
        (["--secure", "{users}", *_HUB_FILES],
         "--tls-ca, --tls-cert, --tls-key and --mtls are for a tls/ --listen, and --listen tcp/127.0.0.1:7447 is not one: "
         "give --listen tls/ADDRESS:PORT for robots on other machines, or leave them out"),
        (["--secure", "{users}", "--listen", "tls/127.0.0.1:7447", "--tls-ca", "{hub}/ca.crt", "--mtls"],
         "--listen tls/127.0.0.1:7447 needs the hub's certificate: --tls-ca, --tls-cert and --tls-key (hub/ca.crt, hub/hub.crt, "
         "hub/hub.key from `swarmrt keys init`); without them a secure launch's hub listens on plain loopback only (tcp/127.0.0.1:PORT)"),
        (["--secure", "{users}", "--listen", "tcp/hub.example:7447"],
         "--listen tcp/hub.example:7447: a secure launch's hub listens on plain loopback only (tcp/127.0.0.1:PORT), where its own "
         "processes are; for robots on other machines listen on tls/hub.example:7447 with --tls-ca, --tls-cert and --tls-key (from "
         "`swarmrt keys init DIR --san hub.example`), or reach a loopback hub through an SSH tunnel (docs/hub.md)"),
        (["--secure", "{users}", "--listen", "tls/hub.example:7447", *_HUB_FILES],
         "--listen tls/hub.example:7447: the hub's certificate {hub}/hub.crt names 127.0.0.1, localhost, not hub.example, and a robot "
         "dialling hub.example refuses it: listen on a name it has, or renew it with `swarmrt keys rotate DIR hub --san hub.example`"),
        (["--secure", "{users}", "--listen", "tls/127.0.0.1:7447", "--mtls", *_HUB_FILES[:2], "--tls-cert", "{alone}/hub/hub.crt",
          "--tls-key", "{alone}/hub/hub.key"],
         "--mtls: the launch's own processes show their certificates too, from the key directory of --tls-cert (DIR/<user>/ "
         "beside DIR/hub/, as `swarmrt keys init` writes it), and {alone}/robot0/client.crt is missing"),
    ],
)
def test_a_bad_tls_option_of_a_launch_is_named(argv, message, keys, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(zenoh, "open", lambda *a, **k: pytest.fail("opened a session"))
    alone = tmp_path / "alone"  # the hub's files without the key directory's other roles
    (alone / "hub").mkdir(parents=True)
    for name in ("hub.crt", "hub.key"):
        (alone / "hub" / name).write_bytes((keys.hub / name).read_bytes())

    def placed(text: str) -> str:
        return text.replace("{hub}", str(keys.hub)).replace("{users}", str(keys.users)).replace("{alone}", str(alone))

    assert live_cli.main(["launch", "gossip", "--robots", "2", *map(placed, argv)]) == 2
    assert capsys.readouterr().err == f"swarmrt: error: {placed(message)}\n"
