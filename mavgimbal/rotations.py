"""Plain-float rotation helpers (3x3 matrices as row tuples, quaternions (w, x, y, z), Z-Y-X Euler).

Per-sample code uses these rather than numpy: on 3-vectors numpy's call overhead costs more than the
arithmetic.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    import numpy as np

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
Quat = tuple[float, float, float, float]


def rot_x(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))


def rot_y(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))


def rot_z(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def matmul(a: Mat3, b: Mat3) -> Mat3:
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = a
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = b
    return ((a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22),
            (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22),
            (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22))


def transpose(a: Mat3) -> Mat3:
    return ((a[0][0], a[1][0], a[2][0]), (a[0][1], a[1][1], a[2][1]), (a[0][2], a[1][2], a[2][2]))


def mul_vec(a: Mat3, v: Vec3) -> Vec3:
    return (a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
            a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
            a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2])


def mul_vec_t(a: Mat3, v: Vec3) -> Vec3:
    """transpose(a) @ v without building the transpose."""
    return (a[0][0] * v[0] + a[1][0] * v[1] + a[2][0] * v[2],
            a[0][1] * v[0] + a[1][1] * v[1] + a[2][1] * v[2],
            a[0][2] * v[0] + a[1][2] * v[1] + a[2][2] * v[2])


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def euler_to_matrix(roll: float, pitch: float, yaw: float) -> Mat3:
    """Z-Y-X Euler -> rotation matrix child -> parent (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr))


def matrix_to_euler(r: Mat3) -> Vec3:
    """Rotation matrix -> Z-Y-X (roll, pitch, yaw)."""
    sp = -r[2][0]
    sp = 1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp)
    return (math.atan2(r[2][1], r[2][2]), math.asin(sp), math.atan2(r[1][0], r[0][0]))


def euler_to_quat(roll: float, pitch: float, yaw: float) -> Quat:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quat_to_euler(q: Quat) -> Vec3:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    sp = 2 * (w * y - z * x)
    sp = 1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp)
    return (roll, math.asin(sp), math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def quat_mul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def quat_integrate(q: Quat, wx: float, wy: float, wz: float, dt: float) -> Quat:
    """`q` turned by the body rate (wx, wy, wz) rad/s held for `dt` s, renormalised: the strapdown
    step, exact for a constant rate over the interval (q ⊗ exp(½ ω dt))."""
    w2 = wx * wx + wy * wy + wz * wz
    if w2 <= 1e-24:
        return q
    qw, qx, qy, qz = q
    wn = math.sqrt(w2)
    h = 0.5 * wn * dt
    c = math.cos(h)
    s = math.sin(h) / wn
    sx, sy, sz = s * wx, s * wy, s * wz
    qw, qx, qy, qz = (qw * c - qx * sx - qy * sy - qz * sz, qw * sx + qx * c + qy * sz - qz * sy,
                      qw * sy - qx * sz + qy * c + qz * sx, qw * sz + qx * sy - qy * sx + qz * c)
    n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (qw * n, qx * n, qy * n, qz * n)


def quat_to_matrix(q: Quat) -> Mat3:
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


_PI = math.pi  # (module constants: wrap_pi runs several times per control cycle)
_TWO_PI = 2.0 * math.pi


_Angle = TypeVar("_Angle", float, "np.ndarray")  # a float, or element-wise an array of them


def wrap_pi(a: _Angle) -> _Angle:
    """Angle wrapped to [-pi, pi) (a float, or element-wise a numpy array: the same operations)."""
    return (a + _PI) % _TWO_PI - _PI
