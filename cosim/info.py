"""`fivebar info RUN.mcap`: topics, message counts, metadata, and the run's summary.

Works on a truncated file (the run killed): it reads every complete chunk and says where the
file stops.
"""

from __future__ import annotations

import json
from pathlib import Path

from .runlog import RunLog, read_run
from .summary import SummarySpec, summarize


def describe(log: RunLog) -> str:
    lines = [f"file: {log.path} ({log.size} bytes)"]
    if log.complete:
        lines.append(f"state: complete ({log.chunks} chunks)")
    else:
        lines.append(f"state: TRUNCATED — {log.problem}; read {log.chunks} complete chunks "
                     f"({log.bytes_read} of {log.size} bytes)")
    run = log.metadata.get("fivebar.run", {})
    if run:
        scenario = json.loads(run.get("scenario", "{}"))
        lines.append(f"scenario: {scenario.get('name', '?')}  step {run.get('step')} s, "
                     f"{run.get('start_time')} .. {run.get('stop_time')} s "
                     f"({run.get('steps')} steps)")
        fmus = json.loads(run.get("fmus", "{}"))
        for name, info in fmus.items():
            lines.append(f"  {name}: {Path(info['path']).name}  guid {info['guid']}  "
                         f"sha256 {info['sha256'][:16]}...")
    lines.append("topics:")
    width = max([len(t) for t in log.topics] + [5])
    for name, topic in log.topics.items():
        span = (f"t = {topic.log_times[0] / 1e9:.6g} .. {topic.log_times[-1] / 1e9:.6g} s"
                if topic.count else "no messages")
        lines.append(f"  {name.ljust(width)}  {topic.count:7d} messages  "
                     f"{topic.schema_name} ({topic.message_encoding})  {span}")
    if log.attachments:
        lines.append("attachments: " + ", ".join(
            f"{n} ({m}, {len(d)} bytes)" for n, (m, d) in log.attachments.items()))
    lines.append("metadata: " + ", ".join(log.metadata) if log.metadata else "metadata: none")
    try:
        figures = run_summary(log)
    except KeyError as exc:
        figures = {}
        lines.append(f"summary: cannot compute, {exc} is not in the file")
    if figures:
        lines.append("summary (from the logged values):")
        w = max(len(k) for k in figures)
        lines += [f"  {k.ljust(w)}  {v}" for k, v in figures.items()]
    recorded = log.metadata.get("fivebar.summary", {})
    if recorded.get("status") and recorded["status"] != "ok":
        lines.append(f"run status: {recorded['status']}: {recorded.get('error', '')}")
    return "\n".join(lines)


def run_summary(log: RunLog) -> dict[str, str]:
    """The summary's figures computed from the logged values, plus the recorded speed."""
    run = log.metadata.get("fivebar.run", {})
    spec = SummarySpec.from_dict(json.loads(run.get("scenario", "{}")).get("summary"))
    figures = summarize(spec, log.column) if spec.variables else {}
    recorded = log.metadata.get("fivebar.summary", {})
    for key in ("simulated", "wall time", "faster than real time"):
        if key in recorded:
            figures[key] = recorded[key]
    return figures


def info(path: Path) -> str:
    return describe(read_run(path))


def robot_info(model) -> str:
    """`fivebar info --robot R.xml`: the robot as the model reads it (fmu_src/robot) and the
    variables of its generic FMUs (fmu_src/robot/interface.py, the one table of names)."""
    from fmu_src.robot import parameters

    n, m = model.nq, model.nc
    lines = [f"robot: {model.name} ({model.path})",
             f"joints: {n} coordinates, {m} restrictions, {model.dof} degrees of freedom, "
             f"{len(model.actuators)} actuated"]
    actuated = {j: a for a in model.actuators for j in (a.joint,)}
    width = max(len(j.name) for j in model.joints)
    for k, joint in enumerate(model.joints):
        unit = "rad" if joint.kind == "hinge" else "m"
        role = (f"actuated by {actuated[k].name} (gear {actuated[k].gear:g}"
                + (f", ctrlrange {actuated[k].ctrlrange[0]:g} .. {actuated[k].ctrlrange[1]:g}"
                   if actuated[k].ctrlrange else "") + ")") if k in actuated else "passive"
        body = model.bodies[joint.body].name
        span = (f", range {joint.range[0]:.6g} .. {joint.range[1]:.6g} {unit}"
                if joint.range else "")
        lines.append(f"  {joint.name.ljust(width)}  {joint.kind:6s} on {body}, {role}, "
                     f"start {model.qpos0[k]:.6g} {unit}{span}")
    lines.append(f"restrictions (m = {m}): " + (", ".join(
        f"{model.sites[a].name} = {model.sites[b].name} (x, y)" for a, b in model.closures)
        or "none"))
    lines.append(f"end effector: site {model.sites[model.end_effector].name}"
                 + (" and its body's angle" if model.dof >= 3 else ""))
    lines.append(f"gravity: ({model.gravity[0]:g}, {model.gravity[1]:g}) m/s^2")
    values = parameters(model)
    lines.append(f"parameters ({len(values)}):")
    groups: dict[str, list[str]] = {}  # one line per body, site, joint: name.key=value
    for name, value in values.items():
        head, dot, key = name.rpartition(".")
        groups.setdefault(head if dot else "", []).append(f"{key}={value:.6g}")
    lines += [f"  {head + ': ' if head else ''}{' '.join(items)}" for head, items in groups.items()]
    try:
        from fmu_src.robot.interface import controller_variables, model_identifier, plant_variables
    except ImportError as exc:
        lines.append(f"the FMUs' variables: not available in this checkout ({exc}; "
                     "fmu_src/robot/interface.py is the table of their names)")
        return "\n".join(lines)
    for kind, table in (("plant", plant_variables), ("controller", controller_variables)):
        variables = table(model)
        lines.append(f"{model_identifier(model, kind)}.fmu ({len(variables)} variables, "
                     "value references 0.. in this order):")
        lines += [f"  {v.name}  {v.causality} {v.variability}"
                  + (f" [{v.unit}]" if v.unit else "")
                  + (f"  start {v.start!r}" if v.start is not None else "")
                  + (f"  {v.description}" if v.description else "") for v in variables]
    return "\n".join(lines)
