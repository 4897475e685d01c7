"""The three control laws for one sample, exactly as tools/docs/control-step.md fixes them.

Each law takes a `Sample` (robot snapshot, hierarchy, desired values, dq, dt) and returns
a `LawResult`; packing into the C API's vectors is done by controller.py.
Units: tau [Nm], E [J], P [W], dt [s].
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from tankctl.spec.model import Tank, Task

from . import tasks as tk
from .hierarchy import Hierarchy
from .kinematics import Snapshot


@dataclass(frozen=True)
class Sample:
    tasks: tuple[Task, ...]
    snap: Snapshot
    hier: Hierarchy | None  # None when the hierarchy is fully ceded (sigma = 0)
    xd: tuple  # per task: desired value (vector or R_d)
    dq: np.ndarray
    dt: float
    sigma: float = 1.0  # singularity valve (singular.py)
    v: tuple | None = None  # per task: the set-point's velocity in use (None: at rest)
    pays_setpoints: bool = False  # energy-budget mode: the tank pays the velocity's damping work

    @functools.cached_property
    def xdot(self) -> list[np.ndarray]:
        """x_i rates J_i dq (orientation: world angular velocity); computed once per sample."""
        return [J.dot(self.dq) for J in self.snap.J]

    @functools.cached_property
    def rel(self) -> list[np.ndarray]:
        """xdot_i - v_i: the rates the dampers act on."""
        return self.xdot if self.v is None else [x - v for x, v in zip(self.xdot, self.v)]

    @functools.cached_property
    def damper_forces(self) -> list[np.ndarray]:
        """D_i (xdot_i - v_i) [N, Nm]; computed once per sample."""
        return [t.D.dot(r) for t, r in zip(self.tasks, self.rel)]

    @functools.cached_property
    def damper_powers(self) -> list[float]:
        """(xdot_i - v_i)^T D_i (xdot_i - v_i) [W] (>= 0): what the dampers dissipate."""
        return [float(r.dot(f)) for r, f in zip(self.rel, self.damper_forces)]

    def port(self, F, phi: float = 1.0) -> float:
        """sum_i v_i^T (F_i - phi F_d,i) [W]: the power the moving set-points put in through the
        springs and dampers (0 at rest; the commanded forces' own work is paid apart)."""
        if self.v is None:
            return 0.0
        return float(sum(v.dot(f - (phi * t.force if t.force is not None else 0.0))
                         for v, f, t in zip(self.v, F, self.tasks)))

    def damper_port(self, rates=None) -> float:
        """-sum_i v_i^T D_i (r_i - v_i) [W]: the dampers' share of the port, r_i the rate each
        damper acts on (default xdot_i); 0 at rest."""
        if self.v is None:
            return 0.0
        rates = self.xdot if rates is None else rates
        return -float(sum(v.dot(t.D.dot(r - v)) for v, t, r in zip(self.v, self.tasks, rates)))

    def base_torque(self) -> np.ndarray:
        """g + sigma tau_mu (tau_mu does no work: scaling it keeps passivity)."""
        return self.snap.g + self.sigma * self.hier.tau_mu

    def direct(self, F) -> np.ndarray:
        """sum J_i^T F_i: the passive, non-hierarchical task torque."""
        return sum(J.T @ f for J, f in zip(self.snap.J, F))


@dataclass(frozen=True)
class LawResult:
    tau: np.ndarray  # (n,) [Nm]
    E_next: float  # tank energy after the step [J] (0 for classical)
    xhat_next: tuple  # previous: x_hat_i^+ for i >= 2; () otherwise
    F: tuple[np.ndarray, ...]  # task forces F_i used
    V: tuple[float, ...]  # task potentials entering S (previous: V_i(x_hat_i) for i >= 2)
    alpha: float
    gamma: float
    tank_power: float  # gamma P [W]
    P: float  # the tank power before the overflow valve [W]
    dissipation: float = 0.0  # the damping power the law means to dissipate (not refilled) [W]
    port: float = 0.0  # sum_i v_i^T F_i: the moving set-points' power [W]
    force_valve: float = 1.0  # phi: the fraction of the commanded forces applied
    force_power: float = 0.0  # what the tank paid for them [W]
    damper_port: float = 0.0  # the dampers' share of `port` [W]


def valve(E: float, tank: Tank) -> float:
    """alpha(E) per (15); delta_alpha = 0 gives a step at E_min (0 at E = E_min)."""
    if E <= tank.E_min:
        return 0.0
    if E < tank.E_min + tank.delta_alpha:
        return 0.5 * (1.0 - math.cos(math.pi * (E - tank.E_min) / tank.delta_alpha))
    return 1.0


def reserve_fade(E: float, tank: Tank) -> float:
    """The tank laws' factor on tau_mu: 1 for E >= E_min, 0 for E <= E_min - delta_alpha, a
    cosine blend between (only settled samples reach below E_min: their reserve)."""
    if E >= tank.E_min:
        return 1.0
    if E <= tank.E_min - tank.delta_alpha:
        return 0.0
    return 0.5 * (1.0 - math.cos(math.pi * (E - tank.E_min + tank.delta_alpha) / tank.delta_alpha))


def _overflow(E: float, P: float, tank: Tank) -> float:
    """gamma per (17)."""
    return 0.0 if (E >= tank.E_max and P > 0.0) else 1.0


def _springs(s: Sample, phi: float = 1.0) -> tuple[list[np.ndarray], list[float], list[np.ndarray]]:
    """F_K(x_i), V(x_i) and the full force F_i = F_K - D_i (xdot_i - v_i) + phi F_d,i at the
    true x_i (F_d,i the task's commanded force, if any)."""
    FK, V, F = [], [], []
    for t, x, xd, damper in zip(s.tasks, s.snap.x, s.xd, s.damper_forces):
        fk, v = tk.elastic(t, x, xd)
        FK.append(fk)
        V.append(v)
        F.append(fk - damper + (phi * t.force if t.force is not None else 0.0))
    return FK, V, F


def force_valve(s: Sample, tank: Tank, E: float, P_base: float) -> tuple[float, float]:
    """(phi, the power the tank pays for the commanded forces [W]): phi = valve(E), limited so
    that E + dt (P_base - phi p) >= E_min, p = sum_i xdot_i^T F_d,i (the force's work on the robot)."""
    rates = s.xdot  # the force's work on the robot
    if all(t.force is None for t in s.tasks):
        return 1.0, 0.0
    p = sum(float(r @ t.force) for r, t in zip(rates, s.tasks) if t.force is not None)
    phi = valve(E, tank)
    if p > 0.0 and E + s.dt * (P_base - phi * p) < tank.E_min:
        phi = min(max((E - tank.E_min + s.dt * P_base) / (s.dt * p), 0.0), phi)
    return phi, phi * p


def classical(s: Sample) -> LawResult:
    """tau = g + tau_mu + sum N_i J_i^T F_i (blended towards g + sum J_i^T F_i by sigma)."""
    _, V, F = _springs(s)
    if s.sigma == 0.0:
        return LawResult(s.snap.g + s.direct(F), 0.0, (), tuple(F), tuple(V), 1.0, 0.0, 0.0, 0.0, port=s.port(F),
                         damper_port=s.damper_port())
    projected = sum(s.hier.projected(i, J, f) for i, (J, f) in enumerate(zip(s.snap.J, F)))
    tau = s.base_torque() + s.sigma * projected + (1.0 - s.sigma) * s.direct(F)
    return LawResult(tau, 0.0, (), tuple(F), tuple(V), 1.0, 0.0, 0.0, 0.0, port=s.port(F), damper_port=s.damper_port())


def proposed(s: Sample, tank: Tank, E: float) -> LawResult:
    """(14)-(17) with the discrete-time guard on the valve."""
    h, dt = s.hier, s.dt
    P_D = sum(t.beta * d for t, d in zip(s.tasks, s.damper_powers))
    if s.pays_setpoints and s.v is not None:  # the tank pays the velocity's damping work -v_i^T D_i (xdot_i - v_i)
        P_D += sum(float(v.dot(f)) for v, f in zip(s.v, s.damper_forces))
    phi, P_force = force_valve(s, tank, E, P_D)
    P_D -= P_force  # the commanded forces are paid first
    _, V, F = _springs(s, phi)
    if s.sigma == 0.0:  # hierarchy fully ceded near a singularity: alpha = 0
        alpha, P, tau = 0.0, P_D, s.snap.g + s.direct(F)
    else:
        alpha0 = s.sigma * valve(E, tank)
        P_w = sum(float(w.dot(f)) for w, f in zip(h.w, F))
        alpha = alpha0
        if P_w < 0.0 and E + dt * (P_D + alpha0 * P_w) < tank.E_min:
            alpha = min(max((E - tank.E_min + dt * P_D) / (-dt * P_w), 0.0), alpha0)
        P = P_D + alpha * P_w
        tau = s.base_torque()
        for N, J, f in zip(h.N, s.snap.J, F):
            JtF = J.T.dot(f)
            tau = tau + JtF + alpha * (N.dot(JtF) - JtF)  # alpha N_i J_i^T F_i + (1 - alpha) J_i^T F_i
    gamma = _overflow(E, P, tank)
    E_next = E + dt * gamma * P
    if E >= tank.E_min:
        E_next = max(E_next, tank.E_min)
    kept = sum((1.0 - t.beta) * d for t, d in zip(s.tasks, s.damper_powers)) + (1.0 - gamma) * P
    return LawResult(tau, E_next, (), tuple(F), tuple(V), alpha, gamma, gamma * P, P, kept, s.port(F, phi), phi,
                     P_force, s.damper_port())


def previous(s: Sample, tank: Tank, E: float, xhat: tuple) -> LawResult:
    """The paper's ref. [11]: x_hat_i (i >= 2) with drift compensation, one global tank.

    `xhat` holds x_hat_i for tasks 2..r (vector or R_hat). The forces use the rates r_i at
    the start of the sample; x_hat's increment and the tank's power use the mid-sample rates
    r_m,i of dq_m = dq + dt/2 M^-1 (tau - g - C dq), tau the branch's own torque, and the
    damping power d_i = max(r_m,i^T D_i r_i, 0) (control-step.md, "Previous").
    """
    tasks, h, dt, xdot, sn, dq = s.tasks, s.hier, s.dt, s.xdot, s.snap, s.dq
    if s.sigma == 0.0:  # fully ceded: passive g + sum J_i^T F_i(x_i), state held
        _, V_true, F_true = _springs(s)
        V_hat = [tk.elastic(t, xh, xd)[1] for t, xh, xd in zip(tasks[1:], xhat, s.xd[1:])]
        return LawResult(sn.g + s.direct(F_true), E, tuple(xhat), tuple(F_true),
                         (V_true[0], *V_hat), 0.0, 1.0, 0.0, 0.0, port=s.port(F_true), damper_port=s.damper_port())
    vs = s.v if s.v is not None else tuple(np.zeros(t.dim) for t in tasks)
    t1 = tasks[0]
    fk1, V1 = tk.elastic(t1, sn.x[0], s.xd[0])
    F1 = fk1 - t1.D @ (xdot[0] - vs[0])
    base = sn.g + h.tau_mu + sn.J[0].T @ F1  # sigma < 1 does not blend this law
    bias = sn.C @ dq

    def branch(F):
        """The branch's torque, and kappa_i at its mid-sample velocity dq_m (i >= 2)."""
        tau = base
        for i in range(1, len(tasks)):
            tau = tau + h.projected(i, sn.J[i], F[i - 1])
        dq_m = dq + 0.5 * dt * np.linalg.solve(sn.M, tau - sn.g - bias)
        return tau, dq_m, [sn.J[i] @ (h.N[i].T @ dq_m) for i in range(1, len(tasks))]

    def damping(rates_m, rates):
        """d_i = (r_m,i - v_i)^T D_i (r_i - v_i): the held damper force's power along x_hat,
        relative to the set-point's motion (< 0: the damper does work on x_hat)."""
        return [float((rm - vi) @ t.D @ (r - vi)) for t, rm, r, vi in zip(tasks[1:], rates_m, rates, vs[1:])]

    def booked(t, d):
        """What the tank books of d_i: beta_i of its dissipating part, all of its negative part."""
        return t.beta * max(d, 0.0) + min(d, 0.0)

    FK, V, drift, rate_act, F_act = [], [], [], [], []
    for i in range(1, len(tasks)):
        t = tasks[i]
        fk, v = tk.elastic(t, xhat[i - 1], s.xd[i])
        d = t.K_P * tk.drift(t, sn.x[i], xhat[i - 1])
        FK.append(fk)
        V.append(v)
        drift.append(d)
        rate_act.append(xdot[i] + d)
        F_act.append(fk - t.D @ (rate_act[-1] - vs[i]))
    tau, dq_m, kappa_m = branch(F_act)
    rates = [sn.J[i] @ dq_m + 0.5 * dt * (sn.dJ[i] @ dq) + drift[i - 1] for i in range(1, len(tasks))]
    damp = damping(rates, rate_act)
    P_act = sum(float((r - k) @ f) + booked(t, d) for t, r, k, f, d in zip(tasks[1:], rates, kappa_m, F_act, damp))
    active = E >= tank.E_min and E + dt * P_act >= tank.E_min
    damper_rates = rate_act  # the rates the lower tasks' dampers act on (inactive: kappa_i)
    if active:
        F, P = F_act, P_act
    else:
        kappa = [h.kappa[i] for i in range(1, len(tasks))]
        damper_rates = kappa
        F = [fk - t.D @ (k - vi) for fk, t, k, vi in zip(FK, tasks[1:], kappa, vs[1:])]
        tau, dq_m, rates = branch(F)
        damp = damping(rates, kappa)
        P = sum(booked(t, d) for t, d in zip(tasks[1:], damp))
    gamma = _overflow(E, P, tank)
    xhat_next = tuple(tk.integrate(t, xh, r, dt) for t, xh, r in zip(tasks[1:], xhat, rates))
    E_next = E + dt * gamma * P
    # active: rounding only; inactive: the negative part as far as the tank holds above E_min,
    # never from the settled samples' reserve below it
    E_next = max(E_next, min(E, tank.E_min))
    kept = float((xdot[0] - vs[0]) @ t1.D @ (xdot[0] - vs[0])) + (1.0 - gamma) * P
    kept += sum((1.0 - t.beta) * max(d, 0.0) for t, d in zip(tasks[1:], damp))
    return LawResult(tau, E_next, xhat_next, (F1, *F), (V1, *V), 1.0 if active else 0.0,
                     gamma, gamma * P, P, kept, s.port((F1, *F)), damper_port=s.damper_port([xdot[0], *damper_rates]))
