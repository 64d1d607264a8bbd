"""The per-user cache of built (and designed) FMUs for the shipped scenario.

`fivebar run` without a scenario file needs FiveBarPlant.fmu and FiveBarController.fmu. They
are built from this checkout's fmu_src (and their gains designed) into
`$XDG_CACHE_HOME/fivebar-cosim/fmus-<key>` (default ~/.cache; `FIVEBAR_CACHE_DIR` overrides
the root), where the key hashes the FMU sources and the design stage's sources, so a changed
checkout never runs stale FMUs. A directory is only ever published complete (built in a
temporary sibling, then renamed).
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

from .errors import CosimError

PROJECT = Path(__file__).resolve().parents[1]
FMU_NAMES = ("FiveBarPlant.fmu", "FiveBarController.fmu")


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


def cache_key() -> str:
    from fmu_src.build import source_digest

    return hashlib.sha256(f"{source_digest()}:{design_sources_digest()}".encode()).hexdigest()[:16]


def design_available() -> bool:
    return (PROJECT / "design" / "cli.py").is_file()


def design_gains(controller: Path, record: Path, say: Callable[[str], None]) -> bool:
    """Run the design stage on the controller FMU (writes the gains into it); False when the
    design stage is not in this checkout."""
    if not design_available():
        say("the design stage (design/cli.py) is not in this checkout yet: the controller keeps "
            "its built-in baseline gains Kp = diag(1.5, 1.5), Kv = diag(2.5, 2.5)")
        return False
    import argparse

    from design.cli import add_design_arguments, run_design

    parser = argparse.ArgumentParser(prog="fivebar design")
    add_design_arguments(parser)
    args = parser.parse_args(["--controller", str(controller), "--out", str(record)])
    code = run_design(args)
    if code != 0:
        raise CosimError(f"designing the gains for {controller} failed (exit code {code}); "
                         "see the message above")
    return True


def ensure_fmus(say: Callable[[str], None] = print) -> Path:
    """The cache directory holding both FMUs for this checkout, built on first use."""
    from fmu_src.build import build_fmus

    root = cache_root()
    target = root / f"fmus-{cache_key()}"
    if all((target / n).is_file() for n in FMU_NAMES):
        return target
    root.mkdir(parents=True, exist_ok=True)
    say(f"building the FMUs for this checkout into the cache {target} (once per source "
        "version)")
    staging = Path(tempfile.mkdtemp(prefix=".building-", dir=root))
    try:
        built = build_fmus(staging)
        if {p.name for p in built} != set(FMU_NAMES):
            raise CosimError("fmu_src/controller_slave.py is missing: the shipped scenario needs "
                             "the controller FMU")
        with contextlib.redirect_stdout(sys.stderr):  # the design report is progress here
            designed = design_gains(staging / "FiveBarController.fmu",
                                    staging / "design.json", say)
        if designed:
            say("designed the gains into the cached FiveBarController.fmu")
        try:
            staging.rename(target)
        except OSError:  # another run published it first
            if not all((target / n).is_file() for n in FMU_NAMES):
                raise
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return target
