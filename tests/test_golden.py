"""Golden runs: fixed-seed lockstep runs whose every emitted packet, metric and summary figure is pinned.

The hashes were taken before the receive path, out-queue, recorder and codec were
optimized; a faster runtime must reproduce them bit for bit. If a deliberate change of
semantics moves them, say so in the commit and re-pin them from a run of the old code.

What the robots did (every packet, every robot's metric and counter) is hashed bit for bit.
The swarm's own float metrics (true lambda2 from LAPACK, distances, speeds) are hashed to 9
significant digits: they go through the BLAS and vector kernels the CPU selects, which round
the last bits differently on another kind of CPU (seen on 2026-12-17: the digests pinned on
the machine of the day before failed on an AVX2 one, and forcing OpenBLAS's SSE3 kernels
here moves lambda2 in its 16th digit and nothing else).
"""

from __future__ import annotations

import hashlib
import textwrap
from pathlib import Path
from types import MappingProxyType

import pytest

from swarmrt.bundled import SCRIPTS
from swarmrt.config import validate
from swarmrt.drivers.lockstep import LockstepSim
from swarmrt.recorder import Recorder
from swarmrt.runtime import Script, decode_packet
from swarmrt.runtime.messages import encode_message

# Every part of the runtime in one script: broadcasts and listeners, puts, gets (queries),
# removals, conflicting writers with a custom rule, swarms, random velocities, logs of all kinds.
EVERYTHING = """
heard = 0

def init(robot):
    def on_hello(topic, value, sender):
        global heard
        heard += 1
        if value[1] % 7 == 0:
            robot.stigmergy(2).put("last_seven", (sender, value[1]))
    robot.neighbors.listen("hello", on_hello)
    robot.stigmergy(2).onconflict(lambda key, local, remote: local if local.value < remote.value else remote)
    robot.stigmergy(2).onconflictlost(lambda key, lost: robot.log("lost", str(key)))

def step(robot):
    k = robot.step_count
    robot.neighbors.broadcast("hello", [robot.id, k, {"x": robot.rng.random()}])
    shared = robot.stigmergy(1)
    shared.put(robot.id, k)
    if k % 5 == robot.id % 5:
        shared.put("common", robot.id * 1000 + k)
    if k % 11 == 3:
        shared.put(robot.id, None)
    robot.stigmergy(2).put("race", robot.id)
    robot.log("common", repr(shared.get("common")))
    robot.log("missing", repr(shared.get(("never" + str(k % 3)))))
    robot.swarm(1).select(robot.rng.random() < 0.5)
    robot.swarm(1).exec(lambda: robot.log("kin", robot.neighbors.kin().count()))
    vx, vy = robot.rng.uniform(-0.2, 0.2, 2)
    robot.set_velocity(vx, vy, frame="body" if k % 2 else "world")
    robot.log("neighbors", robot.neighbors.count())
    robot.log("known", shared.size())
    robot.log("heard", heard)
    robot.log("ages", sum(e.age for e in map(shared.entry, shared.keys()) if e is not None))
"""

CASES = {
    "ideal": {"run": {"robots": 10, "duration": 6.0, "seed": 3}, "world": {"arena": [1.0, 1.0]}},
    "noisy": {
        "run": {"robots": 16, "duration": 6.0, "seed": 5},
        "world": {"arena": [2.0, 2.0]},
        "link": {"loss": 0.2, "jitter": 0.07, "latency": 0.03, "range_noise": 0.01, "bearing_noise": 0.02,
                 "delay": {"max": 0.2, "variable": True}, "packet_bytes": 300},
    },
    # A sparse random swarm of gossip (one key per robot, relayed hop by hop).
    "gossip": {"run": {"robots": 60, "duration": 4.0, "seed": 11}, "world": {"arena": [4.0, 4.0]}},
}

GOLDEN = {
    "gossip": "51015a4f49a4c63d62035e40383efe5bb32b1f2ab86a0df036d4e61365b78d61",
    "ideal": "a7616843d309ec6ae2d3ff7436598d0d23ebe2439e1efb240b05a4431c4e2bcc",
    "noisy": "06711e98dbb5afbf8817585341359c140048a1e0532b8737916de7b5e7232837",
}


def run_digest(tmp_path: Path, case: str | dict, decode: bool = False, workers: int = 1, script: Path | None = None) -> str:
    """sha256 of every packet emitted (in order), metrics.csv, events, and the summary without its
    wall-clock figures. `case`: a name in CASES or a config tree; `script`: EVERYTHING by default."""
    path = tmp_path / "everything.py"
    path.write_text(textwrap.dedent(EVERYTHING))
    if script is None:
        script = SCRIPTS.path("gossip") if case == "gossip" else path
    tree = CASES[case] if isinstance(case, str) else case
    sim = LockstepSim(Script.load(script), validate(tree), Recorder(events_to=None), decode=decode, workers=workers)
    digest = hashlib.sha256()
    schedule = sim._schedule

    def hashing_schedule(now, packets, poses):
        for _, packet in sorted(packets.items()):
            digest.update(b"-" if packet is None else packet)
        schedule(now, packets, poses)

    sim._schedule = hashing_schedule
    summary = sim.run(progress=False)
    sim.recorder.write(tmp_path / "out", summary)
    digest.update(_kernel_independent((tmp_path / "out" / "metrics.csv").read_text()).encode())
    for volatile in ("wall_time", "robot_steps_per_s"):
        summary.pop(volatile)
    digest.update(repr(sorted((name, _digits(value)) for name, value in summary.items())).encode())
    for stats in sim.robot_stats():
        digest.update(repr(sorted(stats.items())).encode())
    if sim.recorder.events:  # none in the pinned runs: their digests stay as they were
        digest.update(repr(sim.recorder.events).encode())
    sim.close()
    return digest.hexdigest()


def _digits(value: object) -> object:
    """A float to 9 significant digits (below 1e-9, zero: a disconnected swarm's lambda2 is rounding noise)."""
    if not isinstance(value, float):
        return value
    return "0" if abs(value) < 1e-9 else f"{value:.9g}"


def _kernel_independent(metrics_csv: str) -> str:
    """metrics.csv with the swarm's rows (no robot id) to 9 significant digits, the robots' rows as written."""
    lines = []
    for line in metrics_csv.splitlines():
        time, robot, name, value = line.split(",", 3)
        if robot == "" and time != "time":
            value = _digits(float(value))
        lines.append(f"{time},{robot},{name},{value}")
    return "\n".join(lines)


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_fixed_seed_run_is_bit_for_bit_the_pinned_one(tmp_path: Path, case: str) -> None:
    assert run_digest(tmp_path, case) == GOLDEN[case]


@pytest.mark.parametrize("case", ["ideal", "noisy"])
def test_unindexed_puts_give_the_same_run(tmp_path: Path, case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # Every PUT lane indexed (Packet.puts) is the default; without the index, PUTs take the
    # one-by-one path that decoded packets take (live robots) and must give the same run bit for bit.
    monkeypatch.setattr("swarmrt.runtime.outbox.RUN_MIN", 10**9)
    assert run_digest(tmp_path, case) == GOLDEN[case]


@pytest.mark.parametrize("case", sorted(CASES))
def test_receivers_that_decode_what_they_hear_give_the_same_run(tmp_path: Path, case: str) -> None:
    # As a live robot receives: every packet decoded from its bytes, relays encoded again.
    assert run_digest(tmp_path, case, decode=True) == GOLDEN[case]


def _typed(value):
    """A value with the type of every part spelled out, so equal means equal to the last type."""
    if isinstance(value, tuple):
        return (type(value).__name__, tuple(_typed(v) for v in value))
    if isinstance(value, MappingProxyType):
        return ("map", tuple((_typed(k), _typed(v)) for k, v in value.items()))
    return (type(value).__name__, value)


@pytest.mark.parametrize("case", ["ideal", "noisy"])
def test_the_lockstep_hands_receivers_exactly_what_they_would_decode(tmp_path: Path, case: str) -> None:
    # The lockstep skips decoding: each robot's out-queue builds the packet as receivers decode it.
    path = tmp_path / "everything.py"
    path.write_text(textwrap.dedent(EVERYTHING))
    sim = LockstepSim(Script.load(path), validate(CASES[case]), Recorder(events_to=None))
    checked = []

    def checking(step):
        def step_and_check(now, inbox, sensors):
            packet, command = step(now, inbox, sensors)
            runtime = step.__self__
            decoded = decode_packet(packet)
            assert _typed(runtime.sent[:4]) == _typed(decoded[:4])
            assert runtime.sent.encoded == tuple(encode_message(m) for m in decoded.messages)
            checked.extend(decoded.messages)
            return packet, command

        return step_and_check

    for runtime in sim.runtimes:
        runtime.step = checking(runtime.step)
    sim.run(progress=False)
    assert {type(m).__name__ for m in checked} == {"Broadcast", "SwarmList", "StigPut", "StigQuery", "SwarmJoin", "SwarmLeave"}
