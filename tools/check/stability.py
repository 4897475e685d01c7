"""Discrete-time stability of the sampled closed loop (`tankctl check`).

The loop is what `tankctl simulate` runs on the exact model: the control step at sample
time dt, its torque held over the sample (zero-order hold), then the robot's own
dynamics (MuJoCo, RK4, one step of dt). Around a hold at a configuration q* (xd = x(q*),
dq = 0, an equilibrium of the loop) the map (q_k, dq_k) -> (q_{k+1}, dq_{k+1}) is
linearised by central differences; the loop is locally stable when the spectral radius
of that 2n x 2n Jacobian is <= 1 + RADIUS_TOL.

The controller's own state is held at its equilibrium value: the tank's linearisation is
neutral (its power is quadratic in the velocities, so it has an eigenvalue 1 that says
nothing about the robot), and the previous law's x_hat follows x at rate K_P, slower
than the sampled modes this check is about. Tank laws are checked in each mode the tank
can put them in: the proposed law with the tank at E0 (hierarchy, alpha = valve(E0))
and empty (E = E_min: alpha = 0, the hierarchy ceded); the previous law active.

Units: dt [s], q [rad or m], eigenvalues per sample [1].
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from tankctl.spec.load import parse_spec, robot_for
from tankctl.spec.model import Spec, default_params, params_layout, state_layout

from .gravity import Shortfall, gravity_shortfalls
from .gravity import remedy as gravity_remedy

# Central differences with these steps give the Jacobian to ~1e-9 on the paper's robots;
# a radius within RADIUS_TOL of 1 counts as stable (neutral to this precision).
FD_STEP_Q = 1e-6  # [rad or m]
FD_STEP_DQ = 1e-6  # [rad/s or m/s]
RADIUS_TOL = 1e-6
SCALE_RANGE = (1.0 / 64.0, 64.0)  # gain scales searched by the check
DT_RANGE = (1.0 / 16.0, 16.0)  # sample times searched, relative to the spec's
DT_FLOOR_S = 1e-4  # ... and down to at least this [s]: a slow spec (0.1 s) may be stable at 1 kHz
HEAVY_CUT = 0.5  # a damping-limit factor below this: the report says which sample time keeps the full D


@dataclass
class ModeResult:
    label: str  # "hold at q0, tank at E0", ...
    q: np.ndarray
    spectral_radius: float
    eigenvalue: complex  # the dominant one
    dominant_joints: list[str]
    dominant_task: str


@dataclass
class Report:
    spec_name: str
    method: str
    sample_time_s: float
    damping_limit: float | None
    spectral_radius: float  # worst over configurations and modes
    stable: bool
    dominant: ModeResult
    max_stable_sample_time_s: float
    tasks: dict[str, dict[str, float]]  # per task: max_stable_D_scale, max_stable_K_scale, damper_ratio
    modes: list[ModeResult] = field(default_factory=list)
    wall_s: float = 0.0
    conditioning_q0: float = 1.0  # rho of the hierarchy at q0 (control-step.md, "Near singularities")
    hierarchy_valve_q0: float = 1.0  # sigma at q0: < 1 means every step there cedes the hierarchy
    # The sampled-damping limit's factor on each task's D (1: not acting): at the hold at q0,
    # and the smallest along the scenario's run (None: not run, or it diverged).
    damping_scale_q0: dict[str, float] = field(default_factory=dict)
    damping_scale_min: dict[str, float] | None = None
    # Joints whose limits.torque is below their gravity torque, at q0 and along the scenario.
    gravity: list[Shortfall] = field(default_factory=list)

    @property
    def holds(self) -> bool:
        """Every checked configuration's gravity torque is within the torque bounds."""
        return not self.gravity

    @property
    def passed(self) -> bool:
        """What `tankctl check` exits 0 on: a stable loop that can hold the arm."""
        return self.stable and self.holds

    def to_json(self) -> dict:
        d = self.dominant
        return {
            "spec": self.spec_name,
            "method": self.method,
            "sample_time_s": self.sample_time_s,
            "damping_limit": self.damping_limit,
            "spectral_radius": self.spectral_radius,
            "stable": self.stable,
            "radius_tolerance": RADIUS_TOL,
            "max_stable_sample_time_s": self.max_stable_sample_time_s,
            "dominant_joints": d.dominant_joints,
            "dominant_task": d.dominant_task,
            "dominant_eigenvalue": [d.eigenvalue.real, d.eigenvalue.imag],
            "dominant_mode": d.label,
            "tasks": self.tasks,
            "modes": [{"label": m.label, "q": m.q.tolist(), "spectral_radius": m.spectral_radius,
                       "dominant_joints": m.dominant_joints, "dominant_task": m.dominant_task} for m in self.modes],
            "wall_s": self.wall_s,
            "conditioning_q0": self.conditioning_q0,
            "hierarchy_valve_q0": self.hierarchy_valve_q0,
            "damping_scale_q0": self.damping_scale_q0,
            "damping_scale_min_along_scenario": self.damping_scale_min,
            "gravity_above_torque_bound": [dataclasses.asdict(g) for g in self.gravity],
        }

    def summary(self) -> str:
        d = self.dominant
        verdict = "stable" if self.stable else "UNSTABLE"
        lines = [
            f"{self.spec_name} ({self.method}), dt = {self.sample_time_s:g} s, damping_limit = "
            f"{'off' if self.damping_limit is None else f'{self.damping_limit:g}'}: "
            f"{verdict}, spectral radius {self.spectral_radius:.4f} per sample",
            f"  dominant mode: eigenvalue {d.eigenvalue.real:+.4f}{d.eigenvalue.imag:+.4f}j in task {d.dominant_task!r}, "
            f"joints {', '.join(d.dominant_joints)} ({d.label})",
            f"  largest stable sample time: {_fmt_dt(self.max_stable_sample_time_s, self.sample_time_s)}",
        ]
        for name, t in self.tasks.items():
            lines.append(f"  task {name}: dt |X D| = {t['damper_ratio']:.3f}, stable for D x {_fmt_scale(t['max_stable_D_scale'])}, "
                         f"K x {_fmt_scale(t['max_stable_K_scale'])} (others unchanged)")
        lines += [f"  {line}" for line in self.damping_lines()]
        for m in self.modes:
            lines.append(f"  {m.label}: radius {m.spectral_radius:.4f}")
        if self.singular_line():
            lines.append("  " + self.singular_line())
        lines[1:1] = [f"  GRAVITY: {g.line()} (the arm cannot hold itself there)" for g in self.gravity]
        return "\n".join(lines)

    def singular_line(self) -> str | None:
        return _singular_line(self.conditioning_q0, self.hierarchy_valve_q0)

    def damping_lines(self) -> list[str]:
        """One line per task whose D the sampled-damping limit cuts, at q0 or along the run."""
        out = []
        for name, at_q0 in self.damping_scale_q0.items():
            least = None if self.damping_scale_min is None else self.damping_scale_min.get(name)
            if at_q0 >= 1.0 and (least is None or least >= 1.0):
                continue
            ratio = self.tasks.get(name, {}).get("damper_ratio")
            why = f" (dt |X D| = {ratio:.3g} > {self.damping_limit:g})" if ratio is not None and at_q0 < 1.0 else ""
            along = "" if least is None else f", smallest factor along the scenario {least:.3g}"
            worst = min(at_q0, least if least is not None else at_q0)
            # dt |X D| grows with dt, so the factor f at dt0 becomes 1 at dt0 * f
            full = (f"; the full D needs dt <= {worst * self.sample_time_s * 1e3:.3g} ms (or more armature on the "
                    "joints that move it)") if worst < HEAVY_CUT else ""
            out.append(f"damping limit: the step scales task {name}'s D by {at_q0:.3g} at q0{along}{why}{full}")
        return out

    def warning(self) -> str | None:
        """One line naming the task, the joints and the remedy, or None when stable. A torque
        bound below gravity comes first: it is why the loop is unstable there, not the gains."""
        if self.gravity:
            return f"warning: {self.spec_name} ({self.method}): {gravity_remedy(self.gravity)}"
        if self.stable:
            line = self.singular_line()
            return None if line is None else f"warning: {self.spec_name} ({self.method}): {line}"
        d = self.dominant
        t = self.tasks.get(d.dominant_task, {})
        remedy = []
        if self.damping_limit is None:
            remedy.append("turn the sampled-damping limit on (damping_limit: 1.8)")
        if t.get("max_stable_D_scale", 0.0) > 0.0:
            remedy.append(f"scale D of {d.dominant_task} by {_fmt_scale(t['max_stable_D_scale'])}")
        if self.max_stable_sample_time_s > 0.0:
            remedy.append(f"sample faster than {_fmt_dt(self.max_stable_sample_time_s, self.sample_time_s)}")
        return (f"warning: the sampled loop of {self.spec_name} ({self.method}) is unstable at dt = "
                f"{self.sample_time_s:g} s: radius {self.spectral_radius:.3f} in task {d.dominant_task!r} "
                f"(joints {', '.join(d.dominant_joints)}); " + ("; or ".join(remedy) or "lower its gains")
                + "; details: tankctl check")


def _singular_line(rho: float, sigma: float) -> str | None:
    """Why every step at q0 returns WARN_SINGULAR, or None (sigma = 1: full hierarchy)."""
    if sigma >= 1.0:
        return None
    return (f"near-singular at q0: conditioning rho = {rho:.3g}, so the hierarchy is ceded "
            f"(sigma = {sigma:.3g} < 1) and every step there returns WARN_SINGULAR; "
            "choose a q0 away from the singularity or other tasks")


def _dt_range(dt0: float) -> tuple[float, float]:
    """The sample times searched, relative to dt0: DT_RANGE, reaching down to DT_FLOOR_S."""
    return min(DT_RANGE[0], DT_FLOOR_S / dt0), DT_RANGE[1]


def _fmt_dt(dt: float, dt0: float) -> str:
    if dt <= 0:
        return f"none found (unstable down to {_dt_range(dt0)[0] * dt0 * 1e3:.3g} ms)"
    if dt >= DT_RANGE[1] * dt0 * (1 - 1e-12):
        return f">= {dt * 1e3:.3g} ms (the longest checked)"
    return f"{dt * 1e3:.3g} ms"


def _fmt_scale(s: float) -> str:
    lo, hi = SCALE_RANGE
    if s >= hi:
        return f"up to >= {hi:g}"
    if s <= 0:
        return f"none in [{lo:g}, {hi:g}] (this task alone does not decide it)"
    return f"<= {s:.3g}"


class _Loop:
    """The sampled loop of one controller on the exact model, at sample time dt."""

    def __init__(self, spec: Spec, ctrl, dt: float):
        import mujoco

        from tankctl.tools.sim.mjmodel import mujoco_model
        from tankctl.tools.sim.plant.model import plant_pinocchio_model

        self.spec, self.ctrl, self.dt = spec, ctrl, dt
        self.model = mujoco_model(plant_pinocchio_model(spec), name=spec.name)
        self.model.opt.timestep = dt
        self.data = mujoco.MjData(self.model)
        self._mj = mujoco

    def next(self, q, dq, xd, state) -> np.ndarray:
        tau, _, _ = self.ctrl.step(q, dq, xd, self.dt, state)
        d = self.data
        self._mj.mj_resetData(self.model, d)
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, dq, tau
        self._mj.mj_step(self.model, d)
        return np.concatenate([d.qpos, d.qvel])

    def jacobian(self, q, xd, state) -> np.ndarray:
        n = q.shape[0]
        A = np.empty((2 * n, 2 * n))
        z0 = np.concatenate([q, np.zeros(n)])
        for j in range(2 * n):
            h = FD_STEP_Q if j < n else FD_STEP_DQ
            zp, zm = z0.copy(), z0.copy()
            zp[j] += h
            zm[j] -= h
            A[:, j] = (self.next(zp[:n], zp[n:], xd, state) - self.next(zm[:n], zm[n:], xd, state)) / (2 * h)
        return A


HOLD_COMMAND_SAMPLES = 1000  # steps of a hold to let the rate-limited command reach its own torque


def _hold_inputs(spec: Spec, ctrl, q: np.ndarray, E: float | None):
    """xd = x(q) and the controller state of a hold at q (tank at E).

    With a torque-rate limit the command starts at g(q) (init); inside a barrier layer the
    hold's torque is g + k p, and a command held at g would clip every perturbation to the
    rate bound, hiding the barrier's spring from the linearisation. So the command slot is
    brought to the hold's own torque first (calls at dq = 0, only that slot carried over)."""
    xd = ctrl.task_values(q) if hasattr(ctrl, "task_values") else ctrl.desired_at_q(q)
    state = np.array(ctrl.init(q), dtype=float)
    if E is not None:
        state[0] = E
    slot = {s.name: s for s in state_layout(spec)}.get("tau_command")
    if slot is not None:
        at = slice(slot.offset, slot.offset + slot.size)
        dt = spec.sample_time_s
        for _ in range(HOLD_COMMAND_SAMPLES):
            tau, nxt, _ = ctrl.step(q, np.zeros(q.shape[0]), xd, dt, state)
            if np.array_equal(nxt[at], state[at]):
                break
            state[at] = nxt[at]
    return xd, state


def _modes(spec: Spec) -> list[tuple[str, float | None]]:
    if spec.method == "classical":
        return [("", None)]
    if spec.method == "previous":
        return [("tank at E0", spec.tank.E0)]
    return [("tank at E0", spec.tank.E0), ("tank empty", spec.tank.E_min)]


def _analyse(spec: Spec, A: np.ndarray, q: np.ndarray, label: str) -> ModeResult:
    n = spec.n
    w, V = np.linalg.eig(A)
    k = int(np.argmax(np.abs(w)))
    v = V[:, k]
    v_dq = v[n:] if np.linalg.norm(v[n:]) > 0 else v[:n]
    share = np.abs(v_dq) / max(np.abs(v_dq).max(), 1e-300)
    robot = robot_for(spec.robot)
    joints = [robot.joint_names[j] for j in np.argsort(-share) if share[j] >= 0.5]
    # The task whose damper carries most of the mode's power: Re(v^H J^T D J v).
    from tankctl.tools.reference.kinematics import Kinematics

    snap = Kinematics(robot, spec.tasks).evaluate(q, np.zeros(n))
    power = [float(np.real(np.conj(J @ v_dq) @ (t.D @ (J @ v_dq)))) for t, J in zip(spec.tasks, snap.J)]
    return ModeResult(label, q, float(np.abs(w[k])), complex(w[k]), joints, spec.tasks[int(np.argmax(power))].name)


def radius(spec: Spec, ctrl, q: np.ndarray, E: float | None, dt: float | None = None) -> float:
    """Spectral radius of the hold at q (tank at E) with sample time dt (default the spec's)."""
    loop = _Loop(spec, ctrl, spec.sample_time_s if dt is None else dt)
    xd, state = _hold_inputs(spec, ctrl, q, E)
    return float(np.max(np.abs(np.linalg.eigvals(loop.jacobian(q, xd, state)))))


def _worst_radius(spec: Spec, ctrl, points, dt: float | None = None) -> float:
    return max(radius(spec, ctrl, q, E, dt) for q, E in points)


def _largest_stable(f, lo: float, hi: float, start: float = 1.0, factor: float = 2.0, refine: int = 6) -> float:
    """Where the loop stays stable as a scale s moves from `start` (the spec's value).

    Stable at start: the largest s in [start, hi] reached upwards (steps of `factor`, then
    bisection) before the first unstable point; hi if none. Unstable at start: the
    largest stable s below it, scanning down to lo; 0 if none is.
    """
    def ok(s: float) -> bool:
        return f(s) <= 1 + RADIUS_TOL

    def bisect(good: float, bad: float) -> float:
        for _ in range(refine):
            mid = math.sqrt(good * bad)
            good, bad = (mid, bad) if ok(mid) else (good, mid)
        return float(good)

    if ok(start):
        s = start
        while s < hi:
            nxt = min(s * factor, hi)
            if not ok(nxt):
                return bisect(s, nxt)
            s = nxt
        return float(hi)
    s = start
    while s > lo:
        nxt = max(s / factor, lo)
        if ok(nxt):
            return bisect(nxt, s)
        s = nxt
    return 0.0


def _scaled(spec: Spec, task: int, key: str, s: float) -> Spec:
    """spec with task's K or D multiplied by s (saturation kept)."""
    t = spec.tasks[task]
    new = dataclasses.replace(t, **{key: s * getattr(t, key)})
    return dataclasses.replace(spec, tasks=spec.tasks[:task] + (new,) + spec.tasks[task + 1:])


class _ScaledGains:
    """`ctrl` with task i's K or D multiplied by s through its runtime parameters, the springs
    in use starting at the scaled ones: the controller of `_scaled(spec, i, key, s)` (runtime
    parameters are the recompiled spec's values, control-step.md) without building it."""

    def __init__(self, spec: Spec, ctrl, task: int, key: str, s: float):
        name = spec.tasks[task].name
        slots = {p.name: p for p in params_layout(spec)}
        self.params = np.array(default_params(spec), dtype=float)
        k = slots[f"{key}_{name}"]
        self.params[k.offset:k.offset + k.size] *= s
        used = {st.name: st for st in state_layout(spec)}.get(f"K_used_{name}") if key == "K" else None
        self._used = None if used is None else (slice(used.offset, used.offset + used.size),
                                                self.params[k.offset:k.offset + k.size].copy())
        self.ctrl = ctrl

    def init(self, q) -> np.ndarray:
        state = np.array(self.ctrl.init(q), dtype=float)
        if self._used is not None:
            state[self._used[0]] = self._used[1]
        return state

    def task_values(self, q) -> np.ndarray:
        c = self.ctrl
        return c.task_values(q) if hasattr(c, "task_values") else c.desired_at_q(q)

    def step(self, q, dq, xd, dt, state, params=None):
        return self.ctrl.step(q, dq, xd, dt, state, params=self.params)


PATH_POINTS = 4  # configurations inside each trajectory of the scenario (evenly spaced in time)


def configurations(spec: Spec, ctrl, progress: bool = False) -> list[np.ndarray]:
    """q0 and the configuration at the end of each scenario segment (from a run of the
    scenario on the exact model), and PATH_POINTS along each trajectory, where the run stays
    finite. Each is checked as a hold there (dq = 0, xd = x(q)): the loop's regulation about
    the path's configurations, not the tracking error's dynamics."""
    return _scenario(spec, ctrl, progress)[0]


def _times(spec: Spec) -> list[float]:
    """When configurations() takes its configurations after q0 [s], in its order."""
    T = spec.scenario.duration_s
    ends = [t for t in sorted(set(_change_times(spec))) if 0 < t < T] + [T]
    for tr in spec.scenario.trajectories:
        t0, t1 = tr.t_s, min(tr.t_s + tr.duration_s, T)
        ends += [t0 + (t1 - t0) * (j + 1) / (PATH_POINTS + 1) for j in range(PATH_POINTS)]
    return sorted(ends)


def _change_times(spec: Spec) -> tuple[float, ...]:
    from tankctl.tools.sim.scenario import schedule

    return schedule(spec).change_times


def _scenario(spec: Spec, ctrl, progress: bool = False) -> tuple[list[np.ndarray], dict[str, float] | None]:
    """(configurations, the smallest damping-limit factor per task along the run (None if it diverged))."""
    from tankctl.errors import TankctlError
    from tankctl.tools.sim.loop import run

    qs = [np.array(spec.q0, dtype=float)]
    try:
        r = run(spec, controller=ctrl, progress=progress)
    except TankctlError:  # diverged: q0 already tells
        return qs, None
    for t_end in _times(spec):  # segment ends, and along each trajectory's path
        k = max(0, min(len(r.t) - 1, int(round(t_end / spec.sample_time_s)) - 1))
        qs.append(r.q[k].copy())
    ok = ~r.failed
    least = {t.name: float(r.col(f"damping_scale_{t.name}")[ok].min()) if ok.any() else 1.0 for t in spec.tasks}
    return qs, least


def _hold_diag(spec: Spec, ctrl, q: np.ndarray) -> dict[str, float]:
    """The scalar diag entries of one step of the hold at q, by name."""
    from tankctl.spec.model import diag_layout

    xd, state = _hold_inputs(spec, ctrl, q, None)
    _, _, diag = ctrl.step(q, np.zeros(spec.n), xd, spec.sample_time_s, state)
    return {s.name: float(diag[s.offset]) for s in diag_layout(spec) if s.size == 1}


def damping_scales(spec: Spec, ctrl, q: np.ndarray) -> dict[str, float]:
    """The sampled-damping limit's factor on each task's D in one step of the hold at q."""
    at = _hold_diag(spec, ctrl, q)
    return {t.name: at[f"damping_scale_{t.name}"] for t in spec.tasks}


def damping_note(spec: Spec, ctrl) -> str | None:
    """generate's one line when the sampled-damping limit cuts a task's D at q0."""
    cut = {k: v for k, v in damping_scales(spec, ctrl, np.array(spec.q0, dtype=float)).items() if v < 1.0}
    if not cut:
        return None
    what = ", ".join(f"{k} x {v:.3g}" for k, v in cut.items())
    return (f"note: {spec.name} ({spec.method}): the sampled-damping limit (damping_limit = {spec.damping_limit:g}) "
            f"scales D at q0: {what}; tankctl check reports it along the scenario")


def check(spec: Spec, backend: str = "generated", along_scenario: bool = True, progress: bool = True) -> Report:
    """The stability report of spec's sampled loop (see the module docstring)."""
    from tankctl.tools.sim.controller import make_controller

    wall0 = time.perf_counter()
    ctrl = make_controller(spec, backend)
    qs, least_scales = (_scenario(spec, ctrl, progress) if along_scenario
                        else ([np.array(spec.q0, dtype=float)], None))
    loop = _Loop(spec, ctrl, spec.sample_time_s)
    results = []
    times = _times(spec) if along_scenario else []
    wheres = ["q0"] + [f"q(t = {t:.4g} s) of the scenario" if spec.scenario.trajectories
                       else f"end of scenario segment {i + 1}" for i, t in enumerate(times)]
    for where, q in zip(wheres, qs):
        for label, E in _modes(spec):
            xd, state = _hold_inputs(spec, ctrl, q, E)
            A = loop.jacobian(q, xd, state)
            results.append(_analyse(spec, A, q, f"hold at {where}" + (f", {label}" if label else "")))
    worst = max(results, key=lambda m: m.spectral_radius)
    points = [(worst.q, E) for _, E in _modes(spec)]
    dt0 = spec.sample_time_s
    dt_max = dt0 * _largest_stable(lambda s: _worst_radius(spec, ctrl, points, s * dt0), *_dt_range(dt0))
    # Gain scales: the same controller with scaled gains in its runtime parameters.
    tasks = {}
    from tankctl.tools.reference.damping import damper_ratio
    from tankctl.tools.reference.kinematics import Kinematics

    from tankctl.tools.sim.plant.model import plant_pinocchio_model

    kin = Kinematics(robot_for(spec.robot), spec.tasks)
    kin.use_model(plant_pinocchio_model(spec))  # with the spec's payload, if any
    snap = kin.evaluate(worst.q, np.zeros(spec.n))
    for i, t in enumerate(spec.tasks):
        entry = {}
        for key in ("D", "K"):
            def f(s, key=key, i=i):
                return _worst_radius(spec, _ScaledGains(spec, ctrl, i, key, s), points)
            entry[f"max_stable_{key}_scale"] = _largest_stable(f, *SCALE_RANGE)
        entry["damper_ratio"] = damper_ratio(snap.J[i], snap.M, t.D, dt0)
        tasks[t.name] = entry
    rho, sigma = _hierarchy_at(spec, ctrl, np.array(spec.q0, dtype=float))
    return Report(spec.name, spec.method, dt0, spec.damping_limit, worst.spectral_radius,
                  worst.spectral_radius <= 1 + RADIUS_TOL, worst, dt_max, tasks, results,
                  time.perf_counter() - wall0, rho, sigma,
                  damping_scales(spec, ctrl, np.array(spec.q0, dtype=float)), least_scales,
                  gravity_shortfalls(spec, list(zip(wheres, qs))))


def _hierarchy_at(spec: Spec, ctrl, q: np.ndarray) -> tuple[float, float]:
    """(rho, sigma) of one step of the hold at q (diag slots conditioning, hierarchy_valve)."""
    at = _hold_diag(spec, ctrl, q)
    return at["conditioning"], at["hierarchy_valve"]


def quick_warning(spec: Spec, ctrl, backend: str = "generated") -> str | None:
    """The one-line warning of `generate` / `simulate`: the hold at q0 only, then the
    full analysis (with `backend`) only if that is unstable."""
    q0 = np.array(spec.q0, dtype=float)
    short = gravity_shortfalls(spec, [("q0", q0)])
    if short:  # before the loop: the bound, not the gains, is why it cannot hold
        return f"warning: {spec.name} ({spec.method}): {gravity_remedy(short)}; details: tankctl check"
    worst = max(radius(spec, ctrl, q0, E) for _, E in _modes(spec))
    if worst <= 1 + RADIUS_TOL:
        line = _singular_line(*_hierarchy_at(spec, ctrl, np.array(spec.q0, dtype=float)))
        return None if line is None else f"warning: {spec.name} ({spec.method}): {line}"
    return check(spec, backend=backend, along_scenario=False, progress=False).warning()


def without_damping_limit(spec: Spec) -> Spec:
    """The same spec with the sampled-damping limit off (for comparisons)."""
    return parse_spec({**spec.raw, "damping_limit": None}, source=f"{spec.name} (no damping limit)")
