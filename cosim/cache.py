"""The per-user cache of built (and designed) FMUs for the shipped scenario.

`fivebar run` without a scenario file needs FiveBarPlant.fmu and FiveBarController.fmu. They
are built from this checkout's fmu_src (and their gains designed) into
`$XDG_CACHE_HOME/fivebar-cosim/fmus-<key>` (default ~/.cache; `FIVEBAR_CACHE_DIR` overrides
the root), where the key hashes everything the cached files are made from: the FMU sources,
the build script, the design stage's sources, the design options used here (DEMO_DESIGN) and
the versions of the tools that generate or solve (pythonfmu, cvxpy, clarabel, numpy); so a
changed checkout never runs stale FMUs. A directory is only ever published complete (built
in a temporary sibling, then renamed); an incomplete one (say, a file deleted by hand) is
rebuilt. The native (C) FMUs (`fivebar run --native`) live beside them in
`native-fmus-<key>`, whose key also hashes the C sources and their generators, the robot file
their plant and controller dynamics are generated from (fmu_src/robots/fivebar.xml: any edit,
a comment included, rebuilds them; the pythonfmu FMUs do not read it) and the compiler used.

Here: where the cache is, its keys and the sweep workers' FMU cache. Filling it (building
the FMUs, then designing their gains: `ensure_fmus`, `design_gains`) is
cosim/pipeline/designed_fmus.py, above the design stage (docs/layers.md).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
from collections.abc import Callable
from pathlib import Path

PROJECT = Path(__file__).resolve().parents[1]
FMU_NAMES = ("FiveBarPlant.fmu", "FiveBarController.fmu", "FiveBarTrajectory.fmu")


def cache_root() -> Path:
    if os.environ.get("FIVEBAR_CACHE_DIR"):
        return Path(os.environ["FIVEBAR_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fivebar-cosim"


def design_sources_digest() -> str:
    h = hashlib.sha256()
    for path in sorted((PROJECT / "design").glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def installed_versions(names: tuple[str, ...]) -> dict[str, str | None]:
    """Each distribution's version, from the `<name>-<version>.dist-info` directories on
    sys.path (one listing per path entry: 1 ms, where importlib.metadata takes 10-40 ms of
    a run's start-up, its import included); importlib.metadata for any not found so."""
    wanted = {n.lower().replace("-", "_"): n for n in names}
    found: dict[str, str | None] = {}
    for entry in sys.path:
        try:
            listing = os.listdir(entry or ".")
        except OSError:
            continue
        for item in listing:
            if not item.endswith(".dist-info"):
                continue
            name, _, version = item[:-len(".dist-info")].partition("-")
            key = name.lower().replace("-", "_").replace(".", "_")
            if key in wanted and wanted[key] not in found:
                found[wanted[key]] = version
    missing = [n for n in names if n not in found]
    if missing:
        from importlib.metadata import PackageNotFoundError, version

        for name in missing:
            try:
                found[name] = version(name)
            except PackageNotFoundError:
                found[name] = None
    return {name: found[name] for name in names}


def _tool_versions() -> str:
    versions = installed_versions(("pythonfmu", "cvxpy", "clarabel", "numpy"))
    return ",".join(f"{name}={v or '?'}" for name, v in versions.items())


def cache_key(native: bool = False) -> str:
    kind = "native-fmus" if native else "fmus"
    context = f"CC={os.environ.get('CC', '')}" if native else ""
    stamped = stamped_digests(kind, key_inputs(native), lambda: _stamped_parts(native),
                              context)
    parts = stamped[:3] + [" ".join(DEMO_DESIGN), _tool_versions()] + stamped[3:]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def _stamped_parts(native: bool) -> list[str]:
    """The parts of the key that only change with files: the content hashes of everything
    the cached FMUs are made from (the FMU sources, the build steps, the design stage;
    native: the C sources and their generators) and, native, the compiler found on PATH."""
    from fmu_src.build import source_digest

    build_steps = b"".join((PROJECT / "fmu_src" / name).read_bytes()
                           for name in ("build.py", "exit_fix.py", "wrapper_guard.py",
                                        "wrapper_guard.c"))
    parts = [source_digest(), hashlib.sha256(build_steps).hexdigest(),
             design_sources_digest()]
    if native:
        from fmu_src.native.build import NoCompilerError, compiler_command, sources_digest

        try:
            compiler = " ".join(compiler_command())
        except NoCompilerError:  # said when the build is tried
            compiler = "none"
        parts += [sources_digest(), compiler]
    return parts


# ---------------------------------------------------------------------------- key stamps
# Hashing every source (and importing the FMU build to list them) costs 10-20 ms of each
# run's start, for a key that changes only when a source does. So the hashes are kept in a
# stamp in the cache with the identity of every file they could depend on (path, size,
# modification and change times in ns, inode: a superset, every file under fmu_src/ and
# design/): while no file's identity differs, the stamp's hashes are the key's; any
# difference (a file edited, added, removed, touched) computes the hashes from the contents
# again. A stamp is only written when every file is older than STAMP_RACY_SECONDS (a file
# written again within the file system's timestamp resolution could keep its identity
# while its content changes: git's "racy" case). One stamp per checkout and kind.
STAMP_RACY_SECONDS = 2.0
KEY_INPUT_DIRS = ("fmu_src", "design")


def key_inputs(native: bool = False) -> list[Path]:
    """Every file the FMU cache's key could depend on (compiled bytecode aside); native, the
    PATH's directories too (the compiler is the first cc, gcc or clang found there: a
    directory's times change when an entry is added, removed or replaced)."""
    files: list[Path] = []
    for top in KEY_INPUT_DIRS:
        for folder, dirs, names in os.walk(PROJECT / top):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            files += (Path(folder) / n for n in sorted(names))
    if native:
        files += (Path(d) for d in os.environ.get("PATH", os.defpath).split(os.pathsep) if d)
    return files


def _identities(paths: list[Path]) -> tuple[list[list], int]:
    """Each file's identity and the newest of their times (ns); a missing file is None."""
    out: list[list] = []
    newest = 0
    for path in paths:
        try:
            st = path.stat()
        except OSError:
            out.append([str(path), None])
            continue
        out.append([str(path), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino])
        newest = max(newest, st.st_mtime_ns, st.st_ctime_ns)
    return out, newest


def stamped_digests(name: str, inputs: list[Path], compute: Callable[[], list[str]],
                    context: str = "") -> list[str]:
    """compute() (what `inputs` and `context` determine), taken from the stamp `name` of this
    checkout while no file of `inputs` differs from when it was written, nor `context`."""
    import json
    import time

    identities, newest = _identities(inputs)
    identities.append([context])
    where = hashlib.sha256(str(PROJECT).encode()).hexdigest()[:16]
    try:
        stamp = cache_root() / "key-stamps" / f"{where}-{name}.json"
    except RuntimeError:  # no home directory: no cache, the hashes every time
        return compute()
    try:
        saved = json.loads(stamp.read_text())
        if saved["files"] == identities:
            return list(saved["digests"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    digests = compute()
    if newest < (time.time() - STAMP_RACY_SECONDS) * 1e9:
        try:
            stamp.parent.mkdir(parents=True, exist_ok=True)
            staging = stamp.with_name(f".{stamp.name}.{os.getpid()}")
            staging.write_text(json.dumps({"files": identities, "digests": digests}))
            os.replace(staging, stamp)
        except OSError:  # a read-only cache: the hashes are computed on every run
            pass
    return digests


# The design the demo and the cache write into the controller (docs/design.md): the sound
# Lyapunov synthesis with decay rate 1.5 1/s and |u_k| <= 10 rad/s^2 for the paper's initial
# error. Theorem 1's structured Lyapunov matrix caps any certified decay rate below 1, so its
# gains could not beat the paper's baseline (decay rate 1), and on the paper's box its Finsler
# relaxation is vacuous anyway (docs/method.md, "Soundness").
DEMO_DESIGN = ("--method", "lyapunov", "--decay-rate", "1.5", "--max-input", "10")


# ---------------------------------------------------------------------------- sweep-fmus/
# A sweep worker keeps the FMUs a study sends it in <cache root>/sweep-fmus/<sha256>.fmu
# (cosim/sweep_worker.py), one file per FMU version: every changed design or build adds one
# (1-2 MB each). Trimmed whenever a new one is written: an FMU is kept while any of the
# SWEEP_FMUS_KEPT most recently delivered ones, or while delivered in the last
# SWEEP_FMUS_IN_USE_DAYS (a study that is running now has its FMUs delivered at its start,
# which refreshes their time); the others, and any unused for SWEEP_FMUS_MAX_AGE_DAYS, go.
SWEEP_FMUS_KEPT = 32
SWEEP_FMUS_IN_USE_DAYS = 1.0
SWEEP_FMUS_MAX_AGE_DAYS = 30.0
DAY = 86400.0


def trim_sweep_fmus(directory: Path, now: float | None = None) -> list[Path]:
    """Apply the rule above to `directory` (a sweep worker's FMU cache); also removes the
    temporary files of writes that were killed (`.fmu-*`, over an hour old). Returns what
    was removed."""
    import time

    now = time.time() if now is None else now
    removed: list[Path] = []
    try:
        entries = [(p, p.stat().st_mtime) for p in directory.iterdir() if p.is_file()]
    except OSError:
        return removed
    fmus = sorted(((p, t) for p, t in entries if p.suffix == ".fmu"
                   and not p.name.startswith(".")), key=lambda e: -e[1])
    for rank, (path, used) in enumerate(fmus):
        age = (now - used) / DAY
        if age > SWEEP_FMUS_MAX_AGE_DAYS or (rank >= SWEEP_FMUS_KEPT
                                             and age > SWEEP_FMUS_IN_USE_DAYS):
            removed.append(path)
    removed += [p for p, t in entries if p.name.startswith(".fmu-") and now - t > 3600]
    for path in removed:
        with contextlib.suppress(OSError):
            path.unlink()
    return removed

