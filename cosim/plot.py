"""The paper's figures, drawn from a run's MCAP file alone (PNG, units on every axis).

- fig2_tracking.png: both active angles against their references (the paper's Fig. 2);
- fig3_torques_closure.png: the torques and the closure residual (the paper's Fig. 3);
- tracking_error.png: |e| on a log scale;
- end_effector.png: the end-effector path against the reference path (circle, waypoints,
  joint path or external: whatever the controller's x_ref, y_ref say);
- task_and_joint_errors.png: the task-space error |E - E_ref| and the joint errors e1, e2.
Variables are found by their FMI names (the FMUs' interface is a contract), in whichever
instance's topic carries them; units come from the topics' schemas (JSON) or channel
metadata (protobuf), see cosim/runlog.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import CosimError, ScenarioError
from .runlog import RunLog, read_run

DPI = 130


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.autolayout": True, "axes.grid": True, "grid.alpha": 0.3,
                         "font.size": 10})
    return plt


def _series(log: RunLog, name: str) -> tuple[np.ndarray, np.ndarray, str] | None:
    found = log.find(name)
    if found is None:
        return None
    topic, field = found
    return topic.times, topic.column(field), topic.unit(field)


def _need(log: RunLog, *names: str) -> list[tuple[np.ndarray, np.ndarray, str]] | None:
    series = [_series(log, n) for n in names]
    return None if any(s is None for s in series) else series


def _label(quantity: str, unit: str) -> str:
    return f"{quantity} [{unit}]" if unit else quantity


def _positive(values: np.ndarray) -> np.ndarray:
    """|values| with exact zeros hidden (a log axis cannot show them)."""
    a = np.abs(values)
    return np.where(a > 0, a, np.nan)


def _window_max(t: np.ndarray, v: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Maximum of v over consecutive windows of `width` seconds (keeps round-off readable)."""
    if len(t) < 2:
        return t, v
    per = max(1, int(round(width / max(t[1] - t[0], 1e-15))))
    n = len(v) // per
    if n == 0:
        return t, v
    head = v[: n * per].reshape(n, per)
    peaks = np.nanmax(np.where(np.isnan(head), -np.inf, head), axis=1)
    return t[: n * per : per] + 0.5 * width, peaks


def _title(log: RunLog, what: str) -> str:
    return f"{what} — {log.path.name}"


def _figure_writer(out_dir: Path):
    """(pyplot, save, written): save(fig, name) writes out_dir/name at DPI, closes the figure
    and appends the path to written (out_dir created first)."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig, name: str) -> None:
        path = out_dir / name
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        written.append(path)

    return plt, save, written


def plot_run(log: RunLog, out_dir: Path) -> tuple[list[Path], list[str]]:
    """Draw every figure whose variables the log holds; returns (written, skipped notes)."""
    plt, save, written = _figure_writer(out_dir)
    skipped: list[str] = []

    s = _need(log, "theta11", "theta11_ref", "theta21", "theta21_ref")
    if s:
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for ax, (actual, ref), joint in zip(axes, ((s[0], s[1]), (s[2], s[3])), ("11", "21"),
                                            strict=True):
            ax.plot(ref[0], ref[1], "k--", lw=1.2, label=f"reference theta{joint}_d")
            ax.plot(actual[0], actual[1], lw=1.5, label=f"theta{joint}")
            ax.set_ylabel(_label(f"theta{joint}", actual[2]))
            ax.legend(loc="best")
        axes[-1].set_xlabel("time t [s]")
        axes[0].set_title(_title(log, "Fig. 2: tracking of the active joints"))
        save(fig, "fig2_tracking.png")
    else:
        skipped.append("fig2_tracking.png: needs theta11, theta21 and their references")

    s = _need(log, "tau1", "tau2")
    c = _need(log, "constraint_x", "constraint_y")
    if s and c:
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for (t, v, _), name in zip(s, ("tau1", "tau2"), strict=True):
            axes[0].plot(t, v, lw=1.2, label=name)
        axes[0].set_ylabel(_label("torque", s[0][2]))
        axes[0].legend(loc="best")
        t, norm = c[0][0], np.hypot(c[0][1], c[1][1])
        tw, peak = _window_max(t, norm, 0.1)
        axes[1].semilogy(tw, _positive(peak), lw=1.2, label="max |Phi| per 0.1 s")
        axes[1].axhline(np.finfo(float).eps * 0.5, color="0.5", ls=":", lw=1,
                        label="half machine epsilon (1.1e-16)")
        top = np.nanmax(peak) if len(peak) and np.isfinite(np.nanmax(peak)) else 1e-16
        axes[1].set_ylim(1e-18, max(1e-10, 10 * top))
        axes[1].set_ylabel(_label("closure residual |Phi|", c[0][2]))
        axes[1].set_title(f"largest |Phi| over the run: {np.nanmax(norm):.3g} {c[0][2]}",
                          fontsize=9)
        axes[1].set_xlabel("time t [s]")
        axes[1].legend(loc="best")
        axes[0].set_title(_title(log, "Fig. 3: torques and closure residual"))
        save(fig, "fig3_torques_closure.png")
    else:
        skipped.append("fig3_torques_closure.png: needs tau1, tau2, constraint_x, constraint_y")

    s = _need(log, "error1", "error2")
    if s:
        fig, ax = plt.subplots(figsize=(8, 4))
        for (t, v, _), name in zip(s, ("|e1|", "|e2|"), strict=True):
            ax.semilogy(t, _positive(v), lw=1.0, label=name)
        ax.set_ylabel(_label("tracking error |e|", s[0][2]))
        ax.set_xlabel("time t [s]")
        ax.legend(loc="best")
        ax.set_title(_title(log, "Tracking error"))
        save(fig, "tracking_error.png")
    else:
        skipped.append("tracking_error.png: needs error1, error2")

    s = _need(log, "x_E", "y_E")
    r = _need(log, "x_ref", "y_ref")
    if s:
        fig, ax = plt.subplots(figsize=(6.5, 6))
        ax.plot(s[0][1], s[1][1], lw=1.2, label="end effector E")
        if r:
            ax.plot(r[0][1], r[1][1], "k--", lw=1.4, zorder=3, label=_reference_label(log))
        ax.plot(s[0][1][:1], s[1][1][:1], "o", label="start")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(_label("x", s[0][2]))
        ax.set_ylabel(_label("y", s[1][2]))
        ax.legend(loc="best")
        ax.set_title(_title(log, "End-effector path"))
        save(fig, "end_effector.png")
    else:
        skipped.append("end_effector.png: needs x_E, y_E")

    task = task_space_error(log)
    e = _need(log, "error1", "error2")
    if task is not None and e:
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        axes[0].semilogy(task[0], _positive(task[1]), lw=1.0, label="|E - E_ref|")
        axes[0].set_ylabel(_label("task-space error", task[2]))
        axes[0].set_title(f"{_title(log, 'Task-space and joint errors')}\nlargest after "
                          f"t = {task[0][0] + 1.0:g} s: {_after(task, 1.0):.3g} {task[2]}",
                          fontsize=9)
        for (t, v, _), name in zip(e, ("e1", "e2"), strict=True):
            axes[1].plot(t, v, lw=1.0, label=name)
        axes[1].set_ylabel(_label("joint error e", e[0][2]))
        axes[1].set_xlabel("time t [s]")
        for ax in axes:
            ax.legend(loc="best")
        save(fig, "task_and_joint_errors.png")
    else:
        skipped.append("task_and_joint_errors.png: needs x_E, y_E, x_ref, y_ref, error1, "
                       "error2")
    return written, skipped


def _reference_label(log: RunLog) -> str:
    """'reference circle' unless the run's scenario chose another reference_kind."""
    import json

    try:
        scenario = json.loads(log.metadata.get("fivebar.run", {}).get("scenario", "{}"))
        kinds = {str(spec.get("parameters", {}).get("reference_kind", "circle"))
                 for spec in scenario.get("instances", {}).values()}
    except (ValueError, AttributeError):
        kinds = set()
    return "reference circle" if kinds <= {"circle"} else "reference path"


def task_space_error(log: RunLog) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(t, |E - E_ref|, unit) at the communication points both topics hold: the plant's end
    effector against the controller's reference point."""
    s = _need(log, "x_E", "y_E", "x_ref", "y_ref")
    if s is None:
        return None
    (t, x, unit), (_, y, _), (tr, xr, _), (_, yr, _) = s
    common, i, j = np.intersect1d(t, tr, return_indices=True)
    return common, np.hypot(x[i] - xr[j], y[i] - yr[j]), unit


def _after(series: tuple[np.ndarray, np.ndarray, str], seconds: float) -> float:
    t, v, _ = series
    later = v[t >= t[0] + seconds] if len(t) else v
    return float(np.nanmax(later)) if len(later) else float("nan")


def plot_file(path: Path, out_dir: Path, robot=None) -> tuple[list[Path], list[str], list[str]]:
    """(figures written, figures skipped, notes: where the data stops early, or that a
    robot's run needs --robot); robot: the run's robot model (fmu_src/robot), whose joints
    and actuators name the figures' data."""
    log = read_run(path)
    if not any(t.count for t in log.topics.values()):
        raise CosimError(f"{path} holds no messages to plot")
    if robot is not None:
        check_run_of_robot(log, robot)
        written, skipped = plot_robot_run(log, robot, out_dir)
        return written, skipped, ends_early(log)
    written, skipped = plot_run(log, out_dir)
    hint = robot_run_hint(log)
    if hint:  # the five-bar's figures' notes would send the user after variables never logged
        return written, [], [hint, *ends_early(log)]
    return written, skipped, ends_early(log)


def robot_run_hint(log: RunLog) -> str | None:
    """Without --robot, a run of a robot file's generic FMUs (its controller's
    `error_<joint>` outputs, not the five-bar's error1, error2) gets only its end-effector
    path: say which option draws the rest."""
    fields = {f for t in log.topics.values() if t.name not in ("/scene", "/log")
              for f in t.fields}
    errors = sorted(f for f in fields
                    if f.startswith("error_") and not f.startswith("error_rate_"))
    if not errors or "error1" in fields:
        return None
    return (f"{log.path} is a run of a robot file's FMUs ({', '.join(errors)}): give "
            "--robot R.xml, the file it was made from, to draw its joint errors, actuator "
            "inputs and closure residuals")


def check_run_of_robot(log: RunLog, model) -> None:
    """`plot RUN --robot R.xml`: the run's FMUs (its fivebar.run metadata) must include this
    robot's generic plant or controller; another robot's run would be drawn under this one's
    names (its tau1, tau2 of three) or not at all. A log without that record is not judged."""
    from fmu_src.robot.interface import KINDS, model_identifier

    try:
        fmus = json.loads(log.metadata.get("fivebar.run", {}).get("fmus", "{}"))
        logged = {name: f["model_identifier"] for name, f in fmus.items()}
    except (ValueError, TypeError, KeyError, AttributeError):
        return
    own = [model_identifier(model, kind) for kind in KINDS]
    if logged and not set(own) & set(logged.values()):
        ran = ", ".join(f"{name} = {ident}" for name, ident in logged.items())
        raise ScenarioError(f"{log.path} is a run of {ran}, not of robot {model.name} "
                            f"({' / '.join(own)}); give --robot the file the run was made "
                            "from, or plot it without --robot")
    # the five-bar's own FMUs share fivebar.xml's identifiers (FiveBarPlant,
    # FiveBarController) but not its generic variables: their error1, error2 say which
    fields = {f for t in log.topics.values() for f in t.fields}
    errors = [f"error_{model.joints[k].name}" for k in model.actuated]
    if "error1" in fields and not any(e in fields for e in errors):
        raise ScenarioError(f"{log.path} is a run of the five-bar's own FMUs (error1, error2), "
                            f"not of the generic FMUs of {model.path} ({', '.join(errors)}); "
                            "plot it without --robot")


def plot_robot_run(log: RunLog, model, out_dir: Path) -> tuple[list[Path], list[str]]:
    """Any robot's run (issue 17): the error of every actuated joint, the input of every
    actuator, the closure residuals, the end-effector path; named from the robot file as its
    generic FMUs name their variables (fmu_src/robot/interface.py)."""
    plt, save, written = _figure_writer(out_dir)
    skipped: list[str] = []

    joints = [model.joints[k].name for k in model.actuated]
    errors = [f"error_{j}" for j in joints]
    s = _need(log, *errors)
    if s:
        fig, ax = plt.subplots(figsize=(8, 4))
        for (t, v, _), name in zip(s, errors, strict=True):
            ax.semilogy(t, _positive(v), lw=1.0, label=f"|{name}|")
        ax.set_ylabel(_label("tracking error |e|", s[0][2]))
        ax.set_xlabel("time t [s]")
        ax.legend(loc="best")
        ax.set_title(_title(log, f"Joint errors of {model.name}"))
        save(fig, "joint_errors.png")
    else:
        skipped.append(f"joint_errors.png: needs {', '.join(errors)}")

    actuators = [a.name for a in model.actuators]
    s = _need(log, *actuators)
    if s:
        fig, axes = plt.subplots(len(s), 1, figsize=(8, 1.2 + 1.8 * len(s)), sharex=True,
                                 squeeze=False)
        for ax, (t, v, unit), name in zip(axes[:, 0], s, actuators, strict=True):
            ax.plot(t, v, lw=1.0)
            ax.set_ylabel(_label(name, unit))
        axes[-1, 0].set_xlabel("time t [s]")
        axes[0, 0].set_title(_title(log, f"Actuator inputs of {model.name}"))
        save(fig, "torques.png")
    else:
        skipped.append(f"torques.png: needs {', '.join(actuators)}")

    residuals = [f"closure_residual[{k}]" for k in range(1, model.nc + 1)]
    c = _need(log, *residuals) if residuals else None
    if c:
        fig, ax = plt.subplots(figsize=(8, 4))
        t, largest = c[0][0], np.max(np.abs(np.vstack([v for _, v, _ in c])), axis=0)
        tw, peak = _window_max(t, largest, 0.1)
        ax.semilogy(tw, _positive(peak), lw=1.2, label="max_k |closure_residual[k]| per 0.1 s")
        ax.set_ylabel(_label("closure residual", c[0][2]))
        ax.set_xlabel("time t [s]")
        ax.legend(loc="best")
        ax.set_title(f"largest |closure_residual[k]| over the run: {np.nanmax(largest):.3g} "
                     f"{c[0][2]}", fontsize=9)
        save(fig, "closure_residual.png")
    elif residuals:
        skipped.append(f"closure_residual.png: needs {', '.join(residuals)}")

    s = _need(log, "x_E", "y_E")
    r = _need(log, "x_ref", "y_ref")
    if s:
        fig, ax = plt.subplots(figsize=(6.5, 6))
        ax.plot(s[0][1], s[1][1], lw=1.2, label="end effector E")
        if r:
            ax.plot(r[0][1], r[1][1], "k--", lw=1.4, zorder=3, label="reference")
        ax.plot(s[0][1][:1], s[1][1][:1], "o", label="start")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(_label("x", s[0][2]))
        ax.set_ylabel(_label("y", s[1][2]))
        ax.legend(loc="best")
        ax.set_title(_title(log, "End-effector path"))
        save(fig, "end_effector.png")
    else:
        skipped.append("end_effector.png: needs x_E, y_E")
    return written, skipped


def ends_early(log: RunLog) -> list[str]:
    """Say so when the figures stop before the run's horizon: a damaged (or cut) file, or a
    run that failed or was interrupted."""
    ends = [t.log_times[-1] for t in log.topics.values()
            if t.count and t.name not in ("/scene", "/log")]
    t_end = max(ends) / 1e9 if ends else 0.0
    if not log.complete:
        return [f"the figures stop at t = {t_end:.9g} s: {log.path} is damaged there "
                f"({log.problem}); everything before that is plotted"]
    recorded = log.metadata.get("fivebar.summary", {})
    status = recorded.get("status", "ok")
    if status != "ok":
        cause = recorded.get("error", "").split("\n")[0]
        return [f"the figures stop at t = {t_end:.9g} s, where the run ended ({status}"
                + (f": {cause}" if cause else "") + ")"]
    return []


def plot_comparison(logs: dict[str, RunLog], out: Path) -> Path | None:
    """|e| of several runs on one log-scale figure (the demo: designed vs baseline gains)."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    unit = ""
    for label, log in logs.items():
        for ax, name in zip(axes, ("error1", "error2"), strict=True):
            s = _series(log, name)
            if s is None:
                plt.close(fig)
                return None
            ax.semilogy(s[0], _positive(s[1]), lw=1.0, label=label)
            unit = s[2]
    for ax, name in zip(axes, ("|e1|", "|e2|"), strict=True):
        ax.set_ylabel(_label(name, unit))
        ax.legend(loc="best")
    axes[-1].set_xlabel("time t [s]")
    axes[0].set_title("Tracking error: " + " vs ".join(logs))
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return Path(out)
