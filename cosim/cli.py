"""The `fivebar` command line: build, design, run, sweep, plot, info, demo."""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
from pathlib import Path

from .errors import CosimError

SHIPPED_SCENARIO = Path(__file__).resolve().parent / "scenarios" / "paper.toml"
BASELINE = ("controller.Kp[1,1]=1.5", "controller.Kp[1,2]=0", "controller.Kp[2,1]=0",
            "controller.Kp[2,2]=1.5", "controller.Kv[1,1]=2.5", "controller.Kv[1,2]=0",
            "controller.Kv[2,1]=0", "controller.Kv[2,2]=2.5")


def say(message: str) -> None:
    print(f"fivebar: {message}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- build / design
def _cmd_build(args: argparse.Namespace) -> int:
    from fmu_src.build import build_fmus

    for path in build_fmus(Path(args.out)):
        print(f"wrote {path}")
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    return _design(args.design_args)


def _design(argv: list[str]) -> int:
    """Delegates to design.cli, imported only here (cvxpy is slow to import)."""
    from design.cli import main as design_main

    return design_main(argv)


# ---------------------------------------------------------------------------- run
def _scenario_from_args(args: argparse.Namespace):
    """The scenario with the command line's overrides, every check that needs no FMU done
    before the shipped scenario's FMUs are built into the cache."""
    from .cache import ensure_fmus
    from .scenario import load_scenario, with_overrides

    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else None
    path = Path(args.scenario) if args.scenario else SHIPPED_SCENARIO

    def load(directory: Path | None):
        return with_overrides(load_scenario(path, fmu_dir=directory), args.set, args.stop_time,
                              args.step)

    scenario = load(fmu_dir)
    if not args.scenario:
        if fmu_dir is None:
            fmu_dir = ensure_fmus(say)
            scenario = load(fmu_dir)
        say(f"running the shipped paper scenario with the FMUs in {fmu_dir}")
    return scenario


def _cmd_run(args: argparse.Namespace) -> int:
    from .runner import check_out_path, describe_log, run
    from .summary import format_summaries

    out = None if args.no_log else Path(args.out)
    if out is not None:
        check_out_path(out)
    scenario = _scenario_from_args(args)
    outcome = run(scenario, out, background_log=False if args.inline_log else None,
                  progress=not args.quiet, verbose=args.verbose,
                  allow_large=args.allow_large_run)
    result = outcome.result
    if outcome.summary and not args.quiet:
        print(format_summaries([scenario.name], [outcome.summary]))
    if result.error is not None:  # the cause first
        print(f"error: {result.error}", file=sys.stderr)
    if out is not None:
        report = describe_log(out, outcome, scenario.start_time)
        if outcome.log is not None:
            print(report, flush=True)
        else:
            say(report)
    if result.error is not None:
        return getattr(result.error, "exit_code", 1)
    return 0


# ---------------------------------------------------------------------------- sweep
def _cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import sweep_main

    return sweep_main(args, say)


# ---------------------------------------------------------------------------- plot / info
def _cmd_plot(args: argparse.Namespace) -> int:
    from .plot import plot_file

    written, skipped, notes = plot_file(Path(args.run), Path(args.out))
    for path in written:
        print(f"wrote {path}")
    for note in skipped:
        say(f"skipped {note}")
    for note in notes:
        say(note)
    return 0 if written else 1


def _cmd_info(args: argparse.Namespace) -> int:
    from .info import info

    print(info(Path(args.run)))
    return 0


# ---------------------------------------------------------------------------- demo
def _cmd_demo(args: argparse.Namespace) -> int:
    """Build, design, run the paper's scenario with designed and baseline gains, plot, compare."""
    from fmu_src.build import build_fmus

    from .cache import DEMO_DESIGN, design_gains
    from .info import run_summary
    from .plot import plot_comparison, plot_run
    from .runlog import read_run
    from .scenario import load_scenario, with_overrides
    from .summary import format_summaries

    out = Path(args.out).resolve()
    with_overrides(load_scenario(SHIPPED_SCENARIO, fmu_dir=out), stop_time=args.stop_time)
    out.mkdir(parents=True, exist_ok=True)
    say(f"1/4 building the FMUs into {out}")
    for path in build_fmus(out):
        say(f"    wrote {path}")
    say(f"2/4 designing the gains (fivebar design {' '.join(DEMO_DESIGN)}), written into "
        "FiveBarController.fmu")
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries the comparison only
        design_gains(out / "FiveBarController.fmu", out / "design.json")
    runs = {"designed gains": ("designed.mcap", ()), "baseline": ("baseline.mcap", BASELINE)}
    say("3/4 running the paper's scenario with each set of gains")
    for label, (name, overrides) in runs.items():
        command = [sys.executable, "-m", "cosim.cli", "run", str(SHIPPED_SCENARIO),
                   "--fmu-dir", str(out), "--out", str(out / name), "--quiet"]
        if args.stop_time is not None:
            command += ["--stop-time", args.stop_time]
        if overrides:
            command += ["--set", *overrides]
        say(f"    {label}: fivebar run ... --out {out / name}"
            + (" --set Kp = diag(1.5, 1.5), Kv = diag(2.5, 2.5)" if overrides else ""))
        code = subprocess.run(command, stdout=sys.stderr).returncode
        if code != 0:
            raise CosimError(f"the {label} run failed (exit code {code}); see above")
    say("4/4 drawing the figures")
    logs = {label: read_run(out / name) for label, (name, _) in runs.items()}
    for label, log in logs.items():
        figures = out / "figures" / Path(runs[label][0]).stem
        written, _ = plot_run(log, figures)
        say(f"    {label}: {len(written)} figures in {figures}")
    comparison = plot_comparison(logs, out / "figures" / "tracking_error_comparison.png")
    if comparison:
        say(f"    comparison: {comparison}")
    summaries = [run_summary(log) for log in logs.values()]
    table = format_summaries(list(logs), summaries)
    (out / "summary.txt").write_text(table + "\n")
    say(f"    summaries side by side: {out / 'summary.txt'} (and below)")
    print(table)
    return 0


# ---------------------------------------------------------------------------- parser
def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fivebar", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    build = sub.add_parser("build", help="build FiveBarPlant.fmu and FiveBarController.fmu")
    build.add_argument("--out", default=".", help="output directory (default: current)")
    build.set_defaults(func=_cmd_build)

    design = sub.add_parser("design", add_help=False,
                            help="design the gains by LMIs and write them into the controller "
                                 "FMU (`fivebar design --help` for its options)")
    design.add_argument("design_args", nargs=argparse.REMAINDER)
    design.set_defaults(func=_cmd_design)

    run = sub.add_parser("run", help="co-simulate a scenario and log it to MCAP")
    run.add_argument("scenario", nargs="?",
                     help="scenario TOML file (default: the shipped paper scenario, with FMUs "
                          "built and designed into a per-user cache)")
    run.add_argument("--out", default="run.mcap", help="MCAP file to write (default: run.mcap)")
    run.add_argument("--stop-time", metavar="SECONDS",
                     help="override the scenario's stop time [s]")
    run.add_argument("--step", metavar="SECONDS", help="override the communication step [s]")
    run.add_argument("--set", action="extend", nargs="+", default=[],
                     metavar="INSTANCE.NAME=VALUE",
                     help="set a parameter before initialisation, e.g. "
                          "--set 'controller.Kp[1,1]=1.5' (repeatable)")
    run.add_argument("--fmu-dir", help="directory for the scenario's relative FMU paths")
    run.add_argument("--no-log", action="store_true", help="run without writing an MCAP file")
    run.add_argument("--inline-log", action="store_true",
                     help="encode and write the log in this process (default: in a writer "
                          "process, on the other core, when there is one)")
    run.add_argument("--allow-large-run", action="store_true",
                     help="run even when the estimated log exceeds 10 GB or the estimated run "
                          "time 1 h (refused otherwise, before anything is loaded)")
    run.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    run.add_argument("--verbose", action="store_true", help="print every FMU log line")
    run.set_defaults(func=_cmd_run)

    sweep = sub.add_parser("sweep", help="run a study of many runs (parameter sweep or Monte "
                                          "Carlo) on a Dask cluster, results as Parquet")
    sweep.add_argument("study", metavar="STUDY.toml",
                       help="study file (e.g. cosim/studies/mass_mismatch.toml)")
    sweep.add_argument("--out", default="results.parquet",
                       help="results file, one row per run (default: results.parquet)")
    sweep.add_argument("--scheduler", metavar="ADDRESS",
                       help="submit to this Dask scheduler, e.g. tcp://host:8786 (default: a "
                            "local cluster)")
    sweep.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the local cluster (default: one per core)")
    sweep.add_argument("--resume", action="store_true",
                       help="keep the runs already in --out and run only the others")
    sweep.add_argument("--log-runs", metavar="DIR",
                       help="write every run's MCAP log into DIR (on the worker's machine)")
    sweep.add_argument("--compare", nargs="+", metavar="CONTROLLER.fmu",
                       help="run every sample with each of these controller FMUs")
    sweep.add_argument("--fmu-dir", help="directory for the scenario's relative FMU paths")
    sweep.add_argument("--figures", metavar="DIR",
                       help="directory for the figures (default: OUT-figures beside --out)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(func=_cmd_sweep)

    plot = sub.add_parser("plot", help="draw the paper's figures from a run's MCAP file")
    plot.add_argument("run", metavar="RUN.mcap")
    plot.add_argument("--out", default="figures", help="output directory (default: figures)")
    plot.set_defaults(func=_cmd_plot)

    info = sub.add_parser("info", help="topics, counts and summary of a run's MCAP file")
    info.add_argument("run", metavar="RUN.mcap")
    info.set_defaults(func=_cmd_info)

    demo = sub.add_parser("demo", help="the whole chain: build, design, run designed and "
                                       "baseline gains, plot, compare")
    demo.add_argument("--out", default="out", help="output directory (default: out)")
    demo.add_argument("--stop-time", metavar="SECONDS",
                      help="shorter runs, e.g. for a smoke test [s]")
    demo.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        if argv[:1] == ["design"]:  # its options belong to design.cli's own parser
            return _design(argv[1:])
        args = make_parser().parse_args(argv)
        return args.func(args)
    except CosimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`fivebar info RUN | head`): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # nothing more to flush at exit
        return 141  # what a shell reports for a process ended by SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
