"""Runtime parameters on SX: the parameter vector, stiffness changes paid through the tank,
and set-point shaping (tools/docs/control-step.md, "Runtime parameters").

The parameter vector is an input of the step, so the generated C reads gains at run time;
its layout is `params_layout` of tankctl.spec.model.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..spec.model import Spec, Task, params_layout, state_layout
from .linalg import so3_exp, vex
from .tasks import Spring, elastic, potential_slope

class Params:
    """Named views into the SX parameter vector."""

    def __init__(self, spec: Spec, p: ca.SX):
        self.spec, self.p = spec, p
        self.slot = {s.name: s for s in params_layout(spec)}

    def __getitem__(self, name: str) -> ca.SX:
        s = self.slot[name]
        return self.p[s.offset : s.offset + s.size]

    def get(self, name: str, default=None):
        return self[name] if name in self.slot else default

    def spring(self, t: Task) -> Spring:
        return Spring(self[f"K_{t.name}"], self.get(f"saturation_{t.name}"))

    def damping(self, t: Task) -> ca.SX:
        return ca.reshape(self[f"D_{t.name}"], t.dim, t.dim).T  # row-major


def state_part(spec: Spec, state: ca.SX, name: str) -> ca.SX:
    s = {sl.name: sl for sl in state_layout(spec)}[name]
    return state[s.offset : s.offset + s.size]


def used_springs(spec: Spec, state: ca.SX) -> list[Spring]:
    """The springs in use at the previous call (state K_used_*, saturation_used_*)."""
    return [Spring(state_part(spec, state, f"K_used_{t.name}"),
                   state_part(spec, state, f"saturation_used_{t.name}") if t.saturation is not None else None)
            for t in spec.tasks]


def _blend(a: Spring, b: Spring, lam: ca.SX) -> Spring:
    return Spring(a.K + lam * (b.K - a.K), None if a.bound is None else a.bound + lam * (b.bound - a.bound))


RELEASE_TOL = 1e-12  # relative: |cost_i(1)| below this share of the potentials is rounding


@dataclass
class StiffnessChange:
    springs: list[Spring]  # in use this step
    blend: ca.SX  # fraction of the requested change made
    E: ca.SX  # tank energy after paying (or storing) the change [J]


def stiffness_change(tasks, points, yd, used: list[Spring], requested: list[Spring],
                     E: ca.SX, E_min: ca.SX, E_max: ca.SX) -> StiffnessChange:
    """Move each task's spring from `used` toward `requested` as far as the tank pays.

    Per task, cost_i(l) = V_i(y_i; blend l) - V_i(y_i; used) at the spring point y_i is
    concave in l (linear for unsaturated springs), so its tangent at 0 bounds it from above.
    Releases first: a task with cost_i(1) <= 0 changes fully and its release joins the
    budget. Raises then in priority order from what is left: l_i = 1 if cost_i(1) <= avail,
    else avail / cost_i'(0) (affordable by concavity); the tank pays sum_i cost_i(l_i),
    evaluated, and stores a net release up to E_max. blend = min_i l_i.
    """
    def V(t, y, d, s):
        return elastic(t, y, d, s)[1]

    V0 = [V(t, y, d, u) for t, y, d, u in zip(tasks, points, yd, used)]
    Vr = [V(t, y, d, r) for t, y, d, r in zip(tasks, points, yd, requested)]
    full = [vr - v0 for vr, v0 in zip(Vr, V0)]  # cost_i(1)
    # a cost at rounding level is a release: a spring one ulp from the requested one lands on it
    releases = [c <= RELEASE_TOL * (ca.fabs(vr) + ca.fabs(v0)) for c, vr, v0 in zip(full, Vr, V0)]
    avail = ca.fmax(E - E_min, 0.0) - sum((ca.if_else(rel, c, 0.0) for rel, c in zip(releases, full)), ca.SX(0.0))
    lams, springs, paid = [], [], ca.SX(0.0)
    for t, y, d, u, r, c1, rel, v0 in zip(tasks, points, yd, used, requested, full, releases, V0):
        slope = potential_slope(t, y, d, u, r.K - u.K, None if u.bound is None else r.bound - u.bound)
        part = ca.logic_and(c1 > avail, slope > avail)  # else cost(1) <= cost'(0) <= avail: rounding only
        lam = ca.if_else(ca.logic_or(rel, c1 <= avail), 1.0,
                         ca.if_else(part, ca.fmax(avail, 0.0) / ca.if_else(part, slope, 1.0), 1.0))
        s = _blend(u, r, lam)
        cost = V(t, y, d, s) - v0
        # a partial raise spends the budget: lower raises wait (what it leaves is rounding-level)
        avail = ca.if_else(rel, avail, ca.if_else(lam < 1.0, 0.0, avail - cost))
        lams.append(lam)
        springs.append(s)
        paid += cost
    E_new = E - paid
    E_new = ca.if_else(paid < 0, ca.fmin(E_new, ca.fmax(E, E_max)), E_new)  # store up to E_max
    E_new = ca.if_else(E >= E_min, ca.fmax(E_new, E_min), E_new)  # rounding only
    blend = lams[0]
    for lam in lams[1:]:
        blend = ca.fmin(blend, lam)
    return StiffnessChange(springs, blend, E_new)


def shaped_setpoint(t: Task, xs: ca.SX, xd: ca.SX, dt: ca.SX, rate: ca.SX, tc: ca.SX) -> ca.SX:
    """The shaped set-point after this sample (flat xd layout of task t).

    First-order filter (backward Euler, stable for any dt): a step of a = dt / (tc + dt) of
    the way to xd (a = 1 when tc = 0); then the step is clipped to rate * dt (Euclidean
    norm in task coordinates; orientation: the angle along the geodesic). Off (both 0): xd.
    """
    a = ca.if_else(tc > 0, dt / (tc + dt), 1.0)
    if t.type == "orientation":
        Rs, Rd = ca.reshape(xs, 3, 3).T, ca.reshape(xd, 3, 3).T
        Re = Rd @ Rs.T
        u = vex(0.5 * (Re - Re.T))
        c = 0.5 * (Re[0, 0] + Re[1, 1] + Re[2, 2] - 1.0)
        s = ca.sqrt(ca.dot(u, u))
        theta = ca.atan2(s, c)
        diff = ca.if_else(s > 0, theta / ca.if_else(s > 0, s, 1.0), 1.0) * u  # log(R_d R_s^T)
    else:
        diff = xd - xs
    step = a * diff
    size = ca.sqrt(ca.dot(step, step))
    limit = rate * dt
    step = ca.if_else(ca.logic_and(rate > 0, size > limit), limit / ca.if_else(size > 0, size, 1.0), 1.0) * step
    if t.type == "orientation":
        nxt = ca.reshape((so3_exp(step) @ Rs).T, 9, 1)
    else:
        nxt = xs + step
    return ca.if_else(ca.logic_and(rate <= 0, tc <= 0), xd, nxt)


def mean_stiffness(t: Task, s: Spring) -> ca.SX:
    """Mean diagonal of K [N/m, Nm/rad] (diag stiffness_*)."""
    if t.type == "orientation" or s.bound is not None or t.dim == 1:
        return ca.sum1(s.K) / s.K.shape[0]
    K = ca.reshape(s.K, t.dim, t.dim)
    return ca.trace(K) / t.dim
