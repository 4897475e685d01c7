"""Trajectory scenarios (`scenario.trajectories`): the set-point and its velocity on the
sample grid, their consistency and limits, and one-line errors for bad trajectories.

Tolerances: limits hold on the samples to 1e-6 relative (finite differences of xd_dot
bound the acceleration and jerk by the mean-value theorem, so only rounding is allowed);
xd is the trapezoid integral of xd_dot to dt^3 j_max / 12 (+0.1 %) per sample (the
trapezoid rule's error on a jerk-limited motion, j_max the bound on d^3x/dt^3) and to
1e-8 [m or rad] summed over the whole run.
"""

from __future__ import annotations

import copy
import subprocess
import sys

import numpy as np
import pytest
import yaml

from tankctl.errors import SpecError, UnknownNameError
from tankctl.spec.load import parse_spec, resolve_spec_path
from tankctl.spec.trajectory import DEFAULT_LIMITS, Circle, Line, Waypoints
from tankctl.tools.sim.scenario import initial_setpoints, schedule

REL = 1e-6
LINE = {"task": "x1", "type": "line", "t": 0.25, "offset": [-0.10, 0.05], "max_velocity": 0.2,
        "max_acceleration": 1.5, "max_jerk": 20.0}
CIRCLE = {"task": "x1", "type": "circle", "t": 3.0, "radius": 0.03, "speed": 0.08, "turns": 1.5}
WAYPOINTS = {"task": "x4", "type": "waypoints", "t": 0.5, "max_velocity": 0.6,
             "waypoints": [{"t": 1.5, "offset": [0.2]}, {"t": 2.5, "offset": [0.35]}, {"t": 3.5, "value": [0.05]}]}
STEPS = [{"t": 2.0, "task": "x2", "offset": [0.05]}, {"t": 2.5, "task": "x1", "offset": [0.0, 0.02]}]


@pytest.fixture(scope="module")
def panda_raw():
    return yaml.safe_load(resolve_spec_path("panda_paper").read_text())


def _with(raw, trajectories, steps=None, **scenario):
    raw = copy.deepcopy(raw)
    raw["scenario"]["trajectories"] = trajectories
    if steps is not None:
        raw["scenario"]["steps"] = steps
    raw["scenario"].update(scenario)
    return raw


@pytest.fixture(scope="module")
def run(panda_raw):
    """The spec with a line, a step, a circle on x1; waypoints on the joint task; a step on x2."""
    spec = parse_spec(_with(panda_raw, [LINE, CIRCLE, WAYPOINTS], STEPS))
    s = schedule(spec)
    dt = spec.sample_time_s
    k = np.arange(int(round(spec.scenario.duration_s / dt)))
    X = np.array([s(kk * dt) for kk in k])
    V = np.array([s.velocity(kk * dt) for kk in k])
    return spec, s, k * dt, X, V


def _slots(spec, name):
    xd_at = np.cumsum([0] + [t.xd_size for t in spec.tasks])
    v_at = np.cumsum([0] + [t.dim for t in spec.tasks])
    k = [t.name for t in spec.tasks].index(name)
    return slice(xd_at[k], xd_at[k + 1]), slice(v_at[k], v_at[k + 1])


def test_parsed_form(run):
    spec = run[0]
    line, circle, wps = spec.scenario.trajectories
    assert isinstance(line, Line) and isinstance(circle, Circle) and isinstance(wps, Waypoints)
    assert circle.plane == (0, 1) and circle.length_m == pytest.approx(1.5 * 2 * np.pi * 0.03)
    assert wps.max_velocity == (0.6,) and wps.max_jerk == (DEFAULT_LIMITS["rad"][2],) and wps.t_end_s == 3.5
    assert line.t_end_s < 2.0 < 2.5 < circle.t_s


def test_xd_is_the_integral_of_xd_dot(run):
    spec, _, t, X, V = run
    dt = spec.sample_time_s
    steps = {int(round(st.t_s / dt)) for st in spec.scenario.steps}
    c = spec.scenario.trajectories[1]
    v, r, (_, a_path, j_path) = c.speed_m_s, c.radius_m, DEFAULT_LIMITS["m"]
    circle_jerk = j_path + 2 * v * a_path / r + v**3 / r**2  # |d^3x/dt^3| on the circle, centripetal part too
    for name, jerk in (("x1", max(20.0, circle_jerk)), ("x4", DEFAULT_LIMITS["rad"][2])):
        xs, vs = _slots(spec, name)
        dx = np.diff(X[:, xs], axis=0)
        trap = (V[1:, vs] + V[:-1, vs]) / 2 * dt
        keep = np.array([k + 1 not in steps for k in range(len(dx))])
        err = (dx - trap)[keep]
        assert np.abs(err).max() <= dt**3 * jerk / 12 * (1 + 1e-3) + 1e-12, name
        assert np.abs(err.sum(axis=0)).max() <= 1e-8, name


def test_xd_dot_is_continuous_and_starts_and_ends_at_rest(run):
    spec, _, t, X, V = run
    dt = spec.sample_time_s
    moving = np.zeros(V.shape, dtype=bool)
    for tr in spec.scenario.trajectories:
        _, vs = _slots(spec, spec.tasks[tr.task].name)
        moving[(t > tr.t_s) & (t < tr.t_end_s), vs] = True
    assert moving.any() and not V[~moving].any()  # at rest at each start and end, 0 where nothing moves
    circle = spec.scenario.trajectories[1]
    centripetal = circle.speed_m_s**2 / circle.radius_m
    for name, amax in (("x1", max(1.5, DEFAULT_LIMITS["m"][1] + centripetal)), ("x4", DEFAULT_LIMITS["rad"][1])):
        _, vs = _slots(spec, name)
        assert np.abs(np.diff(V[:, vs], axis=0)).max() <= amax * dt * (1 + REL), name


def test_limits_hold_on_the_samples(run):
    spec, _, t, X, V = run
    dt = spec.sample_time_s
    _, vs = _slots(spec, "x1")
    on = t < 2.0  # the line only
    speed = np.linalg.norm(V[on][:, vs], axis=1)
    acc = np.linalg.norm(np.diff(V[on][:, vs], axis=0), axis=1) / dt
    jerk = np.linalg.norm(np.diff(V[on][:, vs], 2, axis=0), axis=1) / dt**2
    assert speed.max() == pytest.approx(0.2, rel=1e-6)  # reached: the line is long enough
    assert acc.max() <= 1.5 * (1 + REL) and jerk.max() <= 20.0 * (1 + REL)
    _, vs = _slots(spec, "x4")
    v = V[:, vs][:, 0]
    assert np.abs(v).max() <= 0.6 * (1 + REL)
    assert np.abs(np.diff(v)).max() / dt <= DEFAULT_LIMITS["rad"][1] * (1 + REL)
    assert np.abs(np.diff(v, 2)).max() / dt**2 <= DEFAULT_LIMITS["rad"][2] * (1 + REL)


def test_line_ends_at_its_offset_and_a_later_step_replaces_it(run):
    spec, _, t, X, _ = run
    init = np.concatenate(initial_setpoints(spec))
    xs, _ = _slots(spec, "x1")
    line = spec.scenario.trajectories[0]
    held = X[(t >= line.t_end_s) & (t < 2.5)][:, xs]
    assert np.allclose(held, init[xs] + [-0.10, 0.05], atol=1e-12, rtol=0)
    assert np.allclose(X[(t >= 2.5) & (t < 3.0)][:, xs], init[xs] + [0.0, 0.02], atol=0, rtol=0)


def test_circle_radius_speed_and_start(run):
    spec, _, t, X, V = run
    init = np.concatenate(initial_setpoints(spec))
    xs, vs = _slots(spec, "x1")
    circle = spec.scenario.trajectories[1]
    start = init[xs] + [0.0, 0.02]  # the step's set-point in force at the circle's start
    centre = start - [circle.radius_m, 0.0]
    on = (t >= circle.t_s) & (t < circle.t_end_s)
    assert np.abs(np.linalg.norm(X[on][:, xs] - centre, axis=1) - circle.radius_m).max() < 1e-12
    speed = np.linalg.norm(V[on][:, vs], axis=1)
    assert speed.max() == pytest.approx(circle.speed_m_s, rel=1e-9) and speed.max() <= circle.speed_m_s * (1 + 1e-12)
    v1 = V[on][1, vs]  # leaves along +e_1
    assert speed[0] == 0.0 and v1[1] > 0 and abs(v1[0]) < 1e-6 * v1[1]
    # 1.5 turns end opposite the start, across the centre
    assert np.allclose(X[t >= circle.t_end_s][:, xs], centre - [circle.radius_m, 0.0], atol=1e-12)


def test_waypoints_reached_at_their_times(run):
    spec, s, t, X, V = run
    init = np.concatenate(initial_setpoints(spec))
    xs, vs = _slots(spec, "x4")
    for p, want in zip(spec.scenario.trajectories[2].points, (0.2, 0.35)):
        assert s(p.t_s)[xs][0] == pytest.approx(init[xs][0] + want, abs=1e-9)
    assert s(3.5)[xs][0] == pytest.approx(0.05, abs=1e-9) and s.velocity(3.5)[vs][0] == 0.0
    assert s.velocity(1.5)[vs][0] > 0.05  # passes the first waypoint moving, not stopped


def test_schedule_holds_after_the_last_trajectory(run):
    spec, s, t, X, _ = run
    assert s(100.0).tolist() == X[-1].tolist() and not s.velocity(100.0).any()
    ends = {tr.t_end_s for tr in spec.scenario.trajectories}
    assert s.change_times == tuple(sorted({0.25, 0.5, 3.0, 2.0, 2.5} | ends))  # starts, steps, ends


def _todays_schedule(spec):
    """The schedule before trajectories (steps only), written again."""
    from tankctl.tools.sim.scenario import _apply

    init = initial_setpoints(spec)
    current, times, xds = [v.copy() for v in init], [-np.inf], [np.concatenate(init)]
    for step in spec.scenario.steps:
        current[step.task] = _apply(spec.tasks[step.task], init[step.task], step.offset, step.value)
        if times[-1] == step.t_s:
            xds[-1] = np.concatenate(current)
        else:
            times.append(step.t_s)
            xds.append(np.concatenate(current))
    return tuple(times), xds


@pytest.mark.parametrize("name", ["panda_paper", "double_pendulum_paper"])
def test_without_trajectories_the_schedule_is_todays(name):
    from tankctl.spec.load import load_spec

    spec = load_spec(name)
    s = schedule(spec)
    times, xds = _todays_schedule(spec)
    assert s.times == times and all(np.array_equal(a, b) for a, b in zip(s.xd, xds)) and len(s.xd) == len(xds)
    assert s.change_times == times[1:] and s.moving_xd is None
    dt = spec.sample_time_s
    for k in range(0, int(spec.scenario.duration_s / dt), 7):
        assert s.index(k * dt) == sum(k * dt + 1e-9 * dt >= tt for tt in times[1:])
        assert np.array_equal(s(k * dt), xds[s.index(k * dt)])
    assert s.velocity(2.0).tolist() == [0.0] * sum(t.dim for t in spec.tasks)


def _replace(i, **kv):
    def edit(trajs):
        trajs[i] = {**trajs[i], **kv}
        for k in [k for k, v in kv.items() if v is None]:
            trajs[i].pop(k)
    return edit


ERRORS = {
    "unknown task": (_replace(0, task="x9"), UnknownNameError, ["scenario.trajectories[0].task", "'x9'", "x1, x2"]),
    "orientation task": (_replace(0, task="x3", offset=[0.1, 0, 0]), SpecError,
                         ["scenario.trajectories[0].task", "'x3'", "position or joint task", "orientation"]),
    "overlap": (_replace(1, t=1.0), SpecError, ["scenario.trajectories[1].t", "1.0", "scenario.trajectories[0]",
                                                 "line on task x1", "must not overlap"]),
    "step overlap": (_replace(1, t=2.4), SpecError, ["scenario.steps[1].t", "2.5", "scenario.trajectories[1]",
                                                      "circle on task x1", "must not overlap"]),
    "unreachable waypoint": (_replace(2, waypoints=[{"t": 0.6, "offset": [0.5]}]), SpecError,
                             ["scenario.trajectories[2].waypoints[0].t", "0.6", "a time >= 1.73333 s",
                              "at least 1.23333 s"]),
    "radius <= 0": (_replace(1, radius=0), SpecError, ["scenario.trajectories[1].radius", "0", "> 0"]),
    "speed <= 0": (_replace(1, speed=-0.1), SpecError, ["scenario.trajectories[1].speed", "-0.1", "> 0"]),
    "plane repeated": (_replace(1, plane=[1, 1]), SpecError, ["scenario.trajectories[1].plane", "[1, 1]",
                                                              "two distinct axis indices in [0, 1]"]),
    "plane out of range": (_replace(1, plane=[0, 2]), SpecError,
                           ["scenario.trajectories[1].plane", "[0, 2]", "[0, 1]"]),
    "circle on one axis": (_replace(1, task="x2"), SpecError, ["scenario.trajectories[1].task", "'x2'", ">= 2 axes"]),
    "key of another type": (_replace(0, radius=0.1), SpecError, ["scenario.trajectories[0].radius",
                                                                 "no 'radius' key in a line trajectory"]),
    "ends after the scenario": (_replace(1, turns=10), SpecError, ["scenario.trajectories[1].turns", "10",
                                                                   "fewer turns", "must end by scenario.duration = 8"]),
    "starts too late to end": (_replace(1, t=7.0), SpecError, ["scenario.trajectories[1].t", "7.0", "a start time <=",
                                                               "must end by scenario.duration = 8"]),
    "waypoint times": (_replace(2, waypoints=[{"t": 2.0, "offset": [0.1]}, {"t": 1.9, "offset": [0.0]}]), SpecError,
                       ["scenario.trajectories[2].waypoints[1].t", "1.9", "strictly increasing"]),
    "zero line": (_replace(0, offset=[0, 0]), SpecError, ["scenario.trajectories[0].offset", "non-zero"]),
    "offset size": (_replace(0, offset=[0.1]), SpecError, ["scenario.trajectories[0].offset", "2 values"]),
    "per-axis line limit": (_replace(0, max_velocity=[0.1, 0.1]), SpecError, ["scenario.trajectories[0].max_velocity",
                                                                              "along the path"]),
    "turns and duration": (_replace(1, duration=3.0), SpecError, ["scenario.trajectories[1].duration", "turns"]),
    "circle duration too short": (_replace(1, turns=None, duration=0.05), SpecError,
                                  ["scenario.trajectories[1].duration", "0.05", "ramps"]),
    "start time": (_replace(0, t=8.0), SpecError, ["scenario.trajectories[0].t", "[0, scenario.duration = 8)"]),
    "unknown type": (_replace(0, type="spiral"), SpecError, ["scenario.trajectories[0].type", "line | circle"]),
}


@pytest.mark.parametrize("case", list(ERRORS))
def test_bad_trajectory_message(case, panda_raw):
    edit, kind, fragments = ERRORS[case]
    trajs = copy.deepcopy([LINE, CIRCLE, WAYPOINTS])
    edit(trajs)
    with pytest.raises(kind) as info:
        parse_spec(_with(panda_raw, trajs, STEPS))
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, f"{case}: {fragment!r} not in {message!r}"


def test_circle_by_duration(panda_raw):
    circle = {k: v for k, v in CIRCLE.items() if k != "turns"} | {"duration": 2.0}
    spec = parse_spec(_with(panda_raw, [circle], []))
    tr = spec.scenario.trajectories[0]
    assert tr.duration_s == pytest.approx(2.0, abs=1e-9) and tr.length_m < 2.0 * tr.speed_m_s


def test_the_spec_loader_imports_ruckig_only_for_trajectories():
    code = ("import sys; from tankctl.spec.load import load_spec; load_spec('panda_paper'); "
            "assert 'ruckig' not in sys.modules, 'ruckig imported'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_waypoints_pass_moving_where_rest_to_rest_would_be_too_slow():
    """0.03 rad in 0.12 s needs 0.36 s from rest to rest; passing the waypoints moving keeps the times."""
    from tankctl.spec.trajectory import Waypoint, plan

    w = Waypoints(0, 0.0, tuple(Waypoint(t, np.array([x]), None) for t, x in ((1.0, 0.3), (1.12, 0.33), (1.8, 0.5))),
                  (0.5,), (2.0,), (20.0,))
    dt = 1e-3
    x, v, _ = plan(w, np.zeros(1)).sample(np.arange(1801) * dt)
    assert np.allclose(x[[1000, 1120, 1800], 0], [0.3, 0.33, 0.5], atol=1e-12) and v[1000, 0] > 0.2
    assert np.abs(v).max() <= 0.5 * (1 + REL) and np.abs(np.diff(v[:, 0])).max() / dt <= 2.0 * (1 + REL)
    assert np.abs(np.diff(v[:, 0], 2)).max() / dt**2 <= 20.0 * (1 + REL) and abs(v[-1, 0]) < 1e-12


def test_back_to_back_trajectories_and_a_step_at_the_end(panda_raw):
    """A trajectory may start where the last one ended, a step may come at a trajectory's end."""
    first = parse_spec(_with(panda_raw, [LINE], [])).scenario.trajectories[0]
    back = {**LINE, "t": first.t_end_s, "offset": [0.1, -0.05]}
    later = 2.5
    steps = [{"t": first.t_end_s, "task": "x2", "offset": [0.01]}, {"t": later, "task": "x1", "offset": [0.0, 0.03]}]
    spec = parse_spec(_with(panda_raw, [LINE, back], steps))
    s = schedule(spec)
    init = np.concatenate(initial_setpoints(spec))
    x1, _ = _slots(spec, "x1")
    x2, _ = _slots(spec, "x2")
    end = spec.scenario.trajectories[1].t_end_s
    assert np.allclose(s(end + 0.01)[x1], init[x1], atol=1e-15, rtol=0)  # back where it started
    assert np.array_equal(s(later)[x1], init[x1] + [0.0, 0.03])
    k = int(np.ceil(first.t_end_s / spec.sample_time_s))  # the first sample at or after the step
    dt = spec.sample_time_s
    assert s((k - 1) * dt)[x2][0] == init[x2][0] and s(k * dt)[x2][0] == init[x2][0] + 0.01


def test_joint_trajectory_beyond_the_joint_limit_is_refused():
    """A waypoint (or a line's end) past the joint's URDF limit: one line naming it and the range."""
    import copy

    from tankctl.errors import SpecError
    from tankctl.spec.load import load_spec, parse_spec

    raw = copy.deepcopy(load_spec("panda_paper").raw)
    raw["scenario"] = {"duration": 30.0, "trajectories": [
        {"task": "x4", "type": "waypoints", "t": 0.5, "waypoints": [{"t": 25.0, "value": [3.5]}]}]}
    with pytest.raises(SpecError, match=r"waypoints\[0\].*3\.5.*panda_joint1 within its limits"):
        parse_spec(raw)
    # Too early as well: the limit is named first, not the timing (which no time would fix).
    raw["scenario"]["trajectories"][0]["waypoints"] = [{"t": 1.0, "value": [3.5]}, {"t": 2.0, "value": [0.0]}]
    with pytest.raises(SpecError, match=r"waypoints\[0\].*3\.5.*panda_joint1 within its limits"):
        parse_spec(raw)
