"""Task springs: elastic forces F_K and potentials V (with potential-consistent saturation),
errors for diag, and the previous method's x_hat drift and integration.

A task value (and a spring point y, and a desired value x_d) is
- position: A p(q) in task coordinates [m], shape (m,);
- joint: q_j [rad or m], shape (1,);
- orientation: R (world <- frame), shape (3, 3).
Forces are in task coordinates [N, Nm]; for orientation a world-frame torque [Nm] that is
dual to the world-frame angular velocity (the LOCAL_WORLD_ALIGNED angular Jacobian rows).
Every (F_K, V) pair here satisfies dV/dt = -F_K^T dy/dt exactly.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from tankctl.spec.model import Task

from . import so3


def _linear_spring(task: Task, e: np.ndarray) -> tuple[np.ndarray, float]:
    """Position / joint spring at error e = y - x_d: (F_K, V)."""
    K, Fbar = task.K, task.saturation
    if Fbar is None:
        F = K.dot(e)
        return -F, 0.5 * float(e.dot(F))
    k = K.diagonal()  # diagonal K is enforced by the spec when saturation is set
    ke, a = k * e, np.abs(e)
    F = -np.minimum(np.maximum(ke, -Fbar), Fbar)
    s = np.minimum(k * a, Fbar)  # |F| per axis: V = s |e| - s^2 / 2k is k e^2 / 2 inside, Fbar |e| - Fbar^2 / 2k beyond
    knee = np.divide(s * s, 2.0 * k, out=np.zeros_like(s), where=k > 0)  # k = 0: s = 0, no spring
    return F, float((s * a - knee).sum())


def _versine(nu: float, c: float) -> float:
    """1 - cos(theta) from sin(theta) = nu and c = cos(theta): nu^2 / (1 + c) for c >= 0, which
    is exactly 0 at theta = 0 (1 - c keeps the rounding of c there)."""
    return nu * nu / (1.0 + c) if c >= 0.0 else 1.0 - c


def _orientation_potential(k: float, Fbar: float | None, nu: float, c: float, theta: float) -> float:
    """V(theta) = int_0^theta min(k sin t, Fbar) dt, written with c = cos(theta) where exact."""
    if Fbar is None or k <= Fbar:
        return k * _versine(nu, c)
    th_s = math.asin(Fbar / k)
    if theta <= th_s:
        return k * _versine(nu, c)
    base = k * (1.0 - math.cos(th_s))
    if theta <= math.pi - th_s:
        return base + Fbar * (theta - th_s)
    return base + Fbar * (math.pi - 2.0 * th_s) + k * (-math.cos(th_s) - c)


def _orientation_spring(task: Task, R_y: np.ndarray, R_d: np.ndarray) -> tuple[np.ndarray, float]:
    """Orientation spring (K = k I) at R_y against R_d: (F_K [Nm, world], V [J])."""
    k, Fbar = float(task.K[0, 0]), task.saturation
    u, c = so3.sin_axis_and_cos(R_y.dot(R_d.T))
    nu = math.sqrt(float(u.dot(u)))
    theta = math.atan2(nu, c)
    if Fbar is None:
        F = -k * u
    elif nu == 0.0:
        F = np.zeros(3)
    else:
        F = -k * u * min(1.0, Fbar / (k * nu))
    return F, _orientation_potential(k, Fbar, nu, c, theta)


def elastic(task: Task, y, x_d) -> tuple[np.ndarray, float]:
    """Elastic force F_K(y) (shape (m,)) and potential V(y) [J] of `task` at spring point y."""
    if task.type == "orientation":
        return _orientation_spring(task, np.asarray(y), np.asarray(x_d))
    return _linear_spring(task, np.asarray(y, dtype=float) - np.asarray(x_d, dtype=float))


def potential_slope(task: Task, y, x_d, dK: np.ndarray, dFbar: float) -> float:
    """dV/dl at l = 0 when K -> K + l dK and the saturation Fbar -> Fbar + l dFbar, at y.

    V = int min(k s, Fbar) ds over the error (orientation: min(k sin t, Fbar) dt over the
    angle): its k-derivative integrates s (sin t) where the spring is not clipped, its
    Fbar-derivative is the length of the clipped part. Unsaturated: V is linear in K.
    """
    Fbar = task.saturation
    if Fbar is None:
        return elastic(dataclasses.replace(task, K=dK), y, x_d)[1]
    if task.type == "orientation":
        k, dk = float(task.K[0, 0]), float(dK[0, 0])
        u, c = so3.sin_axis_and_cos(np.asarray(y) @ np.asarray(x_d).T)
        nu = float(np.linalg.norm(u))
        theta = math.atan2(nu, c)
        if k <= Fbar:
            return _versine(nu, c) * dk
        th_s = math.asin(Fbar / k)
        clipped = max(0.0, min(theta, math.pi - th_s) - th_s)
        free = _versine(nu, c) if theta <= th_s else 1.0 - math.cos(th_s)
        if theta > math.pi - th_s:
            free += -math.cos(th_s) - c
        return free * dk + clipped * dFbar
    e = np.abs(np.asarray(y, dtype=float) - np.asarray(x_d, dtype=float))
    k, dk = np.diag(task.K), np.diag(dK)
    knee = Fbar / k  # error where the spring starts to clip
    return float(np.sum(0.5 * np.minimum(e, knee) ** 2 * dk + np.maximum(e - knee, 0.0) * dFbar))


def error(task: Task, x, x_d) -> np.ndarray:
    """The diag error: x - x_d, or for orientation [theta] with theta the angle of R R_d^T."""
    if task.type == "orientation":
        return np.array([so3.angle(np.asarray(x).dot(np.asarray(x_d).T))])
    return np.asarray(x, dtype=float) - np.asarray(x_d, dtype=float)


def drift(task: Task, x, x_hat) -> np.ndarray:
    """Previous method's drift direction: x - x_hat, or vex((R R_hat^T - R_hat R^T)/2)."""
    if task.type == "orientation":
        return so3.vex(np.asarray(x) @ np.asarray(x_hat).T)
    return np.asarray(x, dtype=float) - np.asarray(x_hat, dtype=float)


def integrate(task: Task, x_hat, rate: np.ndarray, dt: float):
    """One explicit step: x_hat + dt rate, or exp([rate dt]x) R_hat (rate = world omega_hat)."""
    if task.type == "orientation":
        return so3.exp(np.asarray(rate) * dt) @ np.asarray(x_hat)
    return np.asarray(x_hat, dtype=float) + dt * np.asarray(rate)


def from_flat(task: Task, values: np.ndarray):
    """A task value from its flat layout entries (orientation: 9 row-major entries)."""
    values = np.asarray(values, dtype=float)
    return values.reshape(3, 3).copy() if task.type == "orientation" else values.copy()


def to_flat(task: Task, value) -> np.ndarray:
    """The flat layout entries of a task value (orientation: R row-major)."""
    return np.asarray(value, dtype=float).reshape(-1).copy()
