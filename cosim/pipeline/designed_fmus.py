"""Filling the per-user FMU cache (cosim/cache.py): the FMUs for the shipped scenario built
from this checkout, then their gains designed (DEMO_DESIGN) into the controller.

This is the step that chains the FMU back-ends, the design stage and the master's cache, so
it is above the design stage and the master (docs/layers.md); where the cache is and its
keys stay in cosim/cache.py, which the sweep workers use too.
"""

from __future__ import annotations

import contextlib
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from cosim.cache import DEMO_DESIGN, FMU_NAMES, cache_key, cache_root
from cosim.errors import CosimError, MissingToolError


def design_gains(controller: Path, record: Path) -> None:
    """Run the design stage on the controller FMU: writes the gains into it and the record
    (DEMO_DESIGN, a Lyapunov design: no vertex co-simulation, which would itself need the
    cached FMUs)."""
    import argparse

    from design.command import add_design_arguments, run_design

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
