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

Trajectories (`scenario.trajectories`, tankctl.spec.trajectory) move a task's set-point
from the one in force at their start and hold their final one from their end on, until a
later step or trajectory of the task; `Schedule.velocity(t)` is the set-point velocity
xd_dot (layout in tools/sim/trajectory.py), 0 where nothing moves. While a trajectory
moves, xd and xd_dot come from tables on the sample grid t_k = k dt: a time between
samples gets the sample before it.

Time is compared with a tolerance of 1e-9 dt so that a step at t_s = 2 s is applied at
sample k = 2000 of a 1 ms loop even when k * dt rounds just below 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from tankctl.spec.load import robot_for, task_values_numeric
from tankctl.spec.model import Spec, Task

from . import trajectory


def _rotvec_exp(phi: np.ndarray) -> np.ndarray:
    """exp([phi]x) (Rodrigues), phi a rotation vector [rad]."""
    return np.asarray(pin.exp3(np.asarray(phi, dtype=float)))


def task_values(spec: Spec, q: np.ndarray) -> list[np.ndarray]:
    """Flat xd-layout entries of every task's value at q (orientation: R row-major)."""
    return task_values_numeric(robot_for(spec.robot), spec.tasks, q)


def _apply(task: Task, initial: np.ndarray, offset: np.ndarray | None, value: np.ndarray | None) -> np.ndarray:
    if value is not None:
        return np.asarray(value, dtype=float).copy()
    if task.type == "orientation":
        return (_rotvec_exp(offset) @ initial.reshape(3, 3)).reshape(-1)
    return initial + offset


@dataclass(frozen=True)
class Schedule:
    """xd(t): the held set-points, `xd[k]` from `times[k]` (times[0] = -inf) on (with
    trajectories: each one's final set-point from its end on), and while trajectories move
    the sample tables `moving_xd`, `moving_xd_dot` (row k: t = k dt; None without trajectories)."""

    times: tuple[float, ...]
    xd: tuple[np.ndarray, ...]
    dt: float
    xd_dot_size: int = 0
    moving_xd: np.ndarray | None = field(default=None, repr=False)
    moving_xd_dot: np.ndarray | None = field(default=None, repr=False)
    starts: tuple[float, ...] = ()  # trajectory start times [s]

    def __call__(self, t: float) -> np.ndarray:
        """The xd vector in force at time t [s] (a fresh copy)."""
        if self.moving_xd is not None:
            k = self._sample(t)
            if 0 <= k < len(self.moving_xd):
                return self.moving_xd[k].copy()
        return self.xd[self.index(t)].copy()

    def velocity(self, t: float) -> np.ndarray:
        """The set-point velocity xd_dot at time t [s] (per task task.dim entries; a fresh copy)."""
        if self.moving_xd_dot is not None:
            k = self._sample(t)
            if 0 <= k < len(self.moving_xd_dot):
                return self.moving_xd_dot[k].copy()
        return np.zeros(self.xd_dot_size)

    def _sample(self, t: float) -> int:
        return math.floor(t / self.dt + 1e-9)  # the sample k at or just before t (index's tolerance)

    def index(self, t: float) -> int:
        tol = 1e-9 * self.dt
        k = 0
        for j in range(1, len(self.times)):
            if t + tol >= self.times[j]:
                k = j
        return k

    @property
    def change_times(self) -> tuple[float, ...]:
        """Times [s] at which the set-point changes (t_s of the steps and trajectory ends, and
        trajectory starts; distinct, > -inf)."""
        if not self.starts:
            return self.times[1:]
        return tuple(sorted(set(self.times[1:]) | set(self.starts)))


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
    moves: dict[int, trajectory.Move] = {}
    for _, kind, item in trajectory.events(spec.scenario, spec.sample_time_s):
        if kind == trajectory.START:  # from the set-point in force now
            k = spec.scenario.trajectories[item].task
            moves[item] = trajectory.move(spec.scenario, item, current[k].copy())
            continue
        if kind == trajectory.END:
            m = moves[item]
            current[m.trajectory.task] = m.motion.final
            t_s = m.trajectory.t_end_s
        else:  # a step (the loader sorts them by t_s)
            current[item.task] = _apply(spec.tasks[item.task], init[item.task], item.offset, item.value)
            t_s = item.t_s
        t_s = max(t_s, times[-1])  # ends are ordered a tolerance early (trajectory.events): keep times sorted
        vec = np.concatenate(current)
        if times[-1] == t_s:
            xds[-1] = vec
        else:
            times.append(t_s)
            xds.append(vec)
    size = trajectory.xd_dot_size(spec)
    if not moves:
        return Schedule(tuple(times), tuple(xds), spec.sample_time_s, size)
    xd, xd_dot = trajectory.tables(spec, list(moves.values()), tuple(times), tuple(xds))
    starts = tuple(sorted({tr.t_s for tr in spec.scenario.trajectories}))
    return Schedule(tuple(times), tuple(xds), spec.sample_time_s, size, xd, xd_dot, starts)


def setpoint_tables(xd_of: Schedule, spec: Spec, t: np.ndarray, nxd: int) -> tuple[np.ndarray, np.ndarray | None]:
    """xd at the samples t, and the set-point velocities there (None when no trajectory moves
    a set-point: the loops then make the regulation call)."""
    xd = np.array([xd_of(tk) for tk in t]).reshape(len(t), nxd)
    if not spec.scenario.trajectories:
        return xd, None
    return xd, np.ascontiguousarray([xd_of.velocity(tk) for tk in t], dtype=np.float64).reshape(len(t), -1)
