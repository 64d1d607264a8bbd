"""Write designed n x n gains into a generic robot controller FMU (`<Model>Controller.fmu`),
atomically, as design/fmu_writer.py does for the five-bar's FiveBarController.fmu.

What changes together: the `start` of every tunable `Kp[i,j]`, `Kv[i,j]`, `Ki[i,j]`
(i, j = 1..n, actuator order; fmu_src/robot/interface.py) and, given the design's reference
circle, of `center_x`, `center_y`, `radius`, `rate`, `phase` in modelDescription.xml (every
other byte kept: the gains hold only for the circle they were designed on, whose start error
and torque rule they took; the default scenario of `fivebar run --robot` sets the circle from
these starts, cosim/scenario.py), the internal defaults resources/gains.json ({"Kp", "Kv",
"Ki"} as n x n lists, the five-bar controller's convention, with "circle": [center_x,
center_y, radius, rate, phase] when a circle is given: both back-ends read them at
instantiation into their start values, so an importer that applies no start value runs the
designed gains on the designed circle) and the design record resources/design.json. A new
archive next to the old one, checked (the start values read back, fmpy's validation), then
renamed over it: a failure leaves the old FMU untouched. The FMU's gain size must be the
design's: a 3-RRR design is not written into a five-bar controller.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from fmu_src.robot.interface import CIRCLE_NAMES

from .errors import FmuError, OutputError
from .fmu_writer import (
    DESIGN_ENTRY,
    GAINS_ENTRY,
    MODEL_DESCRIPTION,
    _read_model_description,
    _validate,
    _write_archive,
    set_start_values,
)
from .output import check_writable, partial_path, remove_stale_partials, replace_atomically

_GAIN = re.compile(r"^(Kp|Kv|Ki)\[(\d+),(\d+)\]$")


def gain_names(n: int) -> list[str]:
    """Kp[i,j] row-major, then Kv, then Ki: the interface's order."""
    return [f"{g}[{i},{j}]" for g in ("Kp", "Kv", "Ki") for i in range(1, n + 1)
            for j in range(1, n + 1)]


def _declared_size(fmu: Path, root) -> int:
    """n of the controller's n x n gains (all three matrices must be complete)."""
    found: dict[str, set[tuple[int, int]]] = {"Kp": set(), "Kv": set(), "Ki": set()}
    for v in root.iter("ScalarVariable"):
        m = _GAIN.match(v.get("name", ""))
        if m and v.find("Real") is not None:
            found[m.group(1)].add((int(m.group(2)), int(m.group(3))))
    n = max((max(i, j) for s in found.values() for i, j in s), default=0)
    full = {(i, j) for i in range(1, n + 1) for j in range(1, n + 1)}
    missing = [f"{g}[{i},{j}]" for g, s in found.items() for i, j in sorted(full - s)]
    if n == 0 or missing:
        name = root.get("modelName", "?")
        what = "no gain parameters Kp[i,j], Kv[i,j], Ki[i,j]" if n == 0 else \
            f"an incomplete gain set (missing {', '.join(missing[:6])})"
        raise FmuError(f"{fmu} (model {name}) is not a robot controller FMU: it declares "
                       f"{what}; pass the <Model>Controller.fmu of `fivebar build --robot`")
    return n


def check_robot_controller(fmu, n: int) -> None:
    """FmuError unless `fmu` is a safe controller FMU with n x n gains; OutputError unless it
    can be replaced."""
    fmu = Path(fmu)
    _, root = _read_model_description(fmu)
    declared = _declared_size(fmu, root)
    if declared != n:
        raise FmuError(f"{fmu} (model {root.get('modelName', '?')}) has {declared} x "
                       f"{declared} gains but the design is for {n} actuated joints; pass the "
                       "controller FMU built from the same robot file")
    check_writable(fmu, "the controller FMU")


def read_robot_circle(fmu) -> tuple[float, ...]:
    """The start values of center_x, center_y, radius, rate, phase in the FMU."""
    _, root = _read_model_description(Path(fmu))
    starts = {v.get("name"): float(v.find("Real").get("start", "nan"))
              for v in root.iter("ScalarVariable") if v.get("name") in CIRCLE_NAMES}
    missing = [n for n in CIRCLE_NAMES if n not in starts]
    if missing:
        raise FmuError(f"{fmu} declares no reference circle parameter {', '.join(missing)}")
    return tuple(starts[n] for n in CIRCLE_NAMES)


def read_robot_gains(fmu) -> dict[str, np.ndarray]:
    """The start values of Kp, Kv, Ki in the FMU's modelDescription.xml, as n x n arrays."""
    fmu = Path(fmu)
    _, root = _read_model_description(fmu)
    n = _declared_size(fmu, root)
    starts = {v.get("name"): float(v.find("Real").get("start", "nan"))
              for v in root.iter("ScalarVariable") if _GAIN.match(v.get("name", ""))}
    return {g: np.array([[starts[f"{g}[{i},{j}]"] for j in range(1, n + 1)]
                         for i in range(1, n + 1)]) for g in ("Kp", "Kv", "Ki")}


def write_robot_gains(fmu, kp, kv, ki=None, record: dict | None = None,
                      circle: tuple[float, ...] | None = None) -> None:
    """Write Kp, Kv, Ki (n x n; Ki = 0 when None), the reference circle (center_x, center_y,
    radius, rate, phase; None: the FMU's kept) and the design record into the robot
    controller FMU, atomically."""
    fmu = Path(fmu)
    kp, kv = np.asarray(kp, dtype=float), np.asarray(kv, dtype=float)
    n = kp.shape[0] if kp.ndim == 2 else 0
    ki = np.zeros((n, n)) if ki is None else np.asarray(ki, dtype=float)
    if (n == 0 or any(g.shape != (n, n) for g in (kp, kv, ki))
            or not np.all(np.isfinite([kp, kv, ki]))):
        raise FmuError(f"gains must be finite n x n matrices Kp, Kv, Ki (got shapes "
                       f"{kp.shape}, {kv.shape}, {ki.shape})")
    check_robot_controller(fmu, n)
    xml_bytes, _ = _read_model_description(fmu)
    values = dict(zip(gain_names(n), [*kp.ravel(), *kv.ravel(), *ki.ravel()], strict=True))
    if circle is not None:
        circle = tuple(float(x) for x in circle)
        if len(circle) != len(CIRCLE_NAMES) or not all(np.isfinite(circle)):
            raise FmuError(f"the reference circle must be {len(CIRCLE_NAMES)} finite numbers "
                           f"({', '.join(CIRCLE_NAMES)}), got {circle}")
        values.update(zip(CIRCLE_NAMES, circle, strict=True))
    new_xml = set_start_values(xml_bytes.decode("utf-8"), values).encode("utf-8")
    replacements = {
        MODEL_DESCRIPTION: new_xml,
        GAINS_ENTRY: json.dumps({"Kp": kp.tolist(), "Kv": kv.tolist(), "Ki": ki.tolist(),
                                 **({"circle": list(circle)} if circle is not None else {})
                                 }).encode(),
        DESIGN_ENTRY: (json.dumps(record or {}, indent=2) + "\n").encode(),
    }
    remove_stale_partials(fmu)
    tmp = partial_path(fmu)
    try:
        try:
            _write_archive(fmu, tmp, replacements)
        except OSError as exc:
            raise OutputError(f"cannot write the controller FMU {fmu}: {exc.strerror or exc} "
                              f"writing {tmp.name}; it was not changed") from None
        written = read_robot_gains(tmp)
        if not all(np.array_equal(written[g], m) for g, m in
                   (("Kp", kp), ("Kv", kv), ("Ki", ki))):
            raise FmuError(f"{fmu}: the start values did not round-trip: {written}")
        if circle is not None and read_robot_circle(tmp) != circle:
            raise FmuError(f"{fmu}: the circle's start values did not round-trip: "
                           f"{read_robot_circle(tmp)} (written {circle})")
        problems = _validate(tmp)
        if problems:
            raise FmuError(f"{fmu}: fmpy validation of the new FMU failed: {problems}")
        replace_atomically(tmp, fmu, "the controller FMU")
    finally:
        if tmp.exists():
            tmp.unlink()
