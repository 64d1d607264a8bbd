"""Small fmpy wrapper for the tests: one FMU instance, variables by name, log captured."""

from __future__ import annotations

import re
import shutil
import tempfile
from ctypes import byref
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy

_LOGS: dict[str, list[tuple[int, str]]] = {}  # FMI instance name -> its log lines


def _route(component, instance, status, category, message) -> None:  # noqa: ARG001
    """fmpy's logger proxy keeps one callback per process: route every line by the name of
    the instance that logged it, so each Instance sees its own messages only."""
    _LOGS.setdefault(instance.decode(), []).append((status, message.decode()))


_LOGGER = fmi2CallbackLoggerTYPE(_route)


EXTRACTION_PREFIX = "fmu_test_"
_INSTANCES: list[Instance] = []  # every Instance made, so that their extractions can go


class Instance:
    def __init__(self, fmu: Path, name: str = "inst", start_time: float = 0.0) -> None:
        self.md = read_model_description(str(fmu))
        self.unzip = extract(str(fmu), unzipdir=tempfile.mkdtemp(prefix=EXTRACTION_PREFIX))
        self.closed = False
        _INSTANCES.append(self)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        name = f"{name}#{len(_LOGS)}"  # unique, so that logs cannot mix between instances
        self.log = _LOGS[name] = []
        self._logger = _LOGGER
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=name)
        from fmpy import calloc, free

        self._callbacks = callbacks = fmi2CallbackFunctions()
        callbacks.logger = self._logger
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(callbacks))  # formats the C varargs of the FMU's messages
        self.fmu.instantiate(callbacks=callbacks, loggingOn=True)
        self.fmu.setupExperiment(startTime=start_time)
        self.time = start_time

    def set(self, **values: float) -> None:
        names = list(values)
        self.fmu.setReal([self.vr[self._fmi(n)] for n in names], [values[n] for n in names])

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[self._fmi(n)] for n in names])

    @staticmethod
    def _fmi(name: str) -> str:
        # Kp_1_2 -> Kp[1,2] for keyword use
        if name[:3] in ("Kp_", "Kv_"):
            return f"{name[:2]}[{name[3]},{name[5]}]"
        return name

    def enter(self) -> None:
        self.fmu.enterInitializationMode()

    def exit(self) -> None:
        self.fmu.exitInitializationMode()

    def initialise(self, **parameters: float) -> None:
        self.enter()
        if parameters:
            self.set(**parameters)
        self.exit()

    def step(self, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
        self.time += h

    def messages(self) -> str:
        return "\n".join(m for _, m in self.log)

    def close(self) -> None:
        """Terminate and free the instance, and remove its extraction (once)."""
        if self.closed:
            return
        self.closed = True
        try:
            self.fmu.terminate()
            self.fmu.freeInstance()
        finally:
            shutil.rmtree(self.unzip, ignore_errors=True)

    def discard(self) -> None:
        """After a test: remove the extraction of an instance the test left open. The
        instance itself is not freed: freeing every instance the tests leave open (some
        after their slave raised) made test_controller.py segfault in a later garbage
        collection (pythonfmu 0.7.0). Its library is mapped, so its files can go."""
        if not self.closed:
            shutil.rmtree(self.unzip, ignore_errors=True)


def discard_instances() -> list[str]:
    """Remove the extractions of every Instance (closed ones removed theirs at close);
    returns the extraction folders that are left on disk (empty unless removing failed)."""
    for inst in _INSTANCES:
        inst.discard()
    return [inst.unzip for inst in _INSTANCES if Path(inst.unzip).exists()]


VALGRIND_ENV = {"PYTHONMALLOC": "malloc"}  # let valgrind see every allocation


def valgrind_prefix(log: Path) -> tuple[str, ...]:
    """The command prefix that runs a host under valgrind, logging to `log`."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind is not installed (not on PATH): this exit check runs the host "
                    "under valgrind; install it with `apt-get install valgrind`")
    return (valgrind, f"--log-file={log}", "--num-callers=12")


def invalid_accesses_in_fmu_binaries(valgrind_log: str) -> list[str]:
    """valgrind error records (invalid read/write/free) with a frame in an FMU binary."""
    records = re.split(r"\n==\d+== \n", valgrind_log)
    return [r for r in records
            if re.search(r"Invalid (read|write|free)", r)
            and re.search(r"binaries/linux64/[\w.]+\.so", r)]


SHIPPED_SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"


def run_shipped_scenario(fmu_dir: Path, stop_time: float, overrides: list[str],
                         recorded: list[str]):
    """The shipped paper scenario (h = 1e-3) through the master with the FMUs in fmu_dir,
    recording `recorded` (instance.variable) at every communication point."""
    from cosim.execution import Execution
    from cosim.observers.memory import MemoryRecorder
    from cosim.scenario import load_scenario, with_overrides
    from cosim.system import build_system, open_archives

    scenario = with_overrides(load_scenario(SHIPPED_SCENARIO, fmu_dir=fmu_dir), overrides,
                              stop_time)
    plan = build_system(scenario, open_archives(scenario), observe_all=True)
    recorder = MemoryRecorder(recorded)
    result = Execution(scenario, plan, [recorder], log_printer=None).run()
    assert result.error is None, result.error
    assert result.steps == scenario.steps
    return recorder
