"""The compiled stepping core (stepper.c): built at first use, loaded, or not available.

The core is one small C file, compiled with the C compiler the native FMUs use ($CC, else
cc, gcc or clang) into the per-user cache (cosim.cache.cache_root(), `core-<key>`, the key
hashing the source, the flags and the compiler's path), published by an atomic rename. Where
no compiler works the master runs its Python loop, which gives the same results, and says so
once per process. FIVEBAR_STEPPING=python asks for the Python loop (benchmarks, tests).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import sys
import tempfile
from pathlib import Path

SOURCE = Path(__file__).resolve().parent / "stepper.c"
# the rounding of the Python loop: no fused multiply-adds, no fast math (t = start + k h)
CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared")


class FbCall(ctypes.Structure):
    _fields_ = [("function", ctypes.c_void_p), ("component", ctypes.c_void_p),
                ("vrs", ctypes.c_void_p), ("n", ctypes.c_size_t), ("offset", ctypes.c_long),
                ("is_get", ctypes.c_long), ("n_copies", ctypes.c_long),
                ("copies", ctypes.c_void_p)]


class FbStepper(ctypes.Structure):
    _fields_ = [("function", ctypes.c_void_p), ("component", ctypes.c_void_p)]


class FbPlan(ctypes.Structure):
    _fields_ = [("start", ctypes.c_double), ("h", ctypes.c_double),
                ("n_steppers", ctypes.c_long), ("n_calls", ctypes.c_long),
                ("width", ctypes.c_long), ("steppers", ctypes.POINTER(FbStepper)),
                ("calls", ctypes.POINTER(FbCall)), ("buffer", ctypes.c_void_p),
                ("k", ctypes.c_long), ("op", ctypes.c_long), ("status", ctypes.c_long)]


def find_compiler() -> str | None:
    """$CC, else cc, gcc or clang on PATH (the search of fmu_src.native.build, repeated
    here so that the run path does not import the FMU build)."""
    for name in filter(None, (os.environ.get("CC"), "cc", "gcc", "clang")):
        found = shutil.which(name)
        if found:
            return found
    return None


_loaded: ctypes.CDLL | None = None
_failed = False  # tried once in this process and failed: said so, not tried again


def _fail(reason: str) -> None:
    global _failed
    if not _failed:
        _failed = True
        print(f"fivebar: {reason}; the master uses its Python loop (same results, slower)",
              file=sys.stderr)


def build(target: Path, compiler: str) -> None:
    """Compile stepper.c into `target`, published whole (a temporary name, then a rename)."""
    import subprocess  # here: a run with the core built starts no process (lean start)

    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".stepper-", suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        result = subprocess.run([compiler, *CFLAGS, "-o", tmp, str(SOURCE)],
                                capture_output=True, text=True)
        if result.returncode != 0:
            raise OSError(f"{Path(compiler).name} failed: "
                          f"{(result.stderr or result.stdout).strip()[:300]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def library(quiet: bool = False) -> ctypes.CDLL | None:
    """The loaded core, built first if needed; None (said once) where it cannot be.
    quiet: say nothing and leave the failure to be found (and said) by the next call (the
    lean start asks first, then leaves a run it cannot take to today's path)."""
    global _loaded
    if _loaded is not None or _failed:
        return _loaded
    if os.environ.get("FIVEBAR_STEPPING") == "python":
        return None
    from ..cache import cache_root

    compiler = find_compiler()
    if compiler is None:
        if not quiet:
            _fail("no C compiler found (set CC or install gcc/clang) for the stepping core")
        return None
    source = SOURCE.read_bytes()
    key = hashlib.sha256(source + " ".join((*CFLAGS, compiler)).encode()).hexdigest()[:16]
    target = cache_root() / f"core-{key}" / "stepper.so"
    try:
        if not target.is_file():
            build(target, compiler)
        lib = ctypes.CDLL(str(target))
    except OSError as exc:
        if not quiet:
            _fail(f"the stepping core could not be built ({exc})")
        return None
    lib.fb_run.restype = ctypes.c_int
    lib.fb_run.argtypes = [ctypes.POINTER(FbPlan), ctypes.c_long, ctypes.c_void_p,
                           ctypes.c_long]
    p, n, d = ctypes.c_void_p, ctypes.c_long, ctypes.c_double
    for name, restype, argtypes in (  # the lean start's (stepper.c, its last part)
            ("fb_gather", None, [p, n, n, p, n, p, n, n]), ("fb_sum", d, [p, n]),
            ("fb_sum_squares", d, [p, n]), ("fb_count_nan", n, [p, n]),
            ("fb_max_abs", d, [p, n]), ("fb_max_norm", d, [p, n, n, n])):
        function = getattr(lib, name)
        function.restype, function.argtypes = restype, argtypes
    _loaded = lib
    return lib
