"""The MCAP observer: copies each communication point's values and hands them to a recorder.

In the hot loop it only copies the algorithm's value buffer (every instance side by side) into
a batch, one copy per step; every `batch_steps` steps the batch goes to the recorder. By
default the recorder runs in a writer process (`python -m cosim.observers.writer_process`),
fed through a pipe, so that encoding and MCAP writing (and the live view's server, if any)
run on the other core; `background=False` runs it inline. The writer process boots while
the master loads (`fivebar run` starts it before it loads the scenario) and answers the
set-up frame with READY; the master waits for that before the first step (see
writer_process.py).

The writer process sits in its own process group: Ctrl-C in a terminal reaches the master
only, which stops between steps and tells the writer to finish. If the master dies (even by
SIGKILL), the writer reads the end of the pipe and still finishes the file.
"""

from __future__ import annotations

import ctypes
import json
import os
import pickle
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import CosimError, Interrupted, ScenarioError
from . import Observer
from .recorder import McapRecorder, partial_path
from .writer_process import FRAME, READY, REPLACED, ROWS

if TYPE_CHECKING:
    from ..execution import Execution
    from ..system import SystemPlan

# 128 KiB of pipe (Linux default 64 KiB): rides out the writer's short pauses (a chunk being
# compressed, the other core busy for a moment) without stalling the master, and still holds
# under half a second of the paper's rows, which bounds what a killed writer can lose
PIPE_BYTES = 128 * 1024
CHUNK_SECONDS = 0.25  # simulated time per MCAP chunk: what a killed writer can lose at most
# simulated time per batch of rows sent to the writer: 0.25 s (the chunk's time) costs the
# writer 10 % less CPU than 0.1 s (fewer frames and recorder calls) and keeps what a killed
# writer loses (the open chunk, the pipe and this batch) under a second
BATCH_SECONDS = 0.25
READY_SECONDS = 120.0  # a writer that is not ready by then (it boots in 0.1-0.3 s) is hung
LIVE_BATCH_SECONDS = 0.04  # with a live view: 25 batches per simulated second reach the viewer
DISTRIBUTIONS = ("fivebar-cosim", "fmpy", "pythonfmu", "mcap", "foxglove-sdk", "protobuf",
                 "numpy", "scipy", "cvxpy")


def tool_versions() -> dict[str, str]:
    from ..cache import installed_versions

    versions = {"python": platform.python_version(), "platform": platform.platform()}
    for dist, version in installed_versions(DISTRIBUTIONS).items():
        versions[dist] = version or "not installed"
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
    unknown = sorted(set(spec) - {"plant", "reference", "rate", "trace_seconds", "robot"})
    if unknown:
        raise ScenarioError(f"unknown key(s) in [scene]: {', '.join(unknown)}; expected plant, "
                            "reference, rate, trace_seconds, robot")
    plant = spec.get("plant")
    if plant not in plan.instances:
        raise ScenarioError(f"[scene] plant = {plant!r} is not an instance of the scenario "
                            f"({', '.join(plan.instances)})")
    inst = plan.instances[plant]
    if "robot" in spec:  # any robot: the plant outputs every joint coordinate by its name
        model = scene_robot(spec)
        missing = [n for n in model.joint_names if n not in inst.outputs]
        what = f"the joints of {spec['robot']}"
    else:
        missing = [n for n in SCENE_ANGLES if n not in inst.outputs] + [
            n for n in SCENE_LENGTHS if n not in inst.archive.variables]
        what = "a five-bar"
    if missing:
        raise ScenarioError(f"[scene] plant = {plant!r}: {inst.archive.path.name} lacks "
                            f"{', '.join(missing)}; the scene draws {what}")
    ref = spec.get("reference")
    if ref is not None and ref not in plan.instances:
        raise ScenarioError(f"[scene] reference = {ref!r} is not an instance of the scenario")
    for key in ("rate", "trace_seconds"):
        value = spec.get(key, 1.0)
        if isinstance(value, bool) or not isinstance(value, int | float) or value <= 0:
            raise ScenarioError(f"[scene] {key} = {value!r} must be a positive number")


def scene_robot(spec: dict, parameters: dict | None = None):
    """The [scene] robot's model (its file read again: a bad or missing file is a scenario
    error), with the plant's values of the model's parameters (a study's link lengths)."""
    from fmu_src.robot import RobotError, load_model, with_parameters
    from fmu_src.robot import parameters as model_parameters

    try:
        model = load_model(Path(spec["robot"]))
        if parameters:
            known = model_parameters(model)
            model = with_parameters(model, {k: float(v) for k, v in parameters.items()
                                            if k in known and isinstance(v, int | float)})
    except (RobotError, ValueError) as exc:
        raise ScenarioError(f"[scene] robot: {exc}") from None
    return model


class InlineSink:
    """Runs the recorder in this process."""

    def start(self, setup: dict[str, Any]) -> None:
        self.recorder = McapRecorder(setup)

    def rows(self, k0: int, count: int, data: memoryview) -> None:
        self.recorder.rows(k0, count, data)

    def log(self, t: float, instance: str, status: int, message: str) -> None:
        self.recorder.log(t, instance, status, message)

    def finish(self, summary: dict[str, str]) -> bool:
        return self.recorder.finish(summary)


def writer_env() -> dict[str, str]:
    """The writer process's environment. It starts with -S (no site: 15 ms less start-up)
    on exactly this process's module path, this package first; and with one BLAS thread,
    since it does no linear algebra (numpy's OpenBLAS otherwise starts a thread per core at
    import, 0.1 s of CPU taken from the master)."""
    package_root = str(Path(__file__).resolve().parents[2])
    path = [package_root] + [p for p in sys.path if p and p != package_root]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(path), "OPENBLAS_NUM_THREADS": "1",
            "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class ProcessSink:
    """Runs the recorder in a writer process fed through a pipe.

    Create it as early as possible (`fivebar run` does so before it loads the scenario): the
    process boots while the master loads. `start` sends the set-up and waits for the
    writer's READY (see writer_process.py); `ready_wait` is how long that wait was."""

    def __init__(self, command: list[str] | None = None) -> None:
        """command: the writer's command line (default: this interpreter running
        cosim.observers.writer_process)."""
        self.proc = subprocess.Popen(
            command or [sys.executable, "-S", "-m", "cosim.observers.writer_process"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, process_group=0, env=writer_env())
        self.fd = self.proc.stdin.fileno()
        self.ready_wait = 0.0
        try:
            import fcntl

            fcntl.fcntl(self.fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        except (ImportError, AttributeError, OSError):
            pass  # not Linux: the default pipe works, with less slack

    def _send(self, kind: bytes, payload: bytes) -> None:
        self._send_raw(FRAME.pack(kind, len(payload)) + payload)

    def _send_raw(self, frame: bytes | memoryview) -> None:
        data = memoryview(frame)
        try:
            while data:
                written = os.write(self.fd, data)
                data = data[written:]
        except BrokenPipeError:
            self._stopped()

    def _stopped(self) -> None:
        code = self.proc.wait()
        raise CosimError(f"the MCAP writer process stopped (exit code {code}); its "
                         "message is above") from None

    def start(self, setup: dict[str, Any]) -> None:
        self._send(b"S", pickle.dumps(setup))
        waited = time.perf_counter()
        answer = self._answer(READY_SECONDS)
        self.ready_wait = time.perf_counter() - waited
        if answer is None:  # hung: a run that never starts must not wait forever
            self.proc.kill()
            self.close()
            raise CosimError(f"the MCAP writer process was not ready {READY_SECONDS:g} s after "
                             "it got the log's set-up; it was stopped. Run again, or log in "
                             "this process with --inline-log")
        if answer != READY:  # it failed to set up (and said why on stderr), or died
            self.close()
            raise CosimError(f"the MCAP writer process could not set up the log (exit code "
                             f"{self.proc.returncode}); its message is above")

    def _answer(self, timeout: float) -> bytes | None:
        """The writer's one-byte answer (b"" if it exited), or None after `timeout` s."""
        fd = self.proc.stdout.fileno()
        try:
            import select

            ready, _, _ = select.select([fd], [], [], timeout)
        except (ImportError, OSError, ValueError):  # no select on pipes here: just wait
            ready = [fd]
        return os.read(fd, 1) if ready else None

    def rows(self, k0: int, count: int, data: memoryview) -> None:
        """One R frame, written from the batch itself (no copy of the values)."""
        raw = data.cast("B")
        head = FRAME.pack(b"R", ROWS.size + raw.nbytes) + ROWS.pack(k0, count)
        try:
            written = os.writev(self.fd, (head, raw))
        except BrokenPipeError:
            self._stopped()
        if written < len(head):  # a partial write (a signal): the rest
            self._send_raw(head[written:] + bytes(raw))
        elif written < len(head) + raw.nbytes:
            self._send_raw(raw[written - len(head):])

    def log(self, t: float, instance: str, status: int, message: str) -> None:
        self._send(b"L", pickle.dumps((t, instance, status, message)))

    def finish(self, summary: dict[str, str]) -> bool:
        """Send the summary; the writer finishes and renames the file. Returns whether that
        replaced a file of the final name."""
        answer = b""
        try:
            self._send(b"F", pickle.dumps(summary))
            answer = os.read(self.proc.stdout.fileno(), 1)  # b"" if it exited without one
        finally:
            code = self.close()
        if code != 0:
            raise CosimError(f"the MCAP writer process failed (exit code {code}); its message "
                             "is above")
        return answer == REPLACED

    def close(self) -> int:
        """End the pipe and wait for the process: a writer that got no set-up frame exits
        writing nothing; one that did finishes its file. Returns its exit code."""
        if not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        code = self.proc.wait()
        self.proc.stdout.close()
        return code


class McapLogger(Observer):
    """Logs every instance's outputs and inputs at every communication point."""

    def __init__(self, path: Path, background: bool = True,
                 chunk_seconds: float = CHUNK_SECONDS, batch_seconds: float = BATCH_SECONDS,
                 compression: str = "lz4",
                 summary_source=None, encoding: str = "protobuf",
                 live: dict[str, Any] | None = None, sink: ProcessSink | None = None) -> None:
        """encoding: "protobuf" (default) or "json"; live: None, or {"host", "port"} to serve
        the run over the Foxglove WebSocket protocol while it is written; sink: a writer
        process started earlier (background=True), which this logger then owns."""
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
        if sink is not None and not background:
            raise ValueError("a writer process was given to an inline logger")
        if background:  # start early: the interpreter boots while the FMUs load
            self.sink = sink or ProcessSink()
        self._early_log: list[tuple[str, int, str]] = []  # lines logged before set-up
        self.written: Path | None = None  # the finished file, once renamed to `path`
        self.started = False  # the file was opened (the run got past set-up)
        self.file_id: tuple[int, int] | None = None  # (device, inode) of the file written
        self.replaced = False  # renaming it to `path` replaced a file there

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
        # the algorithm's buffer holds exactly this point's logged values, instances in order
        self.algorithm_buffer = (ctypes.c_double * offset).from_buffer(alg.buffer)
        self.row_bytes = offset * 8
        self.batch_steps = max(1, min(1000, round(self.batch_seconds / scenario.step)))
        self.batch = (ctypes.c_double * max(1, self.width * self.batch_steps))()
        self.start_time, self.step = scenario.start_time, scenario.step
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
        try:
            self.sink.start(setup)
        except BaseException:
            self.sink = None  # nothing to finish: the log was never set up
            raise
        self.started = True
        try:  # the file this run writes, whatever name it ends under (see runner.describe_log)
            st = os.stat(setup["path"])
            self.file_id = (st.st_dev, st.st_ino)
        except OSError:
            pass
        self.steps_complete, self._flush_rows, self._last_k = self._hot_path()
        for line in self._early_log:
            self.sink.log(scenario.start_time, *line)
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
        if "robot" in spec:
            return self.robot_scene_setup(execution, spec, index, params)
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
            # the circle is drawn only when it is the reference (not for waypoints etc.)
            if rp.get("reference_kind", "circle") == "circle" and all(
                    n in rp for n in ("center_x", "center_y", "radius")):
                geometry.update({n: float(rp[n]) for n in ("center_x", "center_y", "radius")})
            if (ref_inst, "x_ref") in index and (ref_inst, "y_ref") in index:
                ref = [index[(ref_inst, "x_ref")], index[(ref_inst, "y_ref")]]
        rate = float(spec.get("rate", 25.0))
        every = max(1, round(1.0 / (rate * execution.scenario.step)))
        trace_seconds = float(spec.get("trace_seconds", 6.5))
        return {"geometry": geometry, "angles": angles, "ref": ref, "every": every,
                "trace_points": max(2, round(trace_seconds * rate))}

    def robot_scene_setup(self, execution: Execution, spec: dict, index: dict,
                          params: dict) -> dict:
        """The scene of any robot (cosim/scene.py RobotScene): the model, where each joint
        coordinate is in a row, the reference circle and point when the reference instance
        has them."""
        plant, ref_inst = spec.get("plant"), spec.get("reference")
        model = scene_robot(spec, params)
        joints = [index[(plant, n)] for n in model.joint_names]
        circle = ref = None
        if ref_inst:
            rp = execution.parameter_values.get(ref_inst, {})
            if all(n in rp for n in ("center_x", "center_y", "radius")):
                circle = tuple(float(rp[n]) for n in ("center_x", "center_y", "radius"))
            if (ref_inst, "x_ref") in index and (ref_inst, "y_ref") in index:
                ref = [index[(ref_inst, "x_ref")], index[(ref_inst, "y_ref")]]
        rate = float(spec.get("rate", 25.0))
        return {"robot": model, "joints": joints, "circle": circle, "ref": ref,
                "every": max(1, round(1.0 / (rate * execution.scenario.step))),
                "trace_points": max(2, round(float(spec.get("trace_seconds", 6.5)) * rate))}

    # ------------------------------------------------------------------ hot path
    def steps_complete(self, k0: int, t: Any, rows: Any) -> None:
        """Before set-up nothing is logged; `simulation_initialized` replaces this method by
        the closure of `_hot_path`."""

    def _flush_rows(self) -> None:
        pass

    def _hot_path(self):
        """(steps_complete, flush, last k): the blocks of rows copied into the batch, as a
        closure over local variables, and every `batch_steps` points the batch to the sink
        (the same batches whatever the blocks). Rows are consecutive k (the execution hands
        over k = 0, 1, 2, ... in order), so the row of k in the batch is k - k0.

        A block is copied with one numpy slice assignment per batch it spans; on the
        paper's native run that copy is the logger's whole cost in the master."""
        width, batch_steps = self.width, self.batch_steps
        batch = memoryview(self.batch).cast("B")
        values = np.frombuffer(self.batch, dtype=np.float64)[:width * batch_steps].reshape(
            batch_steps, width)
        sink = self.sink
        k0, next_k = 0, 0

        def steps_complete(first: int, t: Any, rows: Any) -> None:
            nonlocal k0, next_k
            n, i = len(rows), 0
            while i < n:
                row = next_k - k0
                take = min(n - i, batch_steps - row)
                values[row:row + take] = rows[i:i + take, :width]
                i += take
                next_k += take
                if row + take == batch_steps:
                    sink.rows(k0, batch_steps, batch[:batch_steps * width * 8].cast("d"))
                    k0 = next_k

        def flush() -> None:
            nonlocal k0
            if next_k > k0:
                sink.rows(k0, next_k - k0, batch[:(next_k - k0) * width * 8].cast("d"))
                k0 = next_k

        def last_k() -> int:
            return next_k - 1

        return steps_complete, flush, last_k

    def fmu_log(self, instance: str, status: int, message: str) -> None:
        if self.sink is None or not self.started:
            self._early_log.append((instance, status, message))  # written once set up
            return
        self._flush_rows()
        self.sink.log(self.start_time + max(0, self._last_k()) * self.step, instance, status,
                      message)

    def simulation_finished(self, execution: Execution, error: BaseException | None) -> None:
        if self.sink is None:
            return
        if not self.started:  # failed before the log was set up
            if isinstance(self.sink, ProcessSink):
                self.sink.close()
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
        self.replaced = sink.finish(summary)
        self.written = self.path
