"""The native FMUs declare exactly what the pythonfmu ones declare, need only libc and libm,
and carry compilable sources; both back-ends give SI base units and initial dependencies."""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from native_helpers import (
    NAMES,
    glibc_version,
    native_dir,  # noqa: F401  (fixture)
    needed_libraries,
    required_versions,
)

from fmu_src.build import BASE_UNITS, MODEL_DESCRIPTION
from fmu_src.native.build import source_files
from fmu_src.native.description import GENERATION_TOOL, NATIVE_CAPABILITIES

# what may differ between the two descriptions: the implementation, not the interface
IMPLEMENTATION_ATTRIBUTES = {"guid", "generationTool", "generationDateAndTime"}
OLDEST_GLIBC = (2, 17)  # CentOS 7 / RHEL 7: the binary must not need anything newer


def description(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read(MODEL_DESCRIPTION))


def binary(fmu: Path) -> bytes:
    with zipfile.ZipFile(fmu) as z:
        (name,) = [n for n in z.namelist() if n.startswith("binaries/linux64/")]
        return z.read(name)


def as_tree(element: ET.Element) -> tuple:
    return (element.tag, sorted(element.attrib.items()),
            [as_tree(child) for child in element])


@pytest.mark.parametrize("name", NAMES)
def test_the_native_description_is_the_pythonfmu_one_but_for_the_implementation(
        native_dir: Path, fmu_dir: Path, name: str) -> None:  # noqa: F811
    native, python = description(native_dir / name), description(fmu_dir / name)
    assert native.get("generationTool") == GENERATION_TOOL
    assert native.get("guid") != python.get("guid")
    for key in set(native.attrib) | set(python.attrib):
        if key not in IMPLEMENTATION_ATTRIBUTES:
            assert native.get(key) == python.get(key), key
    # every variable (name, value reference, causality, variability, initial, description,
    # type, unit, start), the units, the model structure and the default experiment
    for tag in ("ModelVariables", "UnitDefinitions", "ModelStructure", "DefaultExperiment",
                "LogCategories"):
        assert as_tree(native.find(tag)) == as_tree(python.find(tag)), tag
    n_cosim, p_cosim = native.find("CoSimulation"), python.find("CoSimulation")
    assert n_cosim.get("modelIdentifier") == p_cosim.get("modelIdentifier") == name[:-4]
    for key, value in NATIVE_CAPABILITIES.items():
        assert n_cosim.get(key) == value
    for key in set(p_cosim.attrib) - set(NATIVE_CAPABILITIES):
        assert n_cosim.get(key) == p_cosim.get(key), key


@pytest.mark.parametrize("name", NAMES)
def test_the_listed_sources_are_shipped_and_the_binary_needs_only_libc_and_libm(
        native_dir: Path, name: str) -> None:  # noqa: F811
    fmu = native_dir / name
    listed = [f.get("name") for f in description(fmu).find("CoSimulation/SourceFiles")]
    assert listed == source_files("plant" if "Plant" in name else "controller")
    with zipfile.ZipFile(fmu) as z:
        shipped = {n.removeprefix("sources/") for n in z.namelist() if n.startswith("sources/")}
        assert not any(n.startswith("resources/") and n.endswith(".py") for n in z.namelist())
    assert set(listed) <= shipped
    elf = binary(fmu)
    assert set(needed_libraries(elf)) <= {"libc.so.6", "libm.so.6"}
    versions = [v for vs in required_versions(elf).values() for v in vs if v.startswith("GLIBC")]
    newest = max(map(glibc_version, versions))
    assert newest <= OLDEST_GLIBC, f"needs GLIBC {newest}"


def _units(root: ET.Element) -> dict[str, dict[str, int]]:
    return {u.get("name"): {k: int(v) for k, v in u.find("BaseUnit").attrib.items()}
            for u in root.iter("Unit")}


@pytest.mark.parametrize("back_end", ["fmu_dir", "native_dir"])
def test_units_carry_si_base_units_in_both_back_ends(back_end: str, request) -> None:
    folder = request.getfixturevalue(back_end)
    for name in NAMES:
        units = _units(description(folder / name))
        assert units == {u: BASE_UNITS[u] for u in units}
        # the dimensions a host would check: torque and energy kg m2 s-2, angle rad
        assert units["N.m"] == {"kg": 1, "m": 2, "s": -2}
        assert units["rad"] == {"rad": 1}
    plant_units = _units(description(folder / NAMES[0]))
    assert plant_units["J"] == plant_units["N.m"] == {"kg": 1, "m": 2, "s": -2}
    assert plant_units["N"] == {"kg": 1, "m": 1, "s": -2}
    assert plant_units["kg.m2"] == {"kg": 1, "m": 2}


@pytest.mark.parametrize("back_end", ["fmu_dir", "native_dir"])
def test_initial_unknowns_declare_their_true_dependencies(back_end: str, request) -> None:
    """Plant outputs depend at initialisation on its parameters only (not on the torque
    inputs: no false algebraic loop with the controller's feedthrough); the controller's on
    their direct inputs and the parameters."""
    folder = request.getfixturevalue(back_end)
    for name in NAMES:
        root = description(folder / name)
        variables = list(root.find("ModelVariables"))
        causality = {i: v.get("causality") for i, v in enumerate(variables, start=1)}
        parameters = {i for i, c in causality.items() if c == "parameter"}
        inputs = {i for i, c in causality.items() if c == "input"}
        direct = {u.get("index"): {int(i) for i in u.get("dependencies").split()}
                  for u in root.find("ModelStructure/Outputs")}
        initial = list(root.find("ModelStructure/InitialUnknowns"))
        assert {u.get("index") for u in initial} == set(direct)
        for unknown in initial:
            deps = [int(i) for i in unknown.get("dependencies").split()]
            assert deps == sorted(deps)
            assert set(deps) == direct[unknown.get("index")] | parameters
            assert unknown.get("dependenciesKind").split() == ["dependent"] * len(deps)
            if "Plant" in name:
                assert not set(deps) & inputs
        if "Controller" in name:
            tau1 = next(i for i, v in enumerate(variables, start=1) if v.get("name") == "tau1")
            deps = next(u for u in initial if u.get("index") == str(tau1)).get("dependencies")
            assert inputs <= {int(i) for i in deps.split()}
