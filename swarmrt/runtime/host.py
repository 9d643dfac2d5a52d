"""What a robot's services (neighbours, stigmergy, swarms) use of the runtime that holds them.

`RobotRuntime` is the one host. Each service holds it as a `Host`, so no service imports
the runtime, and this page is the whole contract between them.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from swarmrt.runtime.messages import Message


@runtime_checkable
class SwarmMembership(Protocol):
    def executing_members(self) -> set[int]:
        """The robots (this one included, if a member) of the swarm whose `exec` is running; raises outside one."""
        ...


@runtime_checkable
class Host(Protocol):
    id: int  # this robot's id
    time: float  # s, the time of the step being run
    step_count: int  # the step being run, from 0
    swarms: SwarmMembership
    stats: Counter[str]  # this robot's counters: a service counts what it drops there
    # The out-queue a stigmergy's put queues its PUT on in one call (stigmergy.put_entry): its lanes, lane_of,
    # message limit, packer, and refuse(message, size), which raises an oversize message's MessageTooLarge.
    put_queue: tuple[list[dict], dict, int, Any, Any]

    def send(self, message: Message, replaces: Any = None, best_effort: bool = False, encoded: bytes | None = None,
             entry: Any = None) -> None:
        """Queue `message` for the next packet (`RobotRuntime.send`)."""
        ...

    def push_broadcast(self, topic: str, value: Any) -> int:
        """Queue a script's broadcast of `value` (frozen here) on `topic` (`Outbox.push_broadcast`): `send` in one call,
        never best effort. Returns its size; raises outbox.MessageTooLarge or messages.UnsendableValue."""
        ...

    def relay(self, vid: int, keys: tuple, indices: list[int], start: int, messages: tuple[Message, ...],
              encoded: Sequence[bytes | None], entries: tuple, put_type: type | None = None) -> int:
        """Queue, best effort, the PUTs a stigmergy stored from a received run; how many were too large
        to queue (`Outbox.relay`)."""
        ...

    def next_query_serial(self) -> int:
        """A number this robot has not given a query before."""
        ...


def check_callable(call: str, function: Any) -> None:
    """TypeError at registration, naming the script's call, rather than at the first message it should handle."""
    if not callable(function):
        raise TypeError(f"{call}: expected a function, got {type(function).__name__} {function!r}")
