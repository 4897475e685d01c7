"""The set-point schedule of a spec's scenario: xd(t) in the C API's xd layout.

Initial set-point of task i: `scenario.initial[i]` if given, else the task's value at q0
(Pinocchio, numeric): position `A p(q0)` along the task axes [m], joint `q0_j` [rad],
orientation `R(q0)` (world <- frame). Then every `SetpointStep` with `t >= t_s` sets
task i to
- `value`: that absolute set-point (orientation: R_d row-major), or
- `offset`: the *initial* set-point plus the offset, in task coordinates; for an
  orientation task the offset is a rotation vector phi in the world frame [rad] and
  R_d = exp([phi]x) R_d0.
Steps are applied in time order, a later step of the same task replacing an earlier one
(offsets are relative to the initial set-point, not cumulative).

Time is compared with a tolerance of 1e-9 dt so that a step at t_s = 2 s is applied at
sample k = 2000 of a 1 ms loop even when k * dt rounds just below 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec, Task


def _rotvec_exp(phi: np.ndarray) -> np.ndarray:
    """exp([phi]x) (Rodrigues), phi a rotation vector [rad]."""
    return np.asarray(pin.exp3(np.asarray(phi, dtype=float)))


def task_values(spec: Spec, q: np.ndarray) -> list[np.ndarray]:
    """Flat xd-layout entries of every task's value at q (orientation: R row-major)."""
    robot = robot_for(spec.robot)
    model = robot.model
    data = model.createData()
    q = np.asarray(q, dtype=float)
    pin.framesForwardKinematics(model, data, q)
    out = []
    for t in spec.tasks:
        if t.type == "joint":
            out.append(np.array([q[robot.joint_index_v(t.joint)]]))
            continue
        oMf = data.oMf[robot.frame_id(t.frame)]
        if t.type == "position":
            out.append(t.axes @ np.asarray(oMf.translation))
        else:
            out.append(np.asarray(oMf.rotation).reshape(-1).copy())
    return out


def _apply(task: Task, initial: np.ndarray, offset: np.ndarray | None, value: np.ndarray | None) -> np.ndarray:
    if value is not None:
        return np.asarray(value, dtype=float).copy()
    if task.type == "orientation":
        return (_rotvec_exp(offset) @ initial.reshape(3, 3)).reshape(-1)
    return initial + offset


@dataclass(frozen=True)
class Schedule:
    """Piecewise-constant xd(t): `xd[k]` holds from `times[k]` (times[0] = -inf) on."""

    times: tuple[float, ...]
    xd: tuple[np.ndarray, ...]
    dt: float

    def __call__(self, t: float) -> np.ndarray:
        """The xd vector in force at time t [s] (a fresh copy)."""
        return self.xd[self.index(t)].copy()

    def index(self, t: float) -> int:
        tol = 1e-9 * self.dt
        k = 0
        for j in range(1, len(self.times)):
            if t + tol >= self.times[j]:
                k = j
        return k

    @property
    def change_times(self) -> tuple[float, ...]:
        """Times [s] at which the set-point changes (t_s of the steps, distinct, > -inf)."""
        return self.times[1:]


def initial_setpoints(spec: Spec) -> list[np.ndarray]:
    """Per task, the flat set-point at t = 0 before any step (see the module docstring)."""
    values = task_values(spec, spec.q0)
    for k, v in spec.scenario.initial.items():
        values[k] = np.asarray(v, dtype=float).copy()
    return values


def schedule(spec: Spec) -> Schedule:
    """The scenario's set-point schedule as a Schedule."""
    init = initial_setpoints(spec)
    current = [v.copy() for v in init]
    times, xds = [-np.inf], [np.concatenate(current)]
    for step in spec.scenario.steps:  # sorted by t_s by the spec loader
        current[step.task] = _apply(spec.tasks[step.task], init[step.task], step.offset, step.value)
        vec = np.concatenate(current)
        if times[-1] == step.t_s:
            xds[-1] = vec
        else:
            times.append(step.t_s)
            xds.append(vec)
    return Schedule(tuple(times), tuple(xds), spec.sample_time_s)
