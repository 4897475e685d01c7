"""Limits inside the step, on SX (tools/docs/control-step.md, "Limits").

- Joint-limit barrier: per joint with limits lo < hi, penetrations of the layer
  p_lo = max(0, m - (q - lo)), p_hi = max(0, m - (hi - q)), per side the force k min(p, m)
  (bounded past the limit, where p > m) and its potential v(p) (1/2 k p^2, then linear),
  damping -f d dq inside the layer and beyond, with f the sampled-damping factor against the
  joint's own mobility (M^-1)_jj. Added to the law's torque outside the hierarchy.
- Command: tau = clip(rate(clip(tau_law, +-tau_max)), +-tau_max), rate = clip around the
  previous command by +-rate dt. The clipping's work w = dt dq^T (tau - tau_law) is paid by
  the sample's dissipation, then the tank, then by softening the springs (`soften`); when
  negative it is stored in the tank up to E_max. Where no torque of the box fits the tank and
  the springs, the command is the box's torque nearest tau_law that does (`project`), and
  under rate_policy yield, where not even the box's braking corner fits, the rate bound
  yields to braking (`yield_rate`).
Compile-time constants from the spec (they can join a runtime parameter vector as they are).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..spec.model import Spec
from .linalg import cholesky
from .tasks import Spring


@dataclass
class BarrierTerms:
    tau: ca.SX  # (n,) barrier torque [Nm]
    V: ca.SX  # potential [J]
    dissipation: ca.SX  # damping power it dissipates, >= 0 [W]
    active: ca.SX  # number of joints inside their layer


def _dm(a: np.ndarray) -> ca.DM:
    return ca.DM(np.asarray(a, dtype=float))


def joint_mobility(M: ca.SX) -> ca.SX:
    """(M^-1)_jj per joint [1/(kg m^2)]: the mobility a joint-space damper sees."""
    return _inverse_diagonal(M)


def _inverse_diagonal(M: ca.SX) -> ca.SX:
    """(M^-1)_jj = sum_i (L^-1)_ij^2 with M = L L^T: forward substitution only."""
    n, L = M.shape[0], cholesky(M)
    Y = ca.SX.zeros(n, n)  # L^-1, lower triangular
    for c in range(n):
        for i in range(c, n):
            s = ca.SX(1.0 if i == c else 0.0)
            for k in range(c, i):
                s -= L[i, k] * Y[k, c]
            Y[i, c] = s / L[i, i]
    return ca.sum1(Y * Y).T


def _side_potential(k: float, m: float, p: ca.SX) -> ca.SX:
    """v(p) = integral of k min(s, m) ds: 1/2 k p^2 in the layer, k m p - 1/2 k m^2 past the limit [J]."""
    return ca.if_else(p <= m, 0.5 * k * p * p, k * m * p - 0.5 * k * m * m)


def barrier(spec: Spec, M: ca.SX, q: ca.SX, dq: ca.SX, dt: ca.SX, mobility: ca.SX | None = None) -> BarrierTerms:
    n, b = q.shape[0], spec.limits.barrier
    joints = [j for j in range(n) if (np.isfinite(b.lower[j]) or np.isfinite(b.upper[j]))
              and (b.stiffness[j] > 0 or b.damping[j] > 0)]
    tau, V, P, active = ca.SX.zeros(n), ca.SX(0.0), ca.SX(0.0), ca.SX(0.0)
    if not joints:
        return BarrierTerms(tau, V, P, active)
    if spec.damping_limit is None or not any(b.damping[j] > 0 for j in joints):
        mobility = None
    elif mobility is None:
        mobility = _inverse_diagonal(M)
    for j in joints:
        m, k, d = float(b.margin[j]), float(b.stiffness[j]), float(b.damping[j])
        p_lo = ca.fmax(0.0, m - (q[j] - float(b.lower[j]))) if np.isfinite(b.lower[j]) else ca.SX(0.0)
        p_hi = ca.fmax(0.0, m - (float(b.upper[j]) - q[j])) if np.isfinite(b.upper[j]) else ca.SX(0.0)
        inside = ca.logic_or(p_lo > 0, p_hi > 0)
        V += _side_potential(k, m, p_lo) + _side_potential(k, m, p_hi)
        d_used = ca.SX(d)
        if mobility is not None and d > 0:
            ratio = dt * d * mobility[j]
            d_used = ca.if_else(ratio > spec.damping_limit, spec.damping_limit / ratio * d, d)
        damp = ca.if_else(inside, d_used, 0.0)
        tau[j] = k * (ca.fmin(p_lo, m) - ca.fmin(p_hi, m)) - damp * dq[j]
        P += damp * dq[j] * dq[j]
        active += ca.if_else(inside, 1.0, 0.0)
    return BarrierTerms(tau, V, P, active)


@dataclass
class Command:
    tau: ca.SX  # (n,) the commanded torque [Nm]
    saturated: ca.SX  # joints clipped by |tau| <= tau_max
    rate_limited: ca.SX  # joints clipped by the rate bound


def command(spec: Spec, tau_law: ca.SX, tau_last: ca.SX | None, dt: ca.SX) -> Command:
    lim = spec.limits
    tau, sat, rate = tau_law, ca.SX(0.0), ca.SX(0.0)
    if lim.torque is not None:
        hi = _dm(lim.torque)
        tau = ca.fmin(ca.fmax(tau, -hi), hi)
        sat = ca.sum1(ca.if_else(tau != tau_law, 1.0, 0.0) * ca.SX.ones(tau.shape[0]))
    if lim.torque_rate is not None:
        step = dt * _dm(lim.torque_rate)
        limited = ca.fmin(ca.fmax(tau, tau_last - step), tau_last + step)
        rate = ca.sum1(ca.if_else(limited != tau, 1.0, 0.0) * ca.SX.ones(tau.shape[0]))
        tau = limited
        if lim.torque is not None:  # saturation wins if the previous command was outside the bound
            tau = ca.fmin(ca.fmax(tau, -hi), hi)
    return Command(tau, sat, rate)


def initial_command(spec: Spec, g0: ca.SX) -> ca.SX:
    """tau_command after init: the gravity torque at q0, within the torque bound [Nm]."""
    if spec.limits.torque is None:
        return g0
    hi = _dm(spec.limits.torque)
    return ca.fmin(ca.fmax(g0, -hi), hi)


@dataclass
class ClipAccount:
    E: ca.SX  # tank energy after paying / storing the clipping's work [J]
    energy: ca.SX  # w = dt dq^T (tau - tau_law) [J]
    used: ca.SX  # the part of w paid by the sample's dissipation [J]
    shortfall: ca.SX  # the part of w neither the dissipation nor the tank could pay [J]
    discarded: ca.SX  # what the clipping took out beyond E_max (dissipated) [J]


def account(spec: Spec, E: ca.SX | None, dq: ca.SX, tau: ca.SX, tau_law: ca.SX, dt: ca.SX,
            dissipation: ca.SX, E_min: ca.SX | None = None, E_max: ca.SX | None = None) -> ClipAccount:
    """Who pays the clipping's booked work w (control-step.md, "Who pays the clipping"):
    w > 0 first from the sample's intended dissipation [J], then the tank above E_min; w < 0
    is stored up to E_max. E None (classical): nothing pays, the whole w > 0 is short."""
    w = dt * ca.dot(dq, tau - tau_law)
    if E is None:
        return ClipAccount(ca.SX(0.0), w, ca.SX(0.0), ca.fmax(w, 0.0), ca.fmax(-w, 0.0))
    pos = w > 0
    used = ca.if_else(pos, ca.fmin(w, ca.fmax(dissipation, 0.0)), 0.0)
    paid = ca.if_else(pos, ca.fmin(w - used, ca.fmax(E - E_min, 0.0)), 0.0)
    stored = ca.if_else(pos, 0.0, ca.fmin(-w, ca.fmax(E_max - E, 0.0)))
    return ClipAccount(E - paid + stored, w, used, ca.if_else(pos, w - used - paid, 0.0),
                       ca.if_else(pos, 0.0, -w - stored))


SOFTEST = 1e-9  # softening floor, relative to the requested spring: formulas stay finite (k = 0 is 0/0)
SOFTEN_MIN_J = 1e-9  # a spring holding less pays nothing: it would drop to the floor for a rounding


@dataclass
class Softening:
    springs: list  # the springs after softening (Spring)
    factors: list  # lambda_i per task (1: unchanged)
    rest: ca.SX  # what they could not pay [J]


def _floor(k_in_use: ca.SX, k_requested: ca.SX) -> ca.SX:
    """The least factor a spring may be softened by: never below SOFTEST of the requested one."""
    return ca.fmin(1.0, SOFTEST * k_requested / k_in_use)


def releasable(V: list, stiffness: list, requested_stiffness: list) -> ca.SX:
    """What `soften` can release at most [J]: (1 - floor_i) V_i over the springs holding more
    than SOFTEN_MIN_J. The fit's budget counts this, not V_i: a spring already softened towards
    its floor keeps floor_i V_i, which no command may count on (control-step.md, "When nothing
    is left")."""
    return sum((ca.if_else(v > SOFTEN_MIN_J, (1.0 - _floor(k, kr)) * v, 0.0)
                for v, k, kr in zip(V, stiffness, requested_stiffness)), ca.SX(0.0))


def soften(springs: list, V: list, shortfall: ca.SX, stiffness: list, requested_stiffness: list) -> Softening:
    """Pay `shortfall` [J] by scaling springs, lowest priority first (control-step.md,
    "Who pays the clipping"): K and the saturation bound scaled together scale the potential
    exactly, V(lambda k, lambda bound) = lambda V, so task i releases (1 - lambda_i) V_i.
    lambda_i >= min(1, SOFTEST kr_i / ku_i) with k the mean stiffness of the spring in use
    and of the requested one: never below SOFTEST of the requested spring. No shortfall:
    lambda = 1 exactly, the springs unchanged bit for bit."""
    out, rest = list(springs), ca.fmax(shortfall, 0.0)
    factors = [ca.SX(1.0)] * len(springs)
    for i in reversed(range(len(springs))):
        Vi = V[i]
        has = Vi > SOFTEN_MIN_J
        take = ca.fmin(rest, ca.fmax(Vi, 0.0))
        floor = _floor(stiffness[i], requested_stiffness[i])
        lam = ca.if_else(has, ca.fmax(1.0 - take / ca.if_else(has, Vi, 1.0), floor), 1.0)
        s = springs[i]
        out[i] = Spring(lam * s.K, None if s.bound is None else lam * s.bound)
        factors[i] = lam
        gave = ca.if_else(has, (1.0 - lam) * Vi, 0.0)
        rest = ca.fmax(rest - gave, 0.0)
    return Softening(out, factors, rest)


BIG = 1e300  # "no breakpoint": above every multiplier that can occur


def box(spec: Spec, tau_last: ca.SX | None, dt: ca.SX, n: int) -> tuple[ca.SX, ca.SX]:
    """(lo, hi): the box `command` clips into, |tau| <= tau_max intersected with the rate box
    around the last command (saturation wins where they do not meet) [Nm]."""
    lim = spec.limits
    lo, hi = -BIG * ca.SX.ones(n), BIG * ca.SX.ones(n)
    if lim.torque_rate is not None:
        step = dt * _dm(lim.torque_rate)
        lo, hi = tau_last - step, tau_last + step
    if lim.torque is not None:
        t = _dm(lim.torque)
        lo = ca.fmin(ca.fmax(ca.fmax(lo, -t), -t), t)
        hi = ca.fmin(ca.fmax(ca.fmin(hi, t), -t), t)
    return lo, hi


def torque_box(spec: Spec, n: int) -> tuple[ca.SX, ca.SX]:
    """(lo, hi): |tau| <= tau_max alone, the box a yielding rate bound opens to [Nm]."""
    if spec.limits.torque is None:
        return -BIG * ca.SX.ones(n), BIG * ca.SX.ones(n)
    t = _dm(np.minimum(spec.limits.torque, BIG))  # a joint left out (inf): no bound
    return -t, t


FIT_DAMPING_LIMIT = 1.8  # the fit's damper ratio when damping_limit is off (the spec's default limit)


def damper_reach(spec: Spec, mobility: ca.SX, dq: ca.SX, dt: ca.SX, limit: ca.SX) -> ca.SX:
    """Per joint the most torque the fit's braking damper -mu dq may add [Nm]: on a joint
    without a torque bound mu_j |dq_j| with mu_j <= c / (n max(dt, dt_s) (M^-1)_jj), dt_s the
    spec's sample time, c = damping_limit
    (FIT_DAMPING_LIMIT when it is off): then dt lambda_max(M^-1 D) <= dt sum_j mu_j (M^-1)_jj
    <= c < 2 for the damper D = diag(mu_j) on any set of those joints, so held over the sample
    it takes kinetic energy out and never puts it in (control-step.md, "When nothing is left").
    A larger mu would reverse the joint within the sample and create energy its booked work
    dt dq^T tau calls dissipated. A joint with a torque bound brakes at most to the bound
    (BIG here: the box decides), a bounded torque whose sampled error the settlements pay."""
    n = dq.shape[0]
    c = ca.if_else(limit > 0, limit, FIT_DAMPING_LIMIT)
    bound = np.full(n, np.inf) if spec.limits.torque is None else np.asarray(spec.limits.torque, dtype=float)
    # the gain for the longer of dt and the spec's sample time: a bounded torque whatever dt a
    # call passes (its braking work then shrinks with dt; the cap still holds for dt above)
    held = ca.fmax(dt, spec.sample_time_s)
    return ca.vertcat(*(ca.SX(BIG) if np.isfinite(bound[j]) else ca.fabs(dq[j]) * (c / (n * held)) / mobility[j]
                        for j in range(n)))


def reach_box(lo: ca.SX, hi: ca.SX, tau_from: ca.SX, reach: ca.SX, keep: ca.SX | None = None) -> tuple[ca.SX, ca.SX]:
    """The box [lo, hi] narrowed to tau_from +- reach (both clipped into the box, so the box
    wins where they do not meet) [Nm]; `keep`: a torque the narrowed box must still contain
    (the yield's start, whose own braking the narrowing must not undo)."""
    a = ca.fmin(ca.fmax(tau_from - reach, lo), hi)
    b = ca.fmin(ca.fmax(tau_from + reach, lo), hi)
    if keep is not None:
        a, b = ca.fmin(a, keep), ca.fmax(b, keep)
    return a, b


YIELD_TOL_J = 1e-12  # the rate bound yields only to a shortfall above this (a rounding is no reason)


@dataclass
class Yield:
    tau: ca.SX  # (n,) the command [Nm]
    yielded: ca.SX  # joints braked beyond the rate box


def yield_rate(spec: Spec, tau_in_box: ca.SX, tau_law: ca.SX, dq: ca.SX, dt: ca.SX, budget: ca.SX,
               reach: ca.SX, target: ca.SX | None = None) -> Yield:
    """Rate policy `yield` (control-step.md, "When nothing is left"): where the best command of
    the rate box, `tau_in_box` (its corner, when nothing in the box fits), still does more work
    than `budget` [J], brake beyond the rate bound by the least extra damping -s dq whose work
    fits `target` (default: budget; below it when a settled tank is in its reserve, so that the
    braking that leaves the box refills it), within |tau| <= tau_max and the damper's reach
    around tau_law: tau = clip(tau_in_box - s dq), the same projection as `project` started at
    tau_in_box with the target less the work it already does."""
    n = dq.shape[0]
    w_box = dt * ca.dot(dq, tau_in_box - tau_law)
    short = w_box - budget > YIELD_TOL_J
    lo, hi = reach_box(*torque_box(spec, n), tau_law, reach, keep=tau_in_box)
    braked = project(tau_in_box, lo, hi, dq, dt, (budget if target is None else target) - w_box)
    tau = ca.if_else(short, braked, tau_in_box)
    yielded = ca.sum1(ca.if_else(tau != tau_in_box, 1.0, 0.0) * ca.SX.ones(n))
    return Yield(tau, yielded)


def project(tau_law: ca.SX, lo: ca.SX, hi: ca.SX, dq: ca.SX, dt: ca.SX, budget: ca.SX) -> ca.SX:
    """The torque in the box nearest tau_law whose clipping work fits the budget [J]:
    tau(mu) = clip(tau_law - mu dq, lo, hi) with the least mu >= 0 such that
    w(mu) = dt dq^T (tau(mu) - tau_law) <= budget (control-step.md, "When nothing is left").
    Every side of the box is finite (`reach_box` narrows it to the damper's reach).

    w is piecewise linear and nonincreasing in mu, with breakpoints where a joint enters or
    leaves the box; the root lies between the largest breakpoint still above the budget and
    the smallest one below it, where w is linear. No breakpoint below it: the corner (every
    moving joint at the side that opposes its motion), the least work the box allows.
    """
    n = dq.shape[0]

    def tau_at(mu):
        return ca.fmin(ca.fmax(tau_law - mu * dq, lo), hi)

    def work(mu):
        return dt * ca.dot(dq, tau_at(mu) - tau_law)

    cands = []
    for j in range(n):
        moving = dq[j] != 0
        d = ca.if_else(moving, dq[j], 1.0)
        for b in (lo[j], hi[j]):
            cands.append(ca.if_else(moving, ca.fmax((tau_law[j] - b) / d, 0.0), 0.0))
    mu_lo, mu_hi, mu_max = ca.SX(0.0), ca.SX(BIG), ca.SX(0.0)
    for c in cands:
        above = work(c) > budget
        mu_lo = ca.fmax(mu_lo, ca.if_else(above, c, 0.0))
        mu_hi = ca.fmin(mu_hi, ca.if_else(above, BIG, c))
        mu_max = ca.fmax(mu_max, c)
    feasible = mu_hi < BIG
    w_lo, w_hi = work(mu_lo), work(ca.if_else(feasible, mu_hi, mu_lo))
    gap = w_lo - w_hi
    frac = ca.if_else(gap > 0, (w_lo - budget) / ca.if_else(gap > 0, gap, 1.0), 0.0)
    mu = ca.if_else(feasible, mu_lo + ca.fmin(ca.fmax(frac, 0.0), 1.0) * (mu_hi - mu_lo), mu_max)
    return tau_at(mu)
