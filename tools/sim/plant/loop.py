"""The closed loop on a plant that is not the model, with the work of every force logged.

Sample k (t_k = k dt):
1. the sensor measures the plant's (q_k, dq_k): + Gaussian noise (seeded), then rounded
   to the quantisation step; the controller receives the measurement of sample
   max(0, k - delay);
2. the controller computes tau_cmd,k from it (its diag, e.g. S, is the controller's view);
3. the actuator: tau_k = clip(tau_cmd,k, tau_{k-1} +- rate dt) (rate limit; tau_{-1} =
   tau_cmd,0), then clip(., +-limit) (torque limit); a sample counts as clipped when
   any joint is;
4. one RK4 step of the plant with tau_k held (`qfrc_applied`, zero-order hold), plus the
   optional external joint torque tau_ext,k = external(t_k, q_k, dq_k) (the plant's true
   state: an environment), held over the step too.

The RK4 step is MuJoCo's own (the same four mj_forward stages and weights as mj_step,
bit for bit on the same model), done here so that every force is seen at every stage:
the work of force f over the step is W = dt sum_i b_i f_i . v_i (b = 1/6, 1/3, 1/3, 1/6,
v_i the stage velocities), the quadrature under which the RK4 update of q is taken. For
a held torque it is exactly tau_k . (q_{k+1} - q_k). Forces split: the applied torque,
the external torque,
Coulomb friction (constraint rows mjCNSTR_FRICTION_DOF), joint damping (`qfrc_damper`),
joint limits (mjCNSTR_LIMIT_JOINT) and the rest (springs, other constraints). Their sum
equals the change of the plant's energy E = T + U (mj_energyPos/Vel) up to the RK4
error (tankctl.tools.sim.plant.accounting.balance_residual).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from tankctl.spec.model import Spec
from tankctl.tools.sim.record import SimulationDiverged, divergence_message

from tankctl.spec.plant import Plant
from .model import build_plant_model
from .records import PlantModel

RK4_C = (0.5, 0.5, 1.0)
RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)
WORKS = ("applied", "external", "coulomb", "damping", "limit", "other")
UNSTABLE_DQ = 1e3  # |dq| above this [rad/s] is a diverged plant, not a robot


class PlantDivergedError(SimulationDiverged):
    """The plant's state became non-finite or |dq| > UNSTABLE_DQ at t_s; `run` holds the
    samples up to and including that one, with their plant log (None if not kept)."""

    def __init__(self, message: str, t_s: float, partial=None):
        self.t_s = t_s
        super().__init__(message, partial)


@dataclass
class PlantLog:
    """Per sample k = 0..N-1 (works: of the step from t_k to t_k+1) [SI]."""

    source: str  # what the plant is (tankctl.tools.sim.plant.records.PlantModel.source)
    q_plant: np.ndarray  # (N, n) true joint positions [rad]
    dq_plant: np.ndarray  # (N, n) [rad/s]
    tau_cmd: np.ndarray  # (N, n) the controller's torque [Nm] (= Run.tau)
    tau_applied: np.ndarray  # (N, n) what reached the plant [Nm]
    rate_clipped: np.ndarray  # (N,) bool: the rate limit clipped some joint
    torque_clipped: np.ndarray  # (N,) bool: the torque limit clipped some joint
    work: dict  # name in WORKS -> (N,) work of the step [J]
    work_clip: np.ndarray  # (N,) (tau_applied - tau_cmd) . (q_k+1 - q_k) [J]
    energy: np.ndarray  # (N + 1,) plant energy T + U at t_0..t_N [J]
    limit_active: np.ndarray  # (N,) bool: a joint-limit constraint was active at a stage
    torque_limit: np.ndarray | None  # (n,) [Nm]


class Sensor:
    """Noise, quantisation and delay of the measurement (see the module docstring)."""

    def __init__(self, plant: Plant):
        self.p = plant
        self.rng = np.random.default_rng(plant.seeds[1])
        self.history: list[tuple[np.ndarray, np.ndarray]] = []

    def measure(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, dq = q.copy(), dq.copy()
        p = self.p
        if p.noise_q is not None:
            q += self.rng.normal(0.0, 1.0, q.shape) * p.noise_q
        if p.noise_dq is not None:
            dq += self.rng.normal(0.0, 1.0, dq.shape) * p.noise_dq
        if p.quant_q is not None:
            q = np.where(p.quant_q > 0, np.round(q / np.where(p.quant_q > 0, p.quant_q, 1)) * p.quant_q, q)
        if p.quant_dq is not None:
            dq = np.where(p.quant_dq > 0, np.round(dq / np.where(p.quant_dq > 0, p.quant_dq, 1)) * p.quant_dq, dq)
        self.history.append((q, dq))
        return self.history[max(0, len(self.history) - 1 - p.delay)]


class Actuator:
    """Rate limit, then torque limit, on what reaches the plant."""

    def __init__(self, plant: Plant, dt: float):
        self.limit, self.prev = plant.torque_limit_Nm, None
        self.step_max = None if plant.torque_rate_Nm_s is None else plant.torque_rate_Nm_s * dt

    def apply(self, cmd: np.ndarray) -> tuple[np.ndarray, bool, bool]:
        tau, rate_hit, limit_hit = cmd.copy(), False, False
        if self.step_max is not None and self.prev is not None:
            tau = np.clip(tau, self.prev - self.step_max, self.prev + self.step_max)
            rate_hit = bool(np.any(tau != cmd))
        if self.limit is not None:
            clipped = np.clip(tau, -self.limit, self.limit)
            limit_hit = bool(np.any(clipped != tau))
            tau = clipped
        self.prev = tau
        return tau, rate_hit, limit_hit


class PlantStepper:
    """MuJoCo's RK4 step, with the work of each force (see the module docstring)."""

    def __init__(self, pm: PlantModel):
        import mujoco

        self.mj, self.pm, self.m = mujoco, pm, pm.model
        self.d = mujoco.MjData(self.m)
        T = mujoco.mjtConstraint
        self.FRICTION, self.LIMIT = int(T.mjCNSTR_FRICTION_DOF), int(T.mjCNSTR_LIMIT_JOINT)
        self._res = np.zeros(self.m.nv)
        self._ext = np.zeros(self.m.nv)  # external joint torque of the current step (MuJoCo dofs)

    def set_state(self, q: np.ndarray, dq: np.ndarray) -> None:
        self.d.qpos[self.pm.qadr], self.d.qvel[self.pm.dof] = q, dq
        self.mj.mj_forward(self.m, self.d)

    @property
    def q(self) -> np.ndarray:
        return self.d.qpos[self.pm.qadr].copy()

    @property
    def dq(self) -> np.ndarray:
        return self.d.qvel[self.pm.dof].copy()

    def energy(self) -> float:
        self.mj.mj_energyPos(self.m, self.d)
        self.mj.mj_energyVel(self.m, self.d)
        return float(self.d.energy[0] + self.d.energy[1])

    def _constraint_force(self, kind: int) -> np.ndarray:
        d = self.d
        nefc = d.nefc
        mask = d.efc_type[:nefc] == kind
        if not mask.any():
            return np.zeros(self.m.nv)
        vec = np.where(mask, d.efc_force[:nefc], 0.0)
        self.mj.mj_mulJacTVec(self.m, d, self._res, vec)
        return self._res.copy()

    def _powers(self) -> np.ndarray:
        """Power [W] of WORKS at the current stage."""
        d, v = self.d, self.d.qvel
        fric, lim = self._constraint_force(self.FRICTION), self._constraint_force(self.LIMIT)
        other = d.qfrc_passive - d.qfrc_damper + d.qfrc_constraint - fric - lim
        ext = self._ext @ v
        return np.array([d.qfrc_applied @ v - ext, ext, fric @ v, d.qfrc_damper @ v, lim @ v, other @ v])

    def step(self, tau: np.ndarray, tau_ext: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """Advance one sample with `tau` (and `tau_ext`) held; (works of WORKS [J], a limit was active)."""
        mj, m, d = self.mj, self.m, self.d
        h = m.opt.timestep
        self._ext = np.zeros(m.nv)
        if tau_ext is not None:
            self._ext[self.pm.dof] = tau_ext
        d.qfrc_applied[:] = self._ext
        d.qfrc_applied[self.pm.dof] += tau
        mj.mj_forward(m, d)  # stage 1 at the sample (tau enters qacc)
        q0, v0 = d.qpos.copy(), d.qvel.copy()
        V, A, P = [v0.copy()], [d.qacc.copy()], [self._powers()]
        limit = bool(np.any(d.efc_type[:d.nefc] == self.LIMIT))
        for c in RK4_C:
            d.qvel[:] = v0 + h * c * A[-1]
            d.qpos[:] = q0 + h * c * V[-1]
            mj.mj_forward(m, d)
            V.append(d.qvel.copy())
            A.append(d.qacc.copy())
            P.append(self._powers())
            limit = limit or bool(np.any(d.efc_type[:d.nefc] == self.LIMIT))
        dv = sum(b * a for b, a in zip(RK4_B, A))
        dx = sum(b * v for b, v in zip(RK4_B, V))
        d.qpos[:] = q0 + h * dx
        d.qvel[:] = v0 + h * dv
        d.time += h
        mj.mj_forward(m, d)
        return h * sum(b * p for b, p in zip(RK4_B, P)), limit


def run_on_plant(spec: Spec, plant: Plant, backend: str = "generated", duration: float | None = None,
                 progress: bool = True, controller=None, external=None, native: bool | None = None):
    """tankctl.tools.sim.loop.run on `plant`: a Run whose q, dq are what the controller
    measured and whose `plant` is the PlantLog. `external(t, q, dq) -> (n,)` joint torque
    [Nm] of an environment, booked as the `external` work. PlantDivergedError if the
    plant diverges.

    `native`: the loop in C (tankctl.tools.sim.native, loop.c's tankctl_plant_loop: the same
    trajectory bit for bit; the works' sums over a stage's joints may differ from numpy's in
    the last bit) — None: whenever the controller is compiled, there is no `external` and the
    plant's nq = nv; False: this Python loop; True: the C loop or an error."""
    from tankctl.tools.sim.controller import control_step, make_controller, mujoco_warnings
    from tankctl.tools.sim.record import Run
    from tankctl.tools.sim.scenario import schedule, setpoint_tables

    ctrl = controller if controller is not None else make_controller(spec, backend)
    pm = build_plant_model(spec, plant)
    stepper, sensor, actuator = PlantStepper(pm), Sensor(plant), Actuator(plant, spec.sample_time_s)
    dt = spec.sample_time_s
    T = spec.scenario.duration_s if duration is None else float(duration)
    N, n = int(round(T / dt)), spec.n
    xd_of = schedule(spec)
    t = np.arange(N) * dt
    xd, xd_dot = setpoint_tables(xd_of, spec, t, ctrl.nxd)
    q, dq, tau = np.empty((N, n)), np.empty((N, n)), np.empty((N, n))
    diag, states = np.empty((N, ctrl.ndiag)), np.empty((N, ctrl.nstate))
    status, failed = np.zeros(N, dtype=int), np.zeros(N, dtype=bool)
    qp, dqp, tau_app = np.empty((N, n)), np.empty((N, n)), np.empty((N, n))
    rate_hit, limit_hit, lim_active = (np.zeros(N, dtype=bool) for _ in range(3))
    works, w_clip, energy = np.zeros((N, len(WORKS))), np.zeros(N), np.empty(N + 1)
    stepper.set_state(spec.q0, spec.scenario.dq0)
    energy[0] = stepper.energy()
    state = ctrl.init(spec.q0)
    what = f"{spec.name} {spec.method} ({backend}) on the plant"
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=N, desc=what, unit="step", leave=False, mininterval=0.5)
    loop = _native(ctrl, pm, external, native)
    wall0 = time.perf_counter()

    def upto(k: int) -> Run:
        """The run up to sample k (its works and end energy included) with its plant log."""
        keep = slice(0, k + 1)
        log = PlantLog(pm.source, qp[keep], dqp[keep], tau[keep], tau_app[keep], rate_hit[keep], limit_hit[keep],
                       {name: works[keep, i] for i, name in enumerate(WORKS)}, w_clip[keep], energy[:k + 2],
                       lim_active[keep], plant.torque_limit_Nm)
        return Run(spec, backend, t[keep], q[keep], dq[keep], xd[keep], tau[keep], diag[keep], status[keep],
                   failed[keep], states[keep], time.perf_counter() - wall0, xd_of.change_times, plant=log,
                   xd_dot=None if xd_dot is None else xd_dot[keep])

    try:
        with mujoco_warnings() as warnings:
            if loop is not None:
                arrays = dict(xd=np.ascontiguousarray(xd), q=q, dq=dq, states=states, tau=tau, diag=diag,
                              q_plant=qp, dq_plant=dqp, tau_applied=tau_app, works=works, work_clip=w_clip,
                              energy=energy)
                k_bad = _run_native(loop, ctrl, stepper, plant, spec, arrays, state, status, failed, rate_hit,
                                    limit_hit, lim_active, bar, xd_dot)
                if k_bad is not None:
                    raise PlantDivergedError(divergence_message(what, spec, t[k_bad], stepper.dq, warnings,
                                                                _too_fast(stepper.dq)), float(t[k_bad]), upto(k_bad))
            for k in range(0 if loop is None else N, N):
                qp[k], dqp[k] = stepper.q, stepper.dq
                q[k], dq[k] = sensor.measure(qp[k], dqp[k])
                states[k] = state
                tau[k], state, diag[k], status[k], failed[k] = control_step(
                    ctrl, q[k], dq[k], xd[k], dt, state, xd_dot=None if xd_dot is None else xd_dot[k])
                tau_app[k], rate_hit[k], limit_hit[k] = actuator.apply(np.asarray(tau[k], dtype=float))
                tau_ext = None if external is None else np.asarray(external(t[k], qp[k], dqp[k]), dtype=float)
                works[k], lim_active[k] = stepper.step(tau_app[k], tau_ext)
                w_clip[k] = (tau_app[k] - tau[k]) @ (stepper.q - qp[k])
                energy[k + 1] = stepper.energy()
                dq_now = stepper.dq
                if warnings or not np.all(np.isfinite(dq_now)) or np.abs(dq_now).max() > UNSTABLE_DQ:
                    raise PlantDivergedError(divergence_message(what, spec, t[k], dq_now, warnings, _too_fast(dq_now)),
                                             float(t[k]), upto(k))
                if bar is not None and k % 100 == 99:
                    bar.update(100)
    finally:
        if bar is not None:
            bar.close()
    return upto(N - 1)


def _too_fast(dq: np.ndarray) -> str:
    return f"|dq| above {UNSTABLE_DQ:g} rad/s" if np.all(np.isfinite(dq)) else "non-finite dq"


def _native(ctrl, pm: PlantModel, external, native: bool | None):
    from tankctl.runtime.controller import CompiledController
    from tankctl.tools.sim.native import choose

    applies = isinstance(ctrl, CompiledController) and external is None and pm.model.nq == pm.model.nv
    return choose(native, applies, "a compiled controller, no external torque and a plant model with nq = nv")


def _run_native(loop, ctrl, stepper: PlantStepper, plant: Plant, spec: Spec, arrays: dict, state, status, failed,
                rate_hit, limit_hit, lim_active, bar, xd_dot=None):
    """The plant loop in C; the diverged sample or None. The sensor's noise is drawn here, in
    the order the Python Sensor draws it (q then dq, sample by sample), from the same stream."""
    from tankctl.tools.sim.native.build import PlantConfig, _addr

    N, n = arrays["q"].shape
    rng = np.random.default_rng(plant.seeds[1])
    noise_q = np.empty((N, n)) if plant.noise_q is not None else None
    noise_dq = np.empty((N, n)) if plant.noise_dq is not None else None
    for k in range(N if (noise_q is not None or noise_dq is not None) else 0):
        if noise_q is not None:
            noise_q[k] = rng.normal(0.0, 1.0, n) * plant.noise_q
        if noise_dq is not None:
            noise_dq[k] = rng.normal(0.0, 1.0, n) * plant.noise_dq
    keep = [np.ascontiguousarray(stepper.pm.dof, dtype=np.intc), np.ascontiguousarray(stepper.pm.qadr, dtype=np.intc)]
    f64 = [None if a is None else np.ascontiguousarray(np.broadcast_to(a, (n,)), dtype=np.float64)
           for a in (plant.quant_q, plant.quant_dq, plant.torque_limit_Nm)]
    rate = -1.0 if plant.torque_rate_Nm_s is None else float(plant.torque_rate_Nm_s * spec.sample_time_s)
    config = PlantConfig(_addr(keep[0]), _addr(keep[1]), _addr(noise_q), _addr(noise_dq), _addr(f64[0]),
                         _addr(f64[1]), _addr(f64[2]), rate, int(plant.delay))
    flags = {"status": np.zeros(N, dtype=np.intc), **{k: np.zeros(N, dtype=np.uint8)
                                                    for k in ("failed", "rate_hit", "limit_hit", "lim_active")}}
    arrays = {**arrays, **flags, "state": np.ascontiguousarray(state, dtype=np.float64),
              "history": np.zeros((plant.delay + 1, 2 * n))}
    scratch = np.zeros(13 * stepper.m.nv)
    from tankctl.tools.sim.native import run_chunks

    try:
        return run_chunks(N, lambda k0, k1: loop.run_plant(stepper.m, stepper.d, ctrl.track_address,
                                                           ctrl.WARN_SINGULAR, config, k0, k1, spec.sample_time_s,
                                                           UNSTABLE_DQ, arrays, scratch, xd_dot), bar)
    finally:
        status[:] = flags["status"]
        for name, out in (("failed", failed), ("rate_hit", rate_hit), ("limit_hit", limit_hit),
                          ("lim_active", lim_active)):
            out[:] = flags[name].astype(bool)
