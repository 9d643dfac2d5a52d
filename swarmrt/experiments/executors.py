"""Where a sweep's runs execute: local worker processes, or tasks on a Dask distributed cluster.

Both take the same RunJobs and give back the same RunResults (a run depends on
its job only), so runs.csv does not depend on the executor, and a sweep started
on one resumes on the other. An executor's session yields results as runs
finish; after Ctrl-C, `drain` yields what the runs already under way still
deliver and drops the rest (a resume runs them).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import AbstractContextManager, contextmanager
from typing import Any, Callable, Iterator, Protocol

from swarmrt.config import ConfigError
from swarmrt.experiments.runner import RunJob, RunResult, execute


class WorkersDied(Exception):
    """The sweep stopped because worker processes kept dying under its runs (the message says how often and why
    that may be); the runs finished before are in runs.csv and a re-run resumes."""


_DEATH_CAUSES = "killed by a signal, out of memory, a crash in C, or a script that ends its process, e.g. with os._exit"


class Session(Protocol):
    def results(self) -> Iterator[RunResult]: ...

    def drain(self) -> Iterator[RunResult]: ...


class Executor(Protocol):
    description: str  # for the progress line: "2 local worker processes", "Dask scheduler tcp://..."

    def session(self, jobs: list[RunJob]) -> AbstractContextManager[Session]: ...


# -- local worker processes ----------------------------------------------------

_stop_requested: Any = None  # multiprocessing Event in each worker: skip queued runs after Ctrl-C


def _init_worker(stop: Any) -> None:
    global _stop_requested
    _stop_requested = stop
    # Ctrl-C goes to the whole process group; the parent alone decides, so a worker finishes
    # its run (a few seconds) instead of dying with a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _execute_unless_stopped(job: RunJob) -> RunResult | None:
    """`execute` in a local worker; None when the sweep was interrupted before this run started."""
    if _stop_requested is not None and _stop_requested.is_set():
        return None
    return execute(job)


class _LocalSession:
    """The runs on a local pool. A worker that dies (killed, out of memory, a crash in C) breaks the whole
    pool, so the runs not yet delivered go to a fresh pool, up to `restarts` times."""

    def __init__(self, make_pool: Callable[[], ProcessPoolExecutor], jobs: list[RunJob], stop: Any, restarts: int) -> None:
        self.make_pool = make_pool
        self.stop = stop
        self.restarts = restarts
        self.tries = restarts + 1
        self.pool = make_pool()
        self.futures = {self.pool.submit(_execute_unless_stopped, job): job for job in jobs}

    def results(self) -> Iterator[RunResult]:
        while self.futures:
            try:
                for future in as_completed(list(self.futures)):
                    result = future.result()
                    del self.futures[future]
                    yield result
            except BrokenProcessPool:
                if self.restarts == 0:
                    raise WorkersDied(
                        f"a local worker process died while running ({_DEATH_CAUSES}), {self.tries} times: the runs under "
                        f"way were run again on a fresh pool {self.tries - 1} times") from None
                self.restarts -= 1
                self.pool.shutdown(wait=True, cancel_futures=True)
                self.pool = self.make_pool()
                self.futures = {self.pool.submit(_execute_unless_stopped, job): job for job in self.futures.values()}

    def drain(self) -> Iterator[RunResult]:
        self.stop.set()
        for future in self.futures:
            future.cancel()
        # Runs already started finish (workers ignore Ctrl-C); keep them.
        for future in self.futures:
            if not future.cancelled() and (result := future.result()) is not None:
                yield result


def _worker_context() -> multiprocessing.context.BaseContext:
    """How the workers start: forked from this process while it has one thread (the command line's
    case: at once, with everything imported), else forked from a server process that has only
    imported the runner. A fork copies every lock of this process but none of its other threads
    (Rerun's, Zenoh's, a Dask client's, a test runner's): a worker that needs a lock one of them
    held at the fork would wait for ever."""
    if _threads() == 1:
        return multiprocessing.get_context("fork")
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(["swarmrt.experiments.runner"])  # imported once: each worker starts at once
    return context


def _threads() -> int | None:
    """This process's threads, native ones included (Linux), or None where they cannot be counted."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return None


class LocalExecutor:
    """`workers` processes on this machine (default os.cpu_count()); a run per process at a time.
    After a worker dies, the runs not yet delivered are run again on a fresh pool (`restarts` times at most)."""

    def __init__(self, workers: int | None = None, restarts: int = 3) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers or os.cpu_count() or 1
        self.restarts = restarts
        self.description = f"{self.workers} local worker process{'' if self.workers == 1 else 'es'}"

    @contextmanager
    def session(self, jobs: list[RunJob]) -> Iterator[_LocalSession]:
        context = _worker_context()
        stop = context.Event()

        def make_pool() -> ProcessPoolExecutor:
            return ProcessPoolExecutor(min(self.workers, len(jobs)), mp_context=context, initializer=_init_worker,
                                       initargs=(stop,))

        session = _LocalSession(make_pool, jobs, stop, self.restarts)
        try:
            yield session
        finally:
            session.pool.shutdown(wait=True, cancel_futures=True)


# -- Dask distributed ----------------------------------------------------------


class _DaskSession:
    def __init__(self, client: Any, futures: list[Any], jobs: list[RunJob]) -> None:
        from distributed import as_completed as dask_completed

        self.client = client
        self.runs = {future.key: f"{job.combination:03d}, seed {job.seed}" for future, job in zip(futures, jobs)}
        self.pending = set(futures)
        self._completed = dask_completed(futures, loop=client.loop)

    def results(self) -> Iterator[RunResult]:
        from distributed.scheduler import KilledWorker

        for future in self._completed:
            self.pending.discard(future)
            try:
                result = future.result()  # a run's own error is raised here, as with local workers
            except KilledWorker as error:
                tries = getattr(error, "allowed_failures", 3) + 1
                raise WorkersDied(f"Dask stopped the sweep: {'the worker' if tries == 1 else f'each of the {tries} workers'} that ran "
                                  f"the run of combination {self.runs[future.key]} died while running it ({_DEATH_CAUSES}; "
                                  f"distributed.scheduler.allowed-failures = {tries - 1}); the workers' logs say why") from None
            future.release()
            yield result

    def drain(self) -> Iterator[RunResult]:
        finished = [future for future in self.pending if future.status == "finished"]
        self.pending -= set(finished)
        self.cancel_pending()
        for future in finished:
            yield future.result()

    def cancel_pending(self) -> None:
        """Cancel every run not yet delivered, in one request (one per future takes minutes for a large sweep)."""
        if self.pending:
            self.client.cancel(list(self.pending))
            self.pending.clear()


class DaskExecutor:
    """Runs as tasks of a Dask distributed cluster: `cluster` is a scheduler address ("tcp://host:8786"),
    a `distributed.Client`, or a cluster object (LocalCluster, dask-jobqueue's SLURMCluster, ...).

    A worker that dies mid-run loses that run only: the scheduler gives the task to another worker
    (up to its `distributed.scheduler.allowed-failures`, default 3, then the sweep stops with KilledWorker).
    Workers need swarmrt installed (the job carries the script's text, so not the spec's files).
    A scheduler address that is malformed, or that no scheduler answers within Dask's
    `distributed.comm.timeouts.connect` (default 30 s), is a ConfigError naming --scheduler."""

    def __init__(self, cluster: Any) -> None:
        try:
            from distributed.comm.addressing import get_address_host_port
        except ImportError:
            raise ConfigError("--scheduler needs Dask's distributed: pip install 'swarmrt[dask]'") from None
        if isinstance(cluster, str):
            try:
                get_address_host_port(cluster)
            except ValueError as error:
                raise ConfigError(f"--scheduler {cluster}: not a scheduler address like tcp://HOST:8786 ({error})") from None
        self.cluster = cluster
        self.address = getattr(cluster, "scheduler_address", cluster)
        self.description = f"Dask scheduler {self.address}"

    @contextmanager
    def session(self, jobs: list[RunJob]) -> Iterator[_DaskSession]:
        from distributed import Client

        if isinstance(self.cluster, Client):
            client = self.cluster
        else:
            try:
                client = Client(self.cluster, set_as_default=False)
            except OSError as error:  # "Timed out trying to connect to tcp://... after 30 s"
                raise ConfigError(f"--scheduler {self.address}: no Dask scheduler answered: {error}") from None
        try:
            # A key of its own per submission: an earlier sweep's run of the same (combination, seed) is another task.
            futures = [client.submit(execute, job, key=f"swarmrt-run-{job.combination}-{job.seed}-{os.urandom(4).hex()}")
                       for job in jobs]
            session = _DaskSession(client, futures, jobs)
            try:
                yield session
            finally:
                session.cancel_pending()
        finally:
            if client is not self.cluster:
                client.close()
