"""A lockstep run's robots on several processes: the same run, bit for bit, on more cores.

`LockstepSim(workers=W)` splits the robots into W fixed groups by their starting x (radio
neighbours then mostly share a group). The lockstep process keeps group 0, the smaller; each other group
lives in a worker process running `python -m swarmrt.drivers.lockstep_workers`, so W
processes step robots in all. Only the robots' steps move: the world, the radio, the metrics
and the recorder stay in the lockstep process. At each grid point it sends every worker its
stepping robots' clocks, sensors and inboxes (as columns), steps group 0 while they step
theirs, and merges the packets, commands, failures and logs in id order, as one process
would step them. A runtime is pure (swarmrt.runtime.robot), so where it runs changes nothing.

A packet crosses to a worker at most once, as bytes, and only if that worker's robots hear
it. The worker decodes it once and hands that one Packet to every receiver, as the
one-process lockstep hands its sender's `sent` to all. A worker keeps its own robots'
packets as they were sent. Either kind stays until the lockstep says its last delivery is
done (`forget`). A packet is named by its sender and the sender's step: k * robots + i.

Protocol: frames of an 8-byte little-endian length and a pickle, on the worker's stdin (requests)
and stdout (replies); only the lockstep's own child processes are on either end. A worker exits
when its stdin closes, so it never outlives the lockstep, and ignores Ctrl-C, which the lockstep
holds back until an exchange is over so that the streams stay in step.
"""

from __future__ import annotations

import marshal
import os
import pickle
import signal
import subprocess
import sys
import threading
import traceback
import weakref
from collections.abc import Mapping, Sequence
from itertools import repeat
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np

from swarmrt.runtime import Delivery, MalformedPacket, Packet, RobotRuntime, Script, ScriptError, decode_packet
from swarmrt.runtime.step_limit import shared_timer

_new_tuple = tuple.__new__  # a named tuple from a tuple of exactly its fields
_LENGTH = 8  # bytes of a frame's length


class WorkerDied(RuntimeError):
    """A worker process ended or failed; the message names it and what it said."""


class StepResult(NamedTuple):
    """What one robot's step gave the lockstep."""

    robot: int
    packet: bytes | None
    command: Any
    failure: str | None  # the robot's traceback once it has failed (from a worker: the first time only)
    logs: list[tuple[str, Any]]


def _write(stream: IO[bytes], message: Any) -> None:
    frame = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(len(frame).to_bytes(_LENGTH, "little"))
    stream.write(frame)
    stream.flush()


def _read(stream: IO[bytes]) -> Any:
    """The next message, or EOFError when the other side has gone."""
    header = stream.read(_LENGTH)
    if len(header) < _LENGTH:
        raise EOFError
    size = int.from_bytes(header, "little")
    frame = stream.read(size)
    if len(frame) < size:
        raise EOFError
    return pickle.loads(frame)


# The lockstep process steps group 0 while it also computes the swarm metrics and records (it
# overlaps the workers' steps: LockstepSim._record_swarm), and its robots step slower there (a
# bigger process: 0.36-0.39 ms a robot against a worker's 0.32-0.36, gossip at N = 200), so group 0
# is the smaller: this share of what each worker gets. At equal halves, per tick, the lockstep's
# group took 36 ms + 4 ms of its own, the worker's 32 ms, and the worker then waited 7-9 ms for the
# lockstep to read its reply; at 0.8 (89 and 111 robots) it waited 4 ms, at 0.7 the lockstep waited.
LOCKSTEP_SHARE = 0.8


def split_by_x(xs: np.ndarray, workers: int, first_share: float = LOCKSTEP_SHARE) -> list[list[int]]:
    """Robot indices in `workers` groups, each a band of starting x: group 0 `first_share` of the
    size of each other (rounded; every group at least one robot, given as many robots as groups)."""
    order = np.argsort(xs, kind="stable")
    shares = np.cumsum([first_share] + [1.0] * (workers - 1))
    ends = np.rint(shares / shares[-1] * len(order)).astype(np.int64)
    ends = np.clip(ends, np.arange(1, workers + 1), len(order) - np.arange(workers - 1, -1, -1))
    return [sorted(group.tolist()) for group in np.split(order, ends[:-1])]


class RobotWorkers:
    """The lockstep's side: group 0 in this process, each other group in a worker process.

    Every request goes to every group; group w > 0 gets it on its process's stdin, group 0
    runs it here (the same `_Worker` code) once the others have theirs.
    """

    def __init__(self, script: Script, groups: list[list[int]], robots: int, *, params: dict[str, Any],
                 packet_bytes: int, seed: int, decode: bool, step_time_limit: float | None = None) -> None:
        self.robots = robots
        self.groups = groups
        self.worker_of = np.empty(robots, dtype=np.int64)
        for w, group in enumerate(groups):
            self.worker_of[group] = w
        self._processes: list[subprocess.Popen] = []  # group w's is [w - 1]
        self._local: _Worker | None = None  # group 0
        self._local_request: tuple | None = None
        self._holding = False  # Ctrl-C held back during an exchange (_hold_interrupts)
        self._interrupted = False
        self.broken = False  # an exchange failed: the workers are stopped
        # Stopped at garbage collection or exit if close() was not called: no stray process.
        self._finalizer = weakref.finalize(self, _stop, self._processes)
        # A worker's stdout is the protocol's; what its robots print goes to this process's stdout,
        # handed over as another descriptor, as the robots stepped here print.
        prints = os.dup(sys.stdout.fileno() if _has_fileno(sys.stdout) else 1)  # not 1: a worker's 1 is the pipe
        try:
            for _ in groups[1:]:
                self._processes.append(subprocess.Popen([sys.executable, "-m", __name__, str(prints)], stdin=subprocess.PIPE,
                                                        stdout=subprocess.PIPE, pass_fds=(prints,)))
        finally:
            os.close(prints)
        code = marshal.dumps(script.code)
        for w, group in enumerate(groups):
            self._send(w, ("load", str(script.path), code, group, robots, params, packet_bytes, seed, decode, step_time_limit))
        self._replies()  # group 0 loads while the workers do
        self._bytes: dict[int, bytes] = {}  # packets with deliveries still to come
        self._left: dict[int, int] = {}  # and how many
        self._held: list[set[int]] = [set() for _ in groups]  # foreign packets each worker holds
        self._forget: list[int] = []  # packets done with, for every worker at its next step

    def _check_running(self) -> None:
        if self.broken:
            raise WorkerDied("the lockstep workers were stopped by an earlier error")
        if not self._finalizer.alive:
            raise RuntimeError("the lockstep workers are closed (LockstepSim.close)")

    @property
    def pids(self) -> list[int]:
        """The worker processes' ids (groups 1 .. W-1)."""
        return [process.pid for process in self._processes]

    def _replies(self) -> list[Any]:
        """Every worker's reply to the request just sent, in worker order; on any failure the
        workers are stopped (their streams are out of step) and the error raised."""
        try:
            return self._read_replies()
        except BaseException:
            self.broken = True
            self.close()
            raise

    def _send(self, w: int, request: tuple) -> None:
        if w == 0:
            self._local_request = request
            return
        try:
            _write(self._processes[w - 1].stdin, request)
        except OSError:  # its end of the pipe has closed: it has died
            self._died(w)

    def _died(self, w: int) -> None:
        process = self._processes[w - 1]
        self.broken = True
        try:
            code = process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            code = "none yet"
        self.close()
        raise WorkerDied(f"lockstep worker {w} (pid {process.pid}) exited with code {code}; "
                         "its error, if any, is on stderr above") from None

    def _read_replies(self) -> list[Any]:
        request, self._local_request = self._local_request, None
        op, *args = request
        if op == "load":
            self._local = _Worker(*args)
            replies = [None]
        else:
            replies = [getattr(self._local, op)(*args)]
        for w, process in enumerate(self._processes, start=1):
            try:
                status, reply = _read(process.stdout)
            except EOFError:
                self._died(w)
            if status == "script error":
                raise ScriptError(reply)
            if status == "error":
                raise WorkerDied(f"lockstep worker {w} (pid {process.pid}) failed:\n{reply}")
            replies.append(reply)
        return replies

    def sent(self, senders: list[int], steps: list[int], packets: list[bytes], deliveries: np.ndarray) -> np.ndarray:
        """Register the packets just sent (sender i at its step k) with their counts of deliveries; their names."""
        names = np.asarray(steps, dtype=np.int64) * self.robots + np.asarray(senders, dtype=np.int64)
        for name, packet, count in zip(names.tolist(), packets, deliveries.tolist()):
            if count:
                self._bytes[name] = packet
                self._left[name] = count
            else:
                self._forget.append(name)
        return names

    def send(self, stepping: list[int], steps: list[int], times: list[float], sensors: list[Any],
             due: tuple[np.ndarray, ...]) -> None:
        """Start stepping these robots (ascending ids) on their workers; receive() gives the results.
        `due` is what they hear, as columns (receivers, senders, distances, azimuths, sent,
        arrivals, packet names) sorted by receiver."""
        self._check_running()
        self._hold_interrupts()
        try:
            self._send_step(stepping, steps, times, sensors, due)
        except BaseException:
            self.broken = True  # a request may be half written: the streams are out of step
            self.close()
            self._release_interrupts()
            raise

    def _send_step(self, stepping: list[int], steps: list[int], times: list[float], sensors: list[Any],
                   due: tuple[np.ndarray, ...]) -> None:
        receivers, *columns, names = due
        worker = self.worker_of[receivers]
        stepping_worker = self.worker_of[stepping].tolist()
        forget, self._forget = self._forget, []
        if names.size:
            delivered, counts = np.unique(names, return_counts=True)
            for name, count in zip(delivered.tolist(), counts.tolist()):
                left = self._left[name] - count
                if left:
                    self._left[name] = left
                else:
                    del self._left[name]
                    forget.append(name)
        for w in range(len(self.groups)):
            mine = [n for n, owner in enumerate(stepping_worker) if owner == w]
            rows = worker == w
            heard = names[rows]
            group_names = [name for name in np.unique(heard).tolist()
                           if self.worker_of[name % self.robots] != w and name not in self._held[w]]
            self._held[w].update(group_names)
            request = ("step", [stepping[n] for n in mine], [steps[n] for n in mine], [times[n] for n in mine],
                       [sensors[n] for n in mine], receivers[rows], *(column[rows] for column in columns), heard,
                       {name: self._bytes[name] for name in group_names}, forget)
            self._send(w, request)
        for name in forget:
            self._bytes.pop(name, None)
            for held in self._held:
                held.discard(name)

    def receive(self, stepping: list[int]) -> list[StepResult]:
        """What the robots of the last send() gave, in the order of `stepping`; a Ctrl-C during
        the exchange is raised here, once every reply is in."""
        try:
            replies = self._replies()
        finally:
            self._release_interrupts()
        by_robot = {result.robot: result for results in replies for result in results}
        return [by_robot[i] for i in stepping]

    def _hold_interrupts(self) -> None:
        """Hold Ctrl-C back until the exchange is over (`_release_interrupts`): a request cut in
        half, or replies left unread, would put the streams out of step. Only where Ctrl-C is
        Python's default KeyboardInterrupt, in the main thread; elsewhere an interrupted
        exchange stops the workers instead."""
        if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            self._interrupted = False
            signal.signal(signal.SIGINT, self._note_interrupt)
            self._holding = True

    def _note_interrupt(self, signum: int, frame: Any) -> None:
        if not self._interrupted:
            self._interrupted = True
            return
        # A second Ctrl-C: the exchange is not ending (a worker stuck in C, where its step limit
        # cannot reach). The workers are killed, not waited for, and the run stops now.
        self._holding = self._interrupted = False
        signal.signal(signal.SIGINT, signal.default_int_handler)
        self.broken = True
        for process in self._processes:
            process.kill()
        raise KeyboardInterrupt

    def _release_interrupts(self) -> None:
        if not self._holding:
            return
        signal.signal(signal.SIGINT, signal.default_int_handler)
        self._holding = False
        if self._interrupted:
            raise KeyboardInterrupt

    def reset(self) -> None:
        """Every robot starts over (RobotRuntime.reset), keeping its script instance."""
        self._bytes.clear()
        self._left.clear()
        self._forget.clear()
        for held in self._held:
            held.clear()
        self._request(("reset",))

    def finish(self) -> list[tuple[int, str]]:
        """End of run: every robot's destroy(robot) (RobotRuntime.close); (robot, traceback) of those whose
        destroy failed. Nothing if an error stopped the workers."""
        if self.broken:
            return []
        return sorted(failed for reply in self._request(("finish",)) for failed in reply)

    def stats(self) -> list[dict[str, int]]:
        """Each robot's counters (RobotRuntime.counters), in id order; empty once an error stopped the workers."""
        if self.broken:
            return [{} for _ in range(self.robots)]
        by_robot = {robot: stats for reply in self._request(("stats",)) for robot, stats in reply}
        return [by_robot[i] for i in range(self.robots)]

    def _request(self, request: tuple) -> list[Any]:
        """Send `request` to every group and return their replies (a failure stops the workers:
        `_send`, `_replies`)."""
        self._check_running()
        self._hold_interrupts()
        try:
            for w in range(len(self.groups)):
                self._send(w, request)
            return self._replies()
        finally:
            self._release_interrupts()

    def close(self) -> None:
        """End the worker processes (closing their stdin); idempotent."""
        self._finalizer()


def _stop(processes: list[subprocess.Popen]) -> None:
    for process in processes:
        if process.stdin is not None and not process.stdin.closed:
            try:
                process.stdin.close()
            except OSError:  # it has gone already
                pass
    for process in processes:
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        if process.stdout is not None:
            process.stdout.close()


class _Worker:
    """The worker's side: its group's runtimes and the packets they may still hear."""

    def __init__(self, path: str, code: bytes, group: list[int], robots: int, params: dict[str, Any],
                 packet_bytes: int, seed: int, decode: bool, step_time_limit: float | None) -> None:
        script = Script(Path(path), marshal.loads(code))
        self.runtimes = {i: RobotRuntime(i, script, params=params, packet_bytes=packet_bytes, seed=seed,
                                         step_time_limit=step_time_limit) for i in group}
        self.robots = robots
        self.decode = decode
        self.packets: dict[int, Packet | bytes] = {}
        self.reported: set[int] = set()

    def step(self, stepping: list[int], steps: list[int], times: list[float], sensors: list[Any], receivers: np.ndarray,
             senders: np.ndarray, distances: np.ndarray, azimuths: np.ndarray, sent: np.ndarray, arrivals: np.ndarray,
             names: np.ndarray, arriving: dict[int, bytes], forget: list[int]) -> list[StepResult]:
        packets = self.packets
        for name, data in arriving.items():
            packets[name] = data if self.decode else _decoded(data)
        heard = list(map(packets.__getitem__, names.tolist()))
        for name in forget:
            packets.pop(name, None)
        results = step_group(self.runtimes, stepping, times, sensors, (receivers, senders, distances, azimuths, sent, arrivals), heard)
        for n, (k, (i, packet, command, failure, logs)) in enumerate(zip(steps, results)):
            if packet is not None:
                packets[k * self.robots + i] = packet if self.decode else self.runtimes[i].sent
            if failure is not None:
                if i in self.reported:  # told once: a failed robot's traceback does not cross again
                    results[n] = StepResult(i, packet, command, None, logs)
                else:
                    self.reported.add(i)
        return results

    def reset(self) -> None:
        self.packets.clear()
        self.reported.clear()
        for runtime in self.runtimes.values():
            runtime.reset()

    def finish(self) -> list[tuple[int, str]]:
        return close_group(self.runtimes)

    def stats(self) -> list[tuple[int, dict[str, int]]]:
        return [(i, runtime.counters()) for i, runtime in self.runtimes.items()]


def step_group(runtimes: Mapping[int, RobotRuntime] | Sequence[RobotRuntime], stepping: list[int], times: list[float],
               sensors: list[Any], due: tuple[np.ndarray, ...], packets: list[Packet | bytes]) -> list[StepResult]:
    """Phase 3 for a group of robots: each of `stepping` (ascending) steps at its time with its
    sensors and its inbox, cut from `due` (columns receivers, senders, distances, azimuths, sent,
    arrivals, sorted by receiver; `packets` beside them). The failure is the robot's, every step."""
    receivers, senders, distances, azimuths, sent, arrivals = due
    # Python scalars once for all (tolist), the deliveries built at C level, then each
    # receiver's run of them is its inbox.
    fields = zip(senders.tolist(), distances.tolist(), azimuths.tolist(), sent.tolist(), arrivals.tolist(), packets)
    deliveries = list(map(_new_tuple, repeat(Delivery), fields))
    starts = receivers.searchsorted(stepping, side="left").tolist()  # the method: np.searchsorted's wrapper costs as much again
    ends = receivers.searchsorted(stepping, side="right").tolist()
    results = []
    with shared_timer():  # the group's step limits on one timer
        for i, now, sensed, start, end in zip(stepping, times, sensors, starts, ends):
            runtime = runtimes[i]
            packet, command = runtime.step(now, deliveries[start:end], sensed)
            results.append(_new_tuple(StepResult, (i, packet, command, runtime.failure, runtime.take_logs())))
    return results


def close_group(runtimes: Mapping[int, RobotRuntime] | Sequence[RobotRuntime]) -> list[tuple[int, str]]:
    """End of run for a group of robots (RobotRuntime.close: the script's destroy); (robot, traceback)
    of each whose destroy failed, to be said as a step's failure is."""
    failed = []
    for i, runtime in runtimes.items() if isinstance(runtimes, Mapping) else enumerate(runtimes):
        before = runtime.failure
        runtime.close()
        if runtime.failure is not None and before is None:
            failed.append((i, runtime.failure))
    return failed


def _decoded(data: bytes) -> Packet | bytes:
    """The packet as its receivers decode it; bytes that do not decode go as they are (each receiver counts them)."""
    try:
        return decode_packet(data)
    except MalformedPacket:
        return data


def serve(requests: IO[bytes], replies: IO[bytes]) -> None:
    """A worker's loop: one reply per request until the requests end."""
    from swarmrt.drivers.collector import fewer_collections

    worker: _Worker | None = None
    with fewer_collections():
        while True:
            try:
                request = _read(requests)
            except EOFError:
                return
            op, *args = request
            try:
                if op == "load":
                    worker = _Worker(*args)
                    reply = None
                else:
                    reply = getattr(worker, op)(*args)
            except ScriptError as error:  # the script cannot load: the lockstep raises it as it would
                _write(replies, ("script error", str(error)))
                continue
            except Exception:
                _write(replies, ("error", traceback.format_exc()))
                continue
            _write(replies, ("ok", reply))


def _has_fileno(stream: IO[str]) -> bool:
    try:
        stream.fileno()
    except (AttributeError, OSError, ValueError):  # a stream without a descriptor (pytest's capture, StringIO)
        return False
    return True


def main() -> None:
    """`python -m swarmrt.drivers.lockstep_workers [PRINTS_FD]`: serve the lockstep on stdin and stdout."""
    # Ctrl-C reaches the whole process group; the lockstep decides what it means (it finishes
    # the run and closes the workers' stdin), so a worker leaves only when its stdin ends.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The protocol owns the original stdout; anything else written to stdout (a script's
    # print(), a C library) goes to the lockstep's stdout (PRINTS_FD), or stderr without one.
    protocol_out = os.fdopen(os.dup(1), "wb")
    os.dup2(int(sys.argv[1]) if len(sys.argv) > 1 else 2, 1)
    serve(sys.stdin.buffer, protocol_out)


if __name__ == "__main__":
    # Run the module by its own name, so that what a worker pickles (StepResult) is the class
    # the lockstep knows, not a copy in __main__.
    from swarmrt.drivers.lockstep_workers import main as serve_the_lockstep

    serve_the_lockstep()
