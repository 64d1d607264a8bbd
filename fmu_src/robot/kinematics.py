"""Kinematics of a planar robot model: poses, sites, closure Phi (paper eq. 5), Phi_q, gamma.

This is the scalar core: only +, -, *, /, sin, cos and plain lists, branching on the model
only (never on q), so that the same functions can be traced with CasADi SX or SymPy to
generate the C back-end (pass the tracer's sin and cos to `frames`). Numeric linear algebra
(Newton, KKT, S) lives in reduction.py and dynamics.py.

Frames. A body's frame is its parent's composed with the file offset (pos, angle), then with
each of its joints in order (MJCF's rule): a hinge with anchor c (body frame) and sign s turns
the frame by s (q - ref) about the world point A = o + R(theta) c; a slide with unit axis u
translates it by R(theta) u (q - ref).

Jacobians (planar screw columns). For a point P on body b and a joint k that moves b:
hinge  dP/dq_k = s_k perp(P - A_k), dtheta_b/dq_k = s_k;  slide  dP/dq_k = R u_k, 0;
perp(x, y) = (-y, x). Joints that do not move b give zero columns.

Velocity-product terms (gamma, eq. 5 differentiated twice). With q'' = 0 a point P fixed in a
body with angular rate w and origin O has acceleration a_P = a_O - w^2 (P - O) (no angular
acceleration bias in the plane). Through a hinge the anchor carries the acceleration; through a
slide the origin gains -w^2 u d + 2 w d' perp(u) (Coriolis). `motion` propagates these down
the tree, so gamma = a_site1 - a_site2 = (d/dt Phi_q) q'.
"""

from __future__ import annotations

import math

from .model import RobotModel

# ---------------------------------------------------------------------- the tree passes


def frames(model: RobotModel, q, sin=math.sin, cos=math.cos):
    """Positions pass: (poses, offsets, joint_data).

    poses[b] = (x, y, theta, cos theta, sin theta) of body b's frame in the world;
    offsets[b] = world vector from the parent's frame origin to b's frame before its joints;
    joint_data[k] = hinge (Ax, Ay, rax, ray, rpx, rpy): anchor A, A - origin before the turn,
    origin after the turn - A; slide (ux, uy, d): world axis and displacement q - ref.
    """
    poses: list = [None] * len(model.bodies)
    offsets: list = [None] * len(model.bodies)
    jd: list = [None] * len(model.joints)
    for b, body in enumerate(model.bodies):
        if body.parent < 0:
            x, y, th, c, s = 0.0, 0.0, 0.0, 1.0, 0.0
        else:
            x, y, th, c, s = poses[body.parent]
        px, py = body.pos
        rx, ry = c * px - s * py, s * px + c * py
        x, y = x + rx, y + ry
        offsets[b] = (rx, ry)
        if body.angle != 0.0:
            th = th + body.angle
            c, s = cos(th), sin(th)
        for k in body.joints:
            joint = model.joints[k]
            if joint.kind == "hinge":
                jx, jy = joint.pos
                if jx == 0.0 and jy == 0.0:
                    th = th + joint.axis[0] * (q[k] - joint.ref)
                    c, s = cos(th), sin(th)
                    jd[k] = (x, y, 0.0, 0.0, 0.0, 0.0)
                    continue
                rax, ray = c * jx - s * jy, s * jx + c * jy
                ax_, ay_ = x + rax, y + ray
                th = th + joint.axis[0] * (q[k] - joint.ref)
                c, s = cos(th), sin(th)
                rpx, rpy = -(c * jx - s * jy), -(s * jx + c * jy)
                x, y = ax_ + rpx, ay_ + rpy
                jd[k] = (ax_, ay_, rax, ray, rpx, rpy)
            else:
                ux0, uy0 = joint.axis
                ux, uy = c * ux0 - s * uy0, s * ux0 + c * uy0
                d = q[k] - joint.ref
                x, y = x + ux * d, y + uy * d
                jd[k] = (ux, uy, d)
        poses[b] = (x, y, th, c, s)
    return poses, offsets, jd


def motion(model: RobotModel, fr, qd):
    """Velocity pass over `frames`: per body (vx, vy, w, ax, ay), the origin's velocity, the
    body's angular rate and the origin's acceleration at q'' = 0 (velocity-product part)."""
    _, offsets, jd = fr
    out: list = [None] * len(model.bodies)
    for b, body in enumerate(model.bodies):
        if body.parent < 0:
            vx, vy, w, ax, ay = 0.0, 0.0, 0.0, 0.0, 0.0
        else:
            vx, vy, w, ax, ay = out[body.parent]
        rx, ry = offsets[b]
        w2 = w * w
        vx, vy = vx - w * ry, vy + w * rx
        ax, ay = ax - w2 * rx, ay - w2 * ry
        for k in body.joints:
            joint = model.joints[k]
            if joint.kind == "hinge":
                _, _, rax, ray, rpx, rpy = jd[k]
                if joint.pos[0] == 0.0 and joint.pos[1] == 0.0:
                    w = w + joint.axis[0] * qd[k]
                    continue
                w2 = w * w
                vx, vy = vx - w * ray, vy + w * rax  # anchor
                ax, ay = ax - w2 * rax, ay - w2 * ray
                w = w + joint.axis[0] * qd[k]
                w2 = w * w
                vx, vy = vx - w * rpy, vy + w * rpx  # origin after the turn
                ax, ay = ax - w2 * rpx, ay - w2 * rpy
            else:
                ux, uy, d = jd[k]
                v = qd[k]
                ax = ax - w * w * ux * d - 2.0 * w * v * uy
                ay = ay - w * w * uy * d + 2.0 * w * v * ux
                vx, vy = vx - w * uy * d + ux * v, vy + w * ux * d + uy * v
        out[b] = (vx, vy, w, ax, ay)
    return out


# ---------------------------------------------------------------------- points


def point_position(fr, body: int, local) -> tuple:
    """World position of a point given in body `body`'s frame (body -1: the world)."""
    if body < 0:
        return local[0], local[1]
    x, y, _, c, s = fr[0][body]
    lx, ly = local
    return x + c * lx - s * ly, y + s * lx + c * ly


def point_jacobian(model: RobotModel, fr, body: int, px, py) -> tuple[list, list]:
    """(rows dx/dq, dy/dq) of the world point (px, py) fixed in `body` (planar screw columns)."""
    n = len(model.joints)
    jx, jy = [0.0] * n, [0.0] * n
    if body < 0:
        return jx, jy
    jd = fr[2]
    for k in model.ancestors[body]:
        joint = model.joints[k]
        if joint.kind == "hinge":
            s = joint.axis[0]
            jx[k], jy[k] = -s * (py - jd[k][1]), s * (px - jd[k][0])
        else:
            jx[k], jy[k] = jd[k][0], jd[k][1]
    return jx, jy


def angle_jacobian(model: RobotModel, body: int) -> list:
    """d theta_body / dq: the hinge signs of the joints that move the body (constant)."""
    row = [0.0] * len(model.joints)
    if body >= 0:
        for k in model.ancestors[body]:
            if model.joints[k].kind == "hinge":
                row[k] = model.joints[k].axis[0]
    return row


def point_bias_acceleration(fr, mo, body: int, px, py) -> tuple:
    """Acceleration at q'' = 0 of the world point (px, py) fixed in `body`:
    a_O - w^2 (P - O)."""
    if body < 0:
        return 0.0, 0.0
    x, y = fr[0][body][0], fr[0][body][1]
    _, _, w, ax, ay = mo[body]
    w2 = w * w
    return ax - w2 * (px - x), ay - w2 * (py - y)


# ---------------------------------------------------------------------- public functions


def body_poses(model: RobotModel, q, sin=math.sin, cos=math.cos) -> list[tuple]:
    """(x, y, theta) of every body's frame in the world, in body order."""
    return [(p[0], p[1], p[2]) for p in frames(model, q, sin, cos)[0]]


def site_positions(model: RobotModel, q, sin=math.sin, cos=math.cos) -> list[tuple]:
    """World (x, y) of every site, in site order."""
    fr = frames(model, q, sin, cos)
    return [point_position(fr, s.body, s.pos) for s in model.sites]


def closure_from_frames(model: RobotModel, fr) -> list:
    """Phi = [site1 - site2 for each connect], two rows (x, y) each (paper eq. 5) [m]."""
    out = []
    for i1, i2 in model.closures:
        s1, s2 = model.sites[i1], model.sites[i2]
        x1, y1 = point_position(fr, s1.body, s1.pos)
        x2, y2 = point_position(fr, s2.body, s2.pos)
        out += [x1 - x2, y1 - y2]
    return out


def closure_jacobian_from_frames(model: RobotModel, fr) -> list[list]:
    """Phi_q (m x n) = J_site1 - J_site2 per connect."""
    rows = []
    for i1, i2 in model.closures:
        s1, s2 = model.sites[i1], model.sites[i2]
        p1 = point_position(fr, s1.body, s1.pos)
        p2 = point_position(fr, s2.body, s2.pos)
        a = point_jacobian(model, fr, s1.body, *p1)
        b = point_jacobian(model, fr, s2.body, *p2)
        rows.append([u - v for u, v in zip(a[0], b[0], strict=True)])
        rows.append([u - v for u, v in zip(a[1], b[1], strict=True)])
    return rows


def closure_bias_from_frames(model: RobotModel, fr, mo) -> list:
    """gamma = (d/dt Phi_q) q' = a_site1 - a_site2 at q'' = 0."""
    out = []
    for i1, i2 in model.closures:
        s1, s2 = model.sites[i1], model.sites[i2]
        a1 = point_bias_acceleration(fr, mo, s1.body, *point_position(fr, s1.body, s1.pos))
        a2 = point_bias_acceleration(fr, mo, s2.body, *point_position(fr, s2.body, s2.pos))
        out += [a1[0] - a2[0], a1[1] - a2[1]]
    return out


def closure(model: RobotModel, q, sin=math.sin, cos=math.cos) -> list:
    """Phi(q) (m,) [m]."""
    return closure_from_frames(model, frames(model, q, sin, cos))


def closure_jacobian(model: RobotModel, q, sin=math.sin, cos=math.cos) -> list[list]:
    """Phi_q(q) (m x n)."""
    return closure_jacobian_from_frames(model, frames(model, q, sin, cos))


def closure_bias(model: RobotModel, q, qd, sin=math.sin, cos=math.cos) -> list:
    """gamma(q, q') = (d/dt Phi_q) q' (m,), so that Phi'' = Phi_q q'' + gamma."""
    fr = frames(model, q, sin, cos)
    return closure_bias_from_frames(model, fr, motion(model, fr, qd))


def end_effector_pose(model: RobotModel, q, sin=math.sin, cos=math.cos) -> tuple:
    """(x_E, y_E, phi_E): the end_effector site and the orientation of its body [m, rad]."""
    fr = frames(model, q, sin, cos)
    site = model.sites[model.end_effector]
    x, y = point_position(fr, site.body, site.pos)
    return x, y, (fr[0][site.body][2] if site.body >= 0 else 0.0)


def end_effector_jacobian(model: RobotModel, q, sin=math.sin, cos=math.cos) -> list[list]:
    """Rows d(x_E, y_E, phi_E)/dq (3 x n)."""
    return end_effector_jacobian_from_frames(model, frames(model, q, sin, cos))


def end_effector_jacobian_from_frames(model: RobotModel, fr) -> list[list]:
    """end_effector_jacobian from a positions pass."""
    site = model.sites[model.end_effector]
    p = point_position(fr, site.body, site.pos)
    jx, jy = point_jacobian(model, fr, site.body, *p)
    return [jx, jy, angle_jacobian(model, site.body)]
