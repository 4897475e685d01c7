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
from .tasks import Spring, desired_slice, elastic, potential_slope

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
    diff = setpoint_difference(t, xs, xd)
    if t.type == "orientation":
        Rs = ca.reshape(xs, 3, 3).T
    step = a * diff
    size = ca.sqrt(ca.dot(step, step))
    limit = rate * dt
    step = ca.if_else(ca.logic_and(rate > 0, size > limit), limit / ca.if_else(size > 0, size, 1.0), 1.0) * step
    if t.type == "orientation":
        nxt = ca.reshape((so3_exp(step) @ Rs).T, 9, 1)
    else:
        nxt = xs + step
    return ca.if_else(ca.logic_and(rate <= 0, tc <= 0), xd, nxt)


def setpoint_difference(t: Task, xs: ca.SX, xd: ca.SX) -> ca.SX:
    """xd - xs in task coordinates (flat xd layout; orientation: log(R_d R_s^T), a world-frame
    rotation vector)."""
    if t.type != "orientation":
        return xd - xs
    Rs, Rd = ca.reshape(xs, 3, 3).T, ca.reshape(xd, 3, 3).T
    Re = Rd @ Rs.T
    u = vex(0.5 * (Re - Re.T))
    c = 0.5 * (Re[0, 0] + Re[1, 1] + Re[2, 2] - 1.0)
    s = ca.sqrt(ca.dot(u, u))
    theta = ca.atan2(s, c)
    return ca.if_else(s > 0, theta / ca.if_else(s > 0, s, 1.0), 1.0) * u


def setpoint_move(t: Task, xs: ca.SX, target: ca.SX, diff: ca.SX, lam: ca.SX) -> ca.SX:
    """The set-point lam of the way along diff = setpoint_difference(xs, target) from xs (flat
    layout; orientation: along the geodesic); the target itself at lam = 1, exactly (so that
    the set-point in use equals xd and the next call may take the fast path)."""
    if t.type != "orientation":
        moved = xs + lam * diff
    else:
        moved = ca.reshape((so3_exp(lam * diff) @ ca.reshape(xs, 3, 3).T).T, 9, 1)
    return ca.if_else(lam >= 1.0, target, moved)


ADVANCE_BISECTIONS = 20  # the paid fraction to 1e-6 of the move


@dataclass
class Advance:
    setpoints: list[ca.SX]  # flat set-points in use this step
    fraction: ca.SX  # of the requested move made (diag setpoint_advance)
    E: ca.SX  # tank energy after paying the potentials' change [J]


def paid_advance(tasks, points, anchors, targets, springs: list[Spring], Ds, xdot, xd_dot, dt: ca.SX,
                 E: ca.SX, E_min: ca.SX) -> Advance:
    """Energy-budget mode: move every set-point from its anchor toward its target, and its
    velocity from 0 toward xd_dot, by the one fraction l the tank pays (control-step.md,
    "Moving set-points").

    cost(l) = sum_i V_i(y_i; anchor_i moved by l) - V_i(y_i; anchor_i)
              - dt l sum_i xd_dot_i^T D_i (xdot_i - l xd_dot_i)
    is the potentials' jump plus the set-point velocity's damping work over the sample. It is
    0 at l = 0 and convex along the move for the position and joint springs; so is
    max(cost(l), jump(l)), which is what must fit (the jump is paid at the call), so the affordable
    fractions are an interval [0, l*]: l = 1 if cost(1) <= E - E_min, else l* by bisection
    (every candidate kept is affordable, so also an orientation spring's non-convex stretch
    only costs range, never the budget). The potentials' jump is paid here, the damping work
    by the law's tank power.
    """
    diffs = [setpoint_difference(t, a, c) for t, a, c in zip(tasks, anchors, targets)]

    def V(t, y, flat, s):
        return elastic(t, y, desired_slice(t, flat, 0), s)[1]

    V0 = [V(t, y, a, s) for t, y, a, s in zip(tasks, points, anchors, springs)]

    def jump(lam):
        return sum((V(t, y, setpoint_move(t, a, c, d, lam), s) - v0
                    for t, y, a, c, d, s, v0 in zip(tasks, points, anchors, targets, diffs, springs, V0)), ca.SX(0.0))

    def cost(lam):
        # the jump is paid now and the damping work over the sample: each must fit on its own
        # (a damper that credits the tank over the sample cannot pay a jump at the call)
        work = sum((ca.dot(v, D @ (r - lam * v)) for v, D, r in zip(xd_dot, Ds, xdot)), ca.SX(0.0))
        j = jump(lam)
        return ca.fmax(j, j - dt * lam * work)

    budget = ca.fmax(E - E_min, 0.0)
    lo, hi = ca.SX(0.0), ca.SX(1.0)
    for _ in range(ADVANCE_BISECTIONS):
        mid = 0.5 * (lo + hi)
        ok = cost(mid) <= budget
        lo, hi = ca.if_else(ok, mid, lo), ca.if_else(ok, hi, mid)
    lam = ca.if_else(cost(ca.SX(1.0)) <= budget, 1.0, lo)
    # A release is stored whole (not capped at E_max): the law's tank power may still draw
    # the damping work the fraction was chosen with.
    E_new = E - jump(lam)
    E_new = ca.if_else(E >= E_min, ca.fmax(E_new, E_min), E_new)  # rounding only
    return Advance([setpoint_move(t, a, c, d, lam) for t, a, c, d in zip(tasks, anchors, targets, diffs)], lam, E_new)


def mean_stiffness(t: Task, s: Spring) -> ca.SX:
    """Mean diagonal of K [N/m, Nm/rad] (diag stiffness_*)."""
    if t.type == "orientation" or s.bound is not None or t.dim == 1:
        return ca.sum1(s.K) / s.K.shape[0]
    K = ca.reshape(s.K, t.dim, t.dim)
    return ca.trace(K) / t.dim
