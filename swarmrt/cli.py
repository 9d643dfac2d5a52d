"""The `swarmrt` command."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from swarmrt.bundled import RUN_CONFIGS, SCRIPTS
from swarmrt.cli_common import Parser, add_run_options, config_overrides, file_or_builtin, pose_note, positive_int, print_summary, run_handler
from swarmrt.config import ConfigError, load_config
from swarmrt.runtime import Script


def cmd_sim(args: argparse.Namespace) -> int:
    from swarmrt.drivers.lockstep import LockstepSim
    from swarmrt.recorder import Recorder
    from swarmrt.viz.cli import sinks_from_args

    config = load_config(args.config, config_overrides(args))
    script = Script.load(args.script)
    if args.workers > config.run.robots:
        raise ConfigError(f"--workers: {args.workers} workers for {config.run.robots} robots; at most one per robot")
    sinks = sinks_from_args(args, recording_name=Path(args.script).stem, config=config)
    sim = LockstepSim(script, config, Recorder(sinks=sinks), workers=args.workers)
    try:
        summary = sim.run(progress=sys.stderr.isatty())
    finally:
        try:
            if args.out is not None:  # what was recorded, even after an error or Ctrl-C
                sim.recorder.write(args.out, sim.summary())
        finally:
            sim.close()
    robots = summary["robots"]
    print(f"swarmrt sim {args.script}: {robots} robot{'' if robots == 1 else 's'}, {summary['sim_time']:.1f} s simulated")
    print_summary(summary)
    note = pose_note(sim.recorder, summary)
    if note:
        print(f"swarmrt sim: note: {note}", file=sys.stderr)
    if args.out is not None:
        print(f"  wrote {args.out / 'summary.json'}, {args.out / 'metrics.csv'} and figures (lambda2.png, trajectories.png)")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The demo swarm, live: the example script `connectivity` on the hub, world and robot processes, with the config `demo`."""
    from swarmrt.drivers.live.cli import cmd_launch

    args.script = SCRIPTS.path("connectivity")
    args.config = args.config or RUN_CONFIGS.path("demo")
    return cmd_launch(args)


# What `swarmrt init` copies: the demo's script and config, a working start to edit.
INIT_FILES = (SCRIPTS.path("connectivity"), RUN_CONFIGS.path("demo"))


def cmd_init(args: argparse.Namespace) -> int:
    """Copy the example script and config into DIR for the user to edit; never overwrite a file."""
    targets = [args.dir / source.name for source in INIT_FILES]
    existing = [str(target) for target in targets if target.exists()]
    if existing:
        raise ConfigError(f"{', '.join(existing)}: already there; swarmrt init never overwrites a file (choose another DIR)")
    args.dir.mkdir(parents=True, exist_ok=True)
    for source, target in zip(INIT_FILES, targets):
        shutil.copyfile(source, target)
    script, config = targets
    print(f"swarmrt init: wrote {script} and {config}; edit them, then run")
    print(f"  swarmrt sim {script} --config {config}       # lockstep, deterministic")
    print(f"  swarmrt launch {script} --config {config}    # live: hub, world and one process per robot")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from swarmrt.bench import run_all

    rows = run_all(quick=args.quick, only=args.only)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from swarmrt.bench import SECTIONS
    from swarmrt.drivers.live.cli import add_commands as add_live_commands
    from swarmrt.drivers.live.cli import add_launch_options
    from swarmrt.experiments.cli import add_commands as add_sweep_commands
    from swarmrt.keys.cli import add_commands as add_keys_commands
    from swarmrt.mocap.cli import add_commands as add_mocap_commands
    from swarmrt.viz.cli import add_commands as add_view_commands
    from swarmrt.viz.cli import add_sink_options

    # Every subcommand's parser, wherever it is registered, is a Parser too (add_subparsers makes its parent's class):
    # a usage error is one line naming the subcommand.
    parser = Parser(prog="swarmrt", description="Buzz/ARGoS-style swarm runtime")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    sim = commands.add_parser("sim", help="run a script on a simulated swarm, lockstep (deterministic)")
    sim.add_argument("script", type=file_or_builtin(SCRIPTS), help=f"controller script: a .py file defining step(robot), or an example ({', '.join(SCRIPTS.names())})")
    add_run_options(sim)
    sim.add_argument("--workers", type=positive_int, default=1, metavar="N",
                     help="step the robots on N processes (default 1: this one); the same run bit for bit, "
                          "faster from about 100 robots on a machine with N free cores")
    add_sink_options(sim)
    sim.set_defaults(handler=cmd_sim)

    demo = commands.add_parser("demo", help="the demo swarm, live: six robots kept connected by the CBF (example connectivity, config demo)")
    add_launch_options(demo)
    demo.set_defaults(handler=cmd_demo)

    init = commands.add_parser("init", help="copy an example script and config into DIR, to edit (never overwrites)")
    init.add_argument("dir", type=Path, metavar="DIR", help="where to put connectivity.py and demo.toml (created if missing)")
    init.set_defaults(handler=cmd_init)

    bench = commands.add_parser("bench", help="measure speed; prints a table and writes JSON")
    bench.add_argument("--quick", action="store_true", help="tiny sizes, seconds in all (a smoke run)")
    bench.add_argument("--only", action="append", choices=SECTIONS, metavar="SECTION",
                       help=f"run only this section, repeatable ({', '.join(SECTIONS)})")
    bench.add_argument("--json", type=Path, default=Path("bench.json"), help="where to write the rows (default bench.json)")
    bench.set_defaults(handler=cmd_bench)

    add_live_commands(commands)
    add_mocap_commands(commands)
    add_sweep_commands(commands)
    add_view_commands(commands)
    add_keys_commands(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_handler(args.handler, args)


if __name__ == "__main__":
    sys.exit(main())
