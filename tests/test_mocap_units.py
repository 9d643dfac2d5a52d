"""Motion capture without a network: the frame convention, staleness, configs and robots files, NatNet bytes."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest

from swarmrt.config import ConfigError
from swarmrt.drivers.live import wire
from swarmrt.drivers.live.robots_file import load_robots_file
from swarmrt.mocap import natnet_wire
from swarmrt.mocap.capture import CaptureClock
from swarmrt.mocap.config import load_mocap_config
from swarmrt.mocap.frame import ArenaFrame, capture_position, quaternion_of_yaw
from swarmrt.mocap.tracker import Tracker


@pytest.mark.parametrize("up_axis", ["y", "z"])
def test_a_rigid_body_lands_at_its_arena_pose_whatever_the_up_axis(up_axis):
    frame = ArenaFrame()
    for x, y, yaw in [(1.0, 0.5, 0.3), (-2.0, 3.0, -2.5), (0.2, -0.7, math.pi - 0.01)]:
        got = frame.rigid_body(capture_position(x, y, up_axis, 0.05), quaternion_of_yaw(yaw, up_axis), up_axis)
        assert got == pytest.approx((x, y, yaw), abs=1e-9)


def test_y_up_means_arena_y_is_minus_capture_z():
    # Motive's default: a body 1 m along -Z is 1 m along the arena's +y; a quarter turn about +Y faces -Z.
    x, y, yaw = ArenaFrame().rigid_body((0.0, 0.1, -1.0), quaternion_of_yaw(math.pi / 2, "y"), "y")
    assert (x, y, yaw) == pytest.approx((0.0, 1.0, math.pi / 2))
    assert quaternion_of_yaw(math.pi / 2, "y") == pytest.approx((0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)))


def test_origin_and_yaw_offset_rotate_then_shift_the_plane():
    frame = ArenaFrame(origin=(1.0, 2.0), yaw_offset=math.pi / 2)
    assert frame.planar(1.0, 0.0, 0.0) == pytest.approx((1.0, 3.0, math.pi / 2))
    assert frame.planar(0.0, 0.0, math.pi)[2] == pytest.approx(-math.pi / 2)  # wrapped to (-pi, pi]


def test_tracker_loses_an_untracked_body_at_once_and_a_silent_one_after_the_staleness():
    tracker = Tracker({"kh4-00": 0, "kh4-01": 1}, staleness=0.2)
    assert tracker.observe("kh4-00", (0, 0, 0), 10.0).reason == "tracked"
    assert tracker.observe("kh4-01", (1, 0, 0), 10.0) is not None
    assert tracker.observe("kh4-00", (0, 0, 0), 10.01) is None  # still tracked: no change
    lost = tracker.observe("kh4-00", None, 10.02)
    assert (lost.robot, lost.pose) == (0, None)
    assert tracker.expire(10.2) == []  # kh4-01 last seen 0.2 s ago: not stale yet
    [stale] = tracker.expire(10.21)
    assert stale.robot == 1 and "200 ms" in stale.reason
    assert tracker.tracked == []
    assert tracker.observe("kh4-01", (1, 0, 0), 11.0).reason == "tracked"  # back
    assert tracker.observe("someone-else", (0, 0, 0), 11.0) is None
    assert dict(tracker.counters) == {"poses": 4, "lost": 2, "tracked": 3, "unknown_bodies": 1}


def _write(tmp_path: Path, text: str, name: str = "lab.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    (tmp_path / "k0.key").write_text("ab" * 32 + "\n")  # the key file LAB names
    return path


NATNET = 'source = {kind = "natnet", up_axis = "y"}\n'


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[mocap]\nsource = {kind = "natnet"}\nbodies = {a = 0}\n', "`mocap.source.up_axis`: Field required"),
        ('[mocap]\nsource = {kind = "pose_stream", up_axis = "y"}\nbodies = {a = 0}\n',
         'unknown key `mocap.source.up_axis`: an option of kind = "natnet", not of "pose_stream"'),
        (f'[mocap]\n{NATNET[:-2]}, listen = "127.0.0.1:8888"}}\nbodies = {{a = 0}}\n',
         'unknown key `mocap.source.listen`: an option of kind = "pose_stream", not of "natnet"'),
        (f'[mocap]\n{NATNET[:-2]}, up_axes = "y"}}\nbodies = {{a = 0}}\n', "unknown key `mocap.source.up_axes`"),
        ('[mocap]\nsource = {kind = "vicon"}\nbodies = {a = 0}\n', "`mocap.source.kind`: must be one of 'natnet', 'pose_stream'"),
        (f"[mocap]\n{NATNET}bodies = {{a = 0, b = 0}}\n", "robot id(s) [0] mapped from more than one rigid body"),
        (f"[mocap]\n{NATNET}bodies = {{a = 0}}\nstaleness = 0\n", "`mocap.staleness`"),
        ('[mocap]\nsource = {kind = "pose_stream", listen = "8888"}\nbodies = {a = 0}\n', "expected HOST:PORT"),
    ],
)
def test_a_bad_mocap_config_names_the_file_and_key(tmp_path, text, message):
    path = _write(tmp_path, text, "mocap.toml")
    with pytest.raises(ConfigError, match=f"^{path}: .*") as error:
        load_mocap_config(path)
    assert message in str(error.value)


def test_a_mocap_config_reads_source_bodies_and_frame(tmp_path):
    path = _write(tmp_path, f"[mocap]\n{NATNET}bodies = {{kh4-03 = 3}}\norigin = [1.0, 2.0]\nyaw_offset = 0.5\n", "mocap.toml")
    config = load_mocap_config(path)
    assert (config.source.up_axis, config.source.command_port, config.bodies, config.origin, config.staleness) == \
        ("y", 1510, {"kh4-03": 3}, (1.0, 2.0), 0.2)


LAB = f'''
[[robots]]
id = 0
body = "khepera:127.0.0.1:4950"
key_file = "k0.key"
[[robots]]
id = 1
body = "pymunk"
[mocap]
{NATNET}bodies = {{K00 = 0}}
'''


def test_a_robots_file_says_who_is_real_and_who_is_simulated(tmp_path):
    lab = load_robots_file(_write(tmp_path, LAB))
    assert lab.simulated == [1] and list(lab.real) == [0] and str(lab.real[0]) == "khepera:127.0.0.1:4950"
    assert lab.key_file(0) == tmp_path / "k0.key"  # relative to the robots file
    assert lab.world_kind == "pymunk" and lab.rigid_body(0) == "K00"
    with pytest.raises(ValueError, match='world.kind is "kinematic"; set world.kind = "pymunk"'):
        lab.check_world_kind("kinematic")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("id = 1", "id = 2"), "robot ids must be 0 .. N-1"),
        (("bodies = {K00 = 0}", "bodies = {K00 = 0, K01 = 1}"), "robot(s) [1], which are not real robots"),
        (('body = "pymunk"', 'body = "kinematic"\nkey_file = "x"'), "key_file is for a real robot"),
        (('body = "pymunk"', 'body = "bogus"'), "`robots.1.body`: unknown body 'bogus'"),
        (('[mocap]\nsource = {kind = "natnet", up_axis = "y"}\nbodies = {K00 = 0}', ""), "real robots [0] need a [mocap] table"),
        (('up_axis = "y"', 'up_axis = "x"'), "`mocap.source.up_axis`"),
        (('key_file = "k0.key"', 'key_file = "lost.key"'), "`robots.0`: key_file "),
        (('key_file = "k0.key"', ''), "`robots.0`: robot 0 is a real robot (khepera:127.0.0.1:4950): give its key_file"),
        (('body = "pymunk"', 'body = "world"'),
         "`robots.1.body`: body 'world' is swarmrt robot's; a robots file names a simulated robot by its world kind"),
    ],
)
def test_a_bad_robots_file_names_the_file_and_key(tmp_path, change, message):
    path = _write(tmp_path, LAB.replace(*change))
    with pytest.raises(ConfigError, match=f"^{path}: ") as error:
        load_robots_file(path)
    assert message in str(error.value)


def test_capture_times_take_out_the_delays_frames_do_not_share():
    clock = CaptureClock(window=10.0)
    epoch, shortest = 1_000.0, 0.002  # the capture system's time 0 on this machine's clock; the fastest transport
    latency = [0.005, shortest] + [shortest + (0.050 if k % 7 == 0 else 0.001 * (k % 3)) for k in range(2, 600)]
    captured = [clock.capture_time(k / 120, epoch + k / 120 + late) for k, late in enumerate(latency)]
    assert captured[0] == pytest.approx(epoch + 0.005)  # one frame: all it knows is its arrival
    # From the fastest frame on, every frame's capture time is exact up to the shared delay, however late it came.
    assert max(abs(t - (epoch + k / 120 + shortest)) for k, t in enumerate(captured) if k >= 1) < 1e-9
    assert all(t <= epoch + k / 120 + late + 1e-12 for k, (t, late) in enumerate(zip(captured, latency)))


def test_the_capture_clock_follows_a_restart_and_a_drift():
    clock = CaptureClock(window=1.0)
    for k in range(240):
        clock.capture_time(100 + k / 120, 5_000.0 + k / 120)
    # The capture system restarted: its timestamps begin again at 0, on a new offset.
    assert clock.capture_time(0.0, 5_010.0) == pytest.approx(5_010.0)
    # The transport got 3 ms slower for good: after one window the old, faster frames no longer count.
    times = [clock.capture_time(k / 120, 5_010.0 + k / 120 + 0.003) for k in range(1, 300)]
    assert times[-1] == pytest.approx(5_010.0 + 299 / 120 + 0.003)


def test_a_withdrawn_pose_is_not_a_pose():
    assert wire.decode_pose_update(wire.encode_pose(1, 2, 3, 4)) == (1.0, 2.0, 3.0, 4.0)
    assert wire.decode_pose_update(wire.encode_pose_lost(5.0)) is None
    with pytest.raises(wire.BadPayload):
        wire.decode_pose(wire.encode_pose_lost(5.0))  # an old reader drops it as malformed, never as a pose
    with pytest.raises(wire.BadPayload):
        wire.decode_pose_update(b"\x92\xa4lost\xa1x")


def test_the_emulators_natnet_bytes_are_what_the_natnet_package_reads():
    from natnet.data_descriptions import DataDescriptions
    from natnet.data_frame import DataFrame
    from natnet.packet_buffer import PacketBuffer
    from natnet.server_info import ServerInfo

    def payload(data: bytes, message_id: int) -> PacketBuffer:
        assert struct.unpack_from("<HH", data) == (message_id, len(data) - 4)
        buffer = PacketBuffer(data)
        buffer.pointer = 4
        return buffer

    info = ServerInfo.read_from_buffer(payload(natnet_wire.server_info(), natnet_wire.NAT_SERVERINFO), None)
    version = info.nat_net_protocol_version
    assert str(version) == "3.1.0.0"
    models = DataDescriptions.read_from_buffer(payload(natnet_wire.model_definitions({1: "K00", 2: "K01"}), natnet_wire.NAT_MODELDEF), version)
    assert [(body.id_num, body.name) for body in models.rigid_bodies] == [(1, "K00"), (2, "K01")]
    samples = [natnet_wire.RigidBodySample(1, (1.0, 0.05, -2.0), (0.0, 0.0, 0.0, 1.0)),
               natnet_wire.RigidBodySample(2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), tracked=False)]
    frame = DataFrame.read_from_buffer(payload(natnet_wire.frame_of_data(42, samples, 1.5, 99), natnet_wire.NAT_FRAMEOFDATA), version)
    assert frame.prefix.frame_number == 42
    assert [(b.id_num, b.tracking_valid) for b in frame.rigid_bodies] == [(1, True), (2, False)]
    assert frame.rigid_bodies[0].pos == pytest.approx((1.0, 0.05, -2.0))


def test_robots_given_beside_a_robots_file_are_an_error_not_ignored(tmp_path, capsys):
    from swarmrt.cli import main

    path = _write(tmp_path, LAB)
    assert main(["launch", "gossip", "--robots", "5", "--robots-file", str(path)]) == 2
    assert f"--robots: the robots file {path} says which robots run" in capsys.readouterr().err


def test_a_rigid_body_the_bodies_table_does_not_map_is_named_once(capsys):
    """A rigid body named K1 in Motive while mocap.bodies says K01: the mocap process says so
    (once), so the launch's 'does not track its rigid body' error is not the only clue."""
    import io

    from swarmrt.drivers.live.mocap_process import MocapProcess
    from swarmrt.drivers.live.session import Keys
    from swarmrt.mocap.config import validate_mocap

    said = io.StringIO()
    config = validate_mocap({"source": {"kind": "pose_stream", "listen": "127.0.0.1:8888"}, "bodies": {"K00": 0, "K01": 1}},
                            "test")
    process = MocapProcess(config, "tcp/127.0.0.1:7447", Keys("units"), events_to=said)  # never run: no hub needed
    for time in (1.0, 1.01, 1.02):
        process._observe("K1", (0.5, 0.5, 0.0), time)
    assert process.events == ["rigid body 'K1' is not in mocap.bodies: ignored (mapped: K00, K01)"]
    assert said.getvalue() == "swarmrt mocap: rigid body 'K1' is not in mocap.bodies: ignored (mapped: K00, K01)\n"
