"""The Panda study (IV-B) meeting a passive environment, and an energy audit of each run.

Scenes (`scenes(spec)`; p0: the interaction frame at q0, world frame — by default the frame
of the spec's highest-priority position task, `panda_hand_tcp` for the paper's Panda), each with the spec's
scenario (the IV-B set-point step at t = 2 s moves the TCP by (-9.1, 0, +5) cm):
- `wall`: half-space x < x_w = p0_x - 3 cm, penalty force F = max(0, k_w pen - d_w v_x) e_x
  while pen = x_w - p_x > 0, k_w = 1e4 N/m, d_w = 20 Ns/m: the step drives the TCP into it.
- `spring`: a 3-D spring-damper to the fixed anchor p0, F = -k (p - p0) - d v, k = 500 N/m,
  d = 10 Ns/m: at rest at t = 0, stretched by the step.
- `pulse`: free space, 20 N along -z for 0.3 s at t = 1 s (tanks full) and at t = 4 s
  (after the step: the proposed law's tank is empty, the previous law inactive); on another
  scenario the same places relative to its set-point steps (`pulse_times`), on a light arm
  a smaller force (`pulse_force`: at most PULSE_MAX_ACCEL on the frame's mass along z).

The environment acts only through `qfrc_applied` (the model and options of
tankctl.tools.sim.loop, contacts disabled, plus a TCP site): the wrench (F, M) of step k is
computed from the state at its start and mapped with the site's world-aligned Jacobians
(mj_jacSite = Pinocchio's LOCAL_WORLD_ALIGNED), tau_ext = J_lin^T F + J_ang^T M, held over
the RK4 step with the controller's torque: its work is exactly tau_ext,k^T (q_{k+1} - q_k).

Audit, with the controller's own S (diag `storage`): W_ext(t_k) = sum_{j<k} tau_ext,j^T
(q_{j+1} - q_j), margin(t) = S(t) - S(0) - W_ext(t) - W_user(t), the user's input netted out
as tools/sim/port.py defines it for every audit: a set-point step's jump of S (S at the new
minus S at the old set-point, same q, dq and state, one extra controller call) and, while a
trajectory moves the set-points, the command's work: the springs' share as the same jumps,
the dampers' share diag command_damper_power held over the sample. Passive: margin(t) <= 0, and margin never rises over any interval (`max_rise`), up
to discretisation (PASSIVE_TOL_J, tests/test_interaction.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tankctl.errors import ControllerStatusError, TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec, pays_setpoints

from . import port
from .controller import make_controller
from .record import Run
from .scenario import schedule, setpoint_tables

SITE = "panda_hand_tcp"  # the paper's Panda TCP (what interaction_frame picks for panda_paper)


_Z = np.zeros(3)


WALL_OFFSET_M, WALL_K, WALL_D = 0.03, 1e4, 20.0  # wall 3 cm behind p0 (world -x) [m, N/m, Ns/m]


SPRING_K, SPRING_D = 500.0, 10.0  # [N/m, Ns/m]


PULSE_N, PULSE_S = 20.0, 0.3  # [N, s]
# A light arm gets a smaller pulse: at most this acceleration of the frame's own effective
# mass along z at q0, 1 / (J_z M^-1 J_z^T) (the paper's Panda: 4.0 kg, so the full 20 N;
# the SO-101's gripper 0.04 kg: 0.24 N instead of a 500 m/s^2 kick) [m/s^2].
PULSE_MAX_ACCEL = 6.0
PULSE_LEAD_S, PULSE_AFTER_S = 1.0, 2.0  # at most this long before the first / after the last set-point step [s]


def pulse_force(spec: Spec, frame: str) -> float:
    """The pulse's force [N]: PULSE_N, or PULSE_MAX_ACCEL times the frame's effective mass
    along z at q0 if that is less."""
    robot = robot_for(spec.robot)
    model, data = robot.model, robot.model.createData()
    q0 = np.asarray(spec.q0, dtype=float)
    J_z = pin.computeFrameJacobian(model, data, q0, robot.frame_id(frame), pin.LOCAL_WORLD_ALIGNED)[2]
    M = pin.crba(model, data, q0)
    M = np.triu(M) + np.triu(M, 1).T
    mobility_z = float(J_z @ np.linalg.solve(M, J_z))  # 1 / the effective mass along z [1/kg]
    if not mobility_z > 0.0:  # the frame cannot move along z here (a base frame): nothing to scale by
        return PULSE_N
    return min(PULSE_N, PULSE_MAX_ACCEL / mobility_z)


@dataclass(frozen=True)
class PushOptions:
    """The `pulse` scene's push as a user asks for it (`simulate --interaction --push-*`):
    force [N] (None: pulse_force's), direction (world frame, normalised here; default -z),
    duration [s]."""

    force_N: float | None = None
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    duration_s: float = PULSE_S

    def __post_init__(self):
        if self.force_N is not None and not (np.isfinite(self.force_N) and self.force_N > 0.0):
            raise TankctlError(f"--push-force {self.force_N!r} is not valid; expected a force > 0 [N]")
        try:
            d = np.asarray(self.direction, dtype=float)
        except (TypeError, ValueError):
            d = np.full(0, np.nan)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.linalg.norm(d) > 0.0:
            raise TankctlError(f"--push-direction {self.direction!r} is not valid; expected three numbers x,y,z "
                               "(world frame), not all zero")
        if not (np.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise TankctlError(f"--push-duration {self.duration_s!r} is not valid; expected a duration > 0 [s]")

    @property
    def unit(self) -> np.ndarray:
        d = np.asarray(self.direction, dtype=float)
        return d / np.linalg.norm(d)


def _direction_text(u: np.ndarray) -> str:
    for k, axis in enumerate("xyz"):
        if abs(abs(u[k]) - 1.0) < 1e-12:
            return f"{'-' if u[k] < 0 else '+'}{axis}"
    return "(" + ", ".join(f"{v:.3g}" for v in u) + ")"


def pulse_times(spec: Spec, duration_s: float = PULSE_S) -> tuple[float, ...]:
    """When the pulses start [s]: one before the scenario's first set-point step (at t = 1 s,
    halfway to the step, or so that it ends a quarter pulse before it, whichever is earliest:
    tanks full; none if the step comes too early for that), one after its last (2 s after, or
    halfway to the end: tanks spent); each only if it ends within the run, and at least one
    (at t = 0). The paper's IV-B (step at 2 s, 8 s): 1 s and 4 s. A scenario with trajectories
    also gets one in the middle of each (a push while the set-point moves)."""
    T = spec.scenario.duration_s
    steps = [t for t in schedule(spec).change_times if 0.0 < t < T]
    first = steps[0] if steps else T
    out = []
    t1 = min(PULSE_LEAD_S, 0.5 * first, first - 1.25 * duration_s)
    if t1 >= 0.0 and t1 + duration_s <= T:
        out.append(t1)
    after = steps[-1] if steps else (t1 + duration_s if out else 0.0)
    t2 = after + min(PULSE_AFTER_S, max(0.0, 0.5 * (T - after - duration_s)))
    if t2 + duration_s <= T and (not out or t2 >= out[0] + duration_s):
        out.append(t2)
    for tr in spec.scenario.trajectories:
        mid = tr.t_s + 0.5 * (tr.duration_s - duration_s)
        if mid >= 0.0 and mid + duration_s <= T and all(abs(mid - t) >= duration_s for t in out):
            out.append(mid)
    return tuple(sorted(out)) or (0.0,)


# Discretisation allowance of the audit for the passive laws at dt = 1 ms [J] (about 2-3x
# the largest rise measured over all scenes; it shrinks with dt: tests/test_interaction.py).
PASSIVE_TOL_J = {"previous": 3e-7, "proposed": 2e-8}
# On another robot the sampled loop's own rise in free space (the held torque's O(dt^2) after
# a set-point step) can exceed those Panda-fitted figures (UR10 2.8e-6 J, xArm7 2.2e-6 J), and
# contact adds discretisation of its own: a scene passes when its margin rises by at most
# PASSIVE_TOL_J plus FREE_RISE_FACTOR times the same law's rise in free space. Measured: the
# xArm7 light-wrist spec's spring scene under the previous law 5.2e-6 J against 2.2e-6 J free
# (2.3x); every other scene of it, of the UR10's and of the Panda's within 1x.
FREE_RISE_FACTOR = 3.0


def audit_tolerance(method: str, free_rise_J: float) -> float:
    """The allowed rise of a scene's margin [J] for a passive law, given its free-space rise."""
    return PASSIVE_TOL_J[method] + FREE_RISE_FACTOR * max(free_rise_J, 0.0)


@dataclass(frozen=True)
class Wall:
    """Half-space n.(p - point) < 0 (n: unit, out of the wall); pushes along n only."""

    point: np.ndarray  # [m]
    normal: np.ndarray
    k: float  # [N/m]
    d: float  # [Ns/m]

    def wrench(self, t, p, v):
        pen = -float(self.normal @ (p - self.point))
        f = max(0.0, self.k * pen - self.d * float(self.normal @ v)) if pen > 0.0 else 0.0
        return f * self.normal, _Z


@dataclass(frozen=True)
class Spring:
    """Spring-damper from the TCP to a fixed anchor [m], k [N/m], d [Ns/m]."""

    anchor: np.ndarray
    k: float
    d: float

    def wrench(self, t, p, v):
        return -self.k * (p - self.anchor) - self.d * v, _Z


@dataclass(frozen=True)
class Pulse:
    """A constant force [N] and moment [Nm] (world frame) at the TCP for t0 <= t < t0 + duration [s]."""

    force: np.ndarray
    moment: np.ndarray
    t0: float
    duration: float

    def wrench(self, t, p, v):
        on = self.t0 <= t + 1e-9 < self.t0 + self.duration
        return (self.force, self.moment) if on else (_Z, _Z)


@dataclass(frozen=True)
class Scene:
    name: str
    title: str
    elements: tuple  # of Wall, Spring, Pulse: wrench(t, p, v) -> (F, M), world frame
    marks: tuple[tuple[float, float], ...] = ()  # time intervals to shade in the figure [s]
    frame: str = SITE  # the robot frame the environment acts on

    def wrench(self, t, p, v):
        parts = [e.wrench(t, p, v) for e in self.elements]
        return sum((f for f, _ in parts), np.zeros(3)), sum((m for _, m in parts), np.zeros(3))


def interaction_frame(spec: Spec, frame: str | None = None) -> str:
    """`frame` (checked), else the frame of the highest-priority position (then orientation) task."""
    if frame is not None:
        robot_for(spec.robot).frame_id(frame, "--frame")
        return frame
    for kind in ("position", "orientation"):
        for t in spec.tasks:
            if t.type == kind:
                return t.frame
    raise TankctlError(f"spec {spec.name!r} has no position or orientation task to take the interaction frame "
                       "from; name one with --frame")


def scenes(spec: Spec, free: bool = False, frame: str | None = None,
           push: PushOptions | None = None) -> dict[str, Scene]:
    """The scenes of the module docstring (with `free`, also "free": no environment), acting on
    `frame` (default: interaction_frame(spec)); `push`: the pulse scene's force, direction
    and duration instead of the defaults."""
    push = push or PushOptions()
    robot = robot_for(spec.robot)
    frame = interaction_frame(spec, frame)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, spec.q0)
    p0 = np.asarray(data.oMf[robot.frame_id(frame)].translation).copy()
    force = push.force_N if push.force_N is not None else pulse_force(spec, frame)
    down = force * push.unit
    out = {"free": Scene("free", "free space (reference)", (), frame=frame)} if free else {}
    axis, sign, reach = wall_axis(spec, frame, p0)
    normal = np.zeros(3)
    normal[axis] = -sign  # out of the wall, against the step's motion
    point = p0 + min(WALL_OFFSET_M, 0.5 * reach) * sign * np.eye(3)[axis]  # halfway at most: the step hits it
    side = f"{'xyz'[axis]} {'<' if sign < 0 else '>'} {point[axis]:.4f} m"
    out["wall"] = Scene("wall", f"wall {side} (k_w = {WALL_K:g} N/m, d_w = {WALL_D:g} Ns/m)",
                        (Wall(point, normal, WALL_K, WALL_D),), frame=frame)
    out["spring"] = Scene("spring", f"spring-damper to p(q0) (k = {SPRING_K:g} N/m, d = {SPRING_D:g} Ns/m)",
                          (Spring(p0, SPRING_K, SPRING_D),), frame=frame)
    dur = push.duration_s
    starts = pulse_times(spec, dur)
    pulses = tuple(Pulse(down, _Z, t0, dur) for t0 in starts)
    out["pulse"] = Scene("pulse", f"{force:.3g} N along {_direction_text(push.unit)} for {dur:g} s at t = "
                         + ", ".join(f"{t0:g}" for t0 in starts) + " s, free space",
                         pulses, marks=tuple((t0, t0 + dur) for t0 in starts), frame=frame)
    return out


def wall_axis(spec: Spec, frame: str, p0: np.ndarray) -> tuple[int, float, float]:
    """(world axis, sign, distance [m]) along which the scenario moves `frame`: the largest
    component of its displacement from q0 at the end of the scenario's free run (generated
    backend, the exact model). The wall stands 3 cm along it, or halfway for a shorter move,
    so the step drives the frame into it (the paper's Panda: -x, the TCP moving by (-9.1, 0,
    +5) cm, the wall 3 cm out). No motion (< 1 mm) or a run that does not finish: -x at 3 cm,
    and the wall may never be touched (main_interaction says so)."""
    from tankctl.spec.load import robot_for as _robot

    from .loop import run

    try:
        r = run(spec, "generated", progress=False)
    except TankctlError:
        return 0, -1.0, np.inf
    robot = _robot(spec.robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, r.q[-1])
    move = np.asarray(data.oMf[robot.frame_id(frame)].translation) - p0
    if np.linalg.norm(move) < 1e-3:
        return 0, -1.0, np.inf
    axis = int(np.argmax(np.abs(move)))
    return axis, float(np.sign(move[axis])), float(abs(move[axis]))


@dataclass
class InteractionRun:
    run: Run  # the controller's log (t, q, dq, xd, tau, diag, state per sample)
    scene: Scene
    tau_ext: np.ndarray  # (N, n) generalized force of the environment over step k [Nm]
    wrench: np.ndarray  # (N, 6) (F, M) at the TCP, world frame [N, Nm]
    p: np.ndarray  # (N, 3) TCP position [m]
    s_jump: np.ndarray  # (N,) jump of S at sample k caused by a set-point change (step or move) [J]
    tank_end: float  # tank energy after the last step [J] (0 for classical)


def simulate(spec: Spec, scene: Scene, backend: str = "generated", controller=None, dt: float | None = None,
             duration: float | None = None, params=None) -> InteractionRun:
    """Spec's scenario (set-point schedule, q0, dq0) with `scene` acting on the TCP. `dt`
    (default spec.sample_time_s): MuJoCo's and the controller's. An error status raises.
    `params`: None (the spec's values) or a gain schedule t [s] -> runtime parameter vector."""
    import mujoco

    from .controller import mujoco_warnings
    from .mjmodel import mujoco_model, site_ids
    from tankctl.tools.sim.plant.model import plant_pinocchio_model

    ctrl = controller if controller is not None else make_controller(spec, backend)
    m = mujoco_model(plant_pinocchio_model(spec), sites=(scene.frame,), name=spec.name)
    sid = site_ids(m, (scene.frame,))[0]
    dt = spec.sample_time_s if dt is None else float(dt)
    m.opt.timestep = dt
    d, xd_of = mujoco.MjData(m), schedule(spec)
    d.qpos[:], d.qvel[:] = spec.q0, spec.scenario.dq0
    N, n = int(round((spec.scenario.duration_s if duration is None else float(duration)) / dt)), spec.n
    t = np.arange(N) * dt
    xd, xd_dot = setpoint_tables(xd_of, spec, t, ctrl.nxd)
    paid = pays_setpoints(spec)  # the energy-budget mode: the tank paid every set-point move, S has no jumps
    q, dq, tau, tau_ext = (np.empty((N, n)) for _ in range(4))
    diag, states, status = np.empty((N, ctrl.ndiag)), np.empty((N, ctrl.nstate)), np.zeros(N, dtype=int)
    wrench, p, s_jump = np.empty((N, 6)), np.empty((N, 3)), np.zeros(N)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    state = ctrl.init(spec.q0)
    what, wall0 = f"{spec.name} {spec.method} in scene {scene.name}", time.perf_counter()
    with mujoco_warnings() as warnings:
        for k in range(N):
            q[k], dq[k], states[k] = d.qpos, d.qvel, state
            try:
                pk = None if params is None else params(t[k])
                moving = {} if xd_dot is None else {"xd_dot": xd_dot[k]}
                tau[k], state, diag[k] = ctrl.step(q[k], dq[k], xd[k], dt, state, params=pk, **moving)
                status[k] = getattr(ctrl, "last_status", 0)  # WARN_SINGULAR: outputs valid
                if k > 0 and not paid and np.any(xd[k] != xd[k - 1]):
                    _, _, old = ctrl.step(q[k], dq[k], xd[k - 1], dt, states[k], params=pk, **moving)
                    s_jump[k] = diag[k, 0] - old[0]
            except ControllerStatusError as exc:
                raise TankctlError(f"{what}: controller status {exc.status} at t = {t[k]:.4f} s") from None
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, jacp, jacr, sid)
            p[k] = d.site_xpos[sid]
            F, M = scene.wrench(t[k], p[k], jacp @ dq[k])
            wrench[k, :3], wrench[k, 3:] = F, M
            tau_ext[k] = jacp.T @ F + jacr.T @ M
            d.qfrc_applied[:] = tau[k] + tau_ext[k]
            mujoco.mj_step(m, d)
            if warnings or not np.all(np.isfinite(d.qpos)):
                why = " ".join(warnings) or "non-finite q"
                raise TankctlError(f"{what} became unstable at t = {t[k]:.4f} s: {why}")
    r = Run(spec, backend if controller is None else "custom", t, q, dq, xd, tau, diag, status,
            np.zeros(N, dtype=bool), states, time.perf_counter() - wall0, xd_of.change_times, xd_dot=xd_dot)
    return InteractionRun(r, scene, tau_ext, wrench, p, s_jump, float(state[0]))


def external_work(ir: InteractionRun) -> np.ndarray:
    """(N,) W_ext(t_k) = sum_{j<k} tau_ext,j^T (q_{j+1} - q_j) [J]."""
    dq = np.diff(ir.run.q, axis=0)
    return np.concatenate([[0.0], np.cumsum(np.einsum("ij,ij->i", ir.tau_ext[:-1], dq))])


def _net_increments(ir: InteractionRun) -> np.ndarray:
    r = ir.run
    P, P_D = (r.col("command_power"), r.col("command_damper_power")) if r.xd_dot is not None else (None, None)
    return port.net_increments(r.col("storage"), r.t, r.xd, r.xd_dot, P, pays_setpoints(r.spec), jumps=ir.s_jump,
                               damper_power=P_D)


def command_work(ir: InteractionRun) -> float:
    """The moving set-points' work netted out of the margin over the run [J] (0 without them,
    and in the energy-budget mode, where the tank paid it): the springs' share measured as
    S's jumps, the dampers' share held (tools/sim/port.py)."""
    r = ir.run
    if r.xd_dot is None or pays_setpoints(r.spec):
        return 0.0
    work = port.moving_work(r.t, r.col("command_power"), ir.s_jump, r.col("command_damper_power"))
    return float(work[port.moving(r.xd_dot, len(r.t))].sum())


def margin(ir: InteractionRun) -> np.ndarray:
    """(N,) S(t) - S(0) - W_ext(t) - W_user(t) [J] (tools/sim/port.py: set-point steps' jumps of S
    and the moving set-points' work netted out): <= 0 if passive."""
    return port.cumulative(_net_increments(ir)) - external_work(ir)


max_rise = port.max_window_rise


@dataclass(frozen=True)
class Audit:
    scene: str
    method: str
    dS: float  # S(T) - S(0), set-point jumps removed [J]
    jump: float  # sum of the set-point steps' jumps of S (a trajectory's moves are in W_cmd) [J]
    W_ext: float  # work of the environment on the robot over the run [J]
    margin_T: float  # dS - W_ext - W_cmd [J]
    max_margin: float  # max_t margin(t) (>= 0: margin(0) = 0) [J]
    t_max_margin: float  # where [s]
    max_rise: float  # largest rise of margin over any interval [J]
    min_tank: float | None  # min over the samples and the final state of E_t - E_min [J]
    min_sigma: float  # smallest singularity valve sigma (1: never near a singularity)
    errors: tuple[float, ...]  # final task errors [m or rad]
    W_cmd: float = 0.0  # the moving set-points' work over the run (default mode) [J]


def audit(ir: InteractionRun) -> Audit:
    r, mg, W = ir.run, margin(ir), external_work(ir)
    k = int(np.argmax(mg))
    min_tank = None
    if r.spec.tank is not None:
        min_tank = float(min(r.col("tank_energy").min(), ir.tank_end) - r.spec.tank.E_min)
    errors = tuple(float(r.task_error(j)[-1]) for j in range(len(r.spec.tasks)))
    W_cmd = command_work(ir)
    steps = port.changed(r.xd)
    steps[1:] &= ~port.moving(r.xd_dot, len(r.t))
    return Audit(ir.scene.name, r.method, float(mg[-1] + W[-1] + W_cmd), float(ir.s_jump[steps].sum()), float(W[-1]),
                 float(mg[-1]), float(mg[k]), float(r.t[k]), max_rise(mg), min_tank,
                 float(r.col("hierarchy_valve").min()), errors, W_cmd)
