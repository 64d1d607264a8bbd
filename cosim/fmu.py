"""One FMU: the archive (checked, hashed, described) and a running co-simulation slave.

`FmuArchive` reads an FMU without running anything: it refuses unsafe zip entries, hashes the
file and parses modelDescription.xml. `Slave` extracts the archive into a private temporary
directory, loads it with fmpy's FMU2Slave and exposes the raw `fmi2GetReal`/`fmi2SetReal`/
`fmi2DoStep` functions for the hot loop (fmpy's Pythonic wrappers allocate ctypes arrays on
every call and raise on the status; the master checks the status itself).
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import io
import os
import shutil
import stat
import tempfile
import zipfile
import zlib
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fmu_src import archive

from .errors import FmuArchiveError, SimulationError
from .markers import touch_marker

STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
# what reading a damaged zip entry raises: bad CRC, bad deflate data, truncated data, an
# unknown compression method
DAMAGED_ENTRY = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, ValueError)
OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
LOG_LINES_KEPT = 40


# ---------------------------------------------------------------------------- the run's folder
RUN_DIR_PREFIX = "fivebar-run-"
_run_dir: Path | None = None
_atexit_registered: list[bool] = []


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_run_dirs(root: Path) -> list[Path]:
    """Remove the run folders (`fivebar-run-PID`) in `root` that are this user's and whose
    process is gone: what a run killed by SIGKILL left (its FMUs' extractions, ~1.7 MB)."""
    removed = []
    try:
        entries = list(root.iterdir())
    except OSError:
        return removed
    for entry in entries:
        pid = entry.name[len(RUN_DIR_PREFIX):]
        if not (entry.name.startswith(RUN_DIR_PREFIX) and pid.isdigit()):
            continue
        try:
            mine = entry.lstat().st_uid == os.getuid() and entry.is_dir()
        except OSError:
            continue
        if mine and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def run_dir() -> Path:
    """This process's folder in the temporary directory (`fivebar-run-PID`, mode 0700), under
    which every FMU (and an SSP's FMUs) is extracted. It is removed at exit; a process killed
    by SIGKILL cannot do that, so the next run removes the folders of processes that are
    gone (remove_stale_run_dirs): one leftover at most, never an accumulation."""
    global _run_dir
    if _run_dir is not None and _run_dir.is_dir():
        return _run_dir
    root = Path(tempfile.gettempdir())
    remove_stale_run_dirs(root)
    path = root / f"{RUN_DIR_PREFIX}{os.getpid()}"
    try:
        path.mkdir(mode=0o700)
    except FileExistsError:  # a dead process of our pid left it, or it is not ours at all
        st = path.lstat()
        if not (stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid()):
            path = Path(tempfile.mkdtemp(prefix=f"{RUN_DIR_PREFIX}{os.getpid()}-"))
    if not _atexit_registered:
        atexit.register(_remove_run_dir)
        _atexit_registered.append(True)
    _run_dir = path
    return path


def release_run_dir() -> None:
    """Remove the run folder once nothing is extracted in it (the last instance closed): a
    process that runs again (tests, the demo) leaves no folder between its runs."""
    global _run_dir
    if _run_dir is not None:
        try:
            _run_dir.rmdir()
        except OSError:  # not empty (another instance, an SSP's FMUs): removed later
            return
        _run_dir = None


def _remove_run_dir() -> None:
    if _run_dir is not None:
        shutil.rmtree(_run_dir, ignore_errors=True)


def status_name(status: int) -> str:
    return f"fmi2{STATUS_NAMES[status]}" if 0 <= status < len(STATUS_NAMES) else f"status {status}"


def check_zip_entries(path: Path, zf: zipfile.ZipFile) -> None:
    """Refuse entries that would land outside the extraction directory, or links (the check
    is fmu_src/archive.py's, which the design stage shares; here it is an FmuArchiveError)."""
    try:
        archive.check_zip_entries(path, zf)
    except archive.UnsafeArchiveError as exc:
        raise FmuArchiveError(str(exc)) from None


def check_zip_data(path: Path, zf: zipfile.ZipFile, what: str = "the FMU",
                   fix: str = "rebuild it (`fivebar build`)") -> None:
    """Read every entry to its end, so that its CRC is checked: a damaged binary is refused
    here, in one line, not as a traceback when the FMU is extracted. `what` and `fix` name
    the archive and the command that makes it again (an SSP: `fivebar export-ssp`)."""
    for info in zf.infolist():
        try:
            with zf.open(info) as f:
                while f.read(1 << 20):
                    pass
        except DAMAGED_ENTRY as exc:
            raise FmuArchiveError(
                f"{path}: {what} is damaged: entry {info.filename!r} cannot be read ({exc}); "
                f"{fix} or copy it again") from None


@dataclass
class FmuArchive:
    """An FMU file, checked and described, not yet extracted or loaded."""

    path: Path
    sha256: str
    model_description: Any  # fmpy.model_description.ModelDescription
    variables: dict[str, Any] = field(repr=False)
    resources: dict[str, bytes] = field(default_factory=dict, repr=False)

    @property
    def guid(self) -> str:
        return self.model_description.guid

    @property
    def model_identifier(self) -> str:
        return self.model_description.coSimulation.modelIdentifier

    @classmethod
    def open(cls, path: Path, wanted_resources: tuple[str, ...] = ("design.json",)) -> FmuArchive:
        from fmpy import read_model_description

        path = Path(path)
        if path.is_dir():
            raise FmuArchiveError(f"FMU {path} is a directory; the master reads FMU archives: "
                                  "give the .fmu file (`fivebar build --out DIR` makes them)")
        if not path.is_file():
            raise FmuArchiveError(
                f"FMU {path} does not exist; build it with `fivebar build --out DIR` and give "
                "--fmu-dir DIR (relative FMU paths are taken from there, else from the "
                "scenario file's folder), or fix the path in the scenario"
            )
        try:
            st = path.stat()
            key = (str(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns,
                   wanted_resources)
        except OSError:
            key = None
        if key in _OPENED:  # a study's runs open the same files again and again
            return _OPENED[key]
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise FmuArchiveError(f"{path}: cannot read the FMU: {exc.strerror}") from None
        sha256 = hashlib.sha256(data).hexdigest()
        marker = validated_marker(sha256)
        known_good = marker is not None and marker.is_file()
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as zf:
                check_zip_entries(path, zf)
                names = set(zf.namelist())
                if "modelDescription.xml" not in names:
                    raise FmuArchiveError(f"{path} is not an FMU: it has no modelDescription.xml")
                if not known_good:  # the same bytes passed already
                    check_zip_data(path, zf)
                resources = {
                    r: zf.read(f"resources/{r}") for r in wanted_resources
                    if f"resources/{r}" in names
                }
        except zipfile.BadZipFile as exc:
            raise FmuArchiveError(f"{path} is not an FMU, or is damaged: not a zip archive "
                                  f"({exc}); rebuild it (`fivebar build`) or copy it again"
                                  ) from None
        try:
            md = read_model_description(io.BytesIO(data), validate=not known_good)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception on bad XML
            raise FmuArchiveError(f"{path}: invalid modelDescription.xml: {exc}") from None
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise FmuArchiveError(
                f"{path}: the master runs FMI 2.0 co-simulation FMUs; this one is FMI "
                f"{md.fmiVersion}{'' if md.coSimulation else ' without co-simulation'}"
            )
        if not known_good and marker is not None:
            touch_marker(marker, VALIDATED_KEPT)
        archive = cls(path=path, sha256=sha256, model_description=md,
                      variables={v.name: v for v in md.modelVariables}, resources=resources)
        if key is not None:
            while len(_OPENED) >= OPENED_KEPT:
                _OPENED.pop(next(iter(_OPENED)))
            _OPENED[key] = archive
        return archive


# FMU contents that passed the checks above (every entry's CRC, fmpy's XSD and model
# validation), one empty file per content hash and fmpy version in the per-user cache: fmpy
# loads and compiles the XSD schema in every process (10-40 ms of a run's start), so the same
# bytes are validated once per user, not once per run. The key is the content's SHA-256
# (computed anyway for the archive), so a changed file is validated again; a cache that
# cannot be written only costs the validation.
VALIDATED_DIR = "validated-fmus"
VALIDATED_KEPT = 256


def validated_marker(sha256: str, fmpy_version: str | None = None) -> Path | None:
    """The marker of these bytes' validation by this fmpy version (imported for its version
    unless given: the lean start reads it without importing fmpy), None without a cache."""
    from .cache import cache_root

    if fmpy_version is None:
        from fmpy import __version__ as fmpy_version
    try:
        return cache_root() / VALIDATED_DIR / f"{sha256}-fmpy{fmpy_version}"
    except (OSError, RuntimeError):  # no home directory to put a cache in
        return None


# archives checked and described in this process, by file identity (path, device, inode,
# size, modification time): the same unchanged file is read, CRC-checked and validated once
# (8-40 ms), which a study's child process would otherwise pay on every run. Extraction
# checks the entries again (Slave.load), so a file changed in between is still caught.
OPENED_KEPT = 32
_OPENED: dict[tuple, FmuArchive] = {}


class Slave:
    """A loaded, instantiated FMU with its raw FMI functions and its own log."""

    def __init__(self, name: str, archive: FmuArchive, on_log=None) -> None:
        self.name = name
        self.archive = archive
        self.log_records: deque[tuple[int, str]] = deque(maxlen=LOG_LINES_KEPT)
        self.phase = ""  # e.g. "in initialisation mode", for the failure message
        self._on_log = on_log
        self._dir: Path | None = None
        self._fmu = None
        self.component = None
        self.initialised = False
        self.failed = False
        self.fatal = False  # after fmi2Fatal no function may be called, not even FreeInstance

    # ------------------------------------------------------------------ loading
    def load(self) -> None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )
        from fmpy.logging import addLoggerProxy

        _LIVE[self.name] = self
        self._dir = Path(tempfile.mkdtemp(prefix=f"fivebar_{self.name}_", dir=run_dir()))
        try:
            with zipfile.ZipFile(self.archive.path) as zf:
                check_zip_entries(self.archive.path, zf)  # the file may have changed since
                check_zip_data(self.archive.path, zf)
                zf.extractall(self._dir)
        except (OSError, zipfile.BadZipFile) as exc:
            raise FmuArchiveError(f"{self.archive.path}: cannot extract the FMU: {exc}; it "
                                  "changed after it was checked") from None
        md = self.archive.model_description
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(self._logger)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(callbacks))
        self._callbacks = callbacks  # kept alive as long as the instance
        try:
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(self._dir),
                            modelIdentifier=self.archive.model_identifier,
                            instanceName=self.name)
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exception
            raise SimulationError(f"{self.name}: cannot load {self.archive.path}: {exc}",
                                  instance=self.name) from None
        self._fmu = fmu
        try:
            fmu.instantiate(callbacks=callbacks, loggingOn=True)
        except Exception:  # noqa: BLE001
            raise SimulationError(
                f"{self.name}: fmi2Instantiate failed for {self.archive.path}",
                instance=self.name, function="fmi2Instantiate",
                log_lines=self.log_lines, cause=self.cause_lines()) from None
        self.component = fmu.component
        functions = fmu._functions  # the C functions, bound once by fmpy at load
        self.fmi2GetReal = functions["fmi2GetReal"]
        self.fmi2SetReal = functions["fmi2SetReal"]
        self.fmi2DoStep = functions["fmi2DoStep"]
        self._functions = functions

    def _logger(self, env, instance_name, status, category, message) -> None:
        # fmpy's native logger proxy (which formats the variadic arguments) keeps a single
        # callback for the process, so route each line by the instance name it carries
        name = instance_name.decode("utf-8", "replace") if instance_name else self.name
        (_LIVE.get(name) or self)._record(status, message)

    def _record(self, status: int, message: bytes | None) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        self.log_records.append((status, text))
        if self._on_log is not None:
            self._on_log(self.name, status, text)

    @property
    def log_lines(self) -> tuple[str, ...]:
        """The FMU's recent log lines, each with its status."""
        return tuple(f"[{STATUS_NAMES[s] if 0 <= s < 6 else s}] {text}"
                     for s, text in self.log_records)

    def cause_lines(self) -> tuple[str, ...]:
        """What the FMU said went wrong: its Error (or Discard) lines; failing those, its
        Fatal lines (pythonfmu adds a generic Fatal line to every Python exception)."""
        for wanted in ((ERROR, DISCARD), (FATAL,)):
            lines = [text for status, text in self.log_records if status in wanted]
            if lines:
                prefix = f"{self.name}: "
                return tuple(prefix + (t[len(prefix):] if t.startswith(prefix) else t)
                             for t in lines)
        return ()

    # ------------------------------------------------------------------ calls
    def check(self, status: int, function: str, time: float | None) -> None:
        """Raise SimulationError for Discard, Error, Fatal (and Pending); Warning is logged."""
        if status == OK:
            return
        if status == WARNING:
            if self._on_log is not None:
                at = f" at t = {time:.9g} s" if time is not None else ""
                self._on_log(self.name, WARNING, f"(master) {function} returned fmi2Warning{at}")
            return
        self.failed = True
        self.fatal = self.fatal or status == FATAL
        at = f" at t = {time:.9g} s" if time is not None else ""
        phase = f" {self.phase}" if self.phase else ""
        cause = self.cause_lines()
        more = ("--verbose shows every line the FMUs logged" if cause else
                "the FMU logged no explanation; --verbose shows its log")
        raise SimulationError(
            f"{self.name}: {function} returned {status_name(status)}{at}{phase}; the run stops "
            f"here; {more}",
            instance=self.name, time=time, function=function, status=status,
            log_lines=self.log_lines, cause=cause)

    def call(self, function: str, *args, time: float | None = None) -> int:
        status = self._functions[function](self.component, *args)
        self.check(status, function, time)
        return status

    def set_value(self, variable: Any, value: Any) -> None:
        """Set one parameter (or input start value) of any type before initialisation."""
        vr = (ctypes.c_uint * 1)(variable.valueReference)
        kind = variable.type
        if kind == "Real":
            buf, fn = (ctypes.c_double * 1)(float(value)), "fmi2SetReal"
        elif kind in ("Integer", "Enumeration"):
            buf, fn = (ctypes.c_int * 1)(int(value)), "fmi2SetInteger"
        elif kind == "Boolean":
            buf, fn = (ctypes.c_int * 1)(1 if value else 0), "fmi2SetBoolean"
        elif kind == "String":
            buf, fn = (ctypes.c_char_p * 1)(str(value).encode("utf-8")), "fmi2SetString"
        else:
            raise SimulationError(f"{self.name}.{variable.name}: cannot set a {kind} variable",
                                  instance=self.name)
        status = self._functions[fn](self.component, vr, 1, buf)
        if status > WARNING:
            self.check(status, f"{fn}({variable.name} = {value!r})", None)

    def get_values(self, variables: list[Any]) -> dict[str, Any]:
        """Read variables of any type (not for the hot loop)."""
        out: dict[str, Any] = {}
        for v in variables:
            vr = (ctypes.c_uint * 1)(v.valueReference)
            if v.type == "Real":
                buf, fn = (ctypes.c_double * 1)(), "fmi2GetReal"
            elif v.type in ("Integer", "Enumeration", "Boolean"):
                buf, fn = (ctypes.c_int * 1)(), (
                    "fmi2GetBoolean" if v.type == "Boolean" else "fmi2GetInteger")
            elif v.type == "String":
                buf, fn = (ctypes.c_char_p * 1)(), "fmi2GetString"
            else:
                continue
            self.call(fn, vr, 1, buf)
            value = buf[0]
            if v.type == "String":
                value = value.decode("utf-8") if value is not None else ""
            elif v.type == "Boolean":
                value = bool(value)
            out[v.name] = value
        return out

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Terminate (unless a call failed) and free (unless one returned fmi2Fatal) the
        instance and remove its extracted files; never unload a library (the log callbacks
        must outlive it; pythonfmu's library could not be unloaded anyway: glibc marks it
        NODELETE because it defines STB_GNU_UNIQUE symbols).

        pythonfmu 0.7.0 re-executes the slave's source at every fmi2Instantiate in the
        namespace of its first import; the slaves tolerate that namespace naming a removed
        extraction (fmi_glue.own_module), so an FMU can be instantiated again after this.
        """
        fmu, self._fmu = self._fmu, None
        try:
            if fmu is not None and self.component is not None and not self.fatal:
                if self.initialised and not self.failed:
                    status = self._functions["fmi2Terminate"](self.component)
                    self.fatal = status == FATAL
                if not self.fatal:
                    self._functions["fmi2FreeInstance"](self.component)
        finally:
            self.component = None
            if fmu is not None:
                _KEPT_ALIVE.append((fmu, self._callbacks))
            if self._dir is not None:
                shutil.rmtree(self._dir, ignore_errors=True)
                self._dir = None
                release_run_dir()


# the slave currently loaded under each instance name (log routing)
_LIVE: dict[str, Slave] = {}

# loaded libraries and their callbacks, which outlive their Slave (see Slave.close)
_KEPT_ALIVE: list[tuple[Any, Any]] = []
