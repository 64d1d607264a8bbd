"""The MCAP observer: copies each communication point's values and hands them to a recorder.

In the hot loop it only copies the algorithm's value buffer (every instance side by side) into
a batch, one memmove per step; every `batch_steps` steps the batch goes to the recorder. By
default the recorder runs in a writer process (`python -m cosim.observers.writer_process`),
fed through a pipe, so that encoding and MCAP writing (and the live view's server, if any)
run on the other core; `background=False` runs it inline.

The writer process sits in its own process group: Ctrl-C in a terminal reaches the master
only, which stops between steps and tells the writer to finish. If the master dies (even by
SIGKILL), the writer reads the end of the pipe and still finishes the file.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import json
import os
import pickle
import platform
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import CosimError, Interrupted, ScenarioError
from . import Observer
from .recorder import McapRecorder, partial_path

if TYPE_CHECKING:
    from ..execution import Execution
    from ..system import SystemPlan

FRAME = struct.Struct("<cI")  # kind, payload length
# 128 KiB of pipe (Linux default 64 KiB): rides out the writer's short pauses (a chunk being
# compressed, the other core busy for a moment) without stalling the master, and still holds
# under half a second of the paper's rows, which bounds what a killed writer can lose
PIPE_BYTES = 128 * 1024
CHUNK_SECONDS = 0.25  # simulated time per MCAP chunk: what a killed writer can lose at most
BATCH_SECONDS = 0.1  # simulated time per batch of rows sent to the writer
ROWS = struct.Struct("<QI")  # k0, count
LIVE_BATCH_SECONDS = 0.04  # with a live view: 25 batches per simulated second reach the viewer
DISTRIBUTIONS = ("fivebar-cosim", "fmpy", "pythonfmu", "mcap", "foxglove-sdk", "protobuf",
                 "numpy", "scipy", "cvxpy")


def tool_versions() -> dict[str, str]:
    versions = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in DISTRIBUTIONS:
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            versions[dist] = "not installed"
    return versions


def _fmt(value: Any) -> Any:
    return value if isinstance(value, str | int | bool) else repr(value) if isinstance(
        value, float) else str(value)


SCENE_ANGLES = ("theta11", "theta21", "theta12", "theta22")
SCENE_LENGTHS = ("l11", "l12", "l21", "l22")


def check_scene(spec: dict | None, plan: SystemPlan) -> None:
    """[scene] names a five-bar plant (and optionally the instance with the reference)."""
    if not spec:
        return
    unknown = sorted(set(spec) - {"plant", "reference", "rate", "trace_seconds"})
    if unknown:
        raise ScenarioError(f"unknown key(s) in [scene]: {', '.join(unknown)}; expected plant, "
                            "reference, rate, trace_seconds")
    plant = spec.get("plant")
    if plant not in plan.instances:
        raise ScenarioError(f"[scene] plant = {plant!r} is not an instance of the scenario "
                            f"({', '.join(plan.instances)})")
    inst = plan.instances[plant]
    missing = [n for n in SCENE_ANGLES if n not in inst.outputs] + [
        n for n in SCENE_LENGTHS if n not in inst.archive.variables]
    if missing:
        raise ScenarioError(f"[scene] plant = {plant!r}: {inst.archive.path.name} lacks "
                            f"{', '.join(missing)}; the scene draws a five-bar")
    ref = spec.get("reference")
    if ref is not None and ref not in plan.instances:
        raise ScenarioError(f"[scene] reference = {ref!r} is not an instance of the scenario")
    for key in ("rate", "trace_seconds"):
        value = spec.get(key, 1.0)
        if isinstance(value, bool) or not isinstance(value, int | float) or value <= 0:
            raise ScenarioError(f"[scene] {key} = {value!r} must be a positive number")


class InlineSink:
    """Runs the recorder in this process."""

    def start(self, setup: dict[str, Any]) -> None:
        self.recorder = McapRecorder(setup)

    def rows(self, k0: int, count: int, data: memoryview) -> None:
        self.recorder.rows(k0, count, data)

    def log(self, t: float, instance: str, status: int, message: str) -> None:
        self.recorder.log(t, instance, status, message)

    def finish(self, summary: dict[str, str]) -> None:
        self.recorder.finish(summary)


class ProcessSink:
    """Runs the recorder in a writer process fed through a pipe."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cosim.observers.writer_process"],
            stdin=subprocess.PIPE, process_group=0,
            env={**os.environ, "PYTHONPATH": os.pathsep.join(
                [str(Path(__file__).resolve().parents[2])]
                + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])})
        self.fd = self.proc.stdin.fileno()
        try:
            import fcntl

            fcntl.fcntl(self.fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        except (ImportError, AttributeError, OSError):
            pass  # not Linux: the default pipe works, with less slack

    def _send(self, kind: bytes, payload: bytes) -> None:
        data = memoryview(FRAME.pack(kind, len(payload)) + payload)
        try:
            while data:
                written = os.write(self.fd, data)
                data = data[written:]
        except BrokenPipeError:
            code = self.proc.wait()
            raise CosimError(f"the MCAP writer process stopped (exit code {code}); its "
                             "message is above") from None

    def start(self, setup: dict[str, Any]) -> None:
        self._send(b"S", pickle.dumps(setup))

    def rows(self, k0: int, count: int, data: memoryview) -> None:
        self._send(b"R", ROWS.pack(k0, count) + bytes(data))

    def log(self, t: float, instance: str, status: int, message: str) -> None:
        self._send(b"L", pickle.dumps((t, instance, status, message)))

    def finish(self, summary: dict[str, str]) -> None:
        try:
            self._send(b"F", pickle.dumps(summary))
        finally:
            self.proc.stdin.close()
            code = self.proc.wait()
        if code != 0:
            raise CosimError(f"the MCAP writer process failed (exit code {code}); its message "
                             "is above")


class McapLogger(Observer):
    """Logs every instance's outputs and inputs at every communication point."""

    def __init__(self, path: Path, background: bool = True,
                 chunk_seconds: float = CHUNK_SECONDS, batch_seconds: float = BATCH_SECONDS,
                 compression: str = "lz4",
                 summary_source=None, encoding: str = "protobuf",
                 live: dict[str, Any] | None = None) -> None:
        """encoding: "protobuf" (default) or "json"; live: None, or {"host", "port"} to serve
        the run over the Foxglove WebSocket protocol while it is written."""
        self.path = Path(path)
        self.encoding = encoding
        self.live = live
        if live is not None:
            batch_seconds = min(batch_seconds, LIVE_BATCH_SECONDS)
        self.background = background
        self.chunk_seconds = chunk_seconds
        self.batch_seconds = batch_seconds
        self.compression = compression
        self.summary_source = summary_source  # callable -> dict[str, str], or None
        self.sink: InlineSink | ProcessSink | None = None
        if background:  # start early: the interpreter boots while the FMUs load
            self.sink = ProcessSink()
        self.t = 0.0
        self._early_log: list[tuple[str, int, str]] = []  # lines logged before set-up
        self.written: Path | None = None  # the finished file, once renamed to `path`
        self.started = False  # the file was opened (the run got past set-up)

    # ------------------------------------------------------------------ set-up
    def simulation_initialized(self, execution: Execution) -> None:
        scenario, plan, alg = execution.scenario, execution.plan, execution.algorithm
        topics, offset = [], 0
        for name, inst in plan.instances.items():
            fields = []
            for var_name in inst.log_names:
                var = inst.variable(var_name)
                fields.append({"name": var_name, "unit": var.unit or var.declaredType and
                               var.declaredType.unit or "",
                               "description": var.description or "",
                               "causality": var.causality})
            topics.append({"topic": f"/{name}", "instance": name,
                           "schema_name": inst.archive.model_identifier,
                           "fmu": inst.archive.path.name, "fields": fields, "offset": offset})
            assert alg.offsets[name] == offset  # the algorithm's buffer has the same layout
            offset += len(fields)
        self.width = offset
        self.source = ctypes.addressof(alg.buffer)
        self.row_bytes = offset * 8
        self.batch_steps = max(1, min(1000, round(self.batch_seconds / scenario.step)))
        self.batch = (ctypes.c_double * max(1, self.width * self.batch_steps))()
        self.batch_address = ctypes.addressof(self.batch)
        self.pending, self.k0 = 0, 0
        setup = {
            "path": str(partial_path(self.path)), "final_path": str(self.path),
            "start_time": scenario.start_time, "step": scenario.step,
            "steps": scenario.steps, "topics": topics, "chunk_seconds": self.chunk_seconds,
            "compression": self.compression, "encoding": self.encoding, "live": self.live,
            "batch_steps": self.batch_steps,
            "metadata": {"fivebar.run": self.run_metadata(execution)},
            "attachments": self.attachments(execution),
            "scene": self.scene_setup(execution, topics),
        }
        if self.sink is None:
            self.sink = InlineSink()
        self.started = True
        self.sink.start(setup)
        self.t = scenario.start_time
        for line in self._early_log:
            self.sink.log(self.t, *line)
        self._early_log = []

    def run_metadata(self, execution: Execution) -> dict[str, str]:
        scenario = execution.scenario
        resolved = scenario.as_dict()
        for name, values in execution.parameter_values.items():
            resolved["instances"][name]["parameters"] = {k: _fmt(v) for k, v in values.items()}
        fmus = {name: {"path": str(inst.archive.path), "sha256": inst.archive.sha256,
                       "guid": inst.archive.guid,
                       "model_identifier": inst.archive.model_identifier,
                       "generation_tool": inst.archive.model_description.generationTool or ""}
                for name, inst in execution.plan.instances.items()}
        meta = {
            "scenario": json.dumps(resolved), "start_time": repr(scenario.start_time),
            "stop_time": repr(scenario.stop_time), "step": repr(scenario.step),
            "steps": str(scenario.steps), "call_order": execution.plan.describe(),
            "fmus": json.dumps(fmus), "versions": json.dumps(tool_versions()),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        for name, info in fmus.items():
            meta[f"{name}.sha256"] = info["sha256"]
            meta[f"{name}.guid"] = info["guid"]
        return meta

    def attachments(self, execution: Execution) -> list[tuple[str, str, bytes]]:
        scenario = execution.scenario
        out = []
        if scenario.text:
            name = scenario.source.name if scenario.source else "scenario.toml"
            out.append((name, "application/toml", scenario.text.encode()))
        for name, inst in execution.plan.instances.items():
            design = inst.archive.resources.get("design.json")
            if design is not None:
                out.append((f"{name}/design.json", "application/json", design))
        return out

    def scene_setup(self, execution: Execution, topics: list[dict]) -> dict | None:
        spec = execution.scenario.scene
        if not spec:
            return None
        plant, ref_inst = spec.get("plant"), spec.get("reference")
        index = {}
        for topic in topics:
            for i, f in enumerate(topic["fields"]):
                index[(topic["instance"], f["name"])] = topic["offset"] + i
        params = execution.parameter_values.get(plant, {})
        try:
            angles = [index[(plant, n)] for n in ("theta11", "theta21", "theta12", "theta22")]
            geometry = {n: float(params[n]) for n in ("l11", "l12", "l21", "l22")}
        except KeyError as exc:
            raise CosimError(f"[scene] plant = {plant!r}: that instance lacks {exc}; the scene "
                             "draws a five-bar (theta11..theta22 outputs, l11..l22 parameters)"
                             ) from None
        geometry["base_distance"] = float(params.get("base_distance", 0.0))
        ref = None
        if ref_inst:
            rp = execution.parameter_values.get(ref_inst, {})
            if all(n in rp for n in ("center_x", "center_y", "radius")):
                geometry.update({n: float(rp[n]) for n in ("center_x", "center_y", "radius")})
            if (ref_inst, "x_ref") in index and (ref_inst, "y_ref") in index:
                ref = [index[(ref_inst, "x_ref")], index[(ref_inst, "y_ref")]]
        rate = float(spec.get("rate", 25.0))
        every = max(1, round(1.0 / (rate * execution.scenario.step)))
        trace_seconds = float(spec.get("trace_seconds", 6.5))
        return {"geometry": geometry, "angles": angles, "ref": ref, "every": every,
                "trace_points": max(2, round(trace_seconds * rate))}

    # ------------------------------------------------------------------ hot path
    def step_complete(self, k: int, t: float) -> None:
        if self.pending == 0:
            self.k0 = k
        ctypes.memmove(self.batch_address + self.pending * self.row_bytes, self.source,
                       self.row_bytes)
        self.pending += 1
        self.t = t
        if self.pending == self.batch_steps:
            self._flush_rows()

    def _flush_rows(self) -> None:
        if self.pending and self.sink is not None:
            view = memoryview(self.batch).cast("B")[:self.pending * self.width * 8].cast("d")
            self.sink.rows(self.k0, self.pending, view)
        self.pending = 0

    def fmu_log(self, instance: str, status: int, message: str) -> None:
        if self.sink is None or not hasattr(self, "width"):
            self._early_log.append((instance, status, message))  # written once set up
            return
        self._flush_rows()
        self.sink.log(self.t, instance, status, message)

    def simulation_finished(self, execution: Execution, error: BaseException | None) -> None:
        if self.sink is None:
            return
        if not hasattr(self, "width"):  # failed before the log was set up
            if isinstance(self.sink, ProcessSink):
                self.sink.proc.stdin.close()
                self.sink.proc.wait()
            self.sink = None
            return
        self._flush_rows()
        summary = dict(self.summary_source() if self.summary_source else {})
        summary["status"] = ("ok" if error is None else
                             "interrupted" if isinstance(error, Interrupted) else "failed")
        summary["t_end"] = repr(execution.t)
        summary["steps_done"] = str(execution.k)
        if error is not None:
            summary["error"] = str(error)
        sink, self.sink = self.sink, None
        sink.finish(summary)
        self.written = self.path
