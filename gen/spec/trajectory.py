"""Moving set-points (spec key `scenario.trajectories`): the parsed form, its JSON schema,
and each trajectory's plan, the motion x(tau) with its velocity and acceleration.

A trajectory moves one position or joint task's set-point x (task coordinates) from the
set-point in force at its start time `t`, at rest, to a final set-point, at rest, with
velocity and acceleration continuous and the jerk bounded; it holds the final set-point
afterwards. Its velocity is the exact derivative of its position (one plan gives both), so
the controller's xd_dot is consistent with xd. Profiles are ruckig's time-optimal
jerk-limited ones; ruckig is imported only when a spec has trajectories.

- `line`: to start + `offset`; one scalar limit each on the speed, acceleration and jerk
  along the line (the path is straight, so they bound the vector norms).
- `circle` (position task, >= 2 axes): in the plane of task axes `plane` = [i, j], through
  the start, centre at start - radius e_i, leaving along +e_j (counter-clockwise from e_i
  to e_j; `plane: [j, i]` turns the other way). The path speed ramps up to `speed` and back
  to 0 within max_acceleration and max_jerk on the path (the centripetal speed^2/radius
  comes on top). The circle lies in task coordinates: a circle in space when the two axes
  are orthogonal.
- `waypoints`: through each `{t, offset | value}` at its time t (absolute, in the
  scenario's clock; offset relative to the start set-point), per-axis limits, at rest at
  the end; one ruckig segment per waypoint (ruckig's community version has no
  intermediate waypoints), its duration the time to the waypoint. The velocity at an
  interior waypoint is the harmonic mean of the neighbouring segments' mean velocities per
  axis (0 where they differ in sign, so no overshoot), clipped to max_velocity, and lowered
  step by step toward 0 where a segment cannot keep its time with it. A waypoint too early
  even from rest to rest is a spec error that names the time it needs.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import SpecError, TankctlError, UnknownNameError, count
from .model import SetpointStep, Task

TYPES = ("line", "circle", "waypoints")
TIME_TOL = 1e-9  # times within TIME_TOL * sample_time are equal (as tools/sim/scenario.py compares them)
SEGMENT_SLACK_S = 1e-9  # a waypoint segment may take this much longer than its time (ruckig's rounding)
VELOCITY_SCALES = (1.0, 0.9, 0.75, 0.5, 0.25, 0.0)  # a waypoint's velocity, lowered where a segment needs it
# Default limits (velocity, acceleration, jerk) per unit of task coordinates: a gentle
# motion a compliant arm tracks with a small lag (the ramp to full speed takes 0.2 s).
DEFAULT_LIMITS = {"m": (0.1, 1.0, 10.0), "rad": (0.5, 2.0, 20.0)}
DEFAULT_PLANE = (0, 1)

_num = {"type": "number"}
_vec = {"type": "array", "items": _num}
_limit_doc = (" (default 0.1 m/s, 1 m/s^2, 10 m/s^3 on position tasks and prismatic joints; 0.5 rad/s, "
              "2 rad/s^2, 20 rad/s^3 on revolute joints)")
_limit = {"anyOf": [_num, {**_vec, "minItems": 1}]}

TRAJECTORY_SCHEMA: dict = {
    "type": "array",
    "description": "moving set-points, each on one position or joint task, starting and ending at rest "
                   "(jerk-limited; tools/sim/scenario.py gives the controller xd and its velocity xd_dot)",
    "items": {
        "type": "object",
        "additionalProperties": False,
        "required": ["task", "type", "t"],
        "properties": {
            "task": {"type": "string", "description": "name of the task whose set-point moves (position or joint; "
                     "not orientation)"},
            "type": {"enum": list(TYPES), "description": "line: to start + offset; circle: a circle through the "
                     "start (a position task with >= 2 axes); waypoints: through timed points"},
            "t": {**_num, "description": "start time [s], in [0, scenario.duration): the trajectory starts at rest "
                  "from the set-point in force then and must end by scenario.duration"},
            "offset": {**_vec, "description": "line: end relative to the start set-point, task coordinates [m or rad]"},
            "radius": {**_num, "description": "circle: radius [m], > 0; centre at start - radius e_i for plane [i, j]"},
            "speed": {**_num, "description": "circle: cruise speed along the path [m/s], > 0 (a short circle may "
                      "not reach it)"},
            "plane": {"type": "array", "items": {"type": "integer"}, "minItems": 2, "maxItems": 2,
                      "description": "circle: indices [i, j] of two task axes (default [0, 1]); leaves the start "
                      "along +e_j"},
            "turns": {**_num, "description": "circle: number of turns, > 0 (default 1; not with duration)"},
            "duration": {**_num, "description": "circle: total time [s] with the ramps, instead of turns"},
            "waypoints": {
                "type": "array",
                "minItems": 1,
                "description": "waypoints: the points, times strictly increasing after t; the last is held",
                "items": {
                    "type": "object",
                    "additionalProperties": False,
                    "required": ["t"],
                    "properties": {
                        "t": {**_num, "description": "time [s] at which the set-point passes the point "
                              "(scenario clock)"},
                        "offset": {**_vec, "description": "relative to the trajectory's start set-point, task "
                                   "coordinates [m or rad]"},
                        "value": {**_vec, "description": "absolute set-point, task coordinates [m or rad]"},
                    },
                },
            },
            "max_velocity": {**_limit, "description": "line: speed along the line; waypoints: per axis (a number "
                             "or one per axis) [m/s or rad/s]" + _limit_doc},
            "max_acceleration": {**_limit, "description": "along the line or the circle's path; waypoints: per "
                                 "axis [m/s^2 or rad/s^2] (defaults: see max_velocity)"},
            "max_jerk": {**_limit, "description": "along the line or the circle's path; waypoints: per axis "
                         "[m/s^3 or rad/s^3] (defaults: see max_velocity)"},
        },
    },
}

_KEYS = {
    "line": {"task", "type", "t", "offset", "max_velocity", "max_acceleration", "max_jerk"},
    "circle": {"task", "type", "t", "radius", "speed", "plane", "turns", "duration", "max_acceleration", "max_jerk"},
    "waypoints": {"task", "type", "t", "waypoints", "max_velocity", "max_acceleration", "max_jerk"},
}


@dataclass(frozen=True, eq=False)
class Line:
    task: int
    t_s: float  # start [s]
    offset: np.ndarray  # (dim,) end - start, task coordinates [m or rad]
    max_velocity: float  # along the line [m/s or rad/s]
    max_acceleration: float
    max_jerk: float
    duration_s: float  # of the profile (time-optimal within the limits)
    type = "line"

    @property
    def t_end_s(self) -> float:
        return self.t_s + self.duration_s


@dataclass(frozen=True, eq=False)
class Circle:
    task: int
    t_s: float
    radius_m: float
    speed_m_s: float  # cruise path speed
    plane: tuple[int, int]  # task axes i, j: centre at start - radius e_i, leaving along +e_j
    length_m: float  # path length (turns * 2 pi radius, or the duration's)
    max_acceleration: float  # path acceleration of the ramps [m/s^2]
    max_jerk: float  # [m/s^3]
    duration_s: float
    type = "circle"

    @property
    def t_end_s(self) -> float:
        return self.t_s + self.duration_s


@dataclass(frozen=True, eq=False)
class Waypoint:
    t_s: float  # absolute time [s]
    offset: np.ndarray | None  # relative to the trajectory's start set-point
    value: np.ndarray | None  # absolute set-point


@dataclass(frozen=True, eq=False)
class Waypoints:
    task: int
    t_s: float
    points: tuple[Waypoint, ...]
    max_velocity: tuple[float, ...]  # per task axis
    max_acceleration: tuple[float, ...]
    max_jerk: tuple[float, ...]
    type = "waypoints"

    @property
    def duration_s(self) -> float:
        return self.points[-1].t_s - self.t_s

    @property
    def t_end_s(self) -> float:
        return self.points[-1].t_s


Trajectory = Line | Circle | Waypoints


# ------------------------------------------------------------------ plans


@dataclass(frozen=True, eq=False)
class Motion:
    """A trajectory planned from its start set-point; tau [s] is the time since its start."""

    start: np.ndarray  # (dim,)
    duration_s: float
    segments: tuple  # (tau at the segment's start, ruckig.Trajectory), consecutive
    shape: Callable  # (P, V, A) of ruckig's DOFs, (N, dofs) -> (x, xd_dot, xd_ddot), (N, dim)
    end: np.ndarray | None = None  # the exact final set-point where known (line, waypoints)

    def sample(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x, its velocity and acceleration at each tau (clamped to [0, duration]), (N, dim)."""
        tau = np.clip(np.asarray(tau, dtype=float).reshape(-1), 0.0, self.duration_s)
        starts = [s for s, _ in self.segments]
        out = np.empty((3, len(tau), self.segments[0][1].degrees_of_freedom))
        for k, tk in enumerate(tau):
            s0, traj = self.segments[max(bisect_right(starts, tk) - 1, 0)]
            out[:, k] = traj.at_time(min(tk - s0, traj.duration))
        return self.shape(out[0], out[1], out[2])

    @property
    def final(self) -> np.ndarray:
        """The set-point held after the end."""
        return self.end.copy() if self.end is not None else self.sample(np.array([self.duration_s]))[0][0]


def _ruckig():
    try:
        import ruckig
    except ImportError:  # a dependency, but name the fix if an environment lacks it
        raise TankctlError("scenario.trajectories needs the ruckig package: pip install ruckig") from None
    return ruckig


def _profile(p0, v0, p1, v1, vmax, amax, jmax, min_duration: float | None = None, velocity_only: bool = False):
    """ruckig's jerk-limited profile (zero acceleration at both ends), or None where ruckig finds none."""
    rk = _ruckig()
    n = len(p0)
    inp = rk.InputParameter(n)
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(p0), list(v0), [0.0] * n
    inp.target_position, inp.target_velocity, inp.target_acceleration = list(p1), list(v1), [0.0] * n
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vmax), list(amax), list(jmax)
    if min_duration is not None:
        inp.minimum_duration = float(min_duration)
    if velocity_only:
        inp.control_interface = rk.ControlInterface.Velocity
    traj = rk.Trajectory(n)
    try:
        result = rk.Ruckig(n).calculate(inp, traj)
    except rk.RuckigError:
        return None
    return traj if result in (rk.Result.Working, rk.Result.Finished) else None


def _line_motion(offset: np.ndarray, vmax: float, amax: float, jmax: float, start: np.ndarray) -> Motion:
    length = float(np.linalg.norm(offset))
    u = offset / length
    traj = _profile([0.0], [0.0], [length], [0.0], [vmax], [amax], [jmax])

    def shape(P, V, A):  # the path parameter s along u
        return start + P * u, V * u, A * u

    return Motion(np.asarray(start, dtype=float), traj.duration, ((0.0, traj),), shape, start + offset)


def _circle_motion(c: Circle, start: np.ndarray) -> Motion:
    traj = _profile([0.0], [0.0], [c.length_m], [0.0], [c.speed_m_s], [c.max_acceleration], [c.max_jerk])
    i, j, r = c.plane[0], c.plane[1], c.radius_m

    def shape(P, V, A):  # arc length s -> angle s / r from e_i toward e_j, about start - r e_i
        th, v, a = P[:, 0] / r, V[:, 0], A[:, 0]
        cos, sin = np.cos(th), np.sin(th)
        x = np.tile(start, (len(th), 1))
        xd, xdd = np.zeros_like(x), np.zeros_like(x)
        x[:, i] += r * (cos - 1.0)
        x[:, j] += r * sin
        xd[:, i], xd[:, j] = -sin * v, cos * v
        xdd[:, i] = -sin * a - cos * v * v / r
        xdd[:, j] = cos * a - sin * v * v / r
        return x, xd, xdd

    return Motion(np.asarray(start, dtype=float), traj.duration, ((0.0, traj),), shape)


def _waypoint_positions(w: Waypoints, start: np.ndarray) -> np.ndarray:
    return np.array([start] + [p.value if p.value is not None else start + p.offset for p in w.points])


def _waypoint_velocities(P: np.ndarray, dts: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """Per axis, the harmonic mean of the neighbouring segments' mean velocities (0 at a turn and at the ends)."""
    d = np.diff(P, axis=0) / dts[:, None]
    V = np.zeros_like(P)
    a, b = d[:-1], d[1:]
    same = a * b > 0
    V[1:-1] = np.where(same, 2 * a * b / np.where(same, a + b, 1.0), 0.0)
    return np.clip(V, -vmax, vmax)


def rest_to_rest_s(p0, p1, vmax, amax, jmax) -> float:
    """Shortest time [s] from rest at p0 to rest at p1 within the limits (per axis, synchronised)."""
    return _profile(p0, [0.0] * len(p0), p1, [0.0] * len(p0), vmax, amax, jmax).duration


def _waypoints_motion(w: Waypoints, start: np.ndarray, field: str = "scenario.trajectories[]") -> Motion:
    P = _waypoint_positions(w, np.asarray(start, dtype=float))
    T = np.array([w.t_s] + [p.t_s for p in w.points])
    dts = np.diff(T)
    vmax, amax, jmax = (np.asarray(x, dtype=float) for x in (w.max_velocity, w.max_acceleration, w.max_jerk))
    H = _waypoint_velocities(P, dts, vmax)
    level = [0] * len(P)  # waypoint k passes at H[k] * VELOCITY_SCALES[level[k]]; levels only rise
    while True:  # each pass succeeds or raises one level: it ends
        segments, restart = [], False
        for i in range(len(dts)):
            v0 = H[i] * VELOCITY_SCALES[level[i]]
            for lvl in range(level[i + 1], len(VELOCITY_SCALES)):  # arrive slower where the time is not kept
                traj = _profile(P[i], v0, P[i + 1], H[i + 1] * VELOCITY_SCALES[lvl], vmax, amax, jmax,
                                min_duration=dts[i])
                if traj is not None and traj.duration <= dts[i] + SEGMENT_SLACK_S:
                    level[i + 1] = lvl
                    break
            else:
                if not np.any(v0):  # from rest, arriving at rest too: the waypoint comes too early
                    _too_early(w, i, P, T, vmax, amax, jmax, field)
                level[i] += 1  # pass the previous point slower
                restart = True
                break
            segments.append((T[i] - T[0], traj))
        if not restart:
            break
    return Motion(P[0], float(T[-1] - T[0]), tuple(segments), lambda P_, V_, A_: (P_, V_, A_), P[-1])


def _too_early(w: Waypoints, i: int, P, T, vmax, amax, jmax, field: str) -> None:
    need = rest_to_rest_s(P[i], P[i + 1], vmax, amax, jmax)
    since = "the start t" if i == 0 else f"waypoints[{i - 1}]"
    if T[i + 1] - T[i] < need - SEGMENT_SLACK_S:
        raise SpecError(f"{field}.waypoints[{i}].t", w.points[i].t_s,
                        f"a time >= {T[i] + need:.6g} s: from {since} ({T[i]:g} s), at rest there, the move needs at "
                        f"least {need:.6g} s within max_velocity, max_acceleration and max_jerk")
    raise TankctlError(f"{field}.waypoints[{i}]: ruckig found no profile from {since}; please report this spec")


def plan(traj: Trajectory, start: np.ndarray, field: str = "scenario.trajectories[]") -> Motion:
    """The motion of `traj` from the set-point `start` (task coordinates, (dim,))."""
    start = np.asarray(start, dtype=float)
    if isinstance(traj, Line):
        return _line_motion(traj.offset, traj.max_velocity, traj.max_acceleration, traj.max_jerk, start)
    if isinstance(traj, Circle):
        return _circle_motion(traj, start)
    return _waypoints_motion(traj, start, field)


# ------------------------------------------------------------------ parsing


def _units(task: Task) -> str:
    return "m" if task.type == "position" or task.prismatic else "rad"


def _positive(value: Any, field: str, what: str) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
    if not ok:
        raise SpecError(field, value, what)
    return float(value)


def _vector(value: Any, size: int, field: str, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise SpecError(field, value, f"{count(size, 'value')} ({what})")
    return arr


def _limits(raw: dict, f: str, task: Task, per_axis: bool) -> tuple:
    """(velocity, acceleration, jerk): scalars (along the path) or per-axis tuples."""
    u = _units(task)
    out = []
    for key, default, unit in zip(("max_velocity", "max_acceleration", "max_jerk"), DEFAULT_LIMITS[u],
                                  (f"{u}/s", f"{u}/s^2", f"{u}/s^3")):
        value = raw.get(key, default)
        if per_axis:
            if isinstance(value, list):
                if len(value) != task.dim:
                    raise SpecError(f"{f}.{key}", value, f"a number > 0 [{unit}] or {task.dim} of them (one per "
                                    f"axis of task {task.name})")
                out.append(tuple(_positive(v, f"{f}.{key}[{k}]", f"a number > 0 [{unit}]")
                                 for k, v in enumerate(value)))
            else:
                out.append((_positive(value, f"{f}.{key}", f"a number > 0 [{unit}], or one per axis"),) * task.dim)
        else:
            out.append(_positive(value, f"{f}.{key}", f"one number > 0 [{unit}] along the path (not per axis)"))
    return tuple(out)


def _parse_one(raw: dict, f: str, tasks: tuple[Task, ...], index: dict, duration_s: float, tol: float) -> Trajectory:
    name = raw["task"]
    if name not in index:
        raise UnknownNameError("task", name, index, f"{f}.task")
    k = index[name]
    task = tasks[k]
    kind = raw["type"]
    if task.type == "orientation":
        raise SpecError(f"{f}.task", name, "a position or joint task (trajectories on orientation tasks are not "
                        "supported; step an orientation with scenario.steps)")
    extra = sorted(set(raw) - _KEYS[kind])
    if extra:
        key = extra[0]
        raise SpecError(f"{f}.{key}", raw[key], f"no '{key}' key in a {kind} trajectory; its keys are "
                        f"{', '.join(sorted(_KEYS[kind]))}")
    t0 = float(raw["t"])
    if not 0.0 <= t0 < duration_s:
        raise SpecError(f"{f}.t", raw["t"], f"a start time in [0, scenario.duration = {duration_s:g}) [s]")
    if kind == "line":
        if "offset" not in raw:
            raise SpecError(f"{f}.offset", "<missing>", f"{count(task.dim, 'value')}, the line's end relative to its start")
        offset = _vector(raw["offset"], task.dim, f"{f}.offset", f"task coordinates of {task.name} [{_units(task)}]")
        if not np.any(offset):
            raise SpecError(f"{f}.offset", raw["offset"], "a non-zero offset (a line of length 0 does not move)")
        vmax, amax, jmax = _limits(raw, f, task, per_axis=False)
        motion = _line_motion(offset, vmax, amax, jmax, np.zeros(task.dim))
        traj = Line(k, t0, offset, vmax, amax, jmax, motion.duration_s)
    elif kind == "circle":
        traj = _parse_circle(raw, f, k, task, t0)
    else:
        traj = _parse_waypoints(raw, f, k, task, t0, duration_s)
    if traj.t_end_s > duration_s + tol:
        latest = duration_s - traj.duration_s
        key, value = "t", raw["t"]
        if latest >= 0:
            when = f"a start time <= {latest:.6g} s"
        elif kind == "circle":  # too long whenever it starts: name what sets its length
            key = "duration" if "duration" in raw else "turns"
            value = raw.get(key, 1)
            when = f"{'a shorter duration' if key == 'duration' else 'fewer turns'} (or a longer scenario.duration)"
        else:
            when = f"a shorter {kind} or a longer scenario.duration"
        raise SpecError(f"{f}.{key}", value, f"{when}: the {kind} takes {traj.duration_s:.6g} s and must end by "
                        f"scenario.duration = {duration_s:g} s")
    return traj


def _parse_circle(raw: dict, f: str, k: int, task: Task, t0: float) -> Circle:
    if task.type != "position" or task.dim < 2:
        raise SpecError(f"{f}.task", raw["task"], f"a position task with >= 2 axes for a circle ({task.name} is a "
                        f"{task.type} task with {task.dim} axis{'es' if task.dim > 1 else ''})")
    for key in ("radius", "speed"):
        if key not in raw:
            raise SpecError(f"{f}.{key}", "<missing>", f"the circle's {key} (> 0)")
    radius = _positive(raw["radius"], f"{f}.radius", "a radius > 0 [m]")
    speed = _positive(raw["speed"], f"{f}.speed", "a path speed > 0 [m/s]")
    plane = raw.get("plane", list(DEFAULT_PLANE))
    if len(set(plane)) != 2 or not all(0 <= int(p) < task.dim for p in plane):
        raise SpecError(f"{f}.plane", plane, f"two distinct axis indices in [0, {task.dim - 1}] of task {task.name}")
    _, amax, jmax = _limits({**raw, "max_velocity": speed}, f, task, per_axis=False)
    if "turns" in raw and "duration" in raw:
        raise SpecError(f"{f}.duration", raw["duration"], "no duration with turns (one of them sets the length)")
    if "duration" in raw:
        total = _positive(raw["duration"], f"{f}.duration", "a duration > 0 [s]")
        ramp = _profile([0.0], [0.0], [0.0], [speed], [speed], [amax], [jmax], velocity_only=True).duration
        if total < 2 * ramp:
            raise SpecError(f"{f}.duration", raw["duration"], f"a duration >= {2 * ramp:.6g} s: the ramps up to speed "
                            f"{speed:g} m/s and down take {ramp:.6g} s each within max_acceleration and max_jerk")
        length = speed * (total - ramp)  # each ramp covers speed * ramp / 2 (a symmetric S-curve)
    else:
        length = 2 * math.pi * radius * _positive(raw.get("turns", 1.0), f"{f}.turns", "a number of turns > 0")
    c = Circle(k, t0, radius, speed, (int(plane[0]), int(plane[1])), length, amax, jmax, 0.0)
    return replace(c, duration_s=_circle_motion(c, np.zeros(task.dim)).duration_s)


def _parse_waypoints(raw: dict, f: str, k: int, task: Task, t0: float, duration_s: float) -> Waypoints:
    if "waypoints" not in raw:
        raise SpecError(f"{f}.waypoints", "<missing>", "a list of {t, offset} or {t, value} points")
    points, last = [], t0
    for j, p in enumerate(raw["waypoints"]):
        g = f"{f}.waypoints[{j}]"
        if ("offset" in p) == ("value" in p):
            raise SpecError(g, p, "exactly one of 'offset' and 'value'")
        key = "offset" if "offset" in p else "value"
        arr = _vector(p[key], task.dim, f"{g}.{key}", f"task coordinates of {task.name} [{_units(task)}]")
        t = float(p["t"])
        if not last < t < duration_s:
            before = "the trajectory's start t" if j == 0 else f"waypoints[{j - 1}].t"
            raise SpecError(f"{g}.t", p["t"], f"a time in ({last:g}, scenario.duration = {duration_s:g}) [s], after "
                            f"{before} (times strictly increasing)")
        points.append(Waypoint(t, arr if key == "offset" else None, arr if key == "value" else None))
        last = t
    vmax, amax, jmax = _limits(raw, f, task, per_axis=True)
    return Waypoints(k, t0, tuple(points), vmax, amax, jmax)


def _setpoint_of_step(step: SetpointStep, initial: np.ndarray) -> np.ndarray:
    """A step's set-point (position and joint tasks: tools/sim/scenario.py has the orientation case)."""
    return np.asarray(step.value, dtype=float) if step.value is not None else initial + step.offset


def _check_overlaps(trajs: list[Trajectory], steps: list[SetpointStep], tasks: tuple[Task, ...], tol: float) -> None:
    def what(j: int) -> str:
        tr = trajs[j]
        return (f"scenario.trajectories[{j}] ({tr.type} on task {tasks[tr.task].name}, {tr.t_s:g} to "
                f"{tr.t_end_s:.6g} s)")

    for j, tr in enumerate(trajs):
        for i in range(j):
            other = trajs[i]
            if other.task == tr.task and tr.t_s < other.t_end_s - tol and other.t_s < tr.t_end_s - tol:
                raise SpecError(f"scenario.trajectories[{j}].t", tr.t_s, f"a {tr.type} that does not overlap "
                                f"{what(i)}; this one runs {tr.t_s:g} to {tr.t_end_s:.6g} s (two trajectories of "
                                f"one task must not overlap in time)")
        for s, st in enumerate(steps):
            if st.task == tr.task and tr.t_s - tol < st.t_s < tr.t_end_s - tol:
                raise SpecError(f"scenario.steps[{s}].t", st.t_s, f"a time before {tr.t_s:g} s or from "
                                f"{tr.t_end_s:.6g} s on: {what(j)} moves this task then (a step and a trajectory of "
                                f"one task must not overlap)")


def parse_trajectories(raw: list | None, tasks: tuple[Task, ...], steps: list[SetpointStep], duration_s: float,
                       sample_time_s: float, initial: Callable[[], list[np.ndarray]],
                       check_targets: Callable | None = None) -> tuple[Trajectory, ...]:
    """The parsed `scenario.trajectories` (in file order), validated against each other and
    the steps (`steps` in file order, so messages can name them). `initial()` gives every
    task's set-point at t = 0; it is called only if a waypoint has an absolute value or
    `check_targets` is given (the other plans do not depend on where they start).
    `check_targets(trajectories, steps, initial set-points)` (the loader's joint-limit check)
    runs before the waypoints are timed: a target out of reach is named first."""
    if not raw:
        return ()
    tol = TIME_TOL * sample_time_s
    index = {t.name: k for k, t in enumerate(tasks)}
    trajs = [_parse_one(r, f"scenario.trajectories[{j}]", tasks, index, duration_s, tol) for j, r in enumerate(raw)]
    _check_overlaps(trajs, steps, tasks, tol)
    if check_targets is not None:
        check_targets(tuple(trajs), steps, initial())
    absolute = [j for j, tr in enumerate(trajs)
                if isinstance(tr, Waypoints) and any(p.value is not None for p in tr.points)]
    starts = start_setpoints(trajs, steps, initial()) if absolute else {}
    for j, tr in enumerate(trajs):  # the waypoints' reachability (lines and circles: checked above)
        if isinstance(tr, Waypoints):
            start = starts[j] if j in starts else np.zeros(tasks[tr.task].dim)
            _waypoints_motion(tr, start, f"scenario.trajectories[{j}]")
    return tuple(trajs)


def start_setpoints(trajs, steps: list[SetpointStep], initial: list[np.ndarray]) -> dict[int, np.ndarray]:
    """{trajectory index: the set-point in force at its start}: steps and earlier trajectories
    of its task in time order (they do not overlap, checked first)."""
    out = {}
    for k in {tr.task for tr in trajs}:
        events = [(st.t_s, 0, st) for st in steps if st.task == k]
        events += [(tr.t_s, 1, j) for j, tr in enumerate(trajs) if tr.task == k]
        current = np.asarray(initial[k], dtype=float)
        for _, kind, item in sorted(events, key=lambda e: (e[0], e[1])):
            if kind == 0:
                current = _setpoint_of_step(item, initial[k])
            else:
                out[item] = current
                current = _final_setpoint(trajs[item], current, f"scenario.trajectories[{item}]")
    return out


def _final_setpoint(tr: Trajectory, start: np.ndarray, field: str) -> np.ndarray:
    """Where a trajectory leaves its set-point. A line's and waypoints' end needs no timing (so
    a target out of reach is reported as such before any timing check); a circle's is planned."""
    if isinstance(tr, Line):
        return start + tr.offset
    if isinstance(tr, Waypoints):
        return _waypoint_positions(tr, start)[-1]
    return plan(tr, start, field).final


def targets(trajs, steps: list[SetpointStep], initial: list[np.ndarray]) -> list[tuple[int, str, np.ndarray]]:
    """(task, the spec field, the set-point it commands) for every point a trajectory must
    reach: a line's end, each waypoint (a circle stays on its circle)."""
    starts = start_setpoints(trajs, steps, initial)
    out = []
    for j, tr in enumerate(trajs):
        f = f"scenario.trajectories[{j}]"
        if isinstance(tr, Line):
            out.append((tr.task, f"{f}.offset", starts[j] + tr.offset))
        elif isinstance(tr, Waypoints):
            for i, x in enumerate(_waypoint_positions(tr, starts[j])[1:]):
                out.append((tr.task, f"{f}.waypoints[{i}]", x))
    return out
