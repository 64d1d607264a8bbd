"""Build the FMUs: stage the model under a unique name, run pythonfmu, check the result.

`fivebar build --out DIR` calls `build_fmus`. Each FMU bundles a copy of `fmu_src/model` and
`fmi_glue.py` as the package `fivebar_bundle_<hash>` (hash of those sources and the slave),
and its slave module as `fivebar_<kind>_<hash>`: FMUs built from different sources never
share code inside one Python process, FMUs built from the same sources share identical code.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

from fmu_src.exit_fix import patch_fmu
from fmu_src.wrapper_guard import guard_fmu

SOURCE_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class FmuKind:
    kind: str  # "plant" or "controller"
    model_identifier: str
    slave_file: str


PLANT = FmuKind("plant", "FiveBarPlant", "plant_slave.py")
CONTROLLER = FmuKind("controller", "FiveBarController", "controller_slave.py")
TRAJECTORY = FmuKind("trajectory", "FiveBarTrajectory", "trajectory_slave.py")
KINDS = (PLANT, CONTROLLER, TRAJECTORY)
CARRY_REFERENCE = ("controller", "trajectory")  # the kinds that take --reference FILE


def _bundled_sources(source_dir: Path) -> list[Path]:
    files = sorted((source_dir / "model").glob("*.py")) + [source_dir / "fmi_glue.py"]
    missing = [f for f in files if not f.is_file()]
    if missing:
        raise FileNotFoundError(f"model sources missing: {', '.join(map(str, missing))}")
    return files


def source_digest(source_dir: Path = SOURCE_DIR, kinds: tuple[FmuKind, ...] = KINDS) -> str:
    """SHA-256 (hex) over the bundled model sources and the slave modules."""
    h = hashlib.sha256()
    paths = _bundled_sources(source_dir) + [source_dir / k.slave_file for k in kinds]
    for path in paths:
        if path.is_file():
            h.update(path.relative_to(source_dir).as_posix().encode())
            h.update(b"\0")
            h.update(path.read_bytes())
    return h.hexdigest()


def _stage(source_dir: Path, kind: FmuKind, stage: Path) -> tuple[Path, Path, str]:
    digest = source_digest(source_dir, (kind,))[:16]
    package = f"fivebar_bundle_{digest}"
    pkg_dir = stage / package
    (pkg_dir / "model").mkdir(parents=True)
    for src in _bundled_sources(source_dir):
        shutil.copy2(src, pkg_dir / src.relative_to(source_dir))
    (pkg_dir / "__init__.py").write_text(
        f'"""Model code bundled into {kind.model_identifier} (sources {digest})."""\n'
    )
    slave_src = (source_dir / kind.slave_file).read_text()
    marker = 'MODEL_PACKAGE = "fmu_src"'
    if marker not in slave_src:
        raise RuntimeError(f"{kind.slave_file} lacks the line {marker!r} the build rewrites")
    slave = stage / f"fivebar_{kind.kind}_{digest}.py"
    slave.write_text(slave_src.replace(marker, f'MODEL_PACKAGE = "{package}"'))
    return slave, pkg_dir, digest


def reference_csv(path: Path) -> str:
    """The waypoint file (CSV or TOML, trajectory.load_waypoints) as the CSV the FMUs carry in
    resources/reference.csv; InvalidParameter names what is wrong with it."""
    from fmu_src.model.trajectory import COLUMNS, load_waypoints

    waypoints = load_waypoints(Path(path))
    rows = [",".join(("t", *COLUMNS[waypoints.space]))]
    rows += [",".join(repr(v) for v in (t, *point))
             for t, point in zip(waypoints.times, waypoints.points, strict=True)]
    return "\n".join(rows) + "\n"


def build_fmu(kind: FmuKind, out_dir: Path, source_dir: Path = SOURCE_DIR,
              reference: Path | None = None, guard: bool = True) -> Path:
    """Build one FMU into out_dir and return its path; fmpy validation must pass.

    `guard` False leaves pythonfmu's binary unguarded: for a build whose binary is discarded
    (the native build takes only the model description and resources).

    `reference` (a waypoint file) goes into the controller's and the trajectory's resources
    as reference.csv: their default reference becomes that path (the slave reads it at
    instantiation, so the start values in modelDescription.xml are the file's)."""
    carried = reference_csv(reference) if reference and kind.kind in CARRY_REFERENCE else None
    from pythonfmu.builder import FmuBuilder

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{kind.model_identifier}.fmu"
    saved_path, saved_modules = list(sys.path), set(sys.modules)
    with tempfile.TemporaryDirectory(prefix="fivebar_stage_") as tmp:
        stage = Path(tmp)
        slave, pkg_dir, digest = _stage(Path(source_dir), kind, stage)
        (stage / "bundle.json").write_text(json.dumps(
            {"kind": kind.kind, "package": pkg_dir.name, "slave_module": slave.stem,
             "source_sha256": source_digest(Path(source_dir), (kind,))}, indent=2))
        project_files = [pkg_dir, stage / "bundle.json"]
        if kind is CONTROLLER:
            # imported here: `fivebar run` imports this module for source_digest only
            from fmu_src.model.control import BASELINE_KP, BASELINE_KV

            # the controller's internal default gains; `fivebar design` rewrites this file
            # together with the start values in modelDescription.xml
            (stage / "gains.json").write_text(json.dumps(
                {"Kp": [list(r) for r in BASELINE_KP], "Kv": [list(r) for r in BASELINE_KV]}))
            project_files.append(stage / "gains.json")
        if carried is not None:
            (stage / "reference.csv").write_text(carried)
            project_files.append(stage / "reference.csv")
        partial = out_dir / f".{kind.model_identifier}.partial.fmu"
        try:
            FmuBuilder.build_FMU(slave, dest=partial, project_files=project_files)
        finally:
            # pythonfmu imports the slave in this process: undo that, so that loading the
            # FMU here later runs the FMU's own copy from its resources
            sys.path[:] = saved_path
            for name in set(sys.modules) - saved_modules:
                if name.startswith((pkg_dir.name, slave.stem)):
                    del sys.modules[name]
    try:
        patch_fmu(partial)  # pythonfmu 0.7.0's use-after-free at exit; see exit_fix.py
        xml = finish_model_description(_read_entry(partial, MODEL_DESCRIPTION))
        _rewrite_entry(partial, MODEL_DESCRIPTION, xml)
        # pythonfmu's wrapper after fmi2Fatal, and the statuses it cannot return: see
        # wrapper_guard.c
        if guard:
            guard_fmu(partial, kind.model_identifier, ET.fromstring(xml).get("guid"))
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    return publish_validated(partial, target, kind.model_identifier)


def publish_validated(partial: Path, target: Path, label: str) -> Path:
    """fmpy-validate the FMU written at `partial`, then move it over `target` atomically (a
    reader never sees a half-written FMU); an FMU that fails is removed, never published."""
    try:
        problems = validate(partial)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    if problems:
        partial.unlink()
        raise RuntimeError(f"{label}: fmpy validation failed: {problems}")
    try:
        partial.replace(target)
    except OSError:  # e.g. a directory in the FMU's place: no partial FMU left beside it
        partial.unlink(missing_ok=True)
        raise
    return target


MODEL_DESCRIPTION = "modelDescription.xml"

# SI base-unit exponents of every unit the FMUs declare (FMI 2.0 <BaseUnit>): hosts can
# then check and convert units. Torque N.m = kg.m2/s2 (no rad: it is not an energy per angle).
BASE_UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "1/s3": {"s": -3},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.s/m": {"kg": 1, "s": -1},  # a slide joint's damping (the generic robot FMUs)
    "J": {"kg": 1, "m": 2, "s": -2},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
}


def finish_model_description(xml: bytes) -> bytes:
    """What pythonfmu cannot write: SI base units, and the true initial dependencies.

    - every <Unit> gets a <BaseUnit> with its SI exponents (BASE_UNITS);
    - every InitialUnknown gets `dependencies`: its output's direct inputs (ModelStructure/
      Outputs) and every parameter. Without the attribute FMI 2.0 reads "depends on all",
      the plant's torque inputs included, which with the controller's feedthrough makes
      masters such as OMSimulator report a false algebraic loop at initialisation.
    """
    root = ET.fromstring(xml)
    for unit in root.iter("Unit"):
        name = unit.get("name")
        if name not in BASE_UNITS:
            raise ValueError(f"unit {name!r} has no SI base units in fmu_src/build.py BASE_UNITS")
        for child in list(unit):
            unit.remove(child)
        ET.SubElement(unit, "BaseUnit", {k: str(v) for k, v in BASE_UNITS[name].items()})
    variables = list(root.find("ModelVariables"))
    parameters = [i for i, v in enumerate(variables, start=1) if v.get("causality") == "parameter"]
    structure = root.find("ModelStructure")
    direct = {u.get("index"): [int(i) for i in u.get("dependencies", "").split()]
              for u in structure.find("Outputs") or ()}
    initial = structure.find("InitialUnknowns")
    for unknown in initial if initial is not None else ():
        deps = sorted(set(direct.get(unknown.get("index"), [])) | set(parameters))
        unknown.set("dependencies", " ".join(map(str, deps)))
        unknown.set("dependenciesKind", " ".join("dependent" for _ in deps))
    ET.indent(root, "\t")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def _read_entry(fmu: Path, name: str) -> bytes:
    with zipfile.ZipFile(fmu) as z:
        return z.read(name)


def _rewrite_entry(fmu: Path, name: str, data: bytes) -> None:
    """Replace one entry of the archive (written to a sibling, then moved over it)."""
    tmp = fmu.with_name(fmu.name + ".tmp")
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            zout.writestr(info, data if info.filename == name else zin.read(info))
    tmp.replace(fmu)


def validate(fmu: Path) -> list[str]:
    from fmpy.validation import validate_fmu

    return validate_fmu(str(fmu))


def build_fmus(out_dir: Path, source_dir: Path = SOURCE_DIR,
               kinds: tuple[FmuKind, ...] | None = None,
               reference: Path | None = None) -> list[Path]:
    """Build the plant and (when their slaves exist) the controller and trajectory FMUs."""
    chosen = kinds or tuple(k for k in KINDS if (Path(source_dir) / k.slave_file).is_file())
    if reference is not None:
        reference_csv(reference)  # a bad file is refused before anything is built
    return [build_fmu(k, out_dir, source_dir, reference) for k in chosen]


def host_environment() -> dict[str, str]:
    """Environment a non-Python FMI host needs to run these FMUs on this machine.

    pythonfmu's binaries do not link libpython: the host must preload it. The embedded
    interpreter then locates its prefix (and so numpy) from the first `python3` on PATH, so
    the environment's bin directory (this venv's) must come first.
    """
    import os
    import sysconfig

    libdir = sysconfig.get_config_var("LIBDIR")
    soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    bindir = str(Path(sys.executable).parent)
    return {
        "LD_PRELOAD": str(Path(libdir) / soname),
        "PATH": bindir + os.pathsep + os.environ.get("PATH", ""),
    }
