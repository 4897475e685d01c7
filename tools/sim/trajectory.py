"""A scenario's trajectories on the sample grid t_k = k dt: the xd and xd_dot tables the
schedule (scenario.py) serves while any trajectory moves.

The xd_dot vector has, per task in task order, task.dim entries: position `A v` along the
task axes [m/s], joint [rad/s], orientation the angular velocity in the world frame
[rad/s] (always 0: orientation tasks take no trajectory). A trajectory covers the samples
with t_0 <= t_k < t_end (within the schedule's time tolerance); at its first sample it
is at rest at its start set-point, from t_end on its final set-point holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tankctl.spec.model import Scenario, Spec
from tankctl.spec.trajectory import TIME_TOL, Motion, Trajectory, plan

STEP, START, END = 1, 2, 0  # order of events at the same time: an end, then steps, then starts


@dataclass(frozen=True, eq=False)
class Move:
    """One trajectory of the scenario, planned from the set-point in force at its start."""

    index: int  # in scenario.trajectories
    trajectory: Trajectory
    motion: Motion


def xd_dot_size(spec: Spec) -> int:
    return sum(t.dim for t in spec.tasks)


def events(scenario: Scenario, dt: float) -> list[tuple[float, int, object]]:
    """(time [s], kind, item) in the order they apply: steps (items SetpointStep, in the
    loader's order) and each trajectory's START and END (items its index). An end is
    ordered a tolerance early, so that a step at the end time replaces the final set-point."""
    out = [(s.t_s, STEP, s) for s in scenario.steps]
    for j, tr in enumerate(scenario.trajectories):
        out += [(tr.t_s, START, j), (tr.t_end_s - TIME_TOL * dt, END, j)]
    return sorted(out, key=lambda e: (e[0], e[1]))  # stable: equal steps keep their order


def move(scenario: Scenario, j: int, start: np.ndarray) -> Move:
    return Move(j, scenario.trajectories[j], plan(scenario.trajectories[j], start, f"scenario.trajectories[{j}]"))


def tables(spec: Spec, moves: list[Move], times: tuple[float, ...], xds: tuple[np.ndarray, ...]):
    """(xd, xd_dot) per sample k = 0 .. K-1, K the first sample after the last trajectory
    ends: the held set-points of (times, xds) with each move's samples written over them."""
    dt, tol = spec.sample_time_s, TIME_TOL * spec.sample_time_s
    K = int(math.floor(max(m.trajectory.t_end_s for m in moves) / dt + TIME_TOL)) + 2
    t = np.arange(K) * dt  # as the loops make their sample times
    held = np.searchsorted(np.asarray(times[1:]), t + tol, side="right")  # Schedule.index of every sample
    xd = np.asarray(xds)[held]
    xd_dot = np.zeros((K, xd_dot_size(spec)))
    xd_at = np.cumsum([0] + [tk.xd_size for tk in spec.tasks])
    v_at = np.cumsum([0] + [tk.dim for tk in spec.tasks])
    for m in moves:
        k = m.trajectory.task
        on = np.nonzero((t + tol >= m.trajectory.t_s) & (t + tol < m.trajectory.t_end_s))[0]
        x, v, _ = m.motion.sample(t[on] - m.trajectory.t_s)
        xd[on, xd_at[k]:xd_at[k + 1]] = x
        xd_dot[on, v_at[k]:v_at[k + 1]] = v
    return xd, xd_dot
