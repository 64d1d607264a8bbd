"""Cost of the generic plant's communication point, per shipped robot (docs/robots.md,
"Generic FMUs"): the outputs computed from the evaluation that checks the point
(simulation.plant_outputs), that evaluation itself, PlanarDAE's 1 ms step with its outputs,
and `<Model>Plant.fmu` (pythonfmu) stepped 1 ms with every output read through fmpy.

Run: .venv/bin/python benchmarks/bench_robot_plant_fmu.py   (builds the plants in a temp dir)
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from bench_robot_model import ROBOTS, per_call  # noqa: E402
from fmu_helpers import Instance  # noqa: E402

from fmu_src.robot import load_model  # noqa: E402
from fmu_src.robot.interface import plant_output_names  # noqa: E402
from fmu_src.robot.simulation import PlanarDAE, plant_outputs  # noqa: E402
from fmu_src.robot_build import build_robot_fmus  # noqa: E402

H = 1e-3


def robot(name: str, out: Path) -> dict[str, float]:
    model = load_model(ROBOTS / name)
    dae = PlanarDAE(model, refuse_serial=True)
    dae.initialise()
    u = np.full(len(model.actuated), 1e-3)
    y, guess, names = dae._y.copy(), list(dae._passive), plant_output_names(model)
    red, _, fr = dae._evaluate(y, guess)
    (fmu,) = build_robot_fmus(ROBOTS / name, out, kinds=("plant",))
    plant = Instance(fmu, "bench")
    plant.initialise()
    plant.fmu.setReal([plant.vr[a.name] for a in model.actuators], list(u))
    vrs = [plant.vr[n] for n in names]

    def fmu_step() -> None:
        plant.step(H)
        plant.fmu.getReal(vrs)

    rows = {
        "evaluation at the point": per_call(lambda: dae._evaluate(y, guess)),
        "outputs from it": per_call(lambda: plant_outputs(model, fr, red, u, names)),
        "PlanarDAE step 1 ms + outputs": per_call(lambda: dae.step(u, H), 1.0),
        "FMU step 1 ms + all outputs": per_call(fmu_step, 1.0),
    }
    plant.close()
    return rows


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="bench_robot_plant_") as tmp:
        for name in ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml"):
            print(f"{name}:")
            for k, v in robot(name, Path(tmp)).items():
                print(f"  {k:32s} {v:9.1f} us")


if __name__ == "__main__":
    main()
