"""The generic robot controller per evaluation, native C vs fmu_src/robot/control.py, per robot.

Run: .venv/bin/python benchmarks/bench_robot_controller.py [--steps N]
- native: the <Model>Controller FMU built by fmu_src/native/robot_build.py, timed from C
  (benchmarks/c/time_fmu_steps.c: set the measurements, get every output, doStep; no Python
  in the loop), the measurements moving by 0.002 sin(t + i) around the keyframe;
- Python: the same evaluation (reference_at + control_law) with control.py in-process;
- the native build time of the controller FMU.
The circle: radius 0.02 m about the default centre (the default radius leaves the workspace).
One evaluation = the reference's task Newton, the passive reconstruction's Newton, the
reduced terms and the law.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from bench_native import time_from_c, timer_program

from fmu_src.native.robot_build import build_robot_native
from fmu_src.robot import control, interface
from fmu_src.robot.model import load_model

ROBOTS = Path(__file__).resolve().parent.parent / "fmu_src" / "robots"
H = 1e-3
# the default circle (radius 0.1 x the length scale) leaves the five-bar's and the 3-RRR's
# workspace; the benchmark's robots carry this radius about the same centre
RADIUS = 0.02


def with_small_circle(path: Path, work: Path) -> Path:
    """A copy of the robot file whose <custom> reference_circle has radius RADIUS."""
    circle = interface.default_reference_circle(load_model(path))
    text = path.read_text()
    custom = (f'  <custom><numeric name="reference_circle" data="{circle.center_x!r} '
              f'{circle.center_y!r} {RADIUS!r} 1 0"/></custom>\n</mujoco>')
    copy = work / path.name
    copy.write_text(text.replace("</mujoco>", custom))
    return copy


def python_per_call(model, steps: int) -> float:
    """[s] per evaluation of control.py, the measurements moving as in time_fmu_steps.c."""
    start = {v.name: v.start for v in interface.controller_variables(model)}
    circle = control.Circle(*(start[n] for n in ("center_x", "center_y", "radius", "rate",
                                                   "phase")))
    guess = [start[f"{model.joints[k].name}_start"] for k in model.passive]
    q_start = control.start_posture(model, guess)
    state = control.reference_start(model, q_start)
    label = state.labels[1]
    passive = [q_start[k] for k in model.passive]
    na = len(model.actuated)
    eye = [[1.0 if i == j else 0.0 for j in range(na)] for i in range(na)]
    kp = [[1.5 * v for v in row] for row in eye]
    kv = [[2.5 * v for v in row] for row in eye]
    ki = [[0.0] * na for _ in range(na)]
    lo, hi = control.ctrl_limits(model)
    base = [model.qpos0[k] for k in model.actuated] + [0.0] * na
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * H
        u = [b + 0.002 * math.sin(t + i) for i, b in enumerate(base)]
        ref = control.reference_at(model, circle, t, state)
        state = ref.state
        out = control.control_law(model, kp, kv, ki, u[:na], u[na:], passive, label,
                                  *ref.actuated(model), [0.0] * na, lo, hi)
        passive = [out.q[j] for j in model.passive]
    return (time.perf_counter() - t0) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_robot_controller_") as tmp:
        work = Path(tmp)
        exe = timer_program(work)
        print(f"{'robot':22s} {'native [us]':>12s} {'control.py [us]':>16s} "
              f"{'ratio':>7s} {'build [s]':>10s}")
        for name in ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml"):
            path = with_small_circle(ROBOTS / name, work)
            model = load_model(path)
            t0 = time.perf_counter()
            fmu = build_robot_native(path, "controller", work / f"{name}.fmu")
            build = time.perf_counter() - t0
            act = [model.joints[k].name for k in model.actuated]
            inputs = act + [f"{j}_rate" for j in act]
            outputs = [v.name for v in interface.controller_variables(model)
                       if v.causality == interface.OUTPUT]
            native = time_from_c(exe, fmu, work / f"{name}.unzip", "get-then-step", inputs,
                                 outputs)
            python = python_per_call(model, min(args.steps, 1000))
            print(f"{name:22s} {native * 1e6:12.2f} {python * 1e6:16.1f} "
                  f"{python / native:7.0f} {build:10.2f}")


if __name__ == "__main__":
    main()
