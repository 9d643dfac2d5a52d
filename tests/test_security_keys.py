"""`swarmrt keys`: the files a lab gets, their modes, their use by the hub, the bridge and the agent, and rotation."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest
from cryptography import x509
from test_agent_c import Agent, Host

from swarmrt.bodies import agent_protocol as p
from swarmrt.cli import main
from swarmrt.drivers.live.security import hub_security
from swarmrt.keys.users import read_dictionary
from swarmrt.keys import lab, pki

SECRETS = {"ca/ca.key", "hub/hub.key", "hub/users.txt"} | {f"{role}/{name}" for role in ("robot0", "robot1", "world", "observer", "mocap")
                                                           for name in ("client.key", "auth.txt")} | {"robot0/agent.key", "robot1/agent.key"}


@pytest.fixture
def keys(tmp_path: Path) -> lab.LabDir:
    return lab.init(tmp_path / "keys", robots=2, sans=["127.0.0.1", "hub.example"])


def files(keys: lab.LabDir) -> dict[str, bytes]:
    return {str(path.relative_to(keys.root)): path.read_bytes() for path in keys.root.rglob("*") if path.is_file()}


def test_init_writes_each_roles_files_and_keeps_the_secret_ones_private(keys):
    written = files(keys)
    assert SECRETS <= set(written)
    for name in written:
        mode = stat.S_IMODE((keys.root / name).stat().st_mode)
        assert mode == (0o600 if name in SECRETS else 0o644), name
    assert stat.S_IMODE(keys.root.stat().st_mode) & 0o077 == 0
    users = read_dictionary(keys.users)
    assert set(users) == {"robot0", "robot1", "world", "observer", "mocap"}
    for role, password in users.items():
        assert (keys.role(role) / "auth.txt").read_text() == f"{role}:{password}\n"
        assert len(password) >= 32
    assert hub_security(keys.users, "lab", robots=2)["access_control"]["enabled"]  # the hub takes it as it is


def test_certificates_chain_to_the_lab_ca_and_name_their_role(keys):
    ca = x509.load_pem_x509_certificate((keys.ca / "ca.crt").read_bytes())
    hub = x509.load_pem_x509_certificate((keys.hub / "hub.crt").read_bytes())
    hub.verify_directly_issued_by(ca)
    assert sorted(pki.server_names(hub)) == ["127.0.0.1", "hub.example"]
    for role in ("robot1", "mocap"):
        cert = x509.load_pem_x509_certificate((keys.role(role) / "client.crt").read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == role
        assert (keys.role(role) / "ca.crt").read_bytes() == (keys.ca / "ca.crt").read_bytes()


def test_a_robots_mac_key_authenticates_its_datagrams_and_no_other_robots(keys):
    key0, key1 = p.load_key(keys.role("robot0") / "agent.key"), p.load_key(keys.role("robot1") / "agent.key")
    assert key0 != key1
    robot0 = p.AgentSession(key0)
    assert isinstance(robot0.handle(p.encode_hello(p.Hello(host_id=7, seq=1), key0), now=0.0), p.HelloReply)
    assert robot0.handle(p.encode_hello(p.Hello(host_id=7, seq=2), key1), now=1.0) == p.Rejected(p.BAD_MAC)


def test_the_c_agent_takes_a_generated_key_file(keys, build):  # noqa: F811
    key = p.load_key(keys.role("robot1") / "agent.key")
    agent = Agent(build, keys.role("robot1") / "agent.key")
    host = Host(agent, key)
    try:
        assert p.Flags.HELLO_REPLY in host.connect().flags
        assert host.drive_until(50.0, 50.0, lambda t: t.sensors.set_speed != (0, 0)).counters.bad_mac == 0
    finally:
        host.close()
        agent.stop()


def test_init_refuses_to_overwrite_a_key_directory_without_force(keys, capsys):
    before = files(keys)
    assert main(["keys", "init", str(keys.root), "--robots", "1"]) == 2
    assert "--force" in capsys.readouterr().err
    assert files(keys) == before
    assert main(["keys", "init", str(keys.root), "--robots", "1", "--force"]) == 0
    after = files(keys)
    assert "robot1/agent.key" not in after and after["robot0/agent.key"] != before["robot0/agent.key"]
    manifest = capsys.readouterr().out  # which files go where, and the command each runs
    assert "robot0/" in manifest
    mocap = keys.root / "mocap"
    assert "swarmrt mocap --config MOCAP.toml --hub tls/" in manifest
    assert (f" --auth {mocap}/auth.txt --tls-ca {mocap}/ca.crt --tls-cert {mocap}/client.crt --tls-key {mocap}/client.key"
            in manifest.partition("swarmrt mocap")[2].splitlines()[0])


def test_rotate_renews_only_the_named_roles(keys, capsys):
    before = files(keys)
    assert main(["keys", "rotate", str(keys.root), "robot1", "hub"]) == 0
    after = files(keys)
    changed = {name for name in before if before[name] != after[name]}
    assert changed == {"robot1/client.crt", "robot1/client.key", "robot1/auth.txt", "robot1/agent.key",
                       "hub/hub.crt", "hub/hub.key", "hub/users.txt"}
    users = read_dictionary(keys.users)
    assert (keys.role("robot1") / "auth.txt").read_text() == f"robot1:{users['robot1']}\n"
    assert read_dictionary(keys.users)["robot0"] == before["robot0/auth.txt"].decode().strip().partition(":")[2]
    hub = x509.load_pem_x509_certificate(after["hub/hub.crt"])
    assert sorted(pki.server_names(hub)) == ["127.0.0.1", "hub.example"]  # the old certificate's names
    assert main(["keys", "rotate", str(keys.root), "robot7"]) == 0  # a new robot joins the lab
    assert "robot7" in read_dictionary(keys.users) and (keys.role("robot7") / "agent.key").is_file()
    assert main(["keys", "rotate", str(keys.root), "mallory"]) == 2
    assert main(["keys", "rotate", str(keys.root), "robot0", "--san", "hub2.example"]) == 2
    assert "unknown role" in capsys.readouterr().err


def test_init_refuses_a_bad_name_or_a_file_before_writing_anything(tmp_path, capsys):
    assert main(["keys", "init", str(tmp_path / "keys"), "--robots", "1", "--san", "hub_lab"]) == 2
    assert "'hub_lab' is neither an IP address nor a host name" in capsys.readouterr().err
    assert not (tmp_path / "keys").exists()  # so the corrected command runs without --force
    (tmp_path / "file").touch()
    assert main(["keys", "init", str(tmp_path / "file"), "--robots", "1"]) == 2  # not a traceback
    assert "is a file, not a directory" in capsys.readouterr().err


def test_rotate_with_the_ca_key_offline_says_to_put_it_back_and_changes_nothing(keys, capsys):
    before = files(keys)
    (keys.ca / "ca.key").rename(keys.root.parent / "ca.key.offline")  # kept offline, as docs/security.md says
    assert main(["keys", "rotate", str(keys.root), "robot1"]) == 2
    err = capsys.readouterr().err
    assert "ca.key is missing" in err and "put back" in err and "keys init" not in err  # init would refuse, or --force wipe the lab
    (keys.root.parent / "ca.key.offline").rename(keys.ca / "ca.key")
    assert files(keys) == before
    assert main(["keys", "rotate", str(keys.root.parent / "nowhere"), "robot1"]) == 2
    assert "is not a key directory" in capsys.readouterr().err


def test_rotate_with_a_bad_san_or_days_renews_no_role(keys, capsys):
    before = files(keys)
    assert main(["keys", "rotate", str(keys.root), "robot1", "hub", "--san", "hub_lab"]) == 2
    assert "'hub_lab' is neither" in capsys.readouterr().err
    assert main(["keys", "rotate", str(keys.root), "robot1", "--days", "0"]) == 2  # a certificate expired when made
    assert "--days must be at least 1" in capsys.readouterr().err
    assert files(keys) == before  # robot1's auth.txt still matches users.txt
