"""Quaternion algebra, initial alignment and the strapdown step (SPEC.md sections 0, 4, 5).

All per-sample functions are numba-compiled and operate in place on small float64 arrays, so that the firmware
(C, float32) can mirror them one to one."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from reference._jit import njit

if TYPE_CHECKING:
    from reference._jit import F64


@njit
def quat_mul(p: F64, q: F64) -> F64:
    """Hamilton product p (x) q, scalar first."""
    out = np.empty(4)
    out[0] = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3]
    out[1] = p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2]
    out[2] = p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1]
    out[3] = p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0]
    return out


@njit
def quat_normalize(q: F64) -> None:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for i in range(4):
        q[i] /= n


@njit
def quat_exp(phi: F64) -> F64:
    """Unit quaternion of the rotation vector phi (rad)."""
    th = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    out = np.empty(4)
    if th < 1e-8:
        out[0] = 1.0
        out[1] = 0.5 * phi[0]
        out[2] = 0.5 * phi[1]
        out[3] = 0.5 * phi[2]
        quat_normalize(out)
    else:
        s = math.sin(0.5 * th) / th
        out[0] = math.cos(0.5 * th)
        out[1] = s * phi[0]
        out[2] = s * phi[1]
        out[3] = s * phi[2]
    return out


@njit
def quat_to_rot(q: F64) -> F64:
    w, x, y, z = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@njit
def euler_to_quat(roll: float, pitch: float, yaw: float) -> F64:
    """Quaternion of Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = np.empty(4)
    q[0] = cy * cp * cr + sy * sp * sr
    q[1] = cy * cp * sr - sy * sp * cr
    q[2] = cy * sp * cr + sy * cp * sr
    q[3] = sy * cp * cr - cy * sp * sr
    return q


@njit
def rot_to_euler(R: F64) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = -math.asin(min(1.0, max(-1.0, R[2, 0])))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


@njit
def level_heading(m: F64, roll: float, pitch: float) -> float:
    """Yaw of the body given a body-frame magnetic field m and roll/pitch: nav y = magnetic north."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    # m_l = Ry(pitch) Rx(roll) m
    y1 = cr * m[1] - sr * m[2]
    z1 = sr * m[1] + cr * m[2]
    mlx = cp * m[0] + sp * z1
    mly = y1
    return math.atan2(mlx, mly)


@njit
def align(f_bar: F64, w_bar: F64, m_bar: F64, use_mag: bool, est_gyro_bias: bool, q_out: F64,
          bg_out: F64) -> tuple[float, float]:
    """Still-start alignment (SPEC 4). Writes q0 and the gyro bias; returns (mag_ref_norm, mag_ref_dip) or NaNs."""
    roll = math.atan2(f_bar[1], f_bar[2])
    pitch = math.atan2(-f_bar[0], math.sqrt(f_bar[1] * f_bar[1] + f_bar[2] * f_bar[2]))
    mag_ok = use_mag and math.isfinite(m_bar[0]) and math.isfinite(m_bar[1]) and math.isfinite(m_bar[2])
    yaw = level_heading(m_bar, roll, pitch) if mag_ok else 0.0
    q = euler_to_quat(roll, pitch, yaw)
    for i in range(4):
        q_out[i] = q[i]
    for i in range(3):
        bg_out[i] = w_bar[i] if est_gyro_bias else 0.0
    if not (math.isfinite(m_bar[0]) and math.isfinite(m_bar[1]) and math.isfinite(m_bar[2])):
        return math.nan, math.nan
    R = quat_to_rot(q)
    mn = R @ m_bar
    norm = math.sqrt(mn[0] ** 2 + mn[1] ** 2 + mn[2] ** 2)
    dip = math.atan2(-mn[2], math.sqrt(mn[0] ** 2 + mn[1] ** 2))
    return norm, dip


@njit
def ins_step(q: F64, v: F64, p: F64, w_hat: F64, f_hat: F64, dt: float, g: float, f_n_out: F64, w_prev: F64,
             order: int) -> None:
    """Strapdown step (SPEC 5), in place on q, v, p; writes the nav-frame specific force f_n_out.

    order 0: rotation vector w^_k dt (rectangular). order 1: the rates are point samples of a linearly varying rate:
    phi = (w_prev + w^_k)/2 dt + (1/12) (w_prev dt) x (w^_k dt) (trapezoid + the coning term of that motion);
    w_prev = the previous step's w^ (NaN: use order 0 for this step)."""
    phi = np.empty(3)
    if order == 1 and math.isfinite(w_prev[0]):
        a0, a1, a2 = w_prev[0] * dt, w_prev[1] * dt, w_prev[2] * dt
        b0, b1, b2 = w_hat[0] * dt, w_hat[1] * dt, w_hat[2] * dt
        phi[0] = 0.5 * (a0 + b0) + (a1 * b2 - a2 * b1) / 12.0
        phi[1] = 0.5 * (a1 + b1) + (a2 * b0 - a0 * b2) / 12.0
        phi[2] = 0.5 * (a2 + b2) + (a0 * b1 - a1 * b0) / 12.0
    else:
        for i in range(3):
            phi[i] = w_hat[i] * dt
    qn = quat_mul(q, quat_exp(phi))
    quat_normalize(qn)
    for i in range(4):
        q[i] = qn[i]
    R = quat_to_rot(q)
    for i in range(3):
        f_n_out[i] = R[i, 0] * f_hat[0] + R[i, 1] * f_hat[1] + R[i, 2] * f_hat[2]
    for i in range(3):
        a = f_n_out[i] - (g if i == 2 else 0.0)
        vn = v[i] + a * dt
        p[i] += 0.5 * (v[i] + vn) * dt
        v[i] = vn
