"""`fivebar design` as the design stage runs it: its options, the run (design, then the
gains written into the controller FMU and the record) and its report; design/cli.py is its
entry point.

It is here, below the command line, because the build-and-design cache
(cosim/pipeline/designed_fmus.py) runs it too, and only the command line imports the layer
that cache is in (docs/layers.md).

Exit codes: 0 done; 2 bad input, infeasible specification, bad FMU or an output that cannot
be written (message on stderr, naming the quantity and, for an infeasible specification, the
best value found that passes the independent verification); 3 the certificate was rejected
by the independent verification (nothing is written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fmu_src.model.errors import ModelError

from .config import DEFAULT_MAX_TORQUE, METHODS, RESTRICTION_KINDS, Box, DesignConfig
from .errors import DesignError, DesignRejected, SpecificationError
from .vertex_runs import VertexRunner

EXIT_OK, EXIT_ERROR, EXIT_REJECTED = 0, 2, 3


def add_design_arguments(parser: argparse.ArgumentParser) -> None:
    """The `fivebar design` options (cosim/cli.py wires them to `run_design`)."""
    parser.add_argument("--method", choices=METHODS,
                        help="theorem1: the paper's LMIs (eqs. 14-15); lyapunov: standard "
                             "state-feedback synthesis with a full Lyapunov matrix; robust: "
                             "gains with a certified error bound for every plant in an "
                             "uncertainty box (docs/robust.md) (default: theorem1, or robust "
                             "when an uncertainty is given)")
    uncertain = parser.add_mutually_exclusive_group()
    uncertain.add_argument("--mass-uncertainty", type=float, metavar="F",
                           help="robust: every mass and inertia of the plant within ±F "
                                "(a fraction, e.g. 0.2) of the controller's model")
    uncertain.add_argument("--uncertainty", action="append", metavar="plant.NAME=±P%",
                           help="robust: plant.NAME (a mass or inertia) within ±P %% of the "
                                "controller's model (repeatable)")
    parser.add_argument("--integral", action="store_true",
                        help="robust: integral action u = -Kp e - Kv e' - Ki int(e), the "
                             "error state augmented with int(e); Ki is written with the gains")
    parser.add_argument("--robust-form", choices=("auto", "polytope", "norm", "structured"),
                        help="robust with --robot: Delta as the entry-wise polytope (2^(n^2) "
                             "vertices), the norm ball ||Delta||_2 <= delta, or structured "
                             "(the entry box, one S-procedure multiplier per entry); auto "
                             "(default): the polytope for two actuated joints, the ball for "
                             "more")
    parser.add_argument("--restrictions", choices=RESTRICTION_KINDS,
                        help="theorem1's restriction: the paper's Taylor R1, its exact "
                             "sum-to-product factorisation, or none (default: paper)")
    parser.add_argument("--no-finsler", action="store_true",
                        help="theorem1 with every Finsler multiplier N_j = 0 (Remark 1)")
    parser.add_argument("--diagonal", action="store_true", help="restrict Kp, Kv to diagonal")
    decay = parser.add_mutually_exclusive_group()
    decay.add_argument("--decay-rate", type=float, metavar="A",
                       help="certified decay rate alpha [1/s], V' <= -2 alpha V "
                            f"(default {DesignConfig.decay_rate:g})")
    decay.add_argument("--max-decay", action="store_true",
                       help="bisect for the largest certifiable decay rate that passes the "
                            "independent verification")
    parser.add_argument("--max-input", type=float, metavar="U",
                        help="bound |u_k| <= U [rad/s^2] on an invariant ellipsoid containing "
                             "the initial errors (Remark 2); robust: the explicit override of "
                             "the input bound --max-torque would choose")
    parser.add_argument("--max-torque", type=float, metavar="T",
                        help="robust: the actuators' limit |tau_k| <= T [N.m]; the input bound "
                             "is chosen (a search) to minimise the certified error bound while "
                             "the torque on the certified set stays within T, and the vertex "
                             "co-simulations clip at T (controller.tau_max) (default: the "
                             "--controller FMU's tau_max if positive, else "
                             f"{DEFAULT_MAX_TORQUE:g}; with --max-input given, only checked)")
    parser.add_argument("--initial-error", type=float, nargs=4, action="append",
                        metavar=("E1", "E2", "ED1", "ED2"),
                        help="a vertex of the initial-error set [rad, rad/s] (repeatable; "
                             "default: the paper scenario's e(0), e'(0))")
    parser.add_argument("--box", type=float, nargs=4,
                        metavar=("TH11_LO", "TH11_HI", "TH21_LO", "TH21_HI"),
                        help="intervals [rad] of the actual and desired active angles "
                             "(default: the paper's 0 pi 0 pi; for a waypoint reference its "
                             "own range and the initial state, 0.1 rad wider)")
    parser.add_argument("--term-bounds", type=float, nargs="+", metavar="Z",
                        help="bounds of the restriction terms, LO HI per term (z1 .. z4), "
                             "instead of computing them over the box; they must contain the "
                             "computed range (to 1e-12, the rule the verification applies)")
    parser.add_argument("--check-gains", nargs="+", metavar="GAIN",
                        help="certify given gains instead of designing: 'paper', 'baseline', "
                             "or KP11 KP12 KP21 KP22 KV11 KV12 KV21 KV22 [KI11 KI12 KI21 "
                             "KI22] (Ki: integral action, robust only); reports the "
                             "largest decay rate whose certificate passes the independent "
                             "verification (robust: the certified error bound)")
    parser.add_argument("--check-certificate", metavar="CERT",
                        help="evaluate a given Theorem 1 certificate instead of solving: "
                             "'paper' (the paper's published P1, P2, M1, M2, with N = 0) or a "
                             "JSON file {\"P1\": [[a, b], [c, d]], \"P2\": ..., \"M1\": ..., "
                             "\"M2\": ..., \"N\": [N_0, ..., N_{2^p - 1}]} (2x2 matrices, "
                             "the symmetric parts of P1, P2 are used; N optional: one 4 x m "
                             "multiplier per vertex of --restrictions, vertex j's binary "
                             "digits, z1 first, picking each term's lower (0) or upper (1) "
                             "bound; absent means N = 0); evaluates (14) and (15) at every "
                             "vertex, reports the largest decay rate they prove and runs the "
                             "independent verification at it")
    parser.add_argument("--solver", choices=("clarabel", "scs"),
                        help="conic solver (default: clarabel)")
    parser.add_argument("--margin", type=float, default=DesignConfig.margin,
                        help="strict LMIs are posed as <= -margin I "
                             f"(default {DesignConfig.margin:g})")
    parser.add_argument("--controller", type=Path, metavar="FMU",
                        help="write the gains into this FiveBarController.fmu (the design "
                             "follows its reference)")
    parser.add_argument("--reference", type=Path, metavar="FILE",
                        help="design for these waypoints (CSV t,x,y or t,theta11,theta21, or "
                             "TOML; default: the controller FMU's reference, else the paper's "
                             "circle); the initial errors stay the paper scenario's, q(0) = "
                             "(2.3, 1.1) rad, unless --initial-error is given")
    parser.add_argument("--out", type=Path, metavar="design.json",
                        help="write the JSON design record here")
    parser.add_argument("--robot", type=Path, metavar="R.xml",
                        help="design for any planar robot given as an MJCF file (issue 17; "
                             "--controller: its <Model>Controller.fmu from `fivebar build "
                             "--robot`); default method: lyapunov")
    # the robot's Theorem 1 (design/robot_theorem1.py) on the reduced error system: the
    # count guard's ways out, given on the command line (issue 17)
    from .robot_restrictions import LMI_LIMIT

    parser.add_argument("--joint-box", nargs="+", metavar="JOINT:LO:HI",
                        help="--robot --method theorem1: the box [rad] of these joints (the "
                             "robot file's joint names) instead of their range; LO = HI fixes "
                             "a joint, its terms become constants: fewer LMIs. The error is in "
                             "the actuated joints (the reduced system: the controller takes "
                             "actuated-joint gains)")
    parser.add_argument("--lmi-limit", type=int, metavar="N",
                        help="--robot --method theorem1: refuse, before building anything, "
                             f"more than N grouped LMIs (3^terms; default {LMI_LIMIT})")


def _unused_flags(args: argparse.Namespace) -> list[str]:
    """'FLAG (why it is not used)' for every given flag the requested run ignores."""
    unused = []
    uncertainty = args.mass_uncertainty is not None or args.uncertainty is not None
    if uncertainty and args.method in ("theorem1", "lyapunov"):
        unused.append(f"--mass-uncertainty / --uncertainty (--method {args.method} certifies "
                      "the nominal model; use --method robust)")
    if args.check_certificate is not None and (uncertainty or args.method == "robust"):
        unused.append("--method robust / --mass-uncertainty / --uncertainty "
                      "(--check-certificate evaluates a Theorem 1 certificate)")
    if args.check_certificate is None and _method(args) == "robust":
        unused += [f"{flag} (--method robust {reason})" for flag, given, reason in (
            ("--restrictions", args.restrictions is not None, "uses no restriction"),
            ("--no-finsler", args.no_finsler, "has no Finsler multipliers"),
            ("--box", args.box is not None, "bounds the error around the reference in its "
                                            "own error box (docs/robust.md)"),
            ("--term-bounds", args.term_bounds is not None, "has no restriction terms"),
            ("--max-decay", args.max_decay, "minimises the error bound at a given decay rate"),
        ) if given]
    if args.check_certificate is not None:
        why = "--check-certificate evaluates the given P1, P2, M1, M2, N; no solver runs"
        unused += [f"{flag} ({reason})" for flag, given, reason in (
            ("--method lyapunov", args.method == "lyapunov",
             "the certificate is Theorem 1's"),
            ("--no-finsler", args.no_finsler, "the certificate's N is given; leave it out of "
                                              "the file for N = 0"),
            ("--diagonal", args.diagonal, "nothing is designed"),
            ("--decay-rate", args.decay_rate is not None, "the decay rate is what it reports"),
            ("--max-decay", args.max_decay, "the decay rate is what it reports"),
            ("--max-input", args.max_input is not None, "it checks no input bound"),
            ("--check-gains", args.check_gains is not None, "check one thing at a time"),
            ("--solver", args.solver is not None, why),
            ("--controller", args.controller is not None,
             "it writes no gains; use --check-gains with them to write them"),
        ) if given]
    elif _method(args) == "robust":
        pass
    elif args.method == "lyapunov":
        unused += [f"{flag} (--method lyapunov {reason})" for flag, given, reason in (
            ("--restrictions", args.restrictions is not None, "uses no restriction"),
            ("--no-finsler", args.no_finsler, "has no Finsler multipliers"),
            ("--box", args.box is not None, "certifies for all angles, not on a box"),
            ("--term-bounds", args.term_bounds is not None, "has no restriction terms"),
        ) if given]
    elif args.restrictions == "none":
        unused += [f"{flag} (--restrictions none {reason})" for flag, given, reason in (
            ("--no-finsler", args.no_finsler, "leaves no Finsler multiplier to set to 0"),
            ("--term-bounds", args.term_bounds is not None, "has no terms to bound"),
        ) if given]
    if args.max_torque is not None and (args.check_certificate is not None
                                        or args.check_gains is not None
                                        or _method(args) != "robust"):
        unused.append("--max-torque (it chooses the input bound of a robust design: "
                      "--method robust, not --check-gains or --check-certificate)")
    if args.check_certificate is None and args.check_gains is not None and args.diagonal:
        unused.append("--diagonal (--check-gains certifies the given gains as they are; "
                      "nothing is made diagonal)")
    return unused


def _method(args: argparse.Namespace) -> str:
    """--method, or robust when an uncertainty is given, else theorem1."""
    if args.method is not None:
        return args.method
    if args.mass_uncertainty is not None or args.uncertainty is not None:
        return "robust"
    return DesignConfig.method


def _uncertainty(args: argparse.Namespace) -> tuple[tuple[str, float], ...]:
    from .uncertainty import mass_uncertainty, parse_uncertainty

    if args.mass_uncertainty is not None:
        if not 0.0 <= args.mass_uncertainty < 1.0:
            raise SpecificationError(
                f"--mass-uncertainty {args.mass_uncertainty:g} must be a fraction in [0, 1) "
                "(0.2 for ±20 %)")
        return mass_uncertainty(args.mass_uncertainty)
    return parse_uncertainty(args.uncertainty or [])


def config_from_args(args: argparse.Namespace) -> DesignConfig:
    from .check_gains import parse_gains

    unused = _unused_flags(args)
    if unused:
        raise SpecificationError(
            "not used by this run, so refused rather than ignored: " + "; ".join(unused)
            + "; drop " + ("it" if len(unused) == 1 else "them"))
    bounds = None
    if args.term_bounds is not None:
        if len(args.term_bounds) % 2:
            raise SpecificationError("--term-bounds takes pairs LO HI, one per term")
        bounds = tuple(zip(args.term_bounds[::2], args.term_bounds[1::2], strict=True))
    box = Box() if args.box is None else Box((args.box[0], args.box[1]),
                                             (args.box[2], args.box[3]))
    if args.check_gains is not None and (args.decay_rate is not None or args.max_decay):
        raise SpecificationError(
            "--check-gains finds the largest decay rate the given gains prove: drop "
            "--decay-rate / --max-decay (they ask for a design)")
    from dataclasses import replace

    from .reference import design_reference, reference_box

    max_torque, torque_source = args.max_torque, "--max-torque"
    if (max_torque is None and args.controller is not None and _method(args) == "robust"
            and args.check_gains is None and args.check_certificate is None):
        from .fmu_writer import read_parameter_start

        # the only torque limit the system has today: what the controller clips at
        tau_max = read_parameter_start(args.controller, "tau_max")
        if tau_max is not None and tau_max > 0.0:
            max_torque, torque_source = tau_max, f"the controller FMU's tau_max ({args.controller})"
    config = DesignConfig(
        method=_method(args), uncertainty=_uncertainty(args), integral=args.integral,
        max_torque=max_torque, max_torque_source=torque_source,
        restrictions=args.restrictions or DesignConfig.restrictions,
        finsler=not args.no_finsler,
        diagonal=args.diagonal,
        decay_rate=DesignConfig.decay_rate if args.decay_rate is None else args.decay_rate,
        max_decay=args.max_decay, max_input=args.max_input,
        initial_errors=tuple(tuple(e) for e in args.initial_error or ()),
        box=box, term_bounds=bounds,
        check_gains=None if args.check_gains is None else parse_gains(args.check_gains),
        solver=(args.solver or DesignConfig.solver).upper(), margin=args.margin)
    # the reference the boxes are computed over, checked feasible; without --box a waypoint
    # reference gets the box of its own range (reference.reference_box)
    reference = design_reference(args.controller, args.reference)
    box = reference_box(reference, config.params, config.initial_active) if args.box is None \
        else config.box
    return replace(config, reference=reference, box=box)


def _matrix(m) -> str:
    return "[" + "; ".join(" ".join(f"{x:10.6g}" for x in row) for row in m) + "]"


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _vertices(n: int) -> str:
    """2^p vertices for p bounded terms; p = 0 (--restrictions none) has no polytope: the
    LMIs hold at the one point there is."""
    return f"{n} vertices" if n != 1 else "no bounded term (a single point, no polytope)"


def summary(result) -> str:
    """Human-readable account of a verified result."""
    from .api import proven_decay_text

    c, ver, t = result.config, result.verification, result.timings
    what = (f"{c.method}" + (f", restrictions {c.restrictions}, "
                             f"{'Finsler' if ver.finsler else 'N = 0'}"
                             if c.method == "theorem1" else "")
            + (", diagonal gains" if c.diagonal else ""))
    doing = {"check": "checked given gains", "design": "designed",
             "certificate": f"checked the certificate {c.check_certificate}"}[result.mode]
    if c.method == "robust":
        return _robust_summary(result, doing)
    lines = [
        f"{doing} with {what}: "
        + (f"{_vertices(result.n_vertices)}, {_count(result.n_lmis, 'grouped LMI')} (15)"
           if c.method == "theorem1" else _count(result.n_lmis, "LMI"))
        + (f", solver {c.solver} ({result.attempt.status})" if result.mode != "certificate"
           else ": (14) and every grouped (15) evaluated at every vertex, no solver"),
        f"  certified decay rate {proven_decay_text(result)} 1/s; the closed loop decays at "
        f"{-max(z.real for z in ver.eigenvalues):.6g} 1/s",
        f"  Kp = {_matrix(result.Kp)}",
        f"  Kv = {_matrix(result.Kv)}",
        "  eigenvalues " + ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in ver.eigenvalues),
        f"  verification passed ({len(ver.checks)} checks), min LMI margin {ver.min_margin:.3g}",
    ]
    if result.input_bound is not None:
        lines.append(f"  certified |u_k| <= {result.input_bound:.6g} rad/s^2 on the invariant "
                     f"ellipsoid (asked {c.max_input:g}); simulated peak "
                     f"{ver.simulated_input_peak:.6g}")
    if result.mode == "certificate":
        lines.append(f"  time: build {t.build:.3f} s, verify {t.verify:.3f} s")
    else:
        lines.append(f"  time: build {t.build:.3f} s, compile {t.compile:.3f} s, solve "
                     f"{t.solve:.3f} s ({t.n_solves} solves, {t.solver:.3f} s in the solver), "
                     f"verify {t.verify:.3f} s")
    lines += [f"  warning: {w}" for w in ver.warnings]
    return "\n".join(lines)


def _robust_summary(result, doing: str) -> str:
    c, ver, t, r = result.config, result.verification, result.timings, result.robust
    box = ", ".join(f"{n}=±{100 * f:g}%" for n, f in r["uncertainty"].items() if f > 0) \
        or "no uncertainty"
    pol = r["polytope"]
    lines = [f"{doing} with robust over {box}: {result.n_vertices} vertices of Delta, "
             f"{result.n_lmis} LMIs, solver {c.solver} ({result.attempt.status}, "
             f"{t.n_solves} solves)"]
    if r["certified_bound_rad"] is None:
        lines.append("  no uncertainty: the error converges (the Lyapunov design's problem)")
    else:
        lines += [
            f"  error box |e_k| <= {pol['error_box']['rho_rad']:g} rad, |e'_k| <= "
            f"{pol['error_box']['rho_v_rad_per_s']:g} rad/s; disturbance |w| <= "
            f"{pol['wbar']:.4g} rad/s^2",
            f"  certified ultimate bound |e|_2 <= {r['certified_bound_rad']:.6g} rad "
            f"(lam = {r['lam']:.4g} 1/s)"]
    if result.mode == "design":
        lines.append(f"  certified decay rate alpha = {result.decay_rate:.6g} 1/s at every "
                     "vertex")
    lines += [f"  Kp = {_matrix(result.Kp)}", f"  Kv = {_matrix(result.Kv)}"]
    if "Ki" in result.values:
        lines.append(f"  Ki = {_matrix(result.values['Ki'])}")
    if result.input_bound is not None:
        asked = ("no input bound asked: the smallest certifiable" if r["max_input_used"] is None
                 else f"input bound {r['max_input_used']:.4g}, {r['max_input_source']}")
        lines.append(f"  certified |u_k| <= {result.input_bound:.6g} rad/s^2 on the invariant "
                     f"ellipsoid holding the initial errors ({asked})")
    lines += _tradeoff_lines(r)
    m = r["measured"]
    if m is not None:
        clip = m["controller_tau_max_Nm"]
        lines.append(f"  co-simulated at {len(m['vertices'])} plants (native FMUs"
                     + (f", the controller clipping at tau_max = {clip:g} N.m" if clip else "")
                     + f"): worst max |e|_2 = {m['worst_max_error_rad']:.6g} rad on "
                     f"[{m['window_s'][0]:g}, {m['window_s'][1]:g}] s, peak |tau| = "
                     f"{m['peak_torque_Nm']:.4g} N.m ({m['settle_peak_torque_Nm']:.4g} on the "
                     "window)")
    lines.append(f"  verification passed ({len(ver.checks)} checks)")
    limit = r["torque_limit"]
    if limit is not None and "tau_max" not in limit["source"]:
        # the FMU keeps its own tau_max (0: no clipping); the gains alone are written
        lines.append(f"  the design assumes the controller clips at {limit['max_torque_Nm']:g} "
                     f"N.m: run it with --set controller.tau_max={limit['max_torque_Nm']:g}")
    lines.append(f"  time: build {t.build:.3f} s, compile {t.compile:.3f} s, solve "
                 f"{t.solve:.3f} s ({t.solver:.3f} s in the solver), verify {t.verify:.3f} s")
    return "\n".join(lines)


def _tradeoff_lines(r: dict) -> list[str]:
    """The input-bound search's table: bound against the torque on the certified set."""
    search, limit = r["input_search"], r["torque_limit"]
    if search is None:
        return []
    lines = []
    if limit is not None:
        lines.append(f"  torque limit |tau_k| <= {limit['max_torque_Nm']:g} N.m "
                     f"({limit['source']}); input bounds tried (torque on the certified set "
                     "{V <= c_box} along the reference; at t = 0 the controller clips):")
    else:
        lines.append("  no torque limit (--max-input alone); the torque it asks (on the "
                     "certified set {V <= c_box} along the reference; at t = 0):")
    lines.append("      U [rad/s^2]  bound [rad]  |tau| on set [N.m]  |tau(0)| [N.m]")
    for c in search["candidates"]:
        if c["certified_bound_rad"] is None:
            lines.append(f"    {c['max_input']:11.4g}  infeasible ({c['solver_status']})")
            continue
        mark = "" if "within_limit" not in c else ("" if c["within_limit"] else "  > limit")
        if c["max_input"] == r["max_input_used"]:
            mark += "  <- chosen" if limit is not None and r["max_input_source"] != \
                "--max-input" else "  <- used"
        lines.append(f"    {c['max_input']:11.4g}  {c['certified_bound_rad']:11.4g}  "
                     f"{c['peak_torque_Nm']:18.4g}  {c['initial_torque_Nm']:14.4g}{mark}")
    if search.get("limit_binds") is False:
        lines.append("    (the largest input bound searched: the torque limit does not bind)")
    return lines


def run_design(args: argparse.Namespace, vertex_runner: VertexRunner | None = None,
               robot_runner=None) -> int:
    """Run `fivebar design` with parsed arguments; returns the exit code. vertex_runner: the
    robust design's co-simulation at the vertices (design.api.design); robot_runner: the
    same for a robot file (design/robot_runs.py RobotRunner, given the file)."""
    from .api import design
    from .fmu_writer import check_controller_fmu, write_gains
    from .output import check_writable
    from .record import write_record

    if getattr(args, "robot", None) is not None:
        return run_robot_design(args, robot_runner)
    theorem1_flags, them = _robot_theorem1_flags(args)
    if theorem1_flags:
        print(f"fivebar design: error: {theorem1_flags} for --robot R.xml --method theorem1 "
              f"(the five-bar's Theorem 1 takes --box and --restrictions); drop {them} or "
              "give --robot", file=sys.stderr)
        return EXIT_ERROR
    if getattr(args, "robust_form", None) is not None:  # the five-bar's is the polytope
        print("fivebar design: error: --robust-form is for --robot (the five-bar's robust "
              "design uses the polytope of its 2 x 2 Delta)", file=sys.stderr)
        return EXIT_ERROR
    try:
        config = config_from_args(args)
        # every output is checked before the work, not after it
        if args.controller is not None:
            check_controller_fmu(args.controller)
        if args.out is not None:
            check_writable(args.out, "the design record")
        if args.check_certificate is not None:
            from .certificate import check_certificate, load_certificate

            result = check_certificate(load_certificate(args.check_certificate), config)
        else:
            result = design(config, vertex_runner)
    except DesignRejected as exc:
        print(f"fivebar design: {exc}", file=sys.stderr)
        if args.controller is not None:
            print(f"fivebar design: {args.controller} was not changed", file=sys.stderr)
        return EXIT_REJECTED
    except (DesignError, ModelError) as exc:
        print(f"fivebar design: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(summary(result))
    record = result.record
    try:  # the FMU first, the record last: a record never claims a design the FMU lacks
        if args.controller is not None:
            write_gains(args.controller, result.Kp, result.Kv, record, result.values.get("Ki"))
            print(f"wrote the gains into {args.controller}")
        if args.out is not None:
            write_record(args.out, record)
            print(f"wrote {args.out}")
    except (DesignError, OSError) as exc:
        print(f"fivebar design: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    return EXIT_OK


# ---------------------------------------------------------------------- any robot (issue 17)
# where each method's design for n actuated joints lives (its module, its function); until a
# part is in the checkout, `--robot` says which one is missing and designs nothing
ROBOT_METHODS = {"lyapunov": ("design.robot_design", "design_robot"),
                 "robust": ("design.robot_design", "design_robot"),
                 "theorem1": ("design.robot_theorem1", "theorem1_robot")}
# the five-bar's options that have no meaning for a robot file (its joints, its reference)
FIVEBAR_ONLY = ("mass_uncertainty", "restrictions", "initial_error", "box",
                "term_bounds", "check_gains", "check_certificate", "reference", "max_torque")


def robot_design_function(method: str):
    """The design function of `method` for any robot, or a DesignError naming the part of
    issue 17 that is not in this checkout."""
    import importlib

    module_name, function = ROBOT_METHODS[method]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        if exc.name != module_name:
            raise
        raise DesignError(f"--robot --method {method} needs {module_name.replace('.', '/')}.py "
                          f"({function}, the design for n actuated joints, issue 17), which "
                          "is not in this checkout yet; nothing was designed") from None
    found = getattr(module, function, None)
    if found is None:
        raise DesignError(f"--robot --method {method}: {module_name} has no {function} yet; "
                          "nothing was designed")
    return found


def run_robot_design(args: argparse.Namespace, vertex_runner=None) -> int:
    """`fivebar design --robot R.xml`: the robot file is checked (one line naming file:line,
    exit 2; also what the FMUs cannot run), every output before the work, then the method's
    design for n actuated joints (design/robot_design.py, design/robot_theorem1.py); the
    gains go into --controller (the robot's <Model>Controller.fmu) and the record into
    --out. vertex_runner: the robust design's co-simulations (design/robot_runs.py's
    RobotRunner; the command line passes cosim/pipeline/robust_vertices.py's)."""
    import json

    from fmu_src.robot import RobotError, load_model

    from .output import check_writable

    method = args.method or ("robust" if args.uncertainty else "lyapunov")
    try:
        given = [f"--{name.replace('_', '-')}" for name in FIVEBAR_ONLY
                 if getattr(args, name, None) not in (None, False, [])]
        if given:
            raise SpecificationError(f"{', '.join(given)}: the five-bar's option(s), not for "
                                     "--robot (the robot's reference and joints come from its "
                                     "file)")
        for flag, given in (("--uncertainty", args.uncertainty), ("--integral", args.integral),
                            ("--robust-form", args.robust_form is not None)):
            if given and method != "robust":
                raise SpecificationError(f"{flag} is for --method robust")
        theorem1_flags, them = _robot_theorem1_flags(args)
        if theorem1_flags and method != "theorem1":
            raise SpecificationError(f"{theorem1_flags} for --method theorem1 (the count "
                                     f"guard of its LMIs), not --method {method}; drop "
                                     f"{them}")
        if method == "theorem1" and args.max_input is not None:
            # the robot's Theorem 1 certifies no input bound: refused rather than ignored
            raise SpecificationError("--max-input is for --method lyapunov or robust with "
                                     "--robot (the robot's Theorem 1 certifies no input "
                                     "bound); drop it")
        model = load_model(args.robot)
        # what the FMUs cannot run is refused before any solve: gains designed for a
        # well-defined model are of no use in a controller FMU the robot cannot have
        _check_runnable(model, args.robot)
        design_function = robot_design_function(method)
        if args.out is not None:
            check_writable(args.out, "the design record")
        if method == "theorem1":
            report, record = _robot_theorem1(design_function, model, args)
        else:
            report, record = _robot_lyapunov(design_function, args, method, vertex_runner)
    except RobotError as exc:
        print(f"fivebar design: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except DesignRejected as exc:
        print(f"fivebar design: {exc}", file=sys.stderr)
        if args.controller is not None:
            print(f"fivebar design: {args.controller} was not changed", file=sys.stderr)
        return EXIT_REJECTED
    except (DesignError, ModelError) as exc:
        print(f"fivebar design: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print(report)
    if args.controller is not None:
        print(f"wrote the gains into {args.controller}")
    if args.out is not None:
        try:
            tmp = args.out.with_name(f".{args.out.name}.{__import__('os').getpid()}.partial")
            tmp.write_text(json.dumps(record, indent=2) + "\n")
            tmp.replace(args.out)
        except OSError as exc:
            print(f"fivebar design: error: {args.out}: {exc.strerror}", file=sys.stderr)
            return EXIT_ERROR
        print(f"wrote {args.out}")
    return EXIT_OK


def _robot_theorem1_flags(args: argparse.Namespace) -> tuple[str, str]:
    """('--joint-box and --lmi-limit are', 'them') for those given, or ('', '')."""
    given = [flag for flag, name in (("--joint-box", "joint_box"), ("--lmi-limit", "lmi_limit"))
             if getattr(args, name, None) is not None]
    if not given:
        return "", ""
    one = len(given) == 1
    return f"{' and '.join(given)} {'is' if one else 'are'}", "it" if one else "them"


def _check_runnable(model, path: Path) -> None:
    """fmu_src/robot/interface.py's check_runnable (the build's and `fivebar run`'s check),
    its message naming the file as theirs does (cosim/cli.py load_robot)."""
    from fmu_src.robot import RobotError
    from fmu_src.robot.interface import check_runnable

    try:
        check_runnable(model)
    except RobotError as exc:
        message = str(exc)
        raise RobotError(message if message.startswith(str(Path(path))) else
                         f"{path}: {message}") from None


def _robot_lyapunov(design_robot, args: argparse.Namespace, method: str, vertex_runner=None):
    """design.robot_design.design_robot with this command line's options (it checks the
    controller FMU before solving and writes the gains after the verification)."""
    from design.robot_design import RobotDesignOptions

    options = {"diagonal": args.diagonal, "margin": args.margin}
    if args.decay_rate is not None:
        options["decay_rate"] = args.decay_rate
    if args.max_input is not None:
        options["max_input"] = args.max_input
    if args.solver is not None:
        options["solver"] = args.solver.upper()
    if args.max_decay:
        raise SpecificationError("--max-decay is not available with --robot yet; give "
                                 "--decay-rate (an infeasible one is told the best rate found)")
    if args.uncertainty:  # the robot's own parameter names: payload.mass=±20%
        from design.robot_mismatch import parse_robot_uncertainty

        options["uncertainty"] = parse_robot_uncertainty(args.uncertainty)
    if args.robust_form is not None:
        options["robust_form"] = args.robust_form
    options["integral"] = bool(args.integral)
    result = design_robot(args.robot, method, RobotDesignOptions(**options),
                          controller=args.controller, vertex_runner=vertex_runner)
    return result.report(), result.record()


def _robot_theorem1(theorem1_robot, model, args: argparse.Namespace):
    """design.robot_theorem1.theorem1_robot on the reduced error system (the actuated
    joints: the gains the controller takes), on --joint-box, under --lmi-limit; the count of
    LMIs is said before solving, and a count above the limit is refused with this command
    line's ways out."""
    from design.robot_restrictions import CLI_WAYS, LMI_LIMIT, TooManyLmis
    from design.robot_theorem1 import parse_box

    joint_box, lmi_limit = getattr(args, "joint_box", None), getattr(args, "lmi_limit", None)
    box = None if joint_box is None else parse_box(joint_box, "--joint-box", model.joint_names)
    limit = LMI_LIMIT if lmi_limit is None else lmi_limit
    if limit < 1:
        raise SpecificationError(f"--lmi-limit {limit}: give at least 1 (the grouped LMIs "
                                 f"allowed; default {LMI_LIMIT})")
    if args.controller is not None:
        from design.robot_fmu_writer import check_robot_controller

        check_robot_controller(args.controller, len(model.actuated))
    try:
        result = theorem1_robot(args.robot, box, "reduced", limit, finsler=not args.no_finsler,
                                diagonal=args.diagonal,
                                decay_rate=None if args.max_decay else args.decay_rate,
                                margin=args.margin,
                                solver=(args.solver or "clarabel").upper(),
                                say=lambda line: print(line, flush=True))
    except TooManyLmis as exc:  # the library names its keywords; this reader types flags
        raise SpecificationError(exc.spelled(CLI_WAYS)) from None
    # the controls the gains ask along the file's circle (the controller's default) from the
    # start error, against ctrlrange (design/robot_torque.py), before anything is written
    from design.robot_reference import default_circle, start_error
    from design.robot_torque import check_nominal_controls, nominal_controls

    circle = default_circle(model)
    controls = nominal_controls(model, circle, result.Kp, result.Kv, None,
                                start_error(model, circle))
    warnings = check_nominal_controls(model, controls)
    record = {"robot": result.robot, "file": str(model.path), "method": "theorem1",
              "choice": result.choice, "coordinates": list(result.coordinates),
              "box": result.as_record()["box"],
              "Kp": result.Kp.tolist(), "Kv": result.Kv.tolist(),
              "decay_rate": result.decay_rate, "lmis": result.n_lmis,
              "verification": {"passed": result.verification.passed},
              "nominal_controls": [c.record() for c in controls], "warnings": warnings}
    if args.controller is not None:
        from design.robot_fmu_writer import write_robot_gains

        write_robot_gains(args.controller, result.Kp, result.Kv, None, record)
    report = result.report().split("\n", 1)[1]  # its first line, the count, was said
    report += "\n  nominal closed loop along the reference (controls from the start error " \
              "to 20 s):" + "".join(f"\n    {c.text()}" for c in controls)
    return report + "".join(f"\n  warning: {w}" for w in warnings), record
