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
