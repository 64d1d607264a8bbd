"""The `fivebar` command line: build, design, run, sweep, export-ssp, plot, info, demo."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
from pathlib import Path

from .errors import CosimError, ScenarioError

SHIPPED_SCENARIO = Path(__file__).resolve().parent / "scenarios" / "paper.toml"
BASELINE = ("controller.Kp[1,1]=1.5", "controller.Kp[1,2]=0", "controller.Kp[2,1]=0",
            "controller.Kp[2,2]=1.5", "controller.Kv[1,1]=2.5", "controller.Kv[1,2]=0",
            "controller.Kv[2,1]=0", "controller.Kv[2,2]=2.5")


def say(message: str) -> None:
    print(f"fivebar: {message}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- build / design
def load_robot(path: str | Path):
    """The robot file's model; a file outside the MJCF subset is refused in one line naming
    file:line and the fix (exit 2), before any output is made; so is one that the generic
    FMUs cannot run (colliding names, no closure, a degree of freedom count the controller's
    circle cannot drive)."""
    from fmu_src.robot import RobotError, load_model
    from fmu_src.robot.interface import check_runnable

    try:
        model = load_model(Path(path))
        check_runnable(model)
        return model
    except RobotError as exc:  # every message names the file (those of the model its name)
        message = str(exc)
        raise ScenarioError(message if message.startswith(str(Path(path))) else
                            f"{path}: {message}") from None


def _check_circle_overrides(model, path: str | Path, assignments: list[str] | None) -> None:
    """The circle a `--robot` run takes when --set moves it (controller.center_x, center_y,
    radius, rate, phase over the file's), checked for one revolution as load_robot checks
    the file's (interface.check_circle_reachable): refused in one line before any FMU is
    built. A value that is not a number is left to the FMU's typing, which refuses it."""
    from fmu_src.robot import RobotError
    from fmu_src.robot.interface import (
        CIRCLE_NAMES,
        ReferenceCircle,
        check_circle_reachable,
        default_reference_circle,
    )

    from .scenario import parse_assignment

    given: dict[str, float] = {}
    for text in assignments or []:
        instance, name, value = parse_assignment(text)
        if instance == "controller" and name in CIRCLE_NAMES:
            try:
                given[name] = float(value)
            except ValueError:
                return
    if not given:
        return
    values = vars(default_reference_circle(model)) | given
    source = ", ".join(f"--set controller.{name}" for name in given)
    try:
        check_circle_reachable(model, ReferenceCircle(*(values[n] for n in CIRCLE_NAMES)),
                               source)
    except RobotError as exc:
        message = str(exc)
        raise ScenarioError(message if message.startswith(str(Path(path))) else
                            f"{path}: {message}") from None


def robot_option(text: str) -> str:
    """argparse type of every --robot: an empty path would read as no --robot at all (the
    five-bar's FMUs built, run or drawn instead), so it is refused (ScenarioError passes
    through argparse: one line, exit 2)."""
    if not text.strip():
        raise ScenarioError("--robot needs the path of a robot file (MJCF), e.g. --robot "
                            "fmu_src/robots/threerrr.xml; it was empty")
    return text


def _cmd_build(args: argparse.Namespace) -> int:
    from .output_paths import check_output_dir

    if args.robot:
        return _build_robot(args)
    from .cache import FMU_NAMES

    check_output_dir(Path(args.out), "--out", files=FMU_NAMES)
    from fmu_src.build import reference_csv
    from fmu_src.model.errors import InvalidParameter

    reference = Path(args.reference) if args.reference else None
    if reference is not None:
        try:
            reference_csv(reference)  # refused before anything is built
        except InvalidParameter as exc:
            print(f"error: --reference: {exc}", file=sys.stderr)
            return 2
    if args.native:
        return _build_native(Path(args.out), reference)
    from fmu_src.build import build_fmus

    for path in build_fmus(Path(args.out), reference=reference):
        print(f"wrote {path}")
    return 0


def _build_robot(args: argparse.Namespace) -> int:
    """`fivebar build --robot R.xml`: <Model>Plant.fmu and <Model>Controller.fmu, pythonfmu
    or native (docs/robots.md); the file is checked whole before anything is written."""
    from .output_paths import check_output_dir
    from .pipeline.designed_fmus import robot_builder

    if args.reference:
        raise ScenarioError("--reference is the five-bar's waypoint file; a robot's controller "
                            "takes its circle from the robot file (drop --reference)")
    from fmu_src.robot.interface import KINDS, model_identifier

    robot = Path(args.robot)
    model = load_robot(robot)
    out = Path(args.out)
    check_output_dir(out, "--out", (robot,),
                     files=tuple(f"{model_identifier(model, kind)}.fmu" for kind in KINDS))
    build = robot_builder()
    if args.native:
        from fmu_src.native.build import NoCompilerError, compiler_command

        try:
            compiler_command()
        except NoCompilerError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    created = not out.exists()
    try:
        paths = build(robot, out, native=args.native)
    except CosimError:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # the folder the failed build made, empty: not left behind
        raise
    for path in paths:
        print(f"wrote {path}")
    return 0


def _build_native(out: Path, reference: Path | None = None) -> int:
    from fmu_src.native.build import NoCompilerError, build_native_fmus

    try:
        paths = build_native_fmus(out, reference)
    except NoCompilerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(f"wrote {path}")
    return 0


def _cmd_design(args: argparse.Namespace) -> int:
    return _design(args.design_args)


def _design(argv: list[str]) -> int:
    """Delegates to design.cli, imported only here (cvxpy is slow to import)."""
    from design.cli import main as design_main

    return design_main(argv)


# ---------------------------------------------------------------------------- run
def _scenario_from_args(args: argparse.Namespace, stack: contextlib.ExitStack | None = None,
                        verb: str = "running", robot_model=None):
    """The scenario with the command line's overrides, every check that needs no FMU done
    before the shipped scenario's FMUs are built into the cache. An .ssp file's FMUs are
    extracted into a directory that `stack` removes. `robot_model`: the --robot file's
    model when the caller has loaded and checked it already (load_robot)."""
    from .pipeline.designed_fmus import ensure_fmus
    from .scenario import load_scenario, with_overrides
    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else None
    native = getattr(args, "native", False)
    if getattr(args, "robot", None):
        return _robot_scenario(args, native, verb, robot_model)
    if native and (args.scenario or fmu_dir):
        raise ScenarioError("--native runs the shipped paper scenario with native FMUs from the "
                            "cache; give no scenario file and no --fmu-dir with it")
    path = Path(args.scenario) if args.scenario else SHIPPED_SCENARIO
    if stack is not None and path.suffix.lower() == ".ssp":  # ssp_import.is_ssp
        from .ssp_import import read_ssp  # here: it imports lxml, which a run never needs

        if fmu_dir is not None:
            raise ScenarioError(f"--fmu-dir does not apply to {path}: an SSP file carries "
                                "its FMUs")
        from .fmu import run_dir  # removed by the next run if this one is killed

        into = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fivebar-ssp-",
                                                                    dir=run_dir())))
        return with_overrides(read_ssp(path, into, args.stop_time, args.step), args.set,
                              args.stop_time, args.step)

    def load(directory: Path | None):
        return with_overrides(load_scenario(path, fmu_dir=directory), args.set, args.stop_time,
                              args.step)

    scenario = load(fmu_dir)
    if not args.scenario:
        if fmu_dir is None:
            fmu_dir = ensure_fmus(say, native=native)
            scenario = load(fmu_dir)
        say(f"{verb} the shipped paper scenario with the FMUs in {fmu_dir}")
    return scenario


def _robot_scenario(args: argparse.Namespace, native: bool, verb: str, model=None):
    """The default scenario of the --robot file (contract of issue 17): its generic FMUs and
    scenario.toml built into the per-user cache on first use. `model`: the file's model,
    already through load_robot (its checks, the reach check among them, are not repeated)."""
    from .pipeline.designed_fmus import ROBOT_SCENARIO, ensure_robot_fmus
    from .scenario import load_scenario, with_overrides

    if args.scenario or args.fmu_dir:
        raise ScenarioError(f"--robot runs the default scenario of {args.robot}; give no "
                            "scenario file and no --fmu-dir with it (or run a scenario file "
                            "without --robot)")
    if model is None:
        model = load_robot(args.robot)  # a bad file: one line, before anything is built
    _check_circle_overrides(model, args.robot, args.set)
    fmu_dir = ensure_robot_fmus(Path(args.robot), say, native=native)
    scenario = with_overrides(load_scenario(fmu_dir / ROBOT_SCENARIO), args.set,
                              args.stop_time, args.step)
    say(f"{verb} the default scenario of {args.robot} with the {'native ' if native else ''}"
        f"FMUs in {fmu_dir}")
    return scenario


def _cmd_run(args: argparse.Namespace) -> int:
    with contextlib.ExitStack() as stack:  # removes an .ssp file's extracted FMUs
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> int:
    from .runner import check_out_path, describe_log, run, start_writer
    from .summary import format_summaries

    out = None if args.no_log else Path(args.out)
    live = _live_options(args)
    # a bad robot file: one line, before the writer or anything else starts
    robot_model = load_robot(args.robot) if args.robot else None
    if out is not None:
        check_out_path(out, inputs=tuple(Path(p) for p in (args.scenario, args.robot) if p))
    # the writer process boots while the scenario loads (and, for the shipped scenario, its
    # FMUs are checked in the cache): its start-up then costs the run nothing
    writer = start_writer(out, inline=args.inline_log)
    try:
        scenario = _scenario_from_args(args, stack, robot_model=robot_model)
    except BaseException:
        if writer is not None:
            writer.close()
        raise
    outcome = None
    if out is None and args.native and not args.robot:  # no fmpy, no numpy, same results
        from .lean_run import run_lean

        outcome = run_lean(scenario, progress=not args.quiet, verbose=args.verbose,
                           allow_large=args.allow_large_run)
    if outcome is None:
        outcome = run(scenario, out, background_log=False if args.inline_log else None,
                      progress=not args.quiet, verbose=args.verbose,
                      allow_large=args.allow_large_run, log_encoding=args.log_encoding,
                      live=live, live_rate=args.live_rate, writer=writer)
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


def _live_options(args: argparse.Namespace) -> dict | None:
    """--live [--host H] [--port P] [--live-rate R], checked before anything runs."""
    if not args.live:
        given = [flag for flag, value in (("--host", args.host), ("--port", args.port),
                                          ("--live-rate", args.live_rate)) if value is not None]
        if given:
            raise ScenarioError(f"{' and '.join(given)} {'is' if len(given) == 1 else 'are'} "
                                "for the live view only: add --live")
        args.live_rate = 0.0
        return None
    if args.no_log:
        raise ScenarioError("--live serves the run as it is logged (the file is written too): "
                            "drop --no-log")
    from .observers.live import DEFAULT_HOST, DEFAULT_PORT, check_address, is_loopback

    if args.live_rate is None:
        args.live_rate = 1.0
    if not (args.live_rate >= 0 and args.live_rate < float("inf")):
        raise ScenarioError(f"--live-rate {args.live_rate:g}: give a multiple of real time "
                            ">= 0 (1: real time, 0: as fast as the run goes)")
    port = DEFAULT_PORT if args.port is None else args.port
    if not 0 <= port <= 65535:
        raise ScenarioError(f"--port {port}: give a TCP port 0..65535 (0: any free port)")
    host = check_address(DEFAULT_HOST if args.host is None else args.host, port)
    if not is_loopback(host):
        say(f"warning: --host {args.host}: the live view has no authentication and no "
            "encryption: anyone who can reach this machine on its port can watch the run; "
            "use it on a network you trust only")
    return {"host": host, "port": port}


# ---------------------------------------------------------------------------- sweep
def _cmd_sweep(args: argparse.Namespace) -> int:
    from .output_paths import check_output_dir, check_output_file
    from .pipeline.designed_fmus import ensure_fmus
    from .sweep import sweep_main

    # every output, before the study runs (the figures' default folder is beside --out)
    study, out = (Path(args.study),), Path(args.out)
    check_output_file(out, "--out", "the results file's name", "results.parquet", study)
    check_output_dir(Path(args.figures) if args.figures else
                     out.with_name(out.stem + "-figures"), "--figures", study)
    if args.log_runs:
        check_output_dir(Path(args.log_runs), "--log-runs", study)
    if args.robot:  # its FMUs and default scenario in place of the paper's
        from .pipeline.designed_fmus import ensure_robot_fmus

        _check_named_gains(Path(args.study), load_robot(args.robot))
        robot = Path(args.robot)

        def ensure_fmus(say, native=False):  # noqa: F811 (the robot's, for sweep.load)
            return ensure_robot_fmus(robot, say, native=native)
    return sweep_main(args, say, ensure_fmus=ensure_fmus)


def _check_named_gains(study: Path, model) -> None:
    """sweep --robot: the study's named gain sets ("baseline", "paper") are the five-bar's
    2 x 2 Kp, Kv; on a robot with another number of actuators they would set a corner of its
    gains and leave the rest (a run under a name it does not have), so they are refused. A
    study file that does not read is left to the study's own checks."""
    import tomllib

    n = len(model.actuated)
    try:
        gains = tomllib.loads(study.read_text()).get("gains", {})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return
    named = [f"{k} = {v!r}" for k, v in gains.items() if isinstance(v, str)] if (
        isinstance(gains, dict) and n != 2) else []
    if named:
        raise ScenarioError(f"{study}: [gains] {named[0]}: the named gain sets are the "
                            f"five-bar's 2 x 2 Kp, Kv and robot {model.name} has {n} actuators; "
                            "give its gains as a table of the controller's parameters "
                            "({\"Kp[1,1]\" = 1.5, ...}), or {} for the FMU's own")


# ---------------------------------------------------------------------------- export-ssp
def _cmd_export_ssp(args: argparse.Namespace) -> int:
    from .output_paths import check_output_file
    from .ssp_export import export_ssp

    if Path(args.scenario or "").suffix.lower() == ".ssp":
        raise ScenarioError(f"{args.scenario} is an SSP file already; export-ssp takes a "
                            "scenario TOML file")
    check_output_file(Path(args.out), "--out", "the archive's file name", "system.ssp",
                      tuple(Path(p) for p in (args.scenario, args.robot) if p))
    # --native: the shipped scenario with the cached, designed native FMUs (as `run --native`)
    scenario = _scenario_from_args(args, verb="exporting")
    print(f"wrote {export_ssp(scenario, Path(args.out), verbose=args.verbose)}")
    return 0


# ---------------------------------------------------------------------------- plot / info
def _cmd_plot(args: argparse.Namespace) -> int:
    from .output_paths import check_output_dir
    from .plot import plot_file

    robot = load_robot(args.robot) if args.robot else None
    check_output_dir(Path(args.out), "--out", (Path(args.run),))
    written, skipped, notes = plot_file(Path(args.run), Path(args.out), robot=robot)
    for path in written:
        print(f"wrote {path}")
    for note in skipped:
        say(f"skipped {note}")
    for note in notes:
        say(note)
    return 0 if written else 1


def _cmd_info(args: argparse.Namespace) -> int:
    from .info import info, robot_info

    if (args.run is None) == (args.robot is None):
        raise ScenarioError("fivebar info takes a run's MCAP file or --robot R.xml (the "
                            "robot's joints, restrictions and FMU variables), one of the two")
    if args.robot:
        print(robot_info(load_robot(args.robot)))
        return 0
    print(info(Path(args.run)))
    return 0


# ---------------------------------------------------------------------------- demo
def _cmd_demo(args: argparse.Namespace) -> int:
    """Build, design, run the paper's scenario with designed and baseline gains, plot, compare;
    and the designed run again with the native (C) FMUs, side by side."""
    from fmu_src.build import build_fmus

    from .cache import DEMO_DESIGN
    from .info import run_summary
    from .pipeline.designed_fmus import design_gains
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
    native = _demo_native_fmus(out / "native")
    say(f"2/4 designing the gains (fivebar design {' '.join(DEMO_DESIGN)}), written into "
        "FiveBarController.fmu")
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries the comparison only
        design_gains(out / "FiveBarController.fmu", out / "design.json")
        if native is not None:
            design_gains(native / "FiveBarController.fmu", native / "design.json")
    runs = {"designed gains": ("designed.mcap", (), out),
            "baseline": ("baseline.mcap", BASELINE, out)}
    if native is not None:
        runs["designed, native FMUs"] = ("designed-native.mcap", (), native)
    say("3/4 running the paper's scenario with each set of gains"
        + (" (and the designed gains with the native FMUs)" if native else ""))
    for label, (name, overrides, fmu_dir) in runs.items():
        command = [sys.executable, "-m", "cosim.cli", "run", str(SHIPPED_SCENARIO),
                   "--fmu-dir", str(fmu_dir), "--out", str(out / name), "--quiet"]
        if args.stop_time is not None:
            command += ["--stop-time", args.stop_time]
        if overrides:
            command += ["--set", *overrides]
        say(f"    {label}: fivebar run ... --fmu-dir {fmu_dir} --out {out / name}"
            + (" --set Kp = diag(1.5, 1.5), Kv = diag(2.5, 2.5)" if overrides else ""))
        import subprocess  # here: the run path never starts a process (lean start)

        code = subprocess.run(command, stdout=sys.stderr).returncode
        if code != 0:
            raise CosimError(f"the {label} run failed (exit code {code}); see above")
    say("4/4 drawing the figures")
    logs = {label: read_run(out / name) for label, (name, _, _) in runs.items()}
    gains_logs = {label: logs[label] for label in ("designed gains", "baseline")}
    for label, log in gains_logs.items():
        figures = out / "figures" / Path(runs[label][0]).stem
        written, _ = plot_run(log, figures)
        say(f"    {label}: {len(written)} figures in {figures}")
    comparison = plot_comparison(gains_logs, out / "figures" / "tracking_error_comparison.png")
    if comparison:
        say(f"    comparison: {comparison}")
    summaries = [run_summary(log) for log in logs.values()]
    table = format_summaries(list(logs), summaries)
    if native is not None:
        python_log, native_log = logs["designed gains"], logs["designed, native FMUs"]
        import numpy as np

        gap = max(float(np.max(np.abs(python_log.column(n)[1] - native_log.column(n)[1])))
                  for n in ("controller.error1", "controller.error2"))
        table += (f"\npythonfmu and native FMUs: largest difference in the tracking error "
                  f"{gap:.3g} rad (same trajectories); compare their wall times above")
    (out / "summary.txt").write_text(table + "\n")
    say(f"    summaries side by side: {out / 'summary.txt'} (and below)")
    print(table)
    return 0


def _demo_native_fmus(out: Path) -> Path | None:
    """The native FMUs for the demo's side-by-side run, or None (said why) without a compiler."""
    from fmu_src.native.build import NoCompilerError, build_native_fmus

    try:
        paths = build_native_fmus(out)
    except NoCompilerError as exc:
        say(f"    skipping the native FMUs: {exc}")
        return None
    for path in paths:
        say(f"    wrote {path} (native)")
    return out


# ---------------------------------------------------------------------------- parser
def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fivebar", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    build = sub.add_parser("build", help="build FiveBarPlant.fmu, FiveBarController.fmu and "
                                          "FiveBarTrajectory.fmu")
    build.add_argument("--out", default=".", help="output directory (default: current)")
    build.add_argument("--native", action="store_true",
                       help="build the native (C) FMUs instead: same variables, no Python at "
                            "run time (needs a C compiler)")
    build.add_argument("--reference", metavar="FILE",
                       help="waypoints (CSV t,x,y or t,theta11,theta21, or TOML) carried in the "
                            "controller and trajectory FMUs as their default reference")
    build.add_argument("--robot", metavar="R.xml", type=robot_option,
                       help="build <Model>Plant.fmu and <Model>Controller.fmu of any planar "
                            "robot given as an MJCF file (docs/robots.md) instead of the "
                            "five-bar's FMUs")
    build.set_defaults(func=_cmd_build)

    design = sub.add_parser("design", add_help=False,
                            help="design the gains by LMIs and write them into the controller "
                                 "FMU (`fivebar design --help` for its options)")
    design.add_argument("design_args", nargs=argparse.REMAINDER)
    design.set_defaults(func=_cmd_design)

    run = sub.add_parser("run", help="co-simulate a scenario and log it to MCAP")
    run.add_argument("scenario", nargs="?",
                     help="scenario TOML file or SSP archive (.ssp) (default: the shipped "
                          "paper scenario, with FMUs built and designed into a per-user cache)")
    run.add_argument("--out", default="run.mcap", help="MCAP file to write (default: run.mcap)")
    run.add_argument("--stop-time", metavar="SECONDS",
                     help="override the scenario's stop time [s]")
    run.add_argument("--step", metavar="SECONDS", help="override the communication step [s]")
    run.add_argument("--set", action="extend", nargs="+", default=[],
                     metavar="INSTANCE.NAME=VALUE",
                     help="set a parameter before initialisation, e.g. "
                          "--set 'controller.Kp[1,1]=1.5' (repeatable)")
    run.add_argument("--fmu-dir", help="directory for the scenario's relative FMU paths")
    run.add_argument("--native", action="store_true",
                     help="run the shipped paper scenario with the native (C) FMUs, built and "
                          "designed into the per-user cache on first use")
    run.add_argument("--robot", metavar="R.xml", type=robot_option,
                     help="run the default scenario of any planar robot given as an MJCF file "
                          "(its FMUs built into the per-user cache on first use; "
                          "docs/robots.md)")
    run.add_argument("--no-log", action="store_true", help="run without writing an MCAP file")
    run.add_argument("--inline-log", action="store_true",
                     help="encode and write the log in this process (default: in a writer "
                          "process, on the other core, when there is one)")
    run.add_argument("--log-encoding", choices=("protobuf", "json"), default="protobuf",
                     help="message encoding of the log: protobuf (default; decoded by Foxglove "
                          "and the mcap readers from the schemas in the file) or json (the "
                          "JSON encoding of earlier versions)")
    run.add_argument("--live", action="store_true",
                     help="also serve the run to the Foxglove app over its WebSocket protocol "
                          "while it runs (the file is still written); prints the URL to open")
    run.add_argument("--host", metavar="H",
                     help="address the live view listens on (default 127.0.0.1: this machine "
                          "only; 0.0.0.0: all its addresses, for a viewer on another machine; "
                          "the stream is not authenticated)")
    run.add_argument("--port", type=int, metavar="P",
                     help="TCP port of the live view (default 8765; 0: any free port)")
    run.add_argument("--live-rate", type=float, metavar="R",
                     help="pace the live run to R x real time (default 1; 0: not paced)")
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
    sweep.add_argument("--worker-timeout", type=float, default=60.0, metavar="SECONDS",
                       help="with --scheduler: end the study (rows kept) when the scheduler has "
                            "had no worker this long (default 60; inf: wait as long as it "
                            "takes)")
    sweep.add_argument("--resume", action="store_true",
                       help="keep the runs already in --out and run only the others")
    sweep.add_argument("--overwrite", action="store_true",
                       help="discard the rows of an existing --out and run the whole study")
    sweep.add_argument("--log-runs", metavar="DIR",
                       help="write every run's MCAP log into DIR (on the worker's machine)")
    sweep.add_argument("--compare", nargs="+", metavar="CONTROLLER.fmu",
                       help="run every sample with each of these controller FMUs")
    sweep.add_argument("--fmu-dir", help="directory for the scenario's relative FMU paths")
    sweep.add_argument("--native", action="store_true",
                       help="run the study's shipped paper scenario on the native (C) FMUs, "
                            "built and designed into the per-user cache")
    sweep.add_argument("--robot", metavar="R.xml", type=robot_option,
                       help="run the study (scenario = \"paper\") on the default scenario of "
                            "this robot file instead, its FMUs built into the per-user cache")
    sweep.add_argument("--figures", metavar="DIR",
                       help="directory for the figures (default: OUT-figures beside --out)")
    sweep.add_argument("--oversubscribe", action="store_true",
                       help="start all --workers even when they are more than the cores")
    sweep.add_argument("--allow-large-run", action="store_true",
                       help="start the study even when a run, or the study, is estimated too "
                            "large (a run: as for `fivebar run`; the study: 2 GB of tasks in "
                            "memory or a day of run time)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")
    sweep.set_defaults(func=_cmd_sweep)


    export = sub.add_parser("export-ssp", help="write a scenario as an SSP 1.0 archive "
                                               "(FMUs, connections, parameters, experiment) "
                                               "for other masters")
    export.add_argument("scenario", nargs="?",
                        help="scenario TOML file (default: the shipped paper scenario, with "
                             "the FMUs built and designed into the per-user cache)")
    export.add_argument("--out", default="system.ssp",
                        help="SSP file to write (default: system.ssp)")
    export.add_argument("--native", action="store_true",
                        help="export native FMUs (no Python inside) instead of pythonfmu ones")
    export.add_argument("--robot", metavar="R.xml", type=robot_option,
                        help="export the default scenario of this robot file (as run --robot)")
    export.add_argument("--stop-time", metavar="SECONDS",
                        help="override the scenario's stop time [s]")
    export.add_argument("--step", metavar="SECONDS", help="override the communication step [s]")
    export.add_argument("--set", action="extend", nargs="+", default=[],
                        metavar="INSTANCE.NAME=VALUE", help="set a parameter, as for run")
    export.add_argument("--fmu-dir", help="directory for the scenario's relative FMU paths")
    export.add_argument("--verbose", action="store_true",
                        help="print every line the FMUs log while the system is initialised "
                             "for its start values")
    export.set_defaults(func=_cmd_export_ssp)

    plot = sub.add_parser("plot", help="draw the paper's figures from a run's MCAP file")
    plot.add_argument("run", metavar="RUN.mcap")
    plot.add_argument("--out", default="figures", help="output directory (default: figures)")
    plot.add_argument("--robot", metavar="R.xml", type=robot_option,
                      help="the robot file of the run: draw its joint errors and torques per "
                           "actuator and its closure residuals")
    plot.set_defaults(func=_cmd_plot)

    info = sub.add_parser("info", help="topics, counts and summary of a run's MCAP file")
    info.add_argument("run", metavar="RUN.mcap", nargs="?")
    info.add_argument("--robot", metavar="R.xml", type=robot_option,
                      help="describe a robot file instead: joints (actuated, passive), "
                           "restrictions, degrees of freedom, parameters, the FMUs' variables")
    info.set_defaults(func=_cmd_info)

    demo = sub.add_parser("demo", help="the whole chain: build, design, run designed and "
                                       "baseline gains, plot, compare")
    demo.add_argument("--out", default="out", help="output directory (default: out)")
    demo.add_argument("--stop-time", metavar="SECONDS",
                      help="shorter runs, e.g. for a smoke test [s]")
    demo.set_defaults(func=_cmd_demo)
    return parser


# options whose value may be a negative number: argparse takes `--step -1e-3` for two options
# (its test for a negative number misses exponents), so such a value is joined to its option
NUMBER_OPTIONS = ("--step", "--stop-time", "--live-rate", "--port", "--workers")


def _join_negative_numbers(argv: list[str]) -> list[str]:
    out: list[str] = []
    for arg in argv:
        if out and out[-1] in NUMBER_OPTIONS and arg.startswith("-") and _is_number(arg):
            out[-1] = f"{out[-1]}={arg}"
        else:
            out.append(arg)
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# Subcommands whose numpy work is many tiny vectors (a run's observers, a study's workers):
# OpenBLAS's thread pool only costs them its threads' start and spinning (about 0.1 s of CPU
# of a native run's 0.45 s on two cores; the wall time is the same within noise) and, in a
# study, one pool per worker competing with the other workers for the cores. Set before
# numpy is first imported; a value the user set is kept.
SINGLE_THREADED_BLAS = ("run", "sweep", "demo")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] and argv[0] in SINGLE_THREADED_BLAS:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    try:
        if argv[:1] == ["design"]:  # its options belong to design.cli's own parser
            return _design(argv[1:])
        args = make_parser().parse_args(_join_negative_numbers(argv))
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
