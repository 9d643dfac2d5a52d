"""`swarmrt sweep`: run a spec's grid x seeds in parallel, then write table.md and figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SWEEP_HELP = """\
Runs every combination of the spec's grid with every seed, one lockstep run per
worker process (or per task of a Dask cluster with --scheduler), and writes into DIR:
  runs.csv     one row per run: swept values, seed, one column per measure of the
               spec's [report.NAME] tables, wall_time (s), script_errors
  table.md     per combination: each measure's aggregates over the runs, runs,
               script errors, links to the figures
  figures/     METRIC_NNN.png per swarm metric and combination (all runs, the
               measure's line), summary_NAME.png per measure
  series/      each run's reported swarm metrics per control step (.npy); spec.json
Runs are appended to runs.csv as they finish. Ctrl-C keeps every finished run;
running the same command with the same --out resumes, skipping runs already in
runs.csv, whichever executor ran them (with all runs done it only rewrites
table.md and the figures). A measure of a swarm metric the runs do not record
is refused before the first run; one of a robot.log metric that no robot logged
in any run is a warning once the runs are over. A spec's script is a path
relative to the spec file's folder, or the name of a built-in example script;
`--show NAME` prints a built-in spec to start your own from. The spec format:
docs/experiments.md.
"""


def cmd_sweep(args: argparse.Namespace) -> int:
    from swarmrt.bundled import SWEEP_SPECS
    from swarmrt.experiments.executors import DaskExecutor, LocalExecutor, WorkersDied
    from swarmrt.experiments.report import summarize, write_figures, write_table
    from swarmrt.experiments.specs import load_spec
    from swarmrt.experiments.sweep import run_sweep

    if args.list:
        names = SWEEP_SPECS.names()
        width = max(map(len, names), default=0)
        for name in names:
            spec = load_spec(name)
            sizes = f"{_count(len(spec.combinations()), 'combination')} x {_count(len(spec.seeds), 'seed')} = {_count(spec.runs, 'run')}"
            print(f"{name:<{width}}  {sizes}: {spec.description}", flush=True)  # a line at a time, as it is read
        return 0
    if args.show is not None:
        print(SWEEP_SPECS.path(args.show).read_text().strip())
        return 0
    if args.spec is None or args.out is None:
        print("swarmrt: error: sweep needs SPEC and --out DIR (or --list / --show NAME)", file=sys.stderr)
        return 2
    if args.scheduler is not None and args.workers is not None:
        print("swarmrt: error: --workers applies to local worker processes; with --scheduler the cluster's "
              "workers run the runs", file=sys.stderr)
        return 2
    spec = load_spec(args.spec)
    executor = LocalExecutor(args.workers) if args.scheduler is None else DaskExecutor(args.scheduler)
    try:
        outcome = run_sweep(spec, args.out, executor)
    except WorkersDied as error:
        write_table(spec, args.out, summarize(spec, args.out))  # the finished runs, without figures, as after Ctrl-C
        print(f"swarmrt sweep {spec.name}: error: {error}", file=sys.stderr)
        return 1
    stats = summarize(spec, args.out)
    finished = outcome.skipped + outcome.completed
    if outcome.interrupted:
        write_table(spec, args.out, stats)
        print(f"swarmrt sweep {spec.name}: interrupted, {finished} of {outcome.total} runs in {args.out / 'runs.csv'}; "
              f"the same command resumes", file=sys.stderr)
        return 130
    try:
        figures = write_figures(spec, args.out, stats)  # before the table, which links the figures that exist
        table = write_table(spec, args.out, stats)
    except KeyboardInterrupt:
        print(f"swarmrt sweep {spec.name}: interrupted while writing the table and figures; all {finished} runs are in "
              f"{args.out / 'runs.csv'}, and the same command writes them", file=sys.stderr)
        return 130
    print(f"swarmrt sweep {spec.name}: {outcome.completed} runs done, {outcome.skipped} already in {args.out / 'runs.csv'}")
    print(f"  wrote {table} and {len(figures)} figures in {args.out / 'figures'}")
    errors = sum(entry.script_errors for entry in stats)
    if errors:
        print(f"swarmrt sweep {spec.name}: warning: {errors} script errors (column script_errors of runs.csv, "
              f"marked in {table}); those robots stopped, so their runs do not measure the controller", file=sys.stderr)
    return 0


def _count(n: int, noun: str) -> str:
    """`1 run`, `2 runs`."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Register `swarmrt sweep SPEC --out DIR [--workers K | --scheduler ADDRESS]` (and --list, --show NAME)."""
    sweep = commands.add_parser("sweep", help="run a grid of configurations x seeds in parallel; table and figures",
                                description=SWEEP_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    sweep.add_argument("spec", nargs="?", help="a built-in spec name (see --list) or a spec TOML file")
    sweep.add_argument("--out", type=Path, metavar="DIR", help="output directory (an existing one is resumed)")
    sweep.add_argument("--workers", type=_positive, metavar="K", help="local worker processes (default: the number of CPUs)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="run the runs as tasks on this Dask distributed scheduler (tcp://HOST:8786; needs swarmrt[dask])")
    sweep.add_argument("--list", action="store_true", help="list the built-in specs and exit")
    sweep.add_argument("--show", metavar="NAME", help="print a built-in spec's TOML (a starting point for your own) and exit")
    sweep.set_defaults(handler=cmd_sweep)
