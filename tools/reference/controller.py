"""NumericController: the numeric reference of one control step, on the C API's vectors.

Layouts (xd, state, diag) are those of tankctl.spec.model; the law is selected by
spec.method. Shares no code with the symbolic path: only the robot model (Pinocchio,
double) and the parsed spec. Units: q [rad], dq [rad/s], dt [s], tau [Nm], energies [J].
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from tankctl.robots import Robot
from tankctl.spec.load import robot_for
from tankctl.spec.model import (LIMITS_DIAG, Spec, Task, default_params, diag_layout, has_forces, layout_size, params_layout,
                               pays_setpoints, pays_stiffness, settles, state_layout, xd_dot_layout, xd_layout)

from . import damping, laws, limits, payload, settle, singular
from . import params as pm
from . import tasks as tk
from .hierarchy import Hierarchy, hierarchy
from .kinematics import Kinematics, Snapshot


@dataclass(frozen=True)
class StepDetails:
    """One step with every intermediate quantity, for tests and debugging."""

    tau: np.ndarray  # the commanded torque (after the limits)
    next_state: np.ndarray
    diag: np.ndarray
    sample: laws.Sample
    law: laws.LawResult
    tau_law: np.ndarray | None = None  # law + barrier, before the torque and rate limits

    @property
    def snap(self) -> Snapshot:
        return self.sample.snap

    @property
    def hier(self) -> Hierarchy:
        return self.sample.hier


def _vector(name: str, value, size: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (size,):
        raise ValueError(f"{name}: expected {size} values, got shape {np.shape(value)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
    return arr


class NumericController:
    """The numeric reference implementation of spec.method (classical, previous, proposed)."""

    def __init__(self, spec: Spec, robot: Robot | None = None):
        self.spec = spec
        self.robot = robot if robot is not None else robot_for(spec.robot)
        self.tasks = spec.tasks
        self.method = spec.method
        self.kin = Kinematics(self.robot, spec.tasks)
        self.xd_slots = xd_layout(spec)
        self.state_slots = state_layout(spec)
        self.diag_slots = diag_layout(spec)
        self.nq = self.robot.nv
        self.nxd = layout_size(self.xd_slots)
        self.xd_dot_slots = xd_dot_layout(spec)
        self.nxd_dot = layout_size(self.xd_dot_slots)
        self.budget = pays_setpoints(spec)
        self.forces = has_forces(spec)
        self.nstate = layout_size(self.state_slots)
        self.ndiag = layout_size(self.diag_slots)
        self.limits = spec.limits
        bar_V = (lambda q: limits.barrier_potential(self.limits, q)) if self.limits and self.limits.barrier else None
        self.settler = settle.Settler(spec, self.robot.model, bar_V) if settles(spec) else None
        self.payloads = payload.PayloadModels(
            self.robot.model, self.robot.frame_id(spec.payload.frame) if spec.payload is not None else None)
        self._slot = {sl.name: sl for sl in self.state_slots}
        self.nparams = layout_size(params_layout(spec))
        self.default_params = default_params(spec)
        self._last_tuning = None  # (parameter vector's bytes, its Tuning)
        self._dslot = {sl.name: sl.offset for sl in self.diag_slots}
        used = [sl for sl in self.state_slots if sl.name.startswith(("K_used_", "saturation_used_"))]
        self._used_span = slice(min(sl.offset for sl in used), max(sl.offset + sl.size for sl in used)) if used else None
        setpoints = [self._slot[f"setpoint_{t.name}"] for t in self.tasks]
        self._setpoint_span = slice(setpoints[0].offset, setpoints[-1].offset + setpoints[-1].size)
        assert self._setpoint_span.stop - self._setpoint_span.start == self.nxd
        self._last_used = None  # (tasks object, K_used state bytes, the tasks with that stiffness)
        self._last_entries = None  # (tasks object, their K_used state entries)
        self._last_stiffness = None  # (tasks object, their mean stiffness for diag)

    # ------------------------------------------------------------ vectors <-> values

    @staticmethod
    def _split(vec: np.ndarray, slots, tasks) -> tuple:
        return tuple(tk.from_flat(t, vec[s.offset:s.offset + s.size]) for t, s in zip(tasks, slots))

    def unpack_xd(self, xd) -> tuple:
        """Per task desired value from an xd vector (orientation: R_d as 3x3)."""
        return self._split(_vector("xd", xd, self.nxd), self.xd_slots, self.tasks)

    def unpack_xhat(self, state) -> tuple:
        """x_hat_i (tasks 2..r; orientation: R_hat as 3x3) from a previous-method state."""
        if self.method != "previous":
            raise ValueError(f"method {self.method!r} has no x_hat states")
        return self._split(_vector("state", state, self.nstate), self.state_slots[1:], self.tasks[1:])

    def desired_at_q(self, q) -> np.ndarray:
        """xd equal to the current task values x_i(q) (orientation: R_d = R(q), row-major)."""
        x = self.kin.values(_vector("q", q, self.nq))
        return np.concatenate([tk.to_flat(t, v) for t, v in zip(self.tasks, x)])

    def init(self, q0) -> np.ndarray:
        """Initial state: E = E0 (0 for classical); previous: x_hat_i = x_i(q0)."""
        q0 = _vector("q0", q0, self.nq)
        self._use_payload(self._tuning(self.default_params).payload)  # init has no params: the spec's payload
        E0 = 0.0 if self.method == "classical" else self.spec.tank.E0
        parts = [np.array([E0])]
        if self.method == "previous":
            x = self.kin.values(q0)
            parts += [tk.to_flat(t, v) for t, v in zip(self.tasks[1:], x[1:])]
        if pays_stiffness(self.spec):  # the spec's springs (and payload) are in use at start
            parts += [a for t in self.tasks for a in pm.to_state(t)]
            if self.spec.payload is not None:
                parts.append(self._tuning(self.default_params).payload)
        parts += [tk.to_flat(t, v) for t, v in zip(self.tasks, self.kin.values(q0))]  # shaped set-points
        if self.settler is not None:  # nothing to settle before the first call
            parts.append(np.zeros(3 + self.nq + self.nxd))
        if self.limits is not None and self.limits.torque_rate is not None:  # at rest at q0, holding gravity
            parts.append(limits.initial_command(self.limits, self.kin.evaluate(q0, np.zeros(self.nq)).g))
        state = np.concatenate(parts)
        assert state.shape == (self.nstate,)
        return state

    # ------------------------------------------------------------ the step

    def parts(self, q, dq, basis: Sequence[tuple[np.ndarray, np.ndarray]] | None = None
              ) -> tuple[Snapshot, Hierarchy]:
        """Robot snapshot and hierarchy at (q, dq); `basis` as in hierarchy.hierarchy."""
        q = _vector("q", q, self.nq)
        dq = _vector("dq", dq, self.nq)
        snap = self.kin.evaluate(q, dq)
        return snap, hierarchy(snap.M, snap.C, snap.J, snap.dJ, dq, basis, snap.Minv)

    def check_params(self, params) -> tuple[int, str]:
        """(0, "ok") or (1 + index of the first bad entry, its name and rule)."""
        p = np.asarray(params, dtype=float).reshape(-1)
        if p.shape != (self.nparams,):
            raise ValueError(f"params: expected {self.nparams} values, got shape {np.shape(params)}")
        return pm.check(self.spec, p)

    def _tuning(self, p: np.ndarray) -> pm.Tuning:
        """The checked parameter vector as the reference's inputs; the last vector's kept, since
        a loop at fixed gains passes the same one every step."""
        key = p.tobytes()
        if self._last_tuning is None or self._last_tuning[0] != key:
            code, msg = pm.check(self.spec, p)
            if code:
                raise ValueError(f"params: {msg}")
            self._last_tuning = (key, pm.read(self.spec, p.copy()))  # a copy: the caller may reuse p
        return self._last_tuning[1]

    def _use_payload(self, value: np.ndarray | None) -> None:
        """M, C, g, U of the model carrying this payload (no payload: the robot's own)."""
        model = self.payloads.model_for(value)
        self.kin.use_model(model)
        if self.settler is not None:
            self.settler.use_model(model)

    def _used(self, tasks: tuple[Task, ...], state: np.ndarray) -> tuple[Task, ...]:
        """The tasks with the stiffness in use from the state; the last answer kept, since
        the stiffness in use changes only when a schedule moves it."""
        key = state[self._used_span].tobytes()
        if self._last_used is None or self._last_used[0] is not tasks or self._last_used[1] != key:
            own = state.copy()  # the cached tasks must not view the caller's buffer, which it may reuse
            self._last_used = (tasks, key, pm.used_from_state(self.spec, tasks, lambda n: self._part(own, n)))
        return self._last_used[2]

    def _used_entries(self, tasks: tuple[Task, ...]) -> np.ndarray:
        """The state's K_used_* / saturation_used_* entries for `tasks`; the last tasks
        object's kept, since it is the same object while no stiffness changes."""
        if self._last_entries is None or self._last_entries[0] is not tasks:
            span = np.empty(self._used_span.stop)
            for t in tasks:
                vals = pm.to_state(t)
                self._part(span, f"K_used_{t.name}")[:] = vals[0]
                if t.saturation is not None:
                    self._part(span, f"saturation_used_{t.name}")[:] = vals[1]
            self._last_entries = (tasks, span[self._used_span].copy())
        return self._last_entries[1]

    def details(self, q, dq, xd, dt, state, method: str | None = None, params=None, xd_dot=None) -> StepDetails:
        """One step with all intermediates; `method` overrides spec.method (same layouts;
        another method than the spec's applies stiffness changes directly); params: the
        runtime parameter vector (None: the spec's values); xd_dot: the set-points'
        velocities (xd_dot layout; None: at rest)."""
        method = method or self.method
        v = None
        if xd_dot is not None:
            flat = _vector("xd_dot", xd_dot, self.nxd_dot)
            v = tuple(flat[sl.offset:sl.offset + sl.size] for sl in self.xd_dot_slots)
        dq = _vector("dq", dq, self.nq)
        xd = _vector("xd", xd, self.nxd)
        state = _vector("state", state, self.nstate)
        p = self.default_params if params is None else _vector("params", params, self.nparams)
        tune = self._tuning(p)
        dt = float(dt)
        if not dt > 0.0:
            raise ValueError(f"dt: expected a sample time > 0 [s], got {dt}")
        q = _vector("q", q, self.nq)
        paying = pays_stiffness(self.spec) and method == self.method
        used = self._used(tune.tasks, state) if paying else tune.tasks
        E = float(state[0])
        next_state = state.copy()
        settling = self.settler is not None and method == self.method
        if settling:  # settle the previous sample first: the law starts from the settled E
            if self.spec.payload is not None:  # gravity over that sample acted on the previous call's payload
                self.settler.use_model(self.payloads.model_for(self._part(state, "payload_used")))
            paid = self.settler.settle(used, E, state[self._at("settle_ready")], state[self._at("settle_base")],
                                       self._part(state, "tau_prev"), self.unpack_xd(self._part(state, "xd_prev")),
                                       q, self.kin.values(q), tune.tank.E_min, tune.tank.E_max,
                                       float(state[self._at("settle_dissipation")]))
            E = paid.E
        load_blend = 1.0
        if self.spec.payload is not None and paying:  # the payload in use moves as far as the tank pays
            change = payload.change(self.payloads, q, dq, self._part(state, "payload_used"), tune.payload, E,
                                    tune.tank)
            load, load_blend, E = change.used, change.blend, change.E
            self._part(next_state, "payload_used")[:] = load
        else:
            load = tune.payload
        self._use_payload(load)  # M, C, g (and the settlements' record) of the payload in use
        snap = self.kin.evaluate(q, dq)
        rho = singular.conditioning(snap.M, snap.J, snap.Minv)
        sigma = singular.valve(rho, tune.singular_threshold)
        hier = hierarchy(snap.M, snap.C, snap.J, snap.dJ, dq, Minv=snap.Minv) if sigma > 0 else None
        if hier is not None:  # tau_mu as every law applies it, limited for the sampled loop
            hier = dataclasses.replace(hier, tau_mu=singular.coupling_scale(hier.tau_mu, snap.M, dq, dt) * hier.tau_mu)
        # Set-point shaping: the law uses the shaped set-point.
        if any(t.rate_limit > 0 or t.time_constant > 0 for t in tune.tasks):
            xs_prev = self._split(state, [self._slot[f"setpoint_{t.name}"] for t in self.tasks], self.tasks)
            xs = tuple(pm.shape(t, a, b, dt) for t, a, b in zip(tune.tasks, xs_prev, self.unpack_xd(xd)))
        else:  # no task shapes its set-point: the law uses xd as given
            xs = self.unpack_xd(xd)
        xs_flat = np.concatenate([tk.to_flat(t, v) for t, v in zip(self.tasks, xs)])
        advance, reserve = 1.0, 0.0
        budget = self.budget and method == self.method
        if budget:  # the set-points move as far as the tank pays
            scales0 = damping.damping_scales(used, snap.J, snap.M, dt, tune.damping_limit, snap.Minv)
            anchors = self._split(state, [self._slot[f"setpoint_{t.name}"] for t in self.tasks], self.tasks)
            adv = pm.paid_advance(damping.with_damping(used, scales0), snap.x, anchors, xs,
                                  [J.dot(dq) for J in snap.J], v or tuple(np.zeros(t.dim) for t in self.tasks),
                                  dt, E, tune.tank)
            xs, advance, E = adv.setpoints, adv.fraction, adv.E
            xs_flat = np.concatenate([tk.to_flat(t, x) for t, x in zip(self.tasks, xs)])
            if v is not None:
                v = tuple(advance * vi for vi in v)
                # the law draws the velocity's damping work later: a stiffness change leaves it in the tank
                limited = damping.with_damping(used, scales0)
                reserve = max(-dt * sum(float(vi @ t.D @ (J.dot(dq) - vi)) for t, vi, J in zip(limited, v, snap.J)),
                              0.0)
        blend, in_use = 1.0, tune.tasks
        if paying:  # the springs move toward the requested ones as far as the tank pays
            points = list(snap.x)
            if self.method == "previous":
                points = points[:1] + list(self.unpack_xhat(state))
            tank = tune.tank if reserve == 0.0 else dataclasses.replace(tune.tank, E_min=tune.tank.E_min + reserve)
            change = pm.stiffness_change(used, tune.tasks, points, xs, E, tank)
            in_use, blend, E = change.tasks, change.blend, change.E
        unsettled = 0.0
        if settling:  # the settled sample's shortfall beyond the dissipation it meant: the springs pay it now
            short = 0.0
            if state[self._at("settle_ready")] == 1.0:
                short = max(paid.unsettled - float(state[self._at("settle_dissipation")]), 0.0)
            points = list(snap.x)
            if self.method == "previous":
                points = points[:1] + list(self.unpack_xhat(state))
            V_now = [tk.elastic(t, y, d)[1] for t, y, d in zip(in_use, points, xs)]
            in_use, rest = limits.soften(in_use, V_now, short, tune.tasks)
            unsettled = paid.unsettled - (short - rest)  # S_k+1 - S_k - W_ext,k = -Delta_k + unsettled
        scales = damping.damping_scales(in_use, snap.J, snap.M, dt, tune.damping_limit, snap.Minv)
        if hier is not None and method != "classical":  # in the reserve (E < E_min) tau_mu is ceded too
            hier = dataclasses.replace(hier, tau_mu=laws.reserve_fade(E, tune.tank) * hier.tau_mu)
        sample = laws.Sample(damping.with_damping(in_use, scales), snap, hier, xs, dq, dt, sigma, v, budget)
        if method == "classical":
            law = laws.classical(sample)
            E_diag = 0.0
        elif method == "proposed":
            law = laws.proposed(sample, tune.tank, E)
            next_state[0], E_diag = law.E_next, E
        elif method == "previous":
            if self.method != "previous":
                raise ValueError("the previous law needs a spec with method 'previous' (its state layout)")
            law = laws.previous(sample, tune.tank, E, self.unpack_xhat(state))
            next_state[0], E_diag = law.E_next, E
            for slot, t, xh in zip(self.state_slots[1:], self.tasks[1:], law.xhat_next):
                next_state[slot.offset:slot.offset + slot.size] = tk.to_flat(t, xh)
        else:
            raise ValueError(f"method: {method!r} is not one of classical, previous, proposed")
        next_state[self._setpoint_span] = xs_flat  # the set-point slots follow one another in task order
        diag = self._diag(sample, law, E_diag, rho, scales, in_use, blend, xs_flat,
                          (advance, self.unpack_xd(xd), xs) if budget else None, load_blend)
        tau, tau_law, kept, short = law.tau, None, dt * law.dissipation, 0.0
        if self.limits is not None:  # barrier on top of the law, then the command limits
            tau, tau_law, extra, short, tail = self._limit(q, dq, dt, snap.M, snap.Minv, law.tau, state, next_state,
                                                           method != "classical", tune.tank, kept,
                                                           limits.releasable(in_use, law.V, tune.tasks),
                                                           tune.damping_limit)
            kept += extra
            diag[0] += tail[0]  # S gains V_barrier
            diag[-len(tail):] = tail
        unaccounted, kept_springs = short, in_use
        if paying and self.limits is not None:  # the springs pay what the dissipation and the tank could not
            kept_springs, unaccounted = limits.soften(in_use, law.V, short, tune.tasks)
        if self.limits is not None:
            diag[-1] = unaccounted
        if paying:
            next_state[self._used_span] = self._used_entries(kept_springs)
        if settling:
            self._record(next_state, sample, law, tau, kept, unaccounted, E, q, xs_flat, state, in_use,
                         kept_springs)
            at = self._dslot["settled"]
            diag[at:at + 3] = paid.settled, unsettled, kept
        return StepDetails(tau, next_state, diag, sample, law, tau_law)

    def _limit(self, q, dq, dt, M, Minv, tau, state, next_state, tank: bool, tuned_tank, dissipation: float,
               springs_V: float, tuned_damping_limit: float | None):
        """Barrier, torque and rate limits; the clipping's work paid by the sample's
        dissipation [J] and the tank (next_state[0]); a clipping that even the springs'
        potentials (springs_V [J]) could not pay is replaced by the nearest torque that fits,
        braking no harder than a stable sampled damper (limits.damper_reach).
        Returns tau, tau_law, the change of the sample's dissipation [J], the shortfall [J]
        and the limits' diag entries."""
        lim, V_b, P_b, active = self.limits, 0.0, 0.0, 0
        tau_law = tau
        if lim.barrier is not None:
            b = limits.barrier(lim, q, dq, M, dt, self.spec.damping_limit, Minv)
            tau_law, V_b, P_b, active = tau + b.tau, b.V, b.dissipation, b.active
        last = self._part(state, "tau_command") if lim.torque_rate is not None else None
        cmd = limits.command(lim, tau_law, last, dt)
        yielded = 0
        if tank:
            above = float(next_state[0]) - tuned_tank.E_min  # < 0: in the settlements' reserve (settled only)
            budget = (above if self.settler is not None else max(above, 0.0)) + springs_V  # not the dissipation
            if dt * float(dq @ (cmd.tau - tau_law)) > budget:
                reach = limits.damper_reach(lim, np.diag(Minv) if Minv is not None else np.diag(np.linalg.inv(M)),
                                            dq, dt, tuned_damping_limit, self.spec.sample_time_s)
                lo, hi = limits.narrowed(*limits.command_box(lim, last, dt, self.nq), tau_law, reach)
                fitted = limits.fit(tau_law, lo, hi, dq, dt, budget)
                if last is not None and lim.rate_policy == "yield":
                    # only what not even the sample's dissipation pays (account() uses it first)
                    paid_by_damping = max(dissipation + dt * P_b, 0.0)
                    # where it yields, the braking past the box refills a reserve too
                    fitted, yielded = limits.yield_rate(lim, fitted, tau_law, dq, dt,
                                                        max(budget, 0.0) + paid_by_damping, reach,
                                                        budget + paid_by_damping)
                cmd = limits.Command(fitted, cmd.saturated, cmd.rate_limited)
        acc = limits.account(tuned_tank if tank else None, float(next_state[0]), dq, cmd.tau, tau_law, dt,
                             dissipation + dt * P_b)
        if tank:
            next_state[0] = acc.E
        if last is not None:
            self._part(next_state, "tau_command")[:] = cmd.tau
        tail = (V_b, active, cmd.saturated, cmd.rate_limited, yielded, acc.energy, acc.short)
        return cmd.tau, tau_law, dt * P_b + acc.discarded - acc.used, acc.short, tail

    def _at(self, name: str) -> int:
        return self._slot[name].offset

    def _part(self, vec: np.ndarray, name: str) -> np.ndarray:
        sl = self._slot[name]
        return vec[sl.offset:sl.offset + sl.size]

    def _record(self, next_state, s: laws.Sample, law: laws.LawResult, tau, kept: float, unaccounted: float,
                E: float, q, xd, state, in_use, kept_springs) -> None:
        """What the next call needs to settle this sample (state slots settle_*, tau_prev, xd_prev)."""
        ceded_previous = self.method == "previous" and s.sigma == 0.0  # state held: not settled
        hats = 0.0
        if self.method == "previous" and not ceded_previous:
            hats = settle.hat_change(in_use, self.unpack_xhat(state), law.xhat_next, s.xd, kept_springs)
        base = self.settler.base(in_use, tau, q, s.snap.x, s.xd, next_state[0] - E, kept, hats, unaccounted)
        if self.method == "proposed" and s.v is not None and not s.pays_setpoints:
            # the dampers' share of the command's work over the sample, -dt v^T D (x_dot - v): the
            # user's input through the set-points' velocity, booked rather than settled
            base -= s.dt * sum(float(v.dot(f)) for v, f in zip(s.v, s.damper_forces))
        next_state[self._at("settle_ready")] = 0.0 if ceded_previous else 1.0
        next_state[self._at("settle_base")] = base
        next_state[self._at("settle_dissipation")] = kept
        self._part(next_state, "tau_prev")[:] = tau  # the commanded torque: its work is what is settled
        self._part(next_state, "xd_prev")[:] = xd

    def step(self, q, dq, xd, dt, state, params=None, xd_dot=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """tau [Nm], next state, diag for one control step of spec.method (params: None =
        the spec's values; xd_dot: None = set-points at rest)."""
        d = self.details(q, dq, xd, dt, state, params=params, xd_dot=xd_dot)
        return d.tau, d.next_state, d.diag

    def _diag(self, s: laws.Sample, law: laws.LawResult, E: float, rho: float, scales, in_use, blend,
              xs_flat, budget=None, load_blend: float = 1.0) -> np.ndarray:
        kinetic = 0.5 * float(s.dq.dot(s.snap.M.dot(s.dq)))
        potential = float(sum(law.V))
        head = [kinetic + potential + E, kinetic, potential, E, law.alpha, law.gamma, law.tank_power,
                rho, s.sigma]
        errs = [tk.error(t, x, xd) for t, x, xd in zip(self.tasks, s.snap.x, s.xd)]
        tail = [np.zeros(3)] if self.settler is not None else []  # settled, unsettled, dissipation
        if self._last_stiffness is None or self._last_stiffness[0] is not in_use:
            self._last_stiffness = (in_use, np.array([pm.mean_stiffness(t) for t in in_use]))
        stiff = self._last_stiffness[1]
        if self.limits is not None:
            tail.append(np.zeros(len(LIMITS_DIAG)))  # the limits' entries, filled by details()
        moving = [np.array([law.port, law.damper_port])]
        if budget is not None:  # the paid fraction, and per task |xd - x_s| (orientation: the angle)
            advance, xd, xs = budget
            moving.append(np.array([advance] + [float(np.linalg.norm(pm.difference(t, b, a)))
                                                for t, a, b in zip(self.tasks, xd, xs)]))
        if self.forces:  # the commanded forces' valve and what the tank paid for them
            moving.append(np.array([law.force_valve, law.force_power]))
        if self.spec.payload is not None and pays_stiffness(self.spec):  # how far the payload in use moved
            moving.append(np.array([load_blend]))
        diag = np.concatenate([np.array(head), np.array(law.V), np.array(scales), *errs, stiff,
                               np.array([blend]), xs_flat, *moving, *tail])
        assert diag.shape == (self.ndiag,)
        return diag
