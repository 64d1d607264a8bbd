"""The shipped robot files read and integrated by Pinocchio, independently of fmu_src/robot.

Pinocchio's MJCF reader wants one root body and keeps gravity at -z whatever <option gravity>
says: `wrapped_copy` moves everything under <worldbody> into one fixed body (in a temporary
copy, never in the shipped file) and `PinocchioRobot` sets model.gravity from the file's own
attribute. The closures (which Pinocchio's reader would turn into soft constraint models) are
rebuilt here from the site frames: Phi = p_site1 - p_site2, Phi_q from the frame Jacobians,
gamma from the frames' classical accelerations at q'' = 0; the DAE is integrated through a KKT
solve with Baumgarte stabilisation by scipy's DOP853 at tight tolerances.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
from lxml import etree
from scipy.integrate import solve_ivp

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def wrapped_copy(src: Path, out_dir: Path) -> Path:
    """A copy of the MJCF file with one fixed root body holding the chains and the world
    sites, without equality, actuator and keyframe sections (Pinocchio's reader's needs)."""
    tree = etree.parse(str(src))
    root = tree.getroot()
    world = root.find("worldbody")
    base = etree.Element("body", name="fixed_base")
    for child in list(world):
        if isinstance(child.tag, str) and child.tag in ("body", "site"):
            world.remove(child)
            base.append(child)
    world.append(base)
    for tag in ("equality", "actuator", "keyframe"):
        for el in root.findall(tag):
            root.remove(el)
    out = out_dir / f"wrapped_{Path(src).name}"
    tree.write(str(out))
    return out


class PinocchioRobot:
    """Pinocchio's model of a robot file, with the file's closures, motors and damping read
    from the XML here (not through fmu_src/robot)."""

    def __init__(self, src: Path, out_dir: Path) -> None:
        xml = etree.parse(str(src)).getroot()
        self.model = pin.buildModelFromMJCF(str(wrapped_copy(src, out_dir)))
        self.data = self.model.createData()
        option = xml.find("option")
        g = [0.0, 0.0, -9.81]
        if option is not None and option.get("gravity"):
            g = [float(v) for v in option.get("gravity").split()]
        self.model.gravity = pin.Motion(np.array(g), np.zeros(3))
        self.joint_names = [n for n in self.model.names[1:]]
        index = {n: i for i, n in enumerate(self.joint_names)}
        self.damping = np.zeros(self.model.nv)
        for el in xml.find("worldbody").iter("joint"):
            self.damping[index[el.get("name")]] = float(el.get("damping", "0"))
        self.closures = [(self.model.getFrameId(c.get("site1")),
                          self.model.getFrameId(c.get("site2"))) for c in xml.iter("connect")]
        self.b = np.zeros((self.model.nv, 0))
        cols = []
        for el in xml.iter("motor"):
            col = np.zeros(self.model.nv)
            col[index[el.get("joint")]] = float(el.get("gear", "1").split()[0])
            cols.append(col)
        self.b = np.array(cols).T
        self.ee = self.model.getFrameId("end_effector")

    # ------------------------------------------------------------------ terms
    def mass_matrix(self, q) -> np.ndarray:
        m = pin.crba(self.model, self.data, np.asarray(q, dtype=float)).copy()
        return np.triu(m) + np.triu(m, 1).T

    def bias(self, q, v) -> np.ndarray:
        """C(q, v) v + g(q) (Pinocchio's nonLinearEffects)."""
        return pin.nonLinearEffects(self.model, self.data, np.asarray(q, dtype=float),
                                    np.asarray(v, dtype=float)).copy()

    def gravity(self, q) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data,
                                             np.asarray(q, dtype=float)).copy()

    def frame_position(self, q, fid: int) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        pin.updateFramePlacements(self.model, self.data)
        return self.data.oMf[fid].translation.copy()

    def frame_jacobian(self, q, fid: int) -> np.ndarray:
        """6 x n in the local-world-aligned frame (linear rows first)."""
        return pin.computeFrameJacobian(self.model, self.data, np.asarray(q, dtype=float), fid,
                                        LWA).copy()

    def frame_bias_acceleration(self, q, v, fid: int) -> np.ndarray:
        """Classical linear acceleration of the frame's origin at q'' = 0."""
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        pin.forwardKinematics(self.model, self.data, q, v, np.zeros_like(v))
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameClassicalAcceleration(self.model, self.data, fid, LWA).linear.copy()

    def closure(self, q) -> np.ndarray:
        return np.concatenate([(self.frame_position(q, a) - self.frame_position(q, b))[:2]
                               for a, b in self.closures])

    def closure_jacobian(self, q) -> np.ndarray:
        return np.vstack([(self.frame_jacobian(q, a) - self.frame_jacobian(q, b))[:2]
                          for a, b in self.closures])

    def closure_bias(self, q, v) -> np.ndarray:
        return np.concatenate([(self.frame_bias_acceleration(q, v, a)
                                - self.frame_bias_acceleration(q, v, b))[:2]
                               for a, b in self.closures])

    def accelerations(self, q, v, u, baumgarte: float = 0.0) -> np.ndarray:
        """q''; see accelerations_and_forces."""
        return self.accelerations_and_forces(q, v, u, baumgarte)[0]

    def accelerations_and_forces(self, q, v, u, baumgarte: float = 0.0):
        """q'' from [[M, -Phi_q^T], [Phi_q, 0]] [q''; lambda] = [B u - nle - D v; -gamma - ...]
        with Baumgarte terms 2 a Phi' + a^2 Phi on the constraint row."""
        n = self.model.nv
        jac = self.closure_jacobian(q)
        m = jac.shape[0]
        kkt = np.zeros((n + m, n + m))
        kkt[:n, :n] = self.mass_matrix(q)
        kkt[:n, n:] = -jac.T
        kkt[n:, :n] = jac
        rhs = np.concatenate([
            self.b @ np.asarray(u, dtype=float) - self.bias(q, v) - self.damping * v,
            -self.closure_bias(q, v) - 2.0 * baumgarte * jac @ v
            - baumgarte**2 * self.closure(q)])
        sol = np.linalg.solve(kkt, rhs)
        return sol[:n], sol[n:]

    def integrate(self, q0, v0, u, times, baumgarte: float = 20.0) -> np.ndarray:
        """Joint positions at `times` (rows) of the DAE from a consistent (q0, v0), u held."""
        n = self.model.nv

        def f(_t, y):
            return np.concatenate([y[n:], self.accelerations(y[:n], y[n:], u, baumgarte)])

        sol = solve_ivp(f, (0.0, times[-1]), np.concatenate([q0, v0]), method="DOP853",
                        t_eval=times, rtol=1e-12, atol=1e-13)
        assert sol.success, sol.message
        return sol.y[:n].T
