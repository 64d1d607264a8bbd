"""Random FMI call sequences against one FMU, in this process (run as a child by the tests).

    python tests/fmu_call_sequences.py FMU FIRST_SEED COUNT

A host that makes every mistake a careless or hostile host makes: set/get of random
variables (NaN, inf, 1e308, long strings, unknown and wrong-type value references), doStep
with zero, negative, NaN and huge steps, calls out of order, reset, the FMU-state functions,
terminate, calls after fmi2Fatal; then fmi2FreeInstance, always. Only what a host may pass
without undefined behaviour in C: valid pointers and array lengths, no freed states.

Each sequence is drawn from `random.Random(seed)` alone, so `calls(model, seed)` rebuilds it
anywhere. The child prints one line per call *before* making it (flushed) and one line per
finished sequence: when the process dies, the parent knows the seed and the calls up to the
crash. A sequence passes when every status is a valid fmi2Status (0..4) and, once a call
returned fmi2Fatal, every later call returns fmi2Fatal too.
"""

from __future__ import annotations

import ctypes
import json
import math
import random
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

CALLS_PER_SEQUENCE = 40
OK, WARNING, DISCARD, ERROR, FATAL = range(5)
UNKNOWN_VRS = (9, 999, 2**31 - 1, 2**31, 2**32 - 1)  # 9 is the controller's String vr case
REALS = (math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, -0.0, 5e-324, 1.0, -1.0, 0.5,
         1e-3, 2.3, 1.1, 0.2, -7.0, 1e9)
STRINGS = ("up", "down", "left", "right", "", "x" * 100_000, "é" * 300, "100%s%n%d",
           None, b"\xff\xfe not utf-8")
STEPS = (1e-3, 1e-2, 0.0, -1e-3, math.nan, math.inf, 1e308, 10.0, 1e-15)
TIMES = (0.0, -1.0, math.nan, 1e308, 0.5)


@dataclass(frozen=True)
class Model:
    """What the sequences draw from: the FMU's value references by type."""

    reals: tuple[int, ...]
    strings: tuple[int, ...]
    guid: str


def read_model(fmu: Path) -> Model:
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    reals = tuple(v.valueReference for v in md.modelVariables if v.type == "Real")
    strings = tuple(v.valueReference for v in md.modelVariables if v.type == "String")
    return Model(reals, strings, md.guid)


def _vrs(rng: random.Random, pool: tuple[int, ...], other: tuple[int, ...]) -> list[int]:
    """1-4 value references, mostly of the right type, sometimes unknown or of another."""
    out = []
    for _ in range(rng.randint(1, 4)):
        r = rng.random()
        if r < 0.75 and pool:
            out.append(rng.choice(pool))
        elif r < 0.9 and other:
            out.append(rng.choice(other))
        else:
            out.append(rng.choice(UNKNOWN_VRS))
    return out


def calls(model: Model, seed: int) -> list[tuple]:
    """The sequence for `seed`: (function, arguments...) tuples, plain JSON-able values."""
    rng = random.Random(seed)
    start = [("fmi2SetupExperiment", 0.0), ("fmi2EnterInitializationMode",),
             ("fmi2ExitInitializationMode",)]
    seq: list[tuple] = []
    t = 0.0
    while len(seq) < CALLS_PER_SEQUENCE:
        r = rng.random()
        if r < 0.12 and start:  # the usual start, so that later calls meet a running instance
            seq.append(start.pop(0))
        elif r < 0.28:
            vrs = _vrs(rng, model.reals, model.strings)
            seq.append(("fmi2SetReal", vrs, [rng.choice(REALS) if rng.random() < 0.6
                                             else rng.gauss(0.0, 2.0) for _ in vrs]))
        elif r < 0.40:
            seq.append(("fmi2GetReal", _vrs(rng, model.reals, model.strings)))
        elif r < 0.46:
            vrs = _vrs(rng, model.strings, model.reals)
            values = [rng.choice(STRINGS) for _ in vrs]
            seq.append(("fmi2SetString", vrs,
                        [v.hex() if isinstance(v, bytes) else v for v in values],
                        [isinstance(v, bytes) for v in values]))
        elif r < 0.50:
            seq.append(("fmi2GetString", _vrs(rng, model.strings, model.reals)))
        elif r < 0.54:
            kind = rng.choice(("Integer", "Boolean"))
            vrs = _vrs(rng, (), model.reals + model.strings)
            if rng.random() < 0.5:
                seq.append((f"fmi2Set{kind}", vrs, [rng.randint(-3, 3) for _ in vrs]))
            else:
                seq.append((f"fmi2Get{kind}", vrs))
        elif r < 0.72:
            h = rng.choice(STEPS)
            at = t if rng.random() < 0.8 else rng.choice(TIMES)
            seq.append(("fmi2DoStep", at, h))
            if at == t and math.isfinite(h) and 0 < h < 1.0:
                t = at + h
        elif r < 0.78:
            seq.append((rng.choice(("fmi2SetupExperiment", "fmi2EnterInitializationMode",
                                    "fmi2ExitInitializationMode")),)
                       + ((rng.choice(TIMES),) if rng.random() < 0.3 else ()))
            if seq[-1][0] == "fmi2SetupExperiment" and len(seq[-1]) == 1:
                seq[-1] = ("fmi2SetupExperiment", 0.0)
        elif r < 0.82:
            seq.append(("fmi2Reset",))
            t = 0.0
        elif r < 0.85:
            seq.append(("fmi2Terminate",))
        elif r < 0.95:
            seq.append((rng.choice(("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
                                    "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate")),
                        rng.randrange(1 << 16)))
        else:
            seq.append((rng.choice(("fmi2SetDebugLogging", "fmi2GetBooleanStatus",
                                    "fmi2GetRealStatus", "fmi2CancelStep")),))
    return seq


# ------------------------------------------------------------------ the host (child side)
class Host:
    """One loaded FMU library and the raw calls of one instance at a time."""

    def __init__(self, fmu: Path) -> None:
        from fmpy import calloc, extract, free, read_model_description
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        md = read_model_description(str(fmu))
        self.model = read_model(fmu)
        self.unzip = extract(str(fmu), unzipdir=tempfile.mkdtemp(prefix="fmu_seq_"))
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName="seq")
        self.dll = self.fmu.dll
        # a logger that never reads the C varargs: the message is kept as the FMU passed it
        self.messages: list[tuple[int, bytes]] = []
        self._logger = fmi2CallbackLoggerTYPE(
            lambda env, name, status, category, message: self.messages.append(
                (status, message or b"")))
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = self._logger
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.resources = (Path(self.unzip) / "resources").as_uri().encode()

    def instantiate(self) -> int | None:
        from fmpy.fmi2 import fmi2CoSimulation

        self.dll.fmi2Instantiate.restype = ctypes.c_void_p
        c = self.dll.fmi2Instantiate(b"seq", fmi2CoSimulation, self.model.guid.encode(),
                                     self.resources, ctypes.byref(self.callbacks), 0, 1)
        return c

    def run(self, seq: list[tuple], out) -> list[int]:
        """Make the calls on a fresh instance, printing each first; free it at the end."""
        c = ctypes.c_void_p(self.instantiate())
        if not c.value:
            raise RuntimeError("fmi2Instantiate returned NULL")
        statuses: list[int] = []
        states: list[ctypes.c_void_p] = []  # live FMU states, so that none is used after free
        blobs: list[bytes] = []
        for i, call in enumerate(seq):
            out.write(json.dumps({"call": i, "args": call}) + "\n")
            out.flush()
            statuses.append(self._call(c, call, states, blobs))
            out.write(json.dumps({"status": statuses[-1]}) + "\n")
        out.write(json.dumps({"call": "fmi2FreeInstance"}) + "\n")
        out.flush()
        self.dll.fmi2FreeInstance(c)
        return statuses

    def _call(self, c, call: tuple, states: list, blobs: list) -> int:
        name, *args = call
        f = getattr(self.dll, name)
        if name in ("fmi2SetReal", "fmi2GetReal", "fmi2SetString", "fmi2GetString",
                    "fmi2SetInteger", "fmi2GetInteger", "fmi2SetBoolean", "fmi2GetBoolean"):
            vrs = (ctypes.c_uint * len(args[0]))(*args[0])
            n = len(args[0])
            if name == "fmi2SetReal":
                buf = (ctypes.c_double * n)(*args[1])
            elif name == "fmi2SetString":
                buf = (ctypes.c_char_p * n)(*[
                    None if v is None else bytes.fromhex(v) if raw else v.encode()
                    for v, raw in zip(args[1], args[2], strict=True)])
            elif name in ("fmi2SetInteger", "fmi2SetBoolean"):
                buf = (ctypes.c_int * n)(*args[1])
            elif name == "fmi2GetReal":
                buf = (ctypes.c_double * n)()
            elif name == "fmi2GetString":
                buf = (ctypes.c_char_p * n)()
            else:
                buf = (ctypes.c_int * n)()
            return f(c, vrs, n, buf)
        if name == "fmi2DoStep":
            return f(c, ctypes.c_double(args[0]), ctypes.c_double(args[1]), 1)
        if name == "fmi2SetupExperiment":
            return f(c, 0, ctypes.c_double(0.0), ctypes.c_double(args[0] if args else 0.0),
                     0, ctypes.c_double(0.0))
        if name in ("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
                    "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate"):
            return self._state_call(c, name, args[0], states, blobs)
        if name == "fmi2SetDebugLogging":
            return f(c, 1, 0, None)
        if name == "fmi2GetBooleanStatus":
            value = ctypes.c_int()
            return f(c, 2, ctypes.byref(value))  # fmi2Terminated
        if name == "fmi2GetRealStatus":
            value = ctypes.c_double()
            return f(c, 2, ctypes.byref(value))  # fmi2LastSuccessfulTime
        return f(c)

    def _state_call(self, c, name: str, pick: int, states: list, blobs: list) -> int:
        dll = self.dll
        if name == "fmi2GetFMUstate" or not states and name != "fmi2DeSerializeFMUstate":
            state = ctypes.c_void_p()
            status = dll.fmi2GetFMUstate(c, ctypes.byref(state))
            if status <= WARNING and state.value:
                states.append(state)
            return status
        if name == "fmi2DeSerializeFMUstate":
            if blobs and pick % 3:
                blob = blobs[pick % len(blobs)]
            else:  # garbage, or a blob cut short
                blob = random.Random(pick).randbytes(pick % 200) if pick % 2 else b"{\"a\": 1"
            buf = ctypes.create_string_buffer(blob, len(blob))
            state = ctypes.c_void_p()
            status = dll.fmi2DeSerializeFMUstate(c, buf, len(blob), ctypes.byref(state))
            if status <= WARNING and state.value:
                states.append(state)
            return status
        state = states[pick % len(states)]
        if name == "fmi2SetFMUstate":
            return dll.fmi2SetFMUstate(c, state)
        if name == "fmi2FreeFMUstate":
            states.remove(state)
            return dll.fmi2FreeFMUstate(c, ctypes.byref(state))
        size = ctypes.c_size_t()
        status = dll.fmi2SerializedFMUstateSize(c, state, ctypes.byref(size))
        if status > WARNING:
            return status
        if size.value > 1 << 24:
            return ERROR + 10  # an absurd size is a failure of the FMU (reported invalid)
        buf = ctypes.create_string_buffer(size.value)
        status = dll.fmi2SerializeFMUstate(c, state, buf, size.value)
        if status <= WARNING:
            blobs.append(buf.raw)
        return status


def problems(statuses: list[int]) -> list[str]:
    """What is wrong with one sequence's statuses (empty: it passed)."""
    found = []
    fatal_at = None
    for i, s in enumerate(statuses):
        if s not in (OK, WARNING, DISCARD, ERROR, FATAL):
            found.append(f"call {i} returned {s}, not an fmi2Status")
        if fatal_at is not None and s != FATAL:
            found.append(f"call {i} returned {s} after fmi2Fatal at call {fatal_at}")
        if s == FATAL and fatal_at is None:
            fatal_at = i
    return found


def main() -> None:
    fmu, first, count = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    host = Host(fmu)
    out = sys.stdout
    for seed in range(first, first + count):
        out.write(json.dumps({"seed": seed}) + "\n")
        out.flush()
        statuses = host.run(calls(host.model, seed), out)
        out.write(json.dumps({"done": seed, "statuses": statuses,
                              "problems": problems(statuses)}) + "\n")
        out.flush()
    out.write(json.dumps({"finished": count}) + "\n")
    out.flush()
    shutil.rmtree(host.unzip, ignore_errors=True)  # the library stays mapped


if __name__ == "__main__":
    main()
