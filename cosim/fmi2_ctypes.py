"""FMI 2.0 co-simulation FMUs without fmpy (the lean start, issue 19).

`fivebar run --native --no-log` spends more time importing fmpy (and the numpy it imports)
than running the paper's 20 000 steps. For an FMU whose exact bytes fmpy has already
validated (`cosim.fmu`'s marker in the per-user cache), this module reads what the master
needs of modelDescription.xml with the standard library, into objects with the attributes
of fmpy's (`ModelDescription`, `ModelVariable`, `Unknown`), and `LeanSlave` loads the binary
with ctypes: the same calls, arguments and callbacks as fmpy's FMU2Slave, the FMU's log
lines formatted by the compiled core's `fb_logger` (fmpy's logger proxy: vsnprintf into 2048
bytes). Anything this module cannot do the same way returns None, and the caller takes
today's path.
"""

from __future__ import annotations

import ctypes
import io
import os
import re
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import FmuArchiveError, SimulationError
from .fmu import (
    _LIVE,
    OPENED_KEPT,
    FmuArchive,
    Slave,
    check_zip_entries,
    run_dir,
    validated_marker,
)

# fmpy's default `initial` for FMI 2.0, by variability and causality
INITIAL_DEFAULTS = {
    "constant": {"output": "exact", "local": "exact"},
    "fixed": {"structuralParameter": "exact", "parameter": "exact",
              "calculatedParameter": "calculated", "local": "calculated"},
    "tunable": {"structuralParameter": "exact", "parameter": "exact",
                "calculatedParameter": "calculated", "local": "calculated"},
    "discrete": {"input": "exact", "output": "calculated", "local": "calculated"},
    "continuous": {"input": "exact", "output": "calculated", "local": "calculated",
                   "independent": None},
}
TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")


@dataclass
class SimpleType:
    name: str
    type: str
    unit: str | None = None


@dataclass
class ModelVariable:
    name: str
    valueReference: int  # noqa: N815 - fmpy's attribute names
    type: str
    causality: str = "local"
    variability: str = "continuous"
    initial: str | None = None
    start: str | None = None
    unit: str | None = None
    declaredType: SimpleType | None = None  # noqa: N815
    description: str | None = None


@dataclass
class Unknown:
    variable: ModelVariable
    dependencies: list[ModelVariable] | None = None


@dataclass
class CoSimulation:
    modelIdentifier: str  # noqa: N815


@dataclass
class ModelDescription:
    fmiVersion: str  # noqa: N815
    guid: str
    coSimulation: CoSimulation | None  # noqa: N815
    modelVariables: list[ModelVariable] = field(default_factory=list)  # noqa: N815
    outputs: list[Unknown] = field(default_factory=list)


def read_model_description(xml: bytes) -> ModelDescription | None:
    """What the master reads of an FMI 2.0 model description, as fmpy reads it; None for
    anything else (today's path then reads it with fmpy and says what is wrong)."""
    from xml.etree import ElementTree

    root = ElementTree.fromstring(xml)
    cs = root.find("CoSimulation")
    if root.get("fmiVersion") != "2.0" or cs is None:
        return None
    md = ModelDescription("2.0", root.get("guid"), CoSimulation(cs.get("modelIdentifier")))
    types: dict[str | None, SimpleType | None] = {None: None}
    for t in root.findall("TypeDefinitions/SimpleType"):
        first = t[0]
        types[t.get("name")] = SimpleType(t.get("name"), first.tag, first.get("unit"))
    for v in root.find("ModelVariables"):
        if v.get("name") is None:
            continue
        value = next((c for c in v if c.tag in TYPES), None)
        if value is None or value.get("declaredType") not in types:
            return None
        var = ModelVariable(v.get("name"), int(v.get("valueReference")), value.tag,
                            v.get("causality", "local"), v.get("variability") or "continuous",
                            v.get("initial"), value.get("start"),
                            value.get("unit") if value.tag == "Real" else None,
                            types[value.get("declaredType")], v.get("description"))
        if var.initial is None:
            var.initial = INITIAL_DEFAULTS.get(var.variability, {}).get(var.causality)
        md.modelVariables.append(var)
    for u in root.findall("ModelStructure/Outputs/Unknown"):
        deps = u.get("dependencies")
        md.outputs.append(Unknown(md.modelVariables[int(u.get("index")) - 1], None if deps is None
                                  else [md.modelVariables[int(i) - 1] for i in deps.split()]))
    return md


def fmpy_version() -> str | None:
    """fmpy's version, read from its __init__.py without importing it (the validation
    marker names it)."""
    import importlib.util

    spec = importlib.util.find_spec("fmpy")
    if spec is None or spec.origin is None:
        return None
    try:
        text = Path(spec.origin).read_text()
    except OSError:
        return None
    match = re.search(r"""^__version__\s*=\s*['"]([^'"]+)['"]""", text, re.M)
    return match.group(1) if match else None


def binary_platform() -> str | None:
    """fmpy's platform folder for this machine, where this module knows it."""
    if sys.platform.startswith("linux") and os.uname().machine == "x86_64":
        return "linux64"
    return None


def open_validated(path: Path, wanted_resources: tuple[str, ...] = ("design.json",)
                   ) -> FmuArchive | None:
    """FmuArchive.open for an FMU whose bytes fmpy validated already (the same checks
    passed, so the same archive), without fmpy; None otherwise (today's path: FmuArchive.open
    validates it and says what is wrong). Not kept in cosim.fmu's table of opened archives:
    its model description is this module's, which only this path reads."""
    import hashlib

    path = Path(path)
    version, folder = fmpy_version(), binary_platform()
    if version is None or folder is None:
        return None
    try:
        data = path.read_bytes()
    except OSError:
        return None
    sha256 = hashlib.sha256(data).hexdigest()
    try:
        marker = validated_marker(sha256, version)
        if marker is None or not marker.is_file():
            return None
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            check_zip_entries(path, zf)
            names = set(zf.namelist())
            md = read_model_description(zf.read("modelDescription.xml"))
            if md is None or (f"binaries/{folder}/{md.coSimulation.modelIdentifier}.so"
                              not in names):
                return None
            resources = {r: zf.read(f"resources/{r}") for r in wanted_resources
                         if f"resources/{r}" in names}
    except (OSError, RuntimeError, KeyError, ValueError, zipfile.BadZipFile, FmuArchiveError):
        return None
    archive = FmuArchive(path=path, sha256=sha256, model_description=md,
                         variables={v.name: v for v in md.modelVariables}, resources=resources)
    while len(_CONTENTS) >= OPENED_KEPT:
        _CONTENTS.pop(next(iter(_CONTENTS)))
    _CONTENTS[sha256] = data
    return archive


# the bytes each validated archive was read, hashed and checked from (by SHA-256): the slave
# extracts these very bytes, so no later change of the file can slip in between
_CONTENTS: dict[str, bytes] = {}


# ---------------------------------------------------------------------------- loading
class CallbackFunctions(ctypes.Structure):
    """fmi2CallbackFunctions"""
    _fields_ = [("logger", ctypes.c_void_p), ("allocateMemory", ctypes.c_void_p),
                ("freeMemory", ctypes.c_void_p), ("stepFinished", ctypes.c_void_p),
                ("componentEnvironment", ctypes.c_void_p)]


_C = _P = ctypes.c_void_p
_D, _I, _S = ctypes.c_double, ctypes.c_int, ctypes.c_size_t
# fmi2<Name>: argument types after the component (fmpy's prototypes)
SIGNATURES: dict[str, list[Any]] = {
    "fmi2SetupExperiment": [_I, _D, _D, _I, _D],
    "fmi2EnterInitializationMode": [], "fmi2ExitInitializationMode": [],
    "fmi2Terminate": [], "fmi2Reset": [],
    "fmi2GetReal": [_P, _S, _P], "fmi2GetInteger": [_P, _S, _P],
    "fmi2GetBoolean": [_P, _S, _P], "fmi2GetString": [_P, _S, _P],
    "fmi2SetReal": [_P, _S, _P], "fmi2SetInteger": [_P, _S, _P],
    "fmi2SetBoolean": [_P, _S, _P], "fmi2SetString": [_P, _S, _P],
    "fmi2DoStep": [_D, _D, _I],
}
_sink_ref: list[Any] = []  # the Python end of the core's fb_logger, kept alive


def _route(env, instance_name, status, category, message) -> None:
    # one sink for the process, as fmpy's proxy: each line goes to its instance by name
    name = instance_name.decode("utf-8", "replace") if instance_name else ""
    slave = _LIVE.get(name)
    if slave is not None:
        slave._record(status, message)


def _install_sink(core: ctypes.CDLL) -> None:
    if not _sink_ref:
        sink = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                                ctypes.c_char_p, ctypes.c_char_p)(_route)
        core.fb_set_log_sink(sink)
        _sink_ref.append(sink)


class LeanSlave(Slave):
    """A Slave loaded without fmpy: the same FMI calls, the same error messages."""

    core: ctypes.CDLL  # the compiled core (cosim.core.library()), set by the caller

    def load(self) -> None:
        _LIVE[self.name] = self
        self._dir = Path(tempfile.mkdtemp(prefix=f"fivebar_{self.name}_", dir=run_dir()))
        # What a native FMU runs from: its binary and its resources (the sources and the
        # model description, 80 % of the entries, are not read by it), extracted from the
        # bytes that were validated; reading each entry to its end checks its CRC.
        wanted = (f"binaries/{binary_platform()}/", "resources/")
        try:
            with zipfile.ZipFile(io.BytesIO(_CONTENTS[self.archive.sha256])) as zf:
                check_zip_entries(self.archive.path, zf)
                zf.extractall(self._dir, [n for n in zf.namelist() if n.startswith(wanted)])
        except (OSError, KeyError, zipfile.BadZipFile) as exc:
            raise FmuArchiveError(f"{self.archive.path}: cannot extract the FMU: {exc}; it "
                                  "changed after it was checked") from None
        md = self.archive.model_description
        _install_sink(self.core)
        libc = ctypes.CDLL(None)
        callbacks = CallbackFunctions()
        callbacks.logger = ctypes.cast(self.core.fb_logger, ctypes.c_void_p).value
        callbacks.allocateMemory = ctypes.cast(libc.calloc, ctypes.c_void_p).value
        callbacks.freeMemory = ctypes.cast(libc.free, ctypes.c_void_p).value
        self._callbacks = callbacks  # kept alive as long as the instance
        library = (self._dir / "binaries" / binary_platform()
                   / f"{self.archive.model_identifier}.so")
        work_dir = os.getcwd()  # fmpy loads from the library's folder (its dependencies)
        try:
            os.chdir(library.parent)
            dll = ctypes.CDLL(str(library))
        except OSError as exc:
            raise SimulationError(f"{self.name}: cannot load {self.archive.path}: Failed to "
                                  f"load shared library {library}. {exc}",
                                  instance=self.name) from None
        finally:
            os.chdir(work_dir)
        functions = {}
        for fname, argtypes in SIGNATURES.items():
            f = getattr(dll, fname)
            f.argtypes, f.restype = [_C, *argtypes], ctypes.c_int
            functions[fname] = f
        self._fmu = dll
        instantiate = dll.fmi2Instantiate
        instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                ctypes.POINTER(CallbackFunctions), ctypes.c_int, ctypes.c_int]
        instantiate.restype = ctypes.c_void_p
        free = dll.fmi2FreeInstance
        free.argtypes, free.restype = [_C], None
        functions["fmi2FreeInstance"] = free
        component = instantiate(self.name.encode("utf-8"), 1, md.guid.encode("utf-8"),
                                (self._dir / "resources").as_uri().encode("utf-8"),
                                ctypes.byref(callbacks), 0, 1)
        if component is None:
            raise SimulationError(
                f"{self.name}: fmi2Instantiate failed for {self.archive.path}",
                instance=self.name, function="fmi2Instantiate",
                log_lines=self.log_lines, cause=self.cause_lines())
        self.component = component
        self.fmi2GetReal = functions["fmi2GetReal"]
        self.fmi2SetReal = functions["fmi2SetReal"]
        self.fmi2DoStep = functions["fmi2DoStep"]
        self._functions = functions
