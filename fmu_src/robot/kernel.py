"""The generated Python of a robot's model, bound to one model's parameter values.

fmu_src/robot/codegen_python.py writes a module of straight-line functions from the CasADi
SX functions the C back-end comes from (the plant's closure, reduced terms and outputs'
terms; the controller's kinematics and bias); the pythonfmu robot FMUs bundle it, and
PlanarDAE and control.py evaluate through a Kernel when given one (the scalar core stays the
reference: without a kernel they run it, and the tests hold the two together).

A Kernel checks that the module belongs to the model (sizes, partition, parameter names, in
order) and picks, as robot_plant.c does, the functions specialised to the built parameter
values while every parameter is bit for bit the built one, else the run-time-p versions with
the model's values. No casadi at run time: the module needs only `math`.

Shapes: every function returns dense tuples, matrices column-major; the methods here turn
the matrices the callers index into lists of rows.
"""

from __future__ import annotations

from .errors import RobotError, SingularConfiguration
from .model import RobotModel, parameters


def _rows(flat, nrows: int, ncols: int) -> list[list[float]]:
    """Rows of a column-major flat matrix."""
    return [list(flat[i::nrows]) for i in range(nrows)] if ncols else [[] for _ in range(nrows)]


def _bits(values) -> list[str]:
    return [float(v).hex() for v in values]


class Kernel:
    """The generated functions of `module` evaluated at `model`'s parameters."""

    def __init__(self, module, model: RobotModel) -> None:
        signature = getattr(module, "STRUCTURE", None)
        expected = {"name": model.name, "nq": model.nq, "nc": model.nc,
                    "actuated": list(model.actuated), "passive": list(model.passive),
                    "joints": list(model.joint_names), "parameters": list(parameters(model))}
        if signature != expected:
            raise RobotError(f"the generated kernel {getattr(module, '__name__', module)} was "
                             f"not generated for robot {model.name} (its structure differs); "
                             "rebuild the FMU")
        values = [float(v) for v in parameters(model).values()]
        self.built = _bits(values) == _bits(module.BUILT)
        self.p = values
        suffix = "_built" if self.built else ""
        self.model = model
        self._closure = getattr(module, f"closure{suffix}")
        self._reduced = getattr(module, f"reduced{suffix}")
        self._outputs = getattr(module, f"outputs{suffix}")
        self._stage = getattr(module, f"stage{suffix}")
        self._point = getattr(module, f"point{suffix}")
        self._kin = getattr(module, f"kin{suffix}")
        self._bias = getattr(module, f"bias{suffix}")
        self._task_step = getattr(module, f"task_step{suffix}")
        self._task_point = getattr(module, f"task_point{suffix}")
        self._law = getattr(module, f"law{suffix}")
        self.n, self.m, self.na = model.nq, model.nc, len(model.actuated)

    def functions(self, *names: str) -> tuple:
        """The chosen (built or run-time-p) generated functions by name, each called as
        f(..., kernel.p) and raising ZeroDivisionError where Phi_p or M~ is singular: for
        the hot loops, without a method call around each evaluation."""
        return tuple(getattr(self, f"_{name}") for name in names)

    # ------------------------------------------------------------------ the plant's
    def closure(self, q) -> tuple[tuple, tuple]:
        """(Phi [m], Phi_p column-major [m x m]) at q."""
        return self._closure(q, self.p)

    def reduced(self, q, qd_a) -> tuple:
        """(M~ col-major, V~, G~, F~ q_a', q' [n], Phi_p col-major) at q on the closure.
        SingularConfiguration where the traced solve with Phi_p divides by zero."""
        try:
            return self._reduced(q, qd_a, self.p)
        except ZeroDivisionError:
            raise self._singular(q) from None

    def _singular(self, q) -> SingularConfiguration:
        return SingularConfiguration(
            f"robot {self.model.name}: Phi_p is singular at q = {[float(v) for v in q]} (a "
            "parallel singularity): the passive rates are not determined there")

    def stage(self, q, qd_a, u) -> tuple:
        """(q_a'', q', (det Phi_p,), (prod of Phi_p's column norms,)) at q on the closure
        with the inputs u (codegen_python.stage_function)."""
        try:
            return self._stage(q, qd_a, u, self.p)
        except ZeroDivisionError:
            raise self._singular(q) from None

    def point(self, q, qd_a, u) -> tuple:
        """The communication point's outputs but the singular values
        (codegen_python.point_function; matrices column-major)."""
        try:
            return self._point(q, qd_a, u, self.p)
        except ZeroDivisionError:
            raise self._singular(q) from None

    def outputs(self, q, qd) -> tuple:
        """(M col-major [n x n], V + G + F q', Phi_q col-major [m x n], gamma, Phi,
        (x_E, y_E, phi_E), J_E col-major [3 x n], (U,))."""
        return self._outputs(q, qd, self.p)

    # ------------------------------------------------------------------ the controller's
    def kin(self, q) -> tuple[tuple, tuple, list[list[float]]]:
        """(Phi, E (x_E, y_E[, phi_E]), A = [Phi_q; J_E rows] as rows, angle row unscaled)."""
        phi, e, a = self._kin(q, self.p)
        return phi, e, _rows(a, self.n, self.n)

    def bias(self, q, qd) -> tuple:
        """[gamma; a_E at q'' = 0] (the angle row 0)."""
        return self._bias(q, qd, self.p)[0]


__all__ = ["Kernel"]
