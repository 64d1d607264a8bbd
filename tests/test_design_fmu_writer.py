"""Writing gains into the controller FMU: start values, internal defaults, record, atomicity."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

import design.fmu_writer as writer
from design.errors import FmuError
from design.fmu_writer import (
    GAIN_VARIABLES,
    read_design_record,
    read_internal_gains,
    read_start_values,
    set_start_values,
    write_gains,
)

KP = np.array([[1.0 / 3.0, -0.1], [0.2, 2.0]])
KV = np.array([[2.5, 1e-17], [-3.25, np.pi]])
RECORD = {"method": "test", "gains": {"Kp": KP.tolist(), "Kv": KV.tolist()}}


def mini_model_description(gains: bool = True) -> str:
    names = GAIN_VARIABLES if gains else ("k1", "k2")
    variables = "".join(
        f'\t\t<ScalarVariable name="{n}" valueReference="{k}" description="gain {n} &gt; 0"'
        f' causality="parameter" variability="tunable" initial="exact">\n'
        f'\t\t\t<Real start="{0.5 + k}" unit="1"/>\n\t\t</ScalarVariable>\n'
        for k, n in enumerate(names))
    out = len(names)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<fmiModelDescription fmiVersion="2.0" modelName="Mini" '
        'guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}" variableNamingConvention="structured">\n'
        '\t<CoSimulation modelIdentifier="Mini"/>\n'
        '\t<UnitDefinitions>\n\t\t<Unit name="1"/>\n\t</UnitDefinitions>\n'
        '\t<ModelVariables>\n' + variables +
        f'\t\t<ScalarVariable name="u1" valueReference="{out}" causality="output" '
        'variability="continuous">\n\t\t\t<Real/>\n\t\t</ScalarVariable>\n'
        '\t</ModelVariables>\n'
        f'\t<ModelStructure>\n\t\t<Outputs>\n\t\t\t<Unknown index="{out + 1}"/>\n'
        f'\t\t</Outputs>\n\t\t<InitialUnknowns>\n\t\t\t<Unknown index="{out + 1}"/>\n'
        '\t\t</InitialUnknowns>\n\t</ModelStructure>\n'
        '</fmiModelDescription>\n')


def make_mini_fmu(path: Path, gains: bool = True) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", mini_model_description(gains))
        z.writestr("resources/gains.json", json.dumps({"Kp": [[1.5, 0], [0, 1.5]],
                                                       "Kv": [[2.5, 0], [0, 2.5]]}))
        z.writestr("resources/other.bin", bytes(range(256)))
        z.writestr("binaries/linux64/Mini.so", b"\x7fELF not really")
    return path


@pytest.fixture
def mini(tmp_path: Path) -> Path:
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    assert validate_fmu(str(fmu)) == []
    return fmu


def entries(fmu: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(fmu) as z:
        return {i.filename: z.read(i) for i in z.infolist()}


def test_write_gains_updates_start_values_defaults_and_record(mini: Path):
    before = entries(mini)
    write_gains(mini, KP, KV, RECORD)
    after = entries(mini)
    starts = read_start_values(mini)
    expected = dict(zip(GAIN_VARIABLES, list(KP.ravel()) + list(KV.ravel()), strict=True))
    assert starts == expected  # exact: 17 significant digits round-trip every double
    assert read_internal_gains(mini) == {"Kp": KP.tolist(), "Kv": KV.tolist()}
    assert read_design_record(mini) == RECORD
    # every other entry byte for byte, in the same order, then the new record
    assert list(after) == list(before) + ["resources/design.json"]
    for name in ("resources/other.bin", "binaries/linux64/Mini.so"):
        assert after[name] == before[name]
    # modelDescription: only the eight start attributes changed, with 17 digits
    old_lines = before["modelDescription.xml"].decode().splitlines()
    new_lines = after["modelDescription.xml"].decode().splitlines()
    changed = [(a, b) for a, b in zip(old_lines, new_lines, strict=True) if a != b]
    assert len(changed) == 8
    assert '\t\t\t<Real start="0.33333333333333331" unit="1"/>' in new_lines
    for a, b in changed:
        assert a.replace(a.split('"')[1], "") == b.replace(b.split('"')[1], "")
    assert validate_fmu(str(mini)) == []
    md = read_model_description(str(mini))
    assert {v.name: float(v.start) for v in md.modelVariables if v.name in starts} == expected


def test_start_attribute_is_added_when_missing_and_quotes_are_kept():
    xml = ("<ModelVariables><ScalarVariable name='Kp[1,1]' description='a > b'>"
           "<Real unit='1'/></ScalarVariable><ScalarVariable name=\"Kp[1,2]\">"
           "<Real start='7' />\n</ScalarVariable></ModelVariables>")
    out = set_start_values(xml, {"Kp[1,1]": 0.1, "Kp[1,2]": -2.0})
    assert out == xml.replace("<Real unit='1'/>", "<Real start=\"0.10000000000000001\" unit='1'/>"
                              ).replace("start='7'", 'start="-2"')
    with pytest.raises(FmuError, match=r"Kv\[1,1\] is not declared"):
        set_start_values(xml, {"Kv[1,1]": 1.0})


def test_refuses_files_that_are_not_controller_fmus(tmp_path: Path):
    text = tmp_path / "notes.fmu"
    text.write_text("not a zip")
    with pytest.raises(FmuError, match="not a zip archive"):
        write_gains(text, KP, KV, RECORD)
    empty = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("readme.txt", "hello")
    with pytest.raises(FmuError, match="has no modelDescription.xml"):
        write_gains(empty, KP, KV, RECORD)
    other = make_mini_fmu(tmp_path / "Other.fmu", gains=False)
    with pytest.raises(FmuError, match=r"not a controller FMU: it has no Real variables Kp\[1,1\]"):
        write_gains(other, KP, KV, RECORD)
    with pytest.raises(FmuError, match="does not exist"):
        write_gains(tmp_path / "missing.fmu", KP, KV, RECORD)
    with pytest.raises(FmuError, match="finite 2x2"):
        write_gains(make_mini_fmu(tmp_path / "M.fmu"), KP * np.nan, KV, RECORD)


def test_plant_fmu_is_refused(plant_fmu: Path):
    with pytest.raises(FmuError, match="FiveBarPlant.*not a controller FMU"):
        writer.check_controller_fmu(plant_fmu)


class Crash(RuntimeError):
    pass


@pytest.mark.parametrize("where", ["mid-write", "validation", "rename"])
def test_a_failure_while_writing_leaves_the_old_fmu_intact(mini: Path, monkeypatch, where):
    before = mini.read_bytes()
    listing = sorted(p.name for p in mini.parent.iterdir())
    if where == "mid-write":
        real = zipfile.ZipFile.writestr
        calls = []

        def failing(self, *args, **kwargs):
            calls.append(1)
            if len(calls) == 3:
                raise Crash("simulated crash while writing the archive")
            return real(self, *args, **kwargs)

        monkeypatch.setattr(zipfile.ZipFile, "writestr", failing)
    elif where == "validation":
        monkeypatch.setattr(writer, "_validate", lambda path: ["simulated problem"])
    else:
        def no_rename(src, dst):
            raise Crash("simulated crash at the rename")

        monkeypatch.setattr(writer.os, "replace", no_rename)
    with pytest.raises((Crash, FmuError)):
        write_gains(mini, KP, KV, RECORD)
    assert mini.read_bytes() == before
    assert sorted(p.name for p in mini.parent.iterdir()) == listing  # no partial file left


# ------------------------------------------------------------------ the real controller
def test_designed_gains_run_in_the_controller_fmu_without_setting_parameters(
        controller_fmu: Path, tmp_path: Path):
    from fmu_helpers import Instance

    from design.cli import main
    from fmu_src.model.control import Gains, computed_torque
    from fmu_src.model.parameters import FiveBarParameters
    from fmu_src.model.reference import CircleReference, desired_active

    fmu = tmp_path / "FiveBarController.fmu"
    shutil.copy(controller_fmu, fmu)
    record_path = tmp_path / "design.json"
    code = main(["--method", "lyapunov", "--decay-rate", "1.5", "--controller", str(fmu),
                 "--out", str(record_path)])
    assert code == 0
    record = json.loads(record_path.read_text())
    kp, kv = np.array(record["gains"]["Kp"]), np.array(record["gains"]["Kv"])
    assert not np.allclose(kp, np.diag([1.5, 1.5]))  # really new gains
    md = read_model_description(str(fmu))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.name in GAIN_VARIABLES}
    assert starts == dict(zip(GAIN_VARIABLES, list(kp.ravel()) + list(kv.ravel()),
                              strict=True))
    assert validate_fmu(str(fmu)) == []
    assert read_design_record(fmu) == record

    inputs = {"theta11": 2.35, "theta21": 1.05, "omega11": 0.1, "omega21": -0.2}
    ctrl = Instance(fmu, "designed")
    try:
        ctrl.initialise()  # no parameter set: the FMU's own defaults
        ctrl.set(**inputs)
        out = dict(zip(("tau1", "tau2", "u1", "u2", "error1", "error2", "error_rate1",
                        "error_rate2"),
                       ctrl.get("tau1", "tau2", "u1", "u2", "error1", "error2",
                                "error_rate1", "error_rate2"), strict=True))
    finally:
        ctrl.close()
    e = np.array([out["error1"], out["error2"]])
    ed = np.array([out["error_rate1"], out["error_rate2"]])
    np.testing.assert_allclose([out["u1"], out["u2"]], -kp @ e - kv @ ed, rtol=1e-12,
                               atol=1e-14)
    p, ref = FiveBarParameters(), CircleReference()
    qd, qd_dot, qd_ddot = desired_active(p, ref, 0.0)
    expected = computed_torque(p, Gains(tuple(map(tuple, kp)), tuple(map(tuple, kv))),
                               (inputs["theta11"], inputs["theta21"]),
                               (inputs["omega11"], inputs["omega21"]), qd, qd_dot, qd_ddot)
    np.testing.assert_allclose([out["tau1"], out["tau2"]], expected.tau, rtol=1e-12,
                               atol=1e-15)
