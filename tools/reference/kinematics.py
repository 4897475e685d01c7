"""Robot dynamics and task kinematics at (q, dq) with Pinocchio's numeric algorithms.

Frames: positions and Jacobians are LOCAL_WORLD_ALIGNED (origin at the task frame, axes
of the world/base frame); angular velocities are world-frame. Units: q [rad or m],
dq [rad/s or m/s], M [kg m^2], C [kg m^2/s], g [Nm].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tankctl.robots import Robot
from tankctl.spec.model import Task


@dataclass(frozen=True)
class Snapshot:
    """Everything the control laws need from the robot at one sample."""

    M: np.ndarray  # (n, n) joint-space inertia, symmetric
    C: np.ndarray  # (n, n) Coriolis matrix with dM/dt = C + C^T
    g: np.ndarray  # (n,) generalized gravity
    x: tuple  # per task: value (vector (m,) or R (3, 3))
    J: tuple[np.ndarray, ...]  # per task: (m, n) Jacobian, xdot = J dq
    dJ: tuple[np.ndarray, ...]  # per task: (m, n) dJ/dt along dq
    Minv: np.ndarray  # (n, n) M^-1 (Pinocchio's computeMinverse), symmetric: every consumer uses this one

    @property
    def dM(self) -> np.ndarray:
        """dM/dt = C + C^T."""
        return self.C + self.C.T


class Kinematics:
    """Evaluates a Snapshot for a fixed task list on one robot (one pin.Data, reused)."""

    def __init__(self, robot: Robot, tasks: tuple[Task, ...]):
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.tasks = tasks
        self._frame = [robot.frame_id(t.frame) if t.frame is not None else None for t in tasks]
        self._joint = [robot.joint_index_v(t.joint) if t.type == "joint" else None for t in tasks]
        self._lower = np.tril_indices(self.model.nv, -1)
        self._joint_J = {}  # joint tasks: J = e_j^T and dJ = 0, the same every sample
        for k, j in enumerate(self._joint):
            if j is not None:
                J = np.zeros((1, self.model.nv))
                J[0, j] = 1.0
                self._joint_J[k] = (J, np.zeros_like(J))

    def use_model(self, model: pin.Model) -> None:
        """Evaluate on `model` from now on (the robot's model with a payload: same frames)."""
        if model is not self.model:
            self.model, self.data = model, model.createData()

    def values(self, q: np.ndarray) -> tuple:
        """Task values x_i(q) only (position A p, joint q_j, orientation R)."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        return tuple(self._value(k, q) for k in range(len(self.tasks)))

    def _value(self, k: int, q: np.ndarray):
        task = self.tasks[k]
        if task.type == "joint":
            return np.array([q[self._joint[k]]])
        oMf = self.data.oMf[self._frame[k]]
        if task.type == "position":
            return task.axes.dot(oMf.translation)
        return oMf.rotation.copy()

    def evaluate(self, q: np.ndarray, dq: np.ndarray) -> Snapshot:
        model, data = self.model, self.data
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        pin.computeJointJacobiansTimeVariation(model, data, q, dq)  # fills data.J as well as data.dJ
        pin.updateFramePlacements(model, data)
        Js, dJs = [], []
        for k, task in enumerate(self.tasks):
            if task.type == "joint":
                J, dJ = self._joint_J[k]
                Js.append(J)
                dJs.append(dJ)
                continue
            fid = self._frame[k]
            J6 = np.array(pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED))
            dJ6 = np.array(pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL_WORLD_ALIGNED))
            if task.type == "position":
                Js.append(task.axes @ J6[:3])
                dJs.append(task.axes @ dJ6[:3])
            else:
                Js.append(J6[3:].copy())
                dJs.append(dJ6[3:].copy())
        x = tuple(self._value(k, q) for k in range(len(self.tasks)))
        lower = self._lower
        M = np.array(pin.crba(model, data, q))
        M[lower] = M.T[lower]  # CRBA fills the upper triangle
        C = np.array(pin.computeCoriolisMatrix(model, data, q, dq))
        g = np.array(pin.computeGeneralizedGravity(model, data, q))
        Minv = np.array(pin.computeMinverse(model, data, q))  # ABA-based, armature included
        Minv[lower] = Minv.T[lower]  # read from the upper triangle, as for M
        if not np.isfinite(Minv).all():  # a singular M (a massless chain): raise as a solve would
            Minv = np.linalg.inv(M)
        return Snapshot(M, C, g, x, tuple(Js), tuple(dJs), Minv)
