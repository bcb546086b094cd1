"""Reference frames, rotations, Euler-rate maps and quaternions.

Conventions, stated once for the whole package:

* World frame: local NED (x north, y east, z down). Gravity is ``+g`` along world z.
* Body frame: FRD (x forward, y right, z down), origin at the centre of gravity.
* Attitude: ZYX (yaw psi, pitch theta, roll phi) Euler angles, ``R = Rz(psi) Ry(theta) Rx(phi)``,
  which maps body-frame vectors to world-frame vectors (``v_world = R v_body``).
* Quaternions are scalar-first ``q = [qw, qx, qy, qz]``, Hamilton product, same body-to-world sense.
"""

from __future__ import annotations

import sympy as sp

__all__ = [
    "COS_THETA_GUARD",
    "body_rates_from_euler_rates",
    "euler_rates_from_body_rates",
    "guarded_cos",
    "quat_multiply",
    "quat_rate",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_from_quat",
    "rotation_zyx",
    "skew",
]

#: Smallest |cos(theta)| the exact Euler-rate map divides by. At theta = +-90 degrees the map
#: is singular; where |cos(theta)| is below the guard the models use +COS_THETA_GUARD in its
#: place (whatever the sign of cos(theta)), so every implementation returns the same large but
#: finite numbers instead of dividing by zero.
COS_THETA_GUARD = sp.Rational(1, 10**6)


def rot_x(a: sp.Expr) -> sp.Matrix:
    """Elementary rotation about x by angle ``a`` (right hand), mapping rotated-frame vectors out."""
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: sp.Expr) -> sp.Matrix:
    """Elementary rotation about y by angle ``a`` (right hand)."""
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: sp.Expr) -> sp.Matrix:
    """Elementary rotation about z by angle ``a`` (right hand)."""
    c, s = sp.cos(a), sp.sin(a)
    return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rotation_zyx(phi: sp.Expr, theta: sp.Expr, psi: sp.Expr) -> sp.Matrix:
    """Body-to-world rotation of the ZYX Euler sequence: yaw about z, then pitch, then roll."""
    return rot_z(psi) * rot_y(theta) * rot_x(phi)


def skew(w: sp.Matrix) -> sp.Matrix:
    """Cross-product matrix: ``skew(w) * v == w.cross(v)``."""
    return sp.Matrix([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def body_rates_from_euler_rates(phi: sp.Expr, theta: sp.Expr, rates: sp.Matrix) -> sp.Matrix:
    """Body rates (p, q, r) from ZYX Euler-angle rates (phi', theta', psi').

    Each Euler rate is carried into the body frame through the rotations that follow it:
    ``w = e1 phi' + Rx(phi)^T e2 theta' + (Ry(theta) Rx(phi))^T e3 psi'``.
    """
    e1, e2, e3 = sp.eye(3).col(0), sp.eye(3).col(1), sp.eye(3).col(2)
    w = e1 * rates[0] + rot_x(phi).T * e2 * rates[1] + (rot_y(theta) * rot_x(phi)).T * e3 * rates[2]
    return sp.simplify(w)


def guarded_cos(theta: sp.Expr) -> sp.Expr:
    """cos(theta), with magnitudes below :data:`COS_THETA_GUARD` replaced by the guard.

    Assumption made visible: the Euler-angle models are not valid at theta = +-90 degrees. The
    guard keeps the generated code's behaviour there defined (finite, sign of the guard positive).
    """
    c = sp.cos(theta)
    return sp.Piecewise((c, sp.Abs(c) >= COS_THETA_GUARD), (COS_THETA_GUARD, True))


def euler_rates_from_body_rates(phi: sp.Expr, theta: sp.Expr, w: sp.Matrix) -> sp.Matrix:
    """Exact inverse of :func:`body_rates_from_euler_rates`, singular at cos(theta) = 0.

    The division by cos(theta) goes through :func:`guarded_cos`.
    """
    ct = guarded_cos(theta)
    sphi, cphi, st = sp.sin(phi), sp.cos(phi), sp.sin(theta)
    p, q, r = w
    return sp.Matrix(
        [
            p + (sphi * q + cphi * r) * st / ct,
            cphi * q - sphi * r,
            (sphi * q + cphi * r) / ct,
        ]
    )


def quat_multiply(a: sp.Matrix, b: sp.Matrix) -> sp.Matrix:
    """Hamilton product ``a (x) b`` of scalar-first quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return sp.Matrix(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def rotation_from_quat(q: sp.Matrix) -> sp.Matrix:
    """Body-to-world rotation of a unit quaternion (polynomial form, no trigonometry).

    Assumes ``|q| = 1``: the polynomial is the rotation only on the unit sphere, which is why
    the quaternion model's integrator renormalizes.
    """
    w, x, y, z = q
    return sp.Matrix(
        [
            [1 - 2 * (y**2 + z**2), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x**2 + z**2), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x**2 + y**2)],
        ]
    )


def quat_rate(q: sp.Matrix, w: sp.Matrix) -> sp.Matrix:
    """Attitude kinematics ``q' = q (x) [0, w] / 2`` with body rates ``w``."""
    return quat_multiply(q, sp.Matrix([0, w[0], w[1], w[2]])) / 2
