"""The neighbor table: who was heard this step, at what range and bearing (Buzz's `neighbors`)."""

from __future__ import annotations

from typing import Any, Callable, Iterator, NamedTuple

from swarmrt.runtime.host import Host, check_callable


class Neighbor(NamedTuple):
    id: int
    distance: float  # m, measured at delivery
    azimuth: float  # rad, in this robot's body frame, counter-clockwise, in (-pi, pi]


class NeighborSet:
    """A read-only set of neighbors with Buzz's query methods; `filter`, `kin` and `nonkin` return new sets."""

    def __init__(self, table: dict[int, Neighbor], host: Host) -> None:
        self._table = table
        self._host = host

    def get(self, robot_id: int) -> Neighbor | None:
        return self._table.get(robot_id)

    def count(self) -> int:
        return len(self._table)

    def __len__(self) -> int:
        return len(self._table)

    def __iter__(self) -> Iterator[Neighbor]:
        return iter(list(self._table.values()))

    def __contains__(self, robot_id: object) -> bool:
        return robot_id in self._table

    def ids(self) -> list[int]:
        return list(self._table)

    def foreach(self, function: Callable[[Neighbor], None]) -> None:
        for neighbor in list(self._table.values()):
            function(neighbor)

    def map(self, function: Callable[[Neighbor], Any]) -> dict[int, Any]:
        """{neighbor id: function(neighbor)}."""
        return {robot_id: function(neighbor) for robot_id, neighbor in self._table.items()}

    def reduce(self, function: Callable[[Any, Neighbor], Any], accumulator: Any) -> Any:
        """Fold like functools.reduce: accumulator = function(accumulator, neighbor) for each neighbor."""
        for neighbor in list(self._table.values()):
            accumulator = function(accumulator, neighbor)
        return accumulator

    def filter(self, predicate: Callable[[Neighbor], bool]) -> NeighborSet:
        return NeighborSet({i: n for i, n in self._table.items() if predicate(n)}, self._host)

    def kin(self) -> NeighborSet:
        """Neighbors that belong to the swarm being executed (inside `swarm.exec`)."""
        members = self._host.swarms.executing_members()
        return NeighborSet({i: n for i, n in self._table.items() if i in members}, self._host)

    def nonkin(self) -> NeighborSet:
        """Neighbors that do not belong to the swarm being executed."""
        members = self._host.swarms.executing_members()
        return NeighborSet({i: n for i, n in self._table.items() if i not in members}, self._host)

    def __repr__(self) -> str:
        return f"NeighborSet({list(self._table.values())!r})"


class Neighbors(NeighborSet):
    """This step's neighbors plus the broadcast/listen channel (Buzz's neighbors.broadcast)."""

    def __init__(self, host: Host) -> None:
        super().__init__({}, host)
        # topic -> function(topic, value, sender); read by the runtime's receive loop, which calls them
        self.listeners: dict[str, Callable[[str, Any, int], None]] = {}

    def broadcast(self, topic: str, value: Any) -> None:
        """Send (topic, value) to every robot in range; raises if it can never fit in a packet."""
        if not isinstance(topic, str):
            raise TypeError(f"broadcast topic must be a str, got {type(topic).__name__}")
        self._host.push_broadcast(str(topic), value)  # queued as every receiver will decode it (its value frozen)

    def listen(self, topic: str, function: Callable[[str, Any, int], None]) -> None:
        """Call function(topic, value, sender_id) for each broadcast on `topic` received from now on."""
        if not isinstance(topic, str):
            raise TypeError(f"listen: a topic is a str, as broadcast sends it; got {type(topic).__name__}")
        check_callable("listen", function)
        self.listeners[topic] = function

    def ignore(self, topic: str) -> None:
        self.listeners.pop(topic, None)

    def rebuild(self, table: dict[int, Neighbor]) -> None:
        self._table = table
