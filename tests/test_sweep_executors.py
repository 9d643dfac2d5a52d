"""Sweep executors: runs as tasks of a Dask cluster (`--scheduler`; here a loopback LocalCluster of 2 worker
processes, no dashboard) give the rows local workers give, resume each other's directories, and both
survive a worker that dies mid-run."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
from pathlib import Path

import dask
import pytest
from distributed import LocalCluster

from swarmrt.cli import main
from swarmrt.experiments.executors import DaskExecutor, LocalExecutor
from swarmrt.experiments.specs import load_spec
from swarmrt.experiments.sweep import run_sweep
from live_harness import group_members, wait_for
from test_sweep_measures import typo_warning, warnings_in, write_rare_spec

# Every robot logs how many it hears; a robot of the first run to start kills its own worker process
# once (the marker file says it has), never the test process itself.
KILLER = """
import os, signal

def init(robot):
    if os.getpid() != robot.params["test_pid"] and robot.id == 0:
        try:
            os.close(os.open(robot.params["marker"], os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return
        os.kill(os.getpid(), signal.SIGKILL)

def step(robot):
    robot.set_velocity(0.05 * (robot.id % 3 - 1), 0.05)
    robot.log("heard", robot.neighbors.count())
"""

SPEC = """
[sweep]
script = "killer.py"
seeds = [1, 2]

[grid]
N = [3, 4]

[link]
loss = 0.3

[run]
duration = 1.5

[params]
test_pid = {pid}
marker = "{marker}"

[report.lambda2_min]
metric = "lambda2"
reduce = "min"

[report.heard]
metric = "heard"
of = "robots"
reduce = "mean"
stats = ["mean", "std"]
"""


@pytest.fixture(scope="module")
def cluster():
    # Workers from a fork server start in a second or two; spawned ones take ~10 s each on a loaded machine. Not
    # forked from this process: its threads (the cluster's own, xdist's) held locks a forked worker may wait on
    # for ever (a worker stuck at the cluster's close had hung the suite).
    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}), LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", scheduler_port=0,
                      dashboard_address=None, worker_dashboard_address=None) as local:
        yield local


def write_spec(folder: Path, kill: bool) -> str:
    (folder / "killer.py").write_text(KILLER)
    marker = folder / "killed"
    if not kill:
        marker.touch()
    (folder / "spec.toml").write_text(SPEC.format(pid=os.getpid(), marker=marker))
    return str(folder / "spec.toml")


def rows_without_wall_time(out: Path) -> list[tuple[str, ...]]:
    with open(out / "runs.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return sorted(tuple(value for key, value in row.items() if key != "wall_time") for row in rows)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("local")
    out = folder / "out"
    assert main(["sweep", write_spec(folder, kill=False), "--out", str(out), "--workers", "2"]) == 0
    return out


def sweep(spec: str, out: Path, executor: LocalExecutor | DaskExecutor) -> tuple[int, int]:
    """(runs done, runs already there) of one sweep, without the figures (seconds each on a loaded machine)."""
    outcome = run_sweep(load_spec(spec), out, executor, progress=False)
    return outcome.completed, outcome.skipped


def test_dask_workers_write_the_rows_and_table_local_workers_write(cluster: LocalCluster, local_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["sweep", write_spec(tmp_path, kill=False), "--out", str(out), "--scheduler", cluster.scheduler_address]) == 0
    assert len(rows_without_wall_time(out)) == 4
    assert rows_without_wall_time(out) == rows_without_wall_time(local_run)
    assert (out / "table.md").read_text() == (local_run / "table.md").read_text()


def test_a_sweep_begun_locally_resumes_on_dask_and_back(cluster: LocalCluster, local_run: Path, tmp_path: Path) -> None:
    spec = write_spec(local_run.parent, kill=False)  # the same spec file: the same experiment
    lines = (local_run / "runs.csv").read_text().splitlines(keepends=True)
    for executor, kept in ((DaskExecutor(cluster.scheduler_address), 1), (LocalExecutor(1), 3)):
        out = tmp_path / f"resumed_{kept}"
        out.mkdir()
        (out / "spec.json").write_bytes((local_run / "spec.json").read_bytes())
        (out / "runs.csv").write_text("".join(lines[: 1 + kept]))
        assert sweep(spec, out, executor) == (4 - kept, kept)
        assert rows_without_wall_time(out) == rows_without_wall_time(local_run)


def test_the_warning_on_robot_metrics_no_run_logged_is_the_same_on_dask(cluster: LocalCluster, tmp_path: Path) -> None:
    """Whichever run finishes first on the cluster (one without `rare` perhaps), `rare` is logged by some: no warning;
    the misspelt `rar` is named as with local workers (test_sweep_measures.py)."""
    spec = write_rare_spec(tmp_path)
    with open(tmp_path / "err.txt", "w") as err:
        outcome = run_sweep(load_spec(spec), tmp_path / "out", DaskExecutor(cluster), progress=False, progress_to=err)
    assert outcome.completed == 4
    assert warnings_in((tmp_path / "err.txt").read_text()) == [typo_warning(spec, "any of the 4 runs of this sweep")]


def test_a_dask_worker_that_dies_loses_only_its_run_which_is_retried(cluster: LocalCluster, local_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert sweep(write_spec(tmp_path, kill=True), out, DaskExecutor(cluster)) == (4, 0)  # a cluster object works too
    assert (tmp_path / "killed").exists()  # a worker did kill itself
    assert rows_without_wall_time(out) == rows_without_wall_time(local_run)


def test_a_local_worker_that_dies_costs_a_fresh_pool_not_the_sweep(local_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert sweep(write_spec(tmp_path, kill=True), out, LocalExecutor(2)) == (4, 0)
    assert (tmp_path / "killed").exists()
    assert rows_without_wall_time(out) == rows_without_wall_time(local_run)


def test_scheduler_and_workers_together_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", write_spec(tmp_path, kill=False), "--out", str(tmp_path / "out"), "--workers", "2",
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "--workers applies to local worker processes" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("address", "reason"),
    [
        ("tcp://127.0.0.1:1", "no Dask scheduler answered: Timed out trying to connect to tcp://127.0.0.1:1 after 0.5 s"),
        ("tcp://127.0.0.1:port", "not a scheduler address like tcp://HOST:8786"),
    ],
)
def test_a_scheduler_that_does_not_answer_is_one_line_naming_it_and_creates_no_directory(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], address: str, reason: str) -> None:
    out = tmp_path / "out"
    with dask.config.set({"distributed.comm.timeouts.connect": "0.5s"}):
        assert main(["sweep", write_spec(tmp_path, kill=False), "--out", str(out), "--scheduler", address]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"swarmrt: error: --scheduler {address}: {reason}") and len(err.splitlines()) == 1
    assert not out.exists()


# Every run kills the worker process that runs it (never the test process).
ALWAYS_KILLS = """
import os, signal

def init(robot):
    if os.getpid() != robot.params["test_pid"]:
        os.kill(os.getpid(), signal.SIGKILL)

def step(robot):
    pass
"""


def write_always_killing_spec(folder: Path) -> str:
    (folder / "killer.py").write_text(ALWAYS_KILLS)
    spec = SPEC.format(pid=os.getpid(), marker="unused").replace("seeds = [1, 2]", "seeds = [1]").replace("N = [3, 4]", "N = [3]")
    (folder / "spec.toml").write_text(spec.replace("duration = 1.5", "duration = 0.5"))
    return str(folder / "spec.toml")


def test_local_workers_that_keep_dying_stop_the_sweep_in_one_line_keeping_the_directory(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["sweep", write_always_killing_spec(tmp_path), "--out", str(out), "--workers", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        "swarmrt sweep spec: error: a local worker process died while running (killed by a signal, out of memory, a crash "
        "in C, or a script that ends its process, e.g. with os._exit), 4 times: the runs under way were run again on a "
        f"fresh pool 3 times; 0 of 1 runs are in {out / 'runs.csv'}, and the same command resumes the others")
    assert "Traceback" not in "\n".join(err)
    assert (out / "table.md").exists() and (out / "spec.json").exists()


def test_dask_workers_that_keep_dying_stop_the_sweep_in_one_line_naming_the_run(
        cluster: LocalCluster, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    allowed, cluster.scheduler.allowed_failures = cluster.scheduler.allowed_failures, 0  # one death, not four
    try:
        assert main(["sweep", write_always_killing_spec(tmp_path), "--out", str(out), "--scheduler", cluster.scheduler_address]) == 1
    finally:
        cluster.scheduler.allowed_failures = allowed
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (
        "swarmrt sweep spec: error: Dask stopped the sweep: the worker that ran the run of combination 000, seed 1 "
        "died while running it (killed by a signal, out of memory, a crash in C, or a script that ends its process, e.g. "
        "with os._exit; distributed.scheduler.allowed-failures = 0); the workers' logs say why; "
        f"0 of 1 runs are in {out / 'runs.csv'}, and the same command resumes the others")
    assert "Traceback" not in "\n".join(err)


# The script takes a lock of a module of the sweep's process; a thread of that process holds it for the whole sweep.
NEEDS_LOCK = """
import sys
sys.path.insert(0, {folder!r})
import held_lock

def step(robot):
    with held_lock.LOCK:
        robot.log("took", 1.0)
"""

TAKE_LOCK_AND_SWEEP = """
import sys, threading
from pathlib import Path
sys.path.insert(0, {folder!r})
import held_lock
from swarmrt.experiments.executors import LocalExecutor
from swarmrt.experiments.specs import load_spec
from swarmrt.experiments.sweep import run_sweep

taken = threading.Event()


def hold() -> None:  # as a thread of Rerun's, Zenoh's or a Dask client's may hold a lock at the fork
    with held_lock.LOCK:
        taken.set()
        threading.Event().wait()


threading.Thread(target=hold, daemon=True).start()
taken.wait()
outcome = run_sweep(load_spec({spec!r}), Path({out!r}), LocalExecutor(2), progress=False)
print(outcome.completed)
"""


def test_local_workers_start_clean_of_the_locks_held_in_the_sweep_process(tmp_path: Path) -> None:
    (tmp_path / "held_lock.py").write_text("import threading\nLOCK = threading.Lock()\n")
    (tmp_path / "needs_lock.py").write_text(NEEDS_LOCK.format(folder=str(tmp_path)))
    spec = tmp_path / "spec.toml"
    spec.write_text('[sweep]\nscript = "needs_lock.py"\nseeds = [1]\n\n[grid]\nN = [2, 3]\n\n[run]\nduration = 0.3\n\n'
                    '[report.took]\nmetric = "took"\nof = "robots"\nreduce = "mean"\n')
    program = TAKE_LOCK_AND_SWEEP.format(folder=str(tmp_path), spec=str(spec), out=str(tmp_path / "out"))
    # A forked worker would inherit the lock held, and wait on it until its step limit.
    result = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and result.stdout.split() == ["2"], result.stderr
    with open(tmp_path / "out" / "runs.csv", newline="") as handle:  # forked, each robot would fail at its step limit
        assert [(row["took"], row["script_errors"]) for row in csv.DictReader(handle)] == [("1.0", "0")] * 2


@pytest.mark.slow
def test_ctrl_c_stops_a_local_sweep_keeping_its_finished_runs_and_leaves_no_process(tmp_path: Path) -> None:
    (tmp_path / "logs.py").write_text("def step(robot):\n    robot.log('x', 1.0)\n")
    (tmp_path / "spec.toml").write_text('[sweep]\nscript = "logs.py"\nseeds = [1, 2, 3, 4, 5, 6, 7, 8]\n\n[grid]\nN = [10]\n\n'
                                        '[run]\nduration = 100\n\n[report.x]\nmetric = "x"\nof = "robots"\nreduce = "mean"\n')
    runs = tmp_path / "out" / "runs.csv"
    # Its own process group, as a terminal's foreground job: Ctrl-C reaches the workers and the fork server too.
    sweep = subprocess.Popen([sys.executable, "-m", "swarmrt.cli", "sweep", str(tmp_path / "spec.toml"), "--out",
                              str(tmp_path / "out"), "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True)
    try:
        assert wait_for(lambda: runs.exists() and runs.read_text().count("\n") >= 2, timeout=120)
        os.killpg(sweep.pid, signal.SIGINT)
        _, err = sweep.communicate(timeout=120)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait()
    assert sweep.returncode == 130, err
    done = runs.read_text().count("\n") - 1
    assert err.strip().splitlines()[-1] == (f"swarmrt sweep spec: interrupted, {done} of 8 runs in {runs}; "
                                            "the same command resumes") and "Traceback" not in err
    assert 1 <= done < 8
    assert wait_for(lambda: not group_members(sweep.pid), timeout=20)  # its workers, and a fork server and resource tracker if any
