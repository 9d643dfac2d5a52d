"""Run a sweep: every (combination, seed) of a spec not yet in the output directory, on an executor.

    spec.py       the spec format: grid, seeds, exclusions, measures ([report.NAME])
    measures.py   per-run reducers, per-combination aggregates, named references
    runner.py     plan the runs (shared starts) and execute one
    executors.py  local worker processes or a Dask cluster
    store.py      runs.csv, series/, spec.json (resume)
    report.py     table.md and figures/
    specs.py      the built-in specs (one registry) and load_spec
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from tqdm import tqdm

from swarmrt.experiments.executors import Executor, LocalExecutor, WorkersDied
from swarmrt.experiments.runner import RobotMetricsSeen, check_swarm_measures, plan_runs
from swarmrt.experiments.spec import SweepSpec
from swarmrt.experiments.store import RunStore


@dataclass(frozen=True)
class SweepOutcome:
    total: int  # runs the spec asks for
    skipped: int  # already in runs.csv when the sweep started
    completed: int  # finished by this call
    interrupted: bool
    warnings: tuple[str, ...] = ()  # printed once the runs are over: `of = "robots"` measures no robot logged


class _ProgressLines:
    """Progress for a log file or pipe (a cluster job's output): a line every `every` seconds and at the end."""

    def __init__(self, name: str, total: int, done: int, to: TextIO, every: float = 30.0) -> None:
        self.name, self.total, self.done, self.to, self.every = name, total, done, to, every
        self.started = self.last = time.monotonic()

    def update(self) -> None:
        self.done += 1
        now = time.monotonic()
        if now - self.last >= self.every or self.done == self.total:
            self.last = now
            print(f"swarmrt sweep {self.name}: {self.done}/{self.total} runs, {now - self.started:.0f} s", file=self.to, flush=True)

    def __enter__(self) -> _ProgressLines:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


def run_sweep(spec: SweepSpec, out: Path, executor: Executor | None = None, progress: bool = True,
              progress_to: TextIO | None = None) -> SweepOutcome:
    """Run every (combination, seed) of `spec` not yet in `out`/runs.csv on `executor` (default: local
    worker processes, one per CPU). Ctrl-C stops queued runs, keeps the ones that finish, and returns.
    A swarm measure whose metric the runs do not record is a ConfigError before `out` or `executor` is
    touched; once the runs are over (all, or those finished by Ctrl-C), a warning per `of = "robots"` measure
    whose metric no robot of any of them logged (a metric logged only on some event may be missing from a few runs).
    Worker processes that keep dying under a run stop the sweep with WorkersDied (the finished runs are kept).
    Progress and warnings go to `progress_to` (default stderr): a bar on a terminal, a line every 30 s elsewhere."""
    executor = executor or LocalExecutor()
    progress_to = progress_to or sys.stderr  # the stream of the call, not of the import
    store = RunStore(out, spec)
    done = store.finished()
    seen = RobotMetricsSeen(spec, store.rows())  # the rows already there tell which robot metrics their runs logged
    jobs = plan_runs(spec, skip=done)
    completed = 0
    interrupted = False
    died: WorkersDied | None = None
    if not jobs:
        return SweepOutcome(spec.runs, len(done), 0, False)
    # Before the session: a measure of a swarm metric these runs do not record writes nothing and submits no task.
    recorded = check_swarm_measures(spec, jobs)
    # The session first: an executor that cannot start (a scheduler that does not answer) leaves `out` as it was.
    with executor.session(jobs) as session:
        if progress:
            print(f"swarmrt sweep {spec.name}: {len(jobs)} runs on {executor.description}"
                  + (f" ({len(done)} already in {store.csv_path})" if done else ""), file=progress_to, flush=True)
        if progress and not progress_to.isatty():
            bar: tqdm | _ProgressLines = _ProgressLines(spec.name, spec.runs, len(done), progress_to)
        else:
            bar = tqdm(total=spec.runs, initial=len(done), unit="run", desc=spec.name, file=progress_to,
                       dynamic_ncols=True, disable=not progress)
        store.open()
        try:
            with bar:
                try:
                    for result in session.results():
                        store.add(result)
                        seen.add(result)
                        completed += 1
                        bar.update()
                except WorkersDied as error:  # the runs finished before it are kept
                    died = error
                except KeyboardInterrupt:
                    interrupted = True
                    for result in session.drain():
                        store.add(result)
                        seen.add(result)
                        completed += 1
                        bar.update()
        finally:
            store.close()
    if died is not None:
        raise WorkersDied(f"{died}; {len(done) + completed} of {spec.runs} runs are in {store.csv_path}, "
                          "and the same command resumes the others")
    # Once the runs are over, not after the first: a script may log a metric only on some event, in some runs.
    warnings = seen.warnings({name for names in recorded.values() for name in names}, interrupted)
    for warning in warnings:
        print(f"swarmrt sweep {spec.name}: warning: {warning}", file=progress_to, flush=True)
    return SweepOutcome(spec.runs, len(done), completed, interrupted, tuple(warnings))
