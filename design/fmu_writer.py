"""Write designed gains into FiveBarController.fmu, atomically.

Three things change together: the `start` attribute of the eight tunable parameters
Kp[i,j], Kv[i,j] in modelDescription.xml (the rest of the file is kept byte for byte), the
controller's internal defaults resources/gains.json (read at instantiation, so a master that
sets no parameter runs the new gains), and the design record resources/design.json. A new
archive is written next to the old one, validated with fmpy, and moved over it with
os.replace: a failure at any point leaves the old FMU untouched. An FMU the master's archive
check refuses (absolute or '..' entries, links) is not touched.
"""

from __future__ import annotations

import json
import os
import re
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from xml.sax.saxutils import unescape

import numpy as np

from .errors import FmuError, OutputError
from .output import (
    check_writable,
    partial_path,
    remove_stale_partials,
    replace_atomically,
)

GAIN_VARIABLES = tuple(f"{m}[{i},{j}]" for m in ("Kp", "Kv") for i in (1, 2) for j in (1, 2))
# integral gains (issue 12); written when the controller declares them (0 without --integral,
# so a gain written over an earlier integral design leaves no stale Ki behind)
INTEGRAL_VARIABLES = tuple(f"Ki[{i},{j}]" for i in (1, 2) for j in (1, 2))
MODEL_DESCRIPTION = "modelDescription.xml"
GAINS_ENTRY = "resources/gains.json"
DESIGN_ENTRY = "resources/design.json"

_ATTRS = r"""(?:\s+[\w:.-]+\s*=\s*(?:"[^"]*"|'[^']*'))*\s*"""  # a tag's attributes
_ATTR = re.compile(r"""\s+([\w:.-]+)\s*=\s*("[^"]*"|'[^']*')""")
_SCALAR_VARIABLE = re.compile(r"<ScalarVariable(" + _ATTRS + r")>")
_REAL = re.compile(r"<Real\b" + _ATTRS + r"/?>")
_START = re.compile(r"""(\sstart\s*=\s*)("[^"]*"|'[^']*')""")


def _format(x: float) -> str:
    return format(float(x), ".17g")  # 17 significant digits: the double round-trips


def _check_entries(fmu: Path, z: zipfile.ZipFile) -> None:
    """The master's archive check (cosim.fmu): an FMU it would refuse to extract (absolute
    or '..' entries, links) is not rewritten either."""
    from cosim.errors import FmuArchiveError
    from cosim.fmu import check_zip_entries

    try:
        check_zip_entries(fmu, z)
    except FmuArchiveError as exc:
        raise FmuError(f"not writing the gains into {fmu}, the master's archive check "
                       f"refuses it: {exc}") from None


def _read_model_description(fmu: Path) -> tuple[bytes, ET.Element]:
    fmu = Path(fmu)
    if fmu.is_dir():
        raise FmuError(f"controller FMU {fmu} is a directory, not an FMU file; give the path "
                       "of FiveBarController.fmu (`fivebar build --out DIR` writes it there)")
    if not fmu.is_file():
        raise FmuError(f"controller FMU {fmu} does not exist; build it with `fivebar build`")
    if not zipfile.is_zipfile(fmu):
        raise FmuError(f"{fmu} is not an FMU: it is not a zip archive")
    with zipfile.ZipFile(fmu) as z:
        _check_entries(fmu, z)
        try:
            xml = z.read(MODEL_DESCRIPTION)
        except KeyError:
            raise FmuError(f"{fmu} is not an FMU: it has no {MODEL_DESCRIPTION}") from None
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise FmuError(f"{fmu}: {MODEL_DESCRIPTION} is not valid XML ({exc})") from None
    if root.tag != "fmiModelDescription":
        raise FmuError(f"{fmu} is not an FMU: {MODEL_DESCRIPTION} has root <{root.tag}>")
    return xml, root


def _gain_elements(fmu: Path, root: ET.Element) -> dict[str, ET.Element]:
    found = {v.get("name"): v for v in root.iter("ScalarVariable")
             if v.get("name") in GAIN_VARIABLES}
    missing = [n for n in GAIN_VARIABLES if n not in found or found[n].find("Real") is None]
    if missing:
        name = root.get("modelName", "?")
        raise FmuError(
            f"{fmu} (model {name}) is not a controller FMU: it has no Real variables "
            f"{', '.join(missing)}; pass FiveBarController.fmu")
    return found


def read_start_values(fmu: Path) -> dict[str, float]:
    """Start values of Kp[i,j], Kv[i,j] in the FMU's modelDescription.xml."""
    _, root = _read_model_description(fmu)
    found = _gain_elements(fmu, root)
    return {n: float(found[n].find("Real").get("start", "nan")) for n in GAIN_VARIABLES}


def read_parameter_start(fmu: Path, name: str) -> float | None:
    """The start value of the Real variable `name` in the FMU's modelDescription.xml (None
    when it declares no such variable or no start)."""
    _, root = _read_model_description(fmu)
    for v in root.iter("ScalarVariable"):
        real = v.find("Real")
        if v.get("name") == name and real is not None and real.get("start") is not None:
            return float(real.get("start"))
    return None


def read_internal_gains(fmu: Path) -> dict:
    """resources/gains.json of the FMU."""
    with zipfile.ZipFile(fmu) as z:
        return json.loads(z.read(GAINS_ENTRY))


def read_design_record(fmu: Path) -> dict:
    with zipfile.ZipFile(fmu) as z:
        return json.loads(z.read(DESIGN_ENTRY))


def check_controller_fmu(fmu: Path) -> None:
    """Raise FmuError unless fmu is a safe zip with a modelDescription declaring the gains,
    and OutputError unless it can be replaced."""
    _, root = _read_model_description(fmu)
    _gain_elements(fmu, root)
    check_writable(fmu, "the controller FMU")


def _attributes(text: str) -> dict[str, str]:
    return {m.group(1): unescape(m.group(2)[1:-1]) for m in _ATTR.finditer(text)}


def set_start_values(xml: str, values: dict[str, float]) -> str:
    """modelDescription text with the start attribute of <Real> of each named variable
    replaced (or added); every other character is kept."""
    heads = {}
    for m in _SCALAR_VARIABLE.finditer(xml):
        name = _attributes(m.group(1)).get("name")
        if name in values:
            if name in heads:
                raise FmuError(f"variable {name} is declared twice in {MODEL_DESCRIPTION}")
            heads[name] = m
    edits = []  # (start, end, new text), applied from the back
    for name, value in values.items():
        if name not in heads:
            raise FmuError(f"variable {name} is not declared in {MODEL_DESCRIPTION}")
        head = heads[name]
        end = xml.find("</ScalarVariable>", head.end())
        real = _REAL.search(xml, head.end(), end)
        if end < 0 or real is None:
            raise FmuError(f"variable {name} has no <Real> element")
        tag = real.group(0)
        text = f'"{_format(value)}"'
        if _START.search(tag):
            new_tag = _START.sub(lambda m, t=text: m.group(1) + t, tag, count=1)
        else:
            new_tag = tag.replace("<Real", f"<Real start={text}", 1)
        edits.append((real.start(), real.end(), new_tag))
    for start, stop, new_tag in sorted(edits, reverse=True):
        xml = xml[:start] + new_tag + xml[stop:]
    return xml


def _gains_dict(kp: np.ndarray, kv: np.ndarray) -> dict[str, float]:
    flat = list(np.asarray(kp, dtype=float).ravel()) + list(np.asarray(kv, dtype=float).ravel())
    return dict(zip(GAIN_VARIABLES, flat, strict=True))


def _validate(path: Path) -> list[str]:
    from fmpy.validation import validate_fmu

    return validate_fmu(str(path))


def _write_archive(src: Path, dst: Path, replacements: dict[str, bytes]) -> None:
    """Copy src to dst entry by entry, with some entries' data replaced or added."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        infos = zin.infolist()
        compress = next((i.compress_type for i in infos if i.filename == MODEL_DESCRIPTION),
                        zipfile.ZIP_DEFLATED)
        for info in infos:
            data = replacements.get(info.filename)
            zout.writestr(info, zin.read(info) if data is None else data)
        present = {i.filename for i in infos}
        for name, data in replacements.items():
            if name not in present:
                zout.writestr(zipfile.ZipInfo(name, infos[0].date_time), data,
                              compress_type=compress)
    with open(dst, "rb") as f:
        os.fsync(f.fileno())


def write_gains(fmu: Path, Kp: np.ndarray, Kv: np.ndarray, record: dict,  # noqa: N803
                Ki: np.ndarray | None = None) -> None:  # noqa: N803
    """Write Kp, Kv, Ki (0 if None; only into a controller that declares Ki[i,j]) and the
    design record into the controller FMU, atomically."""
    fmu = Path(fmu)
    kp, kv = np.asarray(Kp, dtype=float), np.asarray(Kv, dtype=float)
    ki = np.zeros((2, 2)) if Ki is None else np.asarray(Ki, dtype=float)
    if (kp.shape != (2, 2) or kv.shape != (2, 2) or ki.shape != (2, 2)
            or not np.all(np.isfinite([kp, kv, ki]))):
        raise FmuError("gains must be finite 2x2 matrices Kp, Kv (and Ki)")
    xml_bytes, root = _read_model_description(fmu)
    _gain_elements(fmu, root)
    values = _gains_dict(kp, kv)
    declared = {v.get("name") for v in root.iter("ScalarVariable")}
    gains_json = {"Kp": kp.tolist(), "Kv": kv.tolist()}
    if all(n in declared for n in INTEGRAL_VARIABLES):
        values.update(zip(INTEGRAL_VARIABLES, ki.ravel().tolist(), strict=True))
        gains_json["Ki"] = ki.tolist()
    elif Ki is not None and np.any(ki != 0.0):
        raise FmuError(f"{fmu} declares no integral gains Ki[i,j]: rebuild it with this "
                       "version (`fivebar build`) to write an --integral design")
    new_xml = set_start_values(xml_bytes.decode("utf-8"), values).encode("utf-8")
    replacements = {
        MODEL_DESCRIPTION: new_xml,
        GAINS_ENTRY: json.dumps(gains_json).encode(),
        DESIGN_ENTRY: (json.dumps(record, indent=2) + "\n").encode(),
    }
    remove_stale_partials(fmu)  # a killed earlier write's leftover
    tmp = partial_path(fmu)
    try:
        try:
            _write_archive(fmu, tmp, replacements)
        except OSError as exc:
            raise OutputError(f"cannot write the controller FMU {fmu}: {exc.strerror or exc} "
                              f"writing {tmp.name}; it was not changed") from None
        written = read_start_values(tmp)
        if any(written[n] != values[n] for n in GAIN_VARIABLES):
            raise FmuError(f"{fmu}: the start values did not round-trip: {written}")
        problems = _validate(tmp)
        if problems:
            raise FmuError(f"{fmu}: fmpy validation of the new FMU failed: {problems}")
        replace_atomically(tmp, fmu, "the controller FMU")
    finally:
        if tmp.exists():
            tmp.unlink()
