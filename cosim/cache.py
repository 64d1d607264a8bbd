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
`native-fmus-<key>`, whose key also hashes the C sources and the compiler used.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from .errors import CosimError, MissingToolError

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
    from fmu_src.build import source_digest

    build_steps = b"".join((PROJECT / "fmu_src" / name).read_bytes()
                           for name in ("build.py", "exit_fix.py", "wrapper_guard.py",
                                        "wrapper_guard.c"))
    parts = [source_digest(), hashlib.sha256(build_steps).hexdigest(),
             design_sources_digest(), " ".join(DEMO_DESIGN), _tool_versions()]
    if native:
        from fmu_src.native.build import NoCompilerError, compiler_command, sources_digest

        try:
            compiler = " ".join(compiler_command())
        except NoCompilerError:  # said when the build is tried
            compiler = "none"
        parts += [sources_digest(), compiler]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


# The design the demo and the cache write into the controller (docs/design.md): the sound
# Lyapunov synthesis with decay rate 1.5 1/s and |u_k| <= 10 rad/s^2 for the paper's initial
# error. Theorem 1's structured Lyapunov matrix caps any certified decay rate below 1, so its
# gains could not beat the paper's baseline (decay rate 1), and on the paper's box its Finsler
# relaxation is vacuous anyway (docs/method.md, "Soundness").
DEMO_DESIGN = ("--method", "lyapunov", "--decay-rate", "1.5", "--max-input", "10")


def design_gains(controller: Path, record: Path) -> None:
    """Run the design stage on the controller FMU: writes the gains into it and the record."""
    import argparse

    from design.cli import add_design_arguments, run_design

    parser = argparse.ArgumentParser(prog="fivebar design")
    add_design_arguments(parser)
    args = parser.parse_args([*DEMO_DESIGN, "--controller", str(controller),
                              "--out", str(record)])
    code = run_design(args)
    if code != 0:
        raise CosimError(f"designing the gains for {controller} failed (exit code {code}); "
                         "see the message above")


def _build(native: bool, out: Path) -> list[Path]:
    if not native:
        from fmu_src.build import build_fmus

        return build_fmus(out)
    from fmu_src.native.build import NoCompilerError, build_native_fmus

    try:
        return build_native_fmus(out)
    except NoCompilerError as exc:
        raise MissingToolError(str(exc)) from None


def ensure_fmus(say: Callable[[str], None] = print, native: bool = False) -> Path:
    """The cache directory holding the FMUs for this checkout, built on first use
    (native: the C FMUs of `fivebar build --native`)."""
    root = cache_root()
    kind = "native " if native else ""
    target = root / f"{'native-' if native else ''}fmus-{cache_key(native)}"
    if all((target / n).is_file() for n in FMU_NAMES):
        return target
    if native:  # no compiler: say so in one line before anything is built
        from fmu_src.native.build import NoCompilerError, compiler_command

        try:
            compiler_command()
        except NoCompilerError as exc:
            raise MissingToolError(str(exc)) from None
    root.mkdir(parents=True, exist_ok=True)
    say(f"building the {kind}FMUs for this checkout into the cache {target} (once per source "
        "version)")
    staging = Path(tempfile.mkdtemp(prefix=".building-", dir=root))
    try:
        built = _build(native, staging)
        if {p.name for p in built} != set(FMU_NAMES):
            missing = sorted(set(FMU_NAMES) - {p.name for p in built})
            raise CosimError(f"the build made no {', '.join(missing)} (is its slave in fmu_src/ "
                             "missing?): the shipped scenarios need it")
        with contextlib.redirect_stdout(sys.stderr):  # the design report is progress here
            design_gains(staging / "FiveBarController.fmu", staging / "design.json")
        say(f"designed the gains ({' '.join(DEMO_DESIGN)}) into the cached "
            "FiveBarController.fmu")
        if target.exists() and not all((target / n).is_file() for n in FMU_NAMES):
            say(f"replacing the incomplete cache entry {target}")
            shutil.rmtree(target, ignore_errors=True)
        try:
            staging.rename(target)
        except OSError:  # another run published it first
            if not all((target / n).is_file() for n in FMU_NAMES):
                raise CosimError(f"could not publish the FMU cache {target}; remove it and "
                                 "run again") from None
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return target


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

