"""Buzz swarms: named subsets of robots, with membership known one hop away.

A robot announces its own swarms every `LIST_EVERY` steps (and at once on join
or leave); each robot keeps, for every neighbor it heard, which swarms that
neighbor is in, and forgets a membership after `EXPIRY_STEPS` without news.
"""

from __future__ import annotations

from typing import Any, Callable

from swarmrt.runtime.host import Host, check_callable
from swarmrt.runtime.messages import SwarmJoin, SwarmLeave, SwarmList

LIST_EVERY = 10
EXPIRY_STEPS = 50


class Swarm:
    """Handle on swarm `sid` for this robot (what `robot.swarm(sid)` returns)."""

    def __init__(self, sid: int, registry: Swarms) -> None:
        self.id = sid
        self._registry = registry

    def join(self) -> None:
        self._registry.join(self.id)

    def leave(self) -> None:
        self._registry.leave(self.id)

    def in_swarm(self) -> bool:
        return self.id in self._registry.mine

    def select(self, condition: Any) -> None:
        """Join if `condition` is true, else leave."""
        self.join() if condition else self.leave()

    def exec(self, function: Callable[[], Any]) -> Any:
        """Run function() if this robot is a member; inside it, neighbors.kin() means this swarm."""
        check_callable("swarm.exec", function)
        if not self.in_swarm():
            return None
        self._registry.executing.append(self.id)
        try:
            return function()
        finally:
            self._registry.executing.pop()

    def others(self, sid: int) -> Swarm:
        """Swarm `sid` made of the robots not in this swarm: this robot joins it iff it is not a member here."""
        other = self._registry.swarm(sid)
        other.select(not self.in_swarm())
        return other

    def __repr__(self) -> str:
        return f"Swarm({self.id}, member={self.in_swarm()})"


class Swarms:
    def __init__(self, host: Host) -> None:
        self._host = host
        self.mine: set[int] = set()
        self.executing: list[int] = []
        self._handles: dict[int, Swarm] = {}
        # robot id -> {swarm id: step when last heard}
        self._members: dict[int, dict[int, int]] = {}

    def swarm(self, sid: int) -> Swarm:
        if not isinstance(sid, int) or isinstance(sid, bool):
            raise TypeError(f"swarm id must be an int, got {type(sid).__name__}")
        if sid not in self._handles:
            self._handles[sid] = Swarm(int(sid), self)  # a plain int, as receivers decode it
        return self._handles[sid]

    # Join and leave of one swarm share an out-queue slot, so when both happen before the next
    # packet only the last one travels (priority order would otherwise send JOIN before LEAVE).
    def join(self, sid: int) -> None:
        if sid not in self.mine:
            self.mine.add(sid)
            self._host.send(SwarmJoin(sid), replaces=("membership", sid))

    def leave(self, sid: int) -> None:
        if sid in self.mine:
            self.mine.discard(sid)
            self._host.send(SwarmLeave(sid), replaces=("membership", sid))

    def members_of(self, sid: int) -> set[int]:
        """Robots (other than this one) known to be in swarm `sid`."""
        return {robot for robot, swarms in self._members.items() if sid in swarms}

    def executing_members(self) -> set[int]:
        if not self.executing:
            raise RuntimeError("neighbors.kin()/nonkin() only make sense inside swarm.exec(...)")
        return self.members_of(self.executing[-1])

    def receive(self, message: SwarmList | SwarmJoin | SwarmLeave, sender: int) -> None:
        now = self._host.step_count
        if isinstance(message, SwarmList):
            self._members[sender] = dict.fromkeys(message.swarms, now)
        elif isinstance(message, SwarmJoin):
            self._members.setdefault(sender, {})[message.sid] = now
        else:
            self._members.get(sender, {}).pop(message.sid, None)

    def tick(self) -> None:
        """Once per step: announce own swarms periodically, forget stale memberships."""
        step = self._host.step_count
        if self.mine and step % LIST_EVERY == 0:
            self._host.send(SwarmList(tuple(sorted(self.mine))), replaces="swarm-list")
        if not self._members:  # the usual case: no neighbor in any swarm
            return
        horizon = step - EXPIRY_STEPS
        for robot in list(self._members):
            fresh = {sid: heard for sid, heard in self._members[robot].items() if heard > horizon}
            if fresh:
                self._members[robot] = fresh
            else:
                del self._members[robot]
