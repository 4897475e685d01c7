"""An energy audit of the limits (tools/docs/control-step.md, "Limits") that does not read the
controller's storage: S is rebuilt here from the plant and the controller's state.

Closed loop. The generated controller (compiled C, `tankctl.pipeline.compiled_controller`)
is called once per sample at dt (default 1 ms) and its torque tau_k is held over the
sample (zero-order hold), together with the environment's generalised force
tau_ext,k = J_lin^T F + J_ang^T M (world-aligned site Jacobians at q_k, the wrench computed
from the state at t_k). The plant is the MuJoCo model of `tankctl.tools.sim.mjmodel`
(`mujoco_model`: the controller's own rigid-body model, contacts off), integrated by RK4.
Two plants:
- `hard_stops=False`: joint ranges not enforced (the model's default); MuJoCo's mj_step
  (its RK4; the loop below gives the same q, dq bit for bit);
- `hard_stops=True`: `jnt_limited = 1`, `jnt_range` = the URDF's limits (MuJoCo's soft
  limit constraint, default solref/solimp), integrated by the classical RK4 written here
  over `mj_forward` (MuJoCo's stages and weights) so that every stage's force is seen. The
  stop is an element of the environment: its work W_stop,k = dt sum_i b_i
  qfrc_constraint_i . v_i (stages i, b = 1/6, 1/3, 1/3, 1/6: the quadrature under which RK4
  advances q) joins W_ext.
A scene with `contact=True` adds the spec's `scenario.scene` (tankctl.tools.sim.scene.table:
the probe sphere and the table, MuJoCo's soft contact, removed at its `removed_at`) to either
plant and integrates by the same RK4 over `mj_forward`: the contact's work joins W_stop, and
so W_ext, under the same quadrature.

Storage, per sample k = 0..N-1, evaluated here:

    S_k = 1/2 dq_k^T M(q_k) dq_k + sum_i V_i(y_i,k) + V_b(q_k) + E_k

- M from `mj_fullM` at q_k;
- V_i: the contract's potentials ("Tasks"): position / joint quadratic, or elementwise
  saturated (1/2 k e^2 inside, F e - F^2/(2k) outside); orientation
  V(theta) = int_0^theta min(k sin t, F) dt in closed form. Task values from MuJoCo's
  kinematics (site position and frame at the task's frame, joint angles), A the task axes
  of the spec; spring point y = x (previous law, tasks 2..r: x_hat from the state);
- stiffness in use (`K_used_*`, `saturation_used_*`), shaped set-points (`setpoint_*`), x_hat
  and E = state[0] read from the controller's state at the sample (below);
- V_b the bounded-force barrier of the contract: per side v(p) = 1/2 k p^2 (p <= m),
  k m p - 1/2 k m^2 (p > m), p the penetration of the layer of width m inside the limit.

Which state "at the sample". The state returned by call k already holds call k's booking
for the sample ahead (E + dt gamma P, the clipping's estimate, x_hat + dt x_hat_dot): it is
not the controller's store at t_k, and S built on it (`S_booked`, reported) differs from the
sample's storage by that booking, O(dt) per sample, which no window test can allow for. The
store at t_k is the state once call k has settled the last sample and made its stiffness
change, before its own law books anything. The audit asks the controller for exactly that:
a probe call with the same q_k, dq_k, xd, params and input state at dt' = PROBE_DT_S
(1e-15 s), whose returned state carries everything that does not scale with dt (the
settlement, the paid stiffness change, a softening that pays the settlement's shortfall)
and a booking of O(dt') (<= 1e-12 J here). Its result is discarded; the loop continues
from the real call. diag is read only to cross-check (`vs_diag_J`: S against diag
`storage`, which the contract defines at the same point) and for the energy the step
reports it could not account for (`unaccounted`, the one rise the contract allows;
`reported`) and, while a default-mode scene moves the set-points, for the dampers' share of
the command's power (`command_damper_power`: the port through which the user's trajectory
does work, below), never for S.

Energy balance: W_ext(t_k) = sum_{j<k} [tau_ext,j^T (q_{j+1} - q_j) + W_stop,j] (exact for
the held wrench: RK4's q update uses the same weights), R_k = S_k - S_0 - W_ext(t_k). A
scene's set-points are held from t = 0 (the first call's set-point is in S_0), unless it moves
them (`xd_velocity`): then V_i is at the set-point in use (state `setpoint_*`, what the
controller's springs pull to), and R_k also subtracts the command's work W_cmd(t_k) (the
port of tools/sim/port.py, the one definition every audit uses: the springs' share is the
jump of this S when the set-point in use moves, the dampers' share diag
command_damper_power held over each sample); in the energy-budget mode
(`tank.pays_setpoints`) the tank pays it and W_cmd = 0, so R counts the command's energy
too. Passive:
R never rises; `max_window_rise_J` = max_{k>j} R_k - R_j (O(N), running minimum). The plant's
own balance residual (T + U change minus the work of every force, U from mj_energyPos;
~1e-15 J per sample without stops, up to ~1e-4 J where a stop engages inside a sample) is
reported as `plant_error_J`, and R net of it (`max_window_rise_net_J`) is what the
controller did: sum_j (tau_j^T dq_j - dU_j) + the change of its stores, independent of T
and W_ext. Units: SI throughout (J, s, rad, Nm, N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tankctl.errors import ControllerStatusError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec, default_params, diag_layout, params_layout, pays_setpoints, state_layout
from tankctl.tools.sim import port

PROBE_DT_S = 1e-15  # the probe call's sample time: its own booking is dt' * P, ~1e-12 J at P = 1 kW
DIVERGED_DQ_RAD_S = 1e3  # |dq| above this: the plant has run away (as tankctl.tools.sim.plant.loop)
RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)
RK4_C = (0.5, 0.5, 1.0)
SITE = "panda_hand_tcp"
_ZERO = np.zeros(3)
_ZERO.flags.writeable = False


def model_limits(spec: Spec) -> tuple[np.ndarray, np.ndarray]:
    """The URDF's joint limits in q order [rad] (the plant's hard stops)."""
    model = robot_for(spec.robot).model
    return np.asarray(model.lowerPositionLimit, float).copy(), np.asarray(model.upperPositionLimit, float).copy()


# ------------------------------------------------------------------ scenes


def sin2(t: float, t0: float, duration: float) -> float:
    """A smooth pulse: sin^2(pi (t - t0) / duration) on [t0, t0 + duration), else 0."""
    s = (t - t0) / duration
    return math.sin(math.pi * s) ** 2 if 0.0 <= s < 1.0 else 0.0


def pulse(t: float, t0: float, duration: float, ramp: float = 0.0) -> float:
    """0..1: a sin^2 pulse over [t0, t0 + duration) (ramp = 0), or flat with sin^2 ramps of
    length `ramp` at both ends."""
    if ramp <= 0.0:
        return sin2(t, t0, duration)
    a, b = t0, t0 + duration
    if t < a or t >= b:
        return 0.0
    if t < a + ramp:
        return math.sin(0.5 * math.pi * (t - a) / ramp) ** 2
    if t >= b - ramp:
        return math.sin(0.5 * math.pi * (b - t) / ramp) ** 2
    return 1.0


@dataclass(frozen=True)
class Twist:
    """A moment of peak `peak_Nm` about the site's own z axis (recomputed each sample), sign
    +1 or -1; profile `pulse`."""

    peak_Nm: float
    t0_s: float
    duration_s: float
    sign: float = 1.0
    ramp_s: float = 0.0

    def wrench(self, t, p, R, v, w):
        return _ZERO, self.sign * self.peak_Nm * pulse(t, self.t0_s, self.duration_s, self.ramp_s) * R[:, 2]


@dataclass(frozen=True)
class Push:
    """A force of peak `peak_N` along a fixed world direction; profile `pulse`."""

    peak_N: float
    direction: tuple[float, float, float]
    t0_s: float
    duration_s: float
    ramp_s: float = 0.0

    def wrench(self, t, p, R, v, w):
        level = pulse(t, self.t0_s, self.duration_s, self.ramp_s)
        if level == 0.0:
            return _ZERO, _ZERO
        d = np.asarray(self.direction, float)
        return self.peak_N * level * d / np.linalg.norm(d), _ZERO


@dataclass(frozen=True)
class Wall:
    """Penalty half-space n.(p - point) < 0 (as tankctl.tools.sim.interaction.Wall): pushes along n."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    k_N_m: float = 1e4
    d_Ns_m: float = 20.0
    until_s: float = math.inf  # the surface is removed at this time [s] (contact loss)

    def wrench(self, t, p, R, v, w):
        if t >= self.until_s:
            return _ZERO, _ZERO
        n = np.asarray(self.normal, float)
        pen = -float(n @ (p - np.asarray(self.point, float)))
        f = max(0.0, self.k_N_m * pen - self.d_Ns_m * float(n @ v)) if pen > 0.0 else 0.0
        return f * n, _ZERO


@dataclass(frozen=True)
class TipWall:
    """A penalty wall (as Wall) touched by a point fixed to the frame, `offset_m` in frame
    axes: a lever, so that a twist about the frame's z axis presses the tip into the wall.
    Returns the equivalent wrench at the frame's origin: (F, r x F), r = R offset."""

    offset_m: tuple[float, float, float]
    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    k_N_m: float = 1e4
    d_Ns_m: float = 20.0

    def wrench(self, t, p, R, v, w):
        r = R @ np.asarray(self.offset_m, float)
        F, _ = Wall(self.point, self.normal, self.k_N_m, self.d_Ns_m).wrench(t, p + r, R, v + np.cross(w, r), w)
        return F, np.cross(r, F)


@dataclass(frozen=True)
class Scene:
    """Environment acting on `frame`, a constant set-point, optional gain schedule."""

    name: str
    duration_s: float
    elements: tuple = ()  # wrench(t, p, R, v, w) -> (F, M) at the frame's origin, world frame
    xd_offset: dict = field(default_factory=dict)  # task index -> offset added to x(q0) (position tasks) [m]
    schedule_period_s: float = 0.0  # > 0: random stiffness changes at this period (gain_schedule)
    schedule_seed: int = 0
    tank_at_E_min: bool = False  # state[0] = E_min after init
    tank_E_J: float | None = None  # state[0] = this after init (a tank level of the search) [J]
    frame: str = SITE
    # task index -> set-point velocity [m/s] (position tasks, task coordinates) while t < move_until_s:
    # xd(t) = x(q0) + offset + v min(t, move_until_s), xd_dot = v (NAME_track), then held
    xd_velocity: dict = field(default_factory=dict)
    move_until_s: float = 0.0
    contact: bool = False  # the spec's scenario.scene in MuJoCo's contact solver (module docstring)

    def setpoint(self, spec: Spec, xd0: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        """(xd, xd_dot) at time t [s]; xd_dot None for a scene whose set-points never move."""
        if not self.xd_velocity:
            return xd0, None
        xd, v = xd0.copy(), np.zeros(spec.n)
        off, voff = 0, 0
        for i, task in enumerate(spec.tasks):
            if i in self.xd_velocity:
                vel = np.asarray(self.xd_velocity[i], float)
                xd[off:off + task.xd_size] += vel * min(t, self.move_until_s)
                if t < self.move_until_s:
                    v[voff:voff + task.dim] = vel
            off, voff = off + task.xd_size, voff + task.dim
        return xd, v

    def wrench(self, t, p, R, v, w):
        F, M = _ZERO, _ZERO
        for e in self.elements:
            f, m = e.wrench(t, p, R, v, w)
            F, M = F + f, M + m
        return F, M


def random_gains(spec: Spec, base: np.ndarray, period_s: float, duration_s: float, seed: int) -> list[np.ndarray]:
    """One parameter vector per period: `base` with, per task, K x f (f in [0.3, 3]),
    D x sqrt(f) x [0.5, 1.5] and the saturation x [0.5, 2], drawn from `seed`."""
    slots = {s.name: s for s in params_layout(spec)}
    rng, vecs = np.random.default_rng(seed), []
    for _ in range(int(duration_s / period_s) + 1):
        p = base.copy()
        for t in spec.tasks:
            f = rng.uniform(0.3, 3.0)
            for name, factor in ((f"K_{t.name}", f), (f"D_{t.name}", math.sqrt(f) * rng.uniform(0.5, 1.5))):
                s = slots[name]
                p[s.offset:s.offset + s.size] *= factor
            if f"saturation_{t.name}" in slots:
                p[slots[f"saturation_{t.name}"].offset] *= rng.uniform(0.5, 2.0)
        vecs.append(p)
    return vecs


def gain_schedule(spec: Spec, beta: float, period_s: float, duration_s: float, seed: int):
    """t -> params: beta on every task; with period_s > 0 random gains per period
    (`random_gains`, as tests/test_gain_schedule.py); else constant."""
    slots = {s.name: s for s in params_layout(spec)}
    base = default_params(spec)
    for t in spec.tasks:
        if f"beta_{t.name}" in slots:
            base[slots[f"beta_{t.name}"].offset] = beta
    if period_s <= 0.0:
        return lambda t: base
    vecs = random_gains(spec, base, period_s, duration_s, seed)
    return lambda t: vecs[min(int(t / period_s + 1e-9), len(vecs) - 1)]


# ------------------------------------------------------------------ the closed loop


@dataclass
class Trace:
    """One closed-loop run. Samples k = 0..N-1 (controller calls); plant arrays have N + 1 rows."""

    spec: Spec
    scene: Scene
    hard_stops: bool
    beta: float
    dt_s: float
    t: np.ndarray  # (N,) [s]
    q: np.ndarray  # (N+1, n) [rad]
    dq: np.ndarray  # (N+1, n) [rad/s]
    kinetic_J: np.ndarray  # (N+1,) 1/2 dq^T M dq, M from mj_fullM
    potential_U_J: np.ndarray  # (N+1,) gravity potential (mj_energyPos), for the plant balance only
    site_p: dict  # frame -> (N, 3) [m]
    site_R: dict  # frame -> (N, 3, 3)
    tau: np.ndarray  # (N, n) commanded (held) [Nm]
    tau_ext: np.ndarray  # (N, n) environment (held) [Nm]
    W_stop_J: np.ndarray  # (N,) work of the hard stops over sample k
    state_probe: np.ndarray  # (N, nstate) the controller's state at sample k (module docstring)
    state_out: np.ndarray  # (N, nstate) state returned by call k
    diag: np.ndarray  # (N, ndiag) of call k
    diag_probe: np.ndarray  # (N, ndiag) of the probe at k (only its `unaccounted`, `unsettled` are read)
    xd: np.ndarray  # (nxd,)
    failures: int  # controller calls that returned an error status (fallback torque applied)
    diverged: str | None  # why the run stopped early, else None
    wall_s: float = 0.0

    @property
    def N(self) -> int:
        return len(self.t)


def _plant(spec: Spec, frames: tuple[str, ...], hard_stops: bool, dt: float, contact: bool = False):

    from tankctl.tools.sim.mjmodel import mujoco_model
    from tankctl.tools.sim.plant.model import plant_pinocchio_model

    attachments = None
    if contact:
        from tankctl.tools.sim.scene import table

        attachments = table.attachments(spec)
    m = mujoco_model(plant_pinocchio_model(spec), sites=frames, name=spec.name, attachments=attachments)
    if hard_stops:  # the URDF's range as MuJoCo limit constraints (hinges: joint j = dof j = qpos j)
        lo, hi = model_limits(spec)
        m.jnt_limited[:] = 1
        m.jnt_range[:, 0], m.jnt_range[:, 1] = lo, hi
    m.opt.timestep = dt
    return m


def simulate(spec: Spec, scene: Scene, controller=None, hard_stops: bool = False, beta: float = 0.0,
             dt: float = 1e-3, q0=None, dq_range=None) -> Trace:
    """Run `scene` on `spec` (previous or proposed law; module docstring): per sample the
    probe call, the real call, the wrench, one RK4 step. xd is held at x(q0) (+ the scene's
    offsets); params: every beta_NAME = `beta`, and the scene's gain schedule if any. A run
    that diverges (MuJoCo warning, non-finite q, |dq| > DIVERGED_DQ_RAD_S) stops there and
    says why in `diverged`; so does one that leaves `dq_range` ((n,) [rad/s], |dq_j| bounds: the
    operating range the audit is asked about), kept up to the sample before."""
    import time

    import mujoco

    from tankctl.pipeline import compiled_controller
    from tankctl.tools.sim.controller import mujoco_warnings

    ctrl = controller if controller is not None else compiled_controller(spec)
    n = spec.n
    frames = tuple(dict.fromkeys([scene.frame] + [t.frame for t in spec.tasks if t.frame is not None]))
    if scene.contact and spec.scenario.scene is None:
        from tankctl.errors import TankctlError

        raise TankctlError(f"scene {scene.name!r} asks for contact, but spec {spec.name} has no scenario.scene")
    m = _plant(spec, frames, hard_stops, dt, scene.contact)
    k_removed = None
    if scene.contact:
        from tankctl.tools.sim.scene import table

        k_removed = table.removal_sample(spec) if spec.scenario.scene.removed_at_s is not None else None
    d = mujoco.MjData(m)
    sids = {f: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f) for f in frames}
    q0 = spec.q0.copy() if q0 is None else np.asarray(q0, float)
    N = int(round(scene.duration_s / dt))
    params = gain_schedule(spec, beta, scene.schedule_period_s, scene.duration_s, scene.schedule_seed)
    # the set-points that hold q0: the compiled controller's, or the numeric reference's own
    xd = ctrl.task_values(q0) if hasattr(ctrl, "task_values") else ctrl.desired_at_q(q0)
    off = 0
    for i, task in enumerate(spec.tasks):
        size = task.xd_size
        if i in scene.xd_offset:
            xd[off:off + size] += np.asarray(scene.xd_offset[i], float)
        off += size
    state = ctrl.init(q0)
    if scene.tank_at_E_min:
        state[0] = spec.tank.E_min
    if scene.tank_E_J is not None and spec.method != "classical":
        state[0] = scene.tank_E_J
    probe, call = _Caller(ctrl), _Caller(ctrl)

    q, dq = np.full((N + 1, n), np.nan), np.full((N + 1, n), np.nan)
    kin, U = np.full(N + 1, np.nan), np.full(N + 1, np.nan)
    site_p = {f: np.full((N, 3), np.nan) for f in frames}
    site_R = {f: np.full((N, 3, 3), np.nan) for f in frames}
    tau, tau_ext, W_stop = np.zeros((N, n)), np.zeros((N, n)), np.zeros(N)
    st_probe, st_out = np.full((N, ctrl.nstate), np.nan), np.full((N, ctrl.nstate), np.nan)
    diag, diag_probe = np.full((N, ctrl.ndiag), np.nan), np.full((N, ctrl.ndiag), np.nan)
    M = np.zeros((m.nv, m.nv))
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    rk4 = _RK4(mujoco, m, d)
    d.qpos[:], d.qvel[:] = q0, 0.0
    failures, diverged, wall0 = 0, None, time.perf_counter()
    site = sids[scene.frame]

    def energies(k):  # kinematics, M, T and U at the current plant state
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fullM(m, d, M)
        q[k], dq[k] = d.qpos, d.qvel
        kin[k] = 0.5 * float(dq[k] @ M @ dq[k])
        mujoco.mj_energyPos(m, d)
        U[k] = d.energy[0]

    with mujoco_warnings() as warnings:
        energies(0)
        for k in range(N):
            tk = k * dt
            if k == k_removed:
                table.set_present(m, False)
            for f, sid in sids.items():
                site_p[f][k], site_R[f][k] = d.site_xpos[sid], d.site_xmat[sid].reshape(3, 3)
            pk = params(tk)
            xd_k, v_k = scene.setpoint(spec, xd, tk)
            ok, _, st_probe[k], diag_probe[k] = probe(q[k], dq[k], xd_k, PROBE_DT_S, state, pk, v_k)  # the store at t_k
            if not ok:
                st_probe[k] = np.nan  # S undefined at this sample
            ok, tau[k], st_out[k], diag[k] = call(q[k], dq[k], xd_k, dt, state, pk, v_k)
            failures += not ok
            state = st_out[k]  # on an error the C step leaves the state untouched
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            F, Mo = scene.wrench(tk, site_p[scene.frame][k], site_R[scene.frame][k], jacp @ dq[k], jacr @ dq[k])
            tau_ext[k] = jacp.T @ F + jacr.T @ Mo
            W_stop[k] = rk4.step(tau[k] + tau_ext[k], dt)
            if warnings or not np.all(np.isfinite(d.qpos)) or np.abs(d.qvel).max() > DIVERGED_DQ_RAD_S:
                diverged = f"t = {tk + dt:.4f} s: " + ("; ".join(w.strip() for w in warnings) or
                                                      f"max |dq| = {np.abs(d.qvel).max():.3g} rad/s")
                N = k  # keep the samples before the step that blew up
                break
            if dq_range is not None and np.any(np.abs(d.qvel) > dq_range):
                j = int(np.argmax(np.abs(d.qvel) / dq_range))
                diverged = (f"t = {tk + dt:.4f} s: left the operating range (|dq_{j + 1}| = {abs(d.qvel[j]):.3g} "
                            f"> {dq_range[j]:.3g} rad/s)")
                N = k
                break
            energies(k + 1)
    cut = slice(0, N)
    return Trace(spec, scene, hard_stops, beta, dt, np.arange(N) * dt, q[:N + 1], dq[:N + 1], kin[:N + 1],
                 U[:N + 1], {f: a[cut] for f, a in site_p.items()}, {f: a[cut] for f, a in site_R.items()},
                 tau[cut], tau_ext[cut], W_stop[cut], st_probe[cut], st_out[cut], diag[cut], diag_probe[cut], xd,
                 failures, diverged, time.perf_counter() - wall0)


class _Caller:
    """One controller call -> (ok, tau, next state, diag). Compiled controllers go through
    preallocated buffers (their C API, no per-call checks); others through `step`."""

    def __init__(self, ctrl):
        self.ctrl = ctrl
        self.buf = ctrl.buffers() if hasattr(ctrl, "buffers") else None
        self.warn = getattr(ctrl, "WARN_SINGULAR", None)

    def __call__(self, q, dq, xd, dt, state, params, xd_dot=None):
        b = self.buf
        if b is None:
            try:
                extra = {} if xd_dot is None else {"xd_dot": xd_dot}
                tau, nxt, dg = self.ctrl.step(q, dq, xd, dt, state, params=params, **extra)
                return True, tau, nxt, dg
            except ControllerStatusError as exc:
                return False, getattr(exc, "fallback_tau", np.zeros(len(q))), state, np.nan
        b.q[:], b.dq[:], b.xd[:], b.state[:], b.params[:] = q, dq, xd, state, params
        if xd_dot is None:
            status = b.step(dt)
        else:
            b.xd_dot[:] = xd_dot
            status = b.track(dt)
        ok = status == 0 or status == self.warn
        return ok, b.tau.copy(), b.state.copy(), (b.diag.copy() if ok else np.nan)


class _RK4:
    """Classical RK4 of (qpos, qvel) over mj_forward with a held generalised force (the
    stages and weights of MuJoCo's RK4; hinges: qpos integrates as qvel). `step` returns the
    work of the constraint forces (the hard stops) by the same quadrature [J]."""

    def __init__(self, mujoco, m, d):
        self.mj, self.m, self.d = mujoco, m, d
        self.V, self.A = np.zeros((4, m.nv)), np.zeros((4, m.nv))
        self.limited = bool(np.any(m.jnt_limited)) or not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT)

    def step(self, force: np.ndarray, h: float) -> float:
        mj, m, d, V, A = self.mj, self.m, self.d, self.V, self.A
        d.qfrc_applied[:] = force
        if not self.limited:
            mj.mj_step(m, d)  # nothing constrains the plant: MuJoCo's own RK4, the same stages
            return 0.0
        q0, v0 = d.qpos.copy(), d.qvel.copy()
        work = 0.0
        for i in range(4):
            if i:
                c = RK4_C[i - 1]
                d.qpos[:] = q0 + (h * c) * V[i - 1]
                d.qvel[:] = v0 + (h * c) * A[i - 1]
            mj.mj_forward(m, d)
            V[i], A[i] = d.qvel, d.qacc
            work += RK4_B[i] * float(d.qfrc_constraint @ d.qvel)
        d.qpos[:] = q0 + h * (RK4_B[0] * V[0] + RK4_B[1] * V[1] + RK4_B[2] * V[2] + RK4_B[3] * V[3])
        d.qvel[:] = v0 + h * (RK4_B[0] * A[0] + RK4_B[1] * A[1] + RK4_B[2] * A[2] + RK4_B[3] * A[3])
        d.time += h
        return h * work


# ------------------------------------------------------------------ the storage


def _slots(spec: Spec) -> dict:
    return {s.name: s for s in state_layout(spec)}


def _part(states: np.ndarray, slot) -> np.ndarray:
    return states[:, slot.offset:slot.offset + slot.size]


def saturated_linear_V(k: np.ndarray, Fbar: np.ndarray, e: np.ndarray) -> np.ndarray:
    """(N,) sum_j of 1/2 k_j e_j^2 if k_j |e_j| <= F else F |e_j| - F^2 / (2 k_j); k, e (N, m), F (N,)."""
    F = Fbar[:, None]
    a = np.abs(e)
    return np.where(k * a <= F, 0.5 * k * e * e, F * a - F * F / (2.0 * k)).sum(axis=1)


def orientation_V(k: np.ndarray, Fbar: np.ndarray | None, R_y: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """(N,) V(theta) = int_0^theta min(k sin t, F) dt of R_e = R_y R_d^T (contract, "Tasks")."""
    Re = R_y @ np.swapaxes(R_d, 1, 2)
    u = 0.5 * np.stack([Re[:, 2, 1] - Re[:, 1, 2], Re[:, 0, 2] - Re[:, 2, 0], Re[:, 1, 0] - Re[:, 0, 1]], axis=1)
    nu = np.linalg.norm(u, axis=1)
    c = 0.5 * (np.trace(Re, axis1=1, axis2=2) - 1.0)
    theta = np.arctan2(nu, c)
    with np.errstate(divide="ignore", invalid="ignore"):
        vers = np.where(c >= 0.0, nu * nu / (1.0 + c), 1.0 - c)  # 1 - cos: exactly 0 at R_e = I
    quad = k * vers
    if Fbar is None:
        return quad
    with np.errstate(invalid="ignore"):
        ts = np.arcsin(np.minimum(Fbar / k, 1.0))
    base = k * (1.0 - np.cos(ts))
    mid = base + Fbar * (theta - ts)
    top = base + Fbar * (math.pi - 2.0 * ts) + k * (-np.cos(ts) - c)
    sat = np.where(theta <= ts, quad, np.where(theta <= math.pi - ts, mid, top))
    return np.where(k <= Fbar, quad, sat)


def barrier_V(spec: Spec, q: np.ndarray) -> np.ndarray:
    """(N,) the bounded-force barrier potential (contract, "Limits"); 0 without a barrier."""
    if spec.limits is None or spec.limits.barrier is None:
        return np.zeros(len(q))
    b = spec.limits.barrier
    k, mrg = b.stiffness[None, :], b.margin[None, :]
    total = np.zeros(len(q))
    for side in (np.where(np.isfinite(b.lower), mrg - (q - b.lower), -np.inf),
                 np.where(np.isfinite(b.upper), mrg - (b.upper - q), -np.inf)):
        p = np.maximum(side, 0.0)
        total += np.where(p <= mrg, 0.5 * k * p * p, k * mrg * p - 0.5 * k * mrg * mrg).sum(axis=1)
    return total


def task_potentials(tr: Trace, states: np.ndarray) -> np.ndarray:
    """(N, r) V_i at the task values of the plant, with the springs, set-points (and x_hat)
    of `states` (N, nstate)."""
    spec, sl = tr.spec, _slots(tr.spec)
    robot = robot_for(spec.robot)
    N, out = tr.N, np.zeros((tr.N, len(spec.tasks)))
    for i, task in enumerate(spec.tasks):
        sp = _part(states, sl[f"setpoint_{task.name}"])
        Kst, Fbar = _springs(tr, states, task)
        hat = sl.get(f"{task.name}_hat") if spec.method == "previous" and i > 0 else None
        if task.type == "orientation":
            R_y = _part(states, hat).reshape(N, 3, 3) if hat else tr.site_R[task.frame]
            out[:, i] = orientation_V(Kst[:, 0], Fbar, R_y, sp.reshape(N, 3, 3))
            continue
        if task.type == "position":
            x = tr.site_p[task.frame] @ np.asarray(task.axes, float).T
        else:
            x = tr.q[:N, [robot.joint_index_v(task.joint)]]
        y = _part(states, hat) if hat else x
        e = y - sp
        if Fbar is not None:
            out[:, i] = saturated_linear_V(Kst, Fbar, e)
        else:
            m = task.dim
            out[:, i] = 0.5 * np.einsum("ni,nij,nj->n", e, Kst.reshape(N, m, m), e)
    return out


def _springs(tr: Trace, states: np.ndarray, task) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, size of K) stiffness and (N,) saturation bound (None: unsaturated) of `task`: the
    springs in use from the state where the law keeps them (K_used_*), else (the classical
    law: changes apply directly) the run's parameters, held constant here."""
    sl = _slots(tr.spec)
    if f"K_used_{task.name}" in sl:
        Fbar = _part(states, sl[f"saturation_used_{task.name}"])[:, 0] if task.saturation is not None else None
        return _part(states, sl[f"K_used_{task.name}"]), Fbar
    if tr.scene.schedule_period_s > 0.0:
        raise ValueError(f"a gain schedule on the {tr.spec.method} law: the audit reads no springs in use from its state")
    p, ps = gain_schedule(tr.spec, tr.beta, 0.0, 0.0, 0)(0.0), {s.name: s for s in params_layout(tr.spec)}
    K = p[ps[f"K_{task.name}"].offset:ps[f"K_{task.name}"].offset + ps[f"K_{task.name}"].size]
    Fbar = None
    if task.saturation is not None:
        Fbar = np.full(tr.N, p[ps[f"saturation_{task.name}"].offset])
    return np.tile(K, (tr.N, 1)), Fbar


def storage(tr: Trace, states: np.ndarray | None = None) -> dict:
    """S and its parts [J] per sample (module docstring), from `states` (default: the probe's)."""
    states = tr.state_probe if states is None else states
    V = task_potentials(tr, states)
    Vb = barrier_V(tr.spec, tr.q[:tr.N])
    T = tr.kinetic_J[:tr.N]
    E = states[:, 0]
    return {"S": T + V.sum(axis=1) + Vb + E, "T": T, "V": V, "V_barrier": Vb, "E": E}


def step_work(tr: Trace) -> np.ndarray:
    """(N,) work of the environment, hard stops included, over each sample [J]."""
    return np.einsum("ij,ij->i", tr.tau_ext, np.diff(tr.q, axis=0)) + tr.W_stop_J


def _before(x: np.ndarray) -> np.ndarray:
    """(N,) sum_{j<k} x_j."""
    return np.concatenate([[0.0], np.cumsum(x)[:-1]])


def external_work(tr: Trace) -> np.ndarray:
    """(N,) W_ext(t_k) = sum_{j<k} step_work_j [J]."""
    return _before(step_work(tr))


def plant_balance(tr: Trace) -> np.ndarray:
    """(N,) per sample: change of T + U minus the work of every force on the plant (held
    torques, environment, stops) [J]: the plant's own integration and quadrature error,
    ~1e-15 J without stops, larger where a stop engages within a sample."""
    return (np.diff(tr.kinetic_J + tr.potential_U_J)
            - np.einsum("ij,ij->i", tr.tau + tr.tau_ext, np.diff(tr.q, axis=0)) - tr.W_stop_J)


def setpoint_velocities(tr: Trace) -> np.ndarray | None:
    """(N, sum of task dims) the scene's set-point velocities at each call, None if they never move."""
    if not tr.scene.xd_velocity:
        return None
    return np.array([tr.scene.setpoint(tr.spec, tr.xd, float(t))[1] for t in tr.t])


def setpoint_jumps(tr: Trace) -> np.ndarray:
    """(N,) the jump of S at sample k from the set-point's move since sample k-1 [J]: the
    springs' potentials at sample k's task values (and x_hat, springs in use) with sample k's
    set-points in use, less the same with sample k-1's (0 where the set-point held still)."""
    sl, states = _slots(tr.spec), tr.state_probe
    before = states.copy()
    for task in tr.spec.tasks:
        slot = sl[f"setpoint_{task.name}"]
        before[1:, slot.offset:slot.offset + slot.size] = states[:-1, slot.offset:slot.offset + slot.size]
    return task_potentials(tr, states).sum(axis=1) - task_potentials(tr, before).sum(axis=1)


def command_work(tr: Trace) -> np.ndarray:
    """(N,) W_cmd(t_k): the moving set-points' work up to t_k [J], as tools/sim/port.py defines
    the command's port for every audit: the springs' share the set-point's move of this
    audit's own S (setpoint_jumps), the dampers' share diag command_damper_power held over each
    sample; 0 in the energy-budget mode, where the tank pays it, and for a scene whose
    set-points never move."""
    v = setpoint_velocities(tr)
    if v is None or pays_setpoints(tr.spec) or tr.N < 2:
        return np.zeros(tr.N)
    work = port.moving_work(tr.t, None, setpoint_jumps(tr), _diag(tr, "command_damper_power"))
    return port.cumulative(np.where(port.moving(v, tr.N), work, 0.0))


def residual(tr: Trace, net_of_plant: bool = False) -> np.ndarray:
    """(N,) R_k = S_k - S_0 - W_ext(t_k) - W_cmd(t_k) [J]; `net_of_plant`: minus the plant's
    balance error up to t_k (what is then left is the controller's: sum tau^T dq - dU + the
    change of its stores, independent of T and W_ext)."""
    S = storage(tr)["S"]
    R = S - S[0] - external_work(tr) - command_work(tr)
    return R - _before(plant_balance(tr)) if net_of_plant else R


max_rise = port.max_window_rise  # max over k >= j of x_k - x_j: the one window rise of every audit
rise_window = port.rise_window


def _diag(tr: Trace, name: str, probe: bool = False) -> np.ndarray | None:
    for s in diag_layout(tr.spec):
        if s.name == name:
            return (tr.diag_probe if probe else tr.diag)[:, s.offset]
    return None


def reported(tr: Trace, unsettled: bool = False) -> np.ndarray:
    """(N,) the energy the controller reported it could not account for, summed so that it
    explains S up to t_k: diag `unaccounted` of the probe at call k (the settlement of the
    sample before t_k) and the rest of each call's (its clipping, over the sample after it)
    from the next sample on; with `unsettled`, also the probe's `unsettled` (the settlement's
    shortfall, which the contract says softening pays and `unaccounted` reports the rest of)
    [J]. 0 without the slots."""
    real, prb = _diag(tr, "unaccounted"), _diag(tr, "unaccounted", probe=True)
    out = np.zeros(tr.N)
    if real is not None:
        prb = np.nan_to_num(prb)
        out += np.cumsum(prb) + _before(np.nan_to_num(real) - prb)
    uns = _diag(tr, "unsettled", probe=True)
    if unsettled and uns is not None:
        out += np.cumsum(np.nan_to_num(uns))
    return out


def ceiling_violation(tr: Trace) -> float:
    """max(0, ...) of what lifts the tank above max(E, E_max) [J]: a call's own booking while the
    tank is full (probe E >= E_max: the overflow valve must stop inflow), and the settlement /
    stiffness release between calls (probe E of k+1 above max(returned E of k, E_max)). The tank
    may exceed E_max only by the one booking that crosses it."""
    if tr.spec.method == "classical":
        return 0.0
    Ep, Eo, top = tr.state_probe[:, 0], tr.state_out[:, 0], tr.spec.tank.E_max
    full = Ep >= top
    a = np.max(Eo[full] - Ep[full]) if full.any() else 0.0
    b = np.max(Ep[1:] - np.maximum(Eo[:-1], top)) if tr.N > 1 else 0.0
    return float(max(0.0, np.nan_to_num(a), np.nan_to_num(b)))


@dataclass(frozen=True)
class EnergyAudit:
    label: str
    samples: int
    diverged: str | None
    failures: int  # controller calls with an error status
    max_window_rise_J: float  # max_{k>j} R_k - R_j
    window_s: tuple  # (t_j, t_k) of that rise [s]
    max_window_rise_net_J: float  # the same for R net of the plant's balance error
    max_window_rise_unreported_J: float  # ... and net of the reported `unaccounted` (reported())
    max_window_rise_unreported_all_J: float  # ... and net of `unaccounted` and `unsettled`
    total_rise_J: float  # sum of the positive increments of R
    R_end_J: float
    R_max_J: float
    W_ext_J: float  # environment incl. hard stops, over the run
    W_stop_J: float  # the hard stops alone (< 0: they dissipate)
    plant_error_J: float  # sum |plant_balance| over the run
    min_E_minus_E_min_J: float  # over the probe's and the returned states
    E_max_overshoot_J: float  # max E - E_max over both (< 0: never above E_max)
    E_max_violation_J: float  # ceiling_violation: 0 when only one crossing booking lifts E above E_max
    max_inflow_J: float  # largest tank increase one call books (returned minus probe state)
    max_kinetic_J: float
    max_dq_rad_s: float
    max_past_limit_rad: float  # largest distance beyond a URDF limit
    joint_past_limit: int  # which joint (0-based; -1: none)
    saturated_samples: int  # samples with some |tau_j| at its bound (from tau, not diag)
    rate_samples: int  # samples with some |tau_j(k) - tau_j(k-1)| at rate dt
    barrier_samples: int  # samples with a joint inside a barrier layer (from q)
    booked_window_rise_J: float  # max window rise of R on the returned states (S_booked)
    vs_diag_J: float  # max |S - diag storage|
    vs_diag_parts_J: tuple  # max |.| of T - kinetic, sum V - potential, V_b - V_barrier, E - tank_energy
    unaccounted_J: float  # sum of diag `unaccounted` (the contract lets S rise by it)
    unsettled_J: float  # sum of the probes' diag `unsettled` (settlement shortfalls)


def _amax(x) -> float:
    x = np.abs(np.asarray(x, float))
    x = x[np.isfinite(x)]
    return float(x.max()) if len(x) else math.nan


def audit(tr: Trace, label: str = "") -> EnergyAudit:
    """The numbers of one run (module docstring)."""
    spec = tr.spec
    st = storage(tr)
    W = external_work(tr) + command_work(tr)  # the environment's and the command's
    R = st["S"] - st["S"][0] - W
    R_net = R - _before(plant_balance(tr))
    booked = storage(tr, tr.state_out)["S"]
    j, k = rise_window(R)
    tank = spec.method != "classical"
    E_all = np.concatenate([tr.state_probe[:, 0], tr.state_out[:, 0]])
    E_all = E_all[np.isfinite(E_all)]
    lo, hi = model_limits(spec)
    past = np.maximum(np.maximum(tr.q - hi, lo - tr.q), 0.0)
    j_past = int(np.unravel_index(np.argmax(past), past.shape)[1]) if past.max() > 0.0 else -1
    sat = rate = bar = 0
    lim = spec.limits
    if lim is not None and lim.torque is not None:
        sat = int(np.any(np.abs(tr.tau) >= lim.torque - 1e-9, axis=1).sum())
    if lim is not None and lim.torque_rate is not None:
        rate = int(np.any(np.abs(np.diff(tr.tau, axis=0)) >= lim.torque_rate * tr.dt_s - 1e-9, axis=1).sum())
    if lim is not None and lim.barrier is not None:
        b, qs = lim.barrier, tr.q[:tr.N]
        bar = int(np.any((qs - b.lower < b.margin) | (b.upper - qs < b.margin), axis=1).sum())
    vb, un, uns = _diag(tr, "V_barrier"), _diag(tr, "unaccounted"), _diag(tr, "unsettled", probe=True)
    parts = (st["T"] - _diag(tr, "kinetic"), st["V"].sum(axis=1) - _diag(tr, "potential"),
             st["V_barrier"] - (vb if vb is not None else 0.0), st["E"] - _diag(tr, "tank_energy"))
    return EnergyAudit(
        label, tr.N, tr.diverged, tr.failures, max_rise(R), (float(tr.t[j]), float(tr.t[k])), max_rise(R_net),
        max_rise(R_net - reported(tr)), max_rise(R_net - reported(tr, unsettled=True)),
        float(np.nansum(np.maximum(np.diff(R), 0.0))), float(R[-1]), float(np.nanmax(R)),
        float(step_work(tr).sum()), float(tr.W_stop_J.sum()), float(np.nansum(np.abs(plant_balance(tr)))),
        float(E_all.min() - spec.tank.E_min) if tank else math.nan,
        float(E_all.max() - spec.tank.E_max) if tank else math.nan, ceiling_violation(tr),
        float(np.nanmax(tr.state_out[:, 0] - tr.state_probe[:, 0])), float(np.nanmax(tr.kinetic_J)),
        float(np.nanmax(np.abs(tr.dq))), float(past.max()), j_past, sat, rate, bar,
        max_rise(booked - booked[0] - W), _amax(st["S"] - _diag(tr, "storage")), tuple(_amax(p) for p in parts),
        float(np.nansum(un)) if un is not None else 0.0, float(np.nansum(uns)) if uns is not None else 0.0)
