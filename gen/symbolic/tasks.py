"""Task coordinates, Jacobians, elastic forces and potentials on CasADi SX.

Conventions (tools/docs/control-step.md): position x = A p (A's rows are the task axes
in the world frame), joint x = q_j, orientation R (world <- frame); Jacobians are
LOCAL_WORLD_ALIGNED. Every elastic force satisfies dV/dt = -F_K^T dy/dt exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from ..bridge.primitives import Primitives
from ..robots import Robot
from ..spec.model import Task
from .linalg import vex


@dataclass
class TaskKinematics:
    task: Task
    x: ca.SX  # position/joint: [m] column; orientation: R (3x3)
    J: ca.SX  # [m x n]
    dJ: ca.SX  # dJ/dt along dq [m x n]


def task_kinematics(task: Task, robot: Robot, prim: Primitives, q: ca.SX, dq: ca.SX) -> TaskKinematics:
    n = robot.nv
    if task.type == "joint":
        J = ca.SX.zeros(1, n)
        J[0, robot.joint_index_v(task.joint)] = 1.0
        return TaskKinematics(task, q[robot.joint_index_v(task.joint)], J, ca.SX.zeros(1, n))
    p, R, J6, dJ6 = prim.frames[task.frame].function(q, dq)
    if task.type == "position":
        A = ca.DM(task.axes)
        return TaskKinematics(task, A @ p, A @ J6[0:3, :], A @ dJ6[0:3, :])
    return TaskKinematics(task, R, J6[3:6, :], dJ6[3:6, :])


@dataclass
class Spring:
    """A task spring's runtime values: K in the parameter layout (orientation k, saturated:
    the diagonal, else row-major m x m) and the saturation bound (None: unsaturated task)."""

    K: ca.SX
    bound: ca.SX | None


def elastic(task: Task, y: ca.SX, yd: ca.SX, spring: Spring) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(F_K, V, err) at spring point y with set-point yd (orientation: 3x3 rotations).

    err is y - yd for position/joint and the rotation angle for orientation.
    """
    if task.type == "orientation":
        return _orientation(spring, y, yd)
    e = y - yd
    m = task.dim
    if spring.bound is None:
        K = ca.reshape(spring.K, m, m).T  # row-major
        return -(K @ e), 0.5 * ca.dot(e, K @ e), e
    bound = spring.bound
    F, V = [], 0
    for j in range(m):
        k = spring.K[j]
        ke = k * e[j]
        F.append(-ca.fmin(ca.fmax(ke, -bound), bound))
        V += ca.if_else(ca.fabs(ke) <= bound, 0.5 * k * e[j] ** 2, bound * ca.fabs(e[j]) - bound**2 / (2 * k))
    return ca.vertcat(*F), V, e


def _rotation_error(R: ca.SX, Rd: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """(u, c, s, theta) of R Rd^T: u = sin(theta) axis, c = cos(theta), s = |u|."""
    Re = R @ Rd.T
    u = vex(0.5 * (Re - Re.T))
    c = 0.5 * (Re[0, 0] + Re[1, 1] + Re[2, 2] - 1.0)
    s = ca.sqrt(ca.dot(u, u))
    return u, c, s, ca.atan2(s, c)


def _versine(c: ca.SX, s: ca.SX) -> ca.SX:
    """1 - cos(theta) from c = cos(theta), s = sin(theta): s^2 / (1 + c) for c >= 0, exactly 0
    at theta = 0, where 1 - c keeps the rounding of c (a potential the tank would have to pay
    for before any stiffness raise at zero error)."""
    return ca.if_else(c >= 0, s * s / ca.if_else(c >= 0, 1.0 + c, 1.0), 1.0 - c)


def _clip_angle(k: ca.SX, bound: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(sin, theta, cos) of the angle theta* where k sin(theta*) = bound (pi/2 if k <= bound)."""
    ratio = ca.fmin(bound / k, 1.0)
    # cos(theta*) without a cos: theta* <= pi/2
    return ratio, ca.asin(ratio), ca.sqrt(ca.fmax(1.0 - ratio * ratio, 0.0))


def _orientation(spring: Spring, R: ca.SX, Rd: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    k = spring.K[0]
    u, c, s, theta = _rotation_error(R, Rd)
    bound = spring.bound
    V_low = k * _versine(c, s)
    if bound is None:
        return -k * u, V_low, theta
    # Norm-clipped spring: the gradient of V(theta) = int_0^theta min(k sin t, bound) dt
    # (k <= bound: never clipped, V = k (1 - c)).
    safe = ca.if_else(s > 0, s, 1.0)
    scale = ca.if_else(k * s > bound, bound / (k * safe), 1.0)
    _, th_star, c_star = _clip_angle(k, bound)
    V_mid = k * (1.0 - c_star) + bound * (theta - th_star)
    V_high = k * (1.0 - c_star) + bound * (math.pi - 2 * th_star) + k * (-c_star - c)
    V = ca.if_else(ca.logic_or(k <= bound, theta <= th_star), V_low,
                   ca.if_else(theta <= math.pi - th_star, V_mid, V_high))
    return -k * scale * u, V, theta


def potential_slope(task: Task, y: ca.SX, yd: ca.SX, spring: Spring, dK: ca.SX, dbound: ca.SX | None) -> ca.SX:
    """dV/dl at l = 0 along spring(l) = (K + l dK, bound + l dbound), V at point y.

    V is linear in K for an unsaturated spring; a saturated one is V = int_0^|e| min(k s, b) ds
    per element (orientation: int_0^theta min(k sin t, b) dt), whose derivative in k is the
    integral of s (sin t) where the spring is not clipped and in b the length where it is.
    """
    if spring.bound is None:
        return elastic(task, y, yd, Spring(dK, None))[1]  # V(dK): V is linear in K
    b, db = spring.bound, dbound
    if task.type == "orientation":
        k, dk = spring.K[0], dK[0]
        _, c, s, theta = _rotation_error(y, yd)
        _, th_star, c_star = _clip_angle(k, b)
        low = _versine(c, s) * dk
        mid = (1.0 - c_star) * dk + (theta - th_star) * db
        high = (1.0 - 2 * c_star - c) * dk + (math.pi - 2 * th_star) * db
        return ca.if_else(ca.logic_or(k <= b, theta <= th_star), low, ca.if_else(theta <= math.pi - th_star, mid, high))
    e = y - yd
    rate = 0
    for j in range(task.dim):
        k = spring.K[j]
        free = 0.5 * e[j] ** 2 * dK[j]
        clipped = 0.5 * (b / k) ** 2 * dK[j] + (ca.fabs(e[j]) - b / k) * db
        rate += ca.if_else(ca.fabs(k * e[j]) <= b, free, clipped)
    return rate


def desired_slice(task: Task, xd: ca.SX, offset: int) -> ca.SX:
    """The task's set-point from the xd vector (orientation: R_d from 9 row-major values)."""
    if task.type == "orientation":
        return ca.reshape(xd[offset : offset + 9], 3, 3).T  # row-major
    return xd[offset : offset + task.dim]
