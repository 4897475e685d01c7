"""Limits inside the step, numerically (tools/docs/control-step.md, "Limits").

Written from the contract, independently of tankctl.symbolic: the joint-limit barrier
(force k min(p, m) with p the penetration of the layer of width m = `margin` inside a
limit, so bounded past the limit, its potential, and damping inside the layer and beyond,
limited against the joint's mobility (M^-1)_jj like any sampled damper), the torque and
rate clip of the command, and who pays the clipping's work: the sample's dissipation, the
tank, then the springs, softened lowest priority first; where nothing in the box fits them, the
nearest torque that does, and (rate_policy yield) braking past the rate bound, both by a
damper no stronger than a stable sampled damper on the joints' mobility. Units: q [rad], tau [Nm], E [J], P [W], dt [s].
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from tankctl.spec.model import Limits, Tank


@dataclass(frozen=True)
class BarrierResult:
    tau: np.ndarray  # (n,) [Nm]
    V: float  # [J]
    dissipation: float  # damping power, >= 0 [W]
    active: int  # joints inside their layer


def _penetrations(lim: Limits, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far each joint is inside the layer of its lower and upper limit (0 outside) [rad]."""
    b = lim.barrier  # an infinite limit gives margin - inf = -inf: 0 (q and the margin are finite)
    return np.maximum(0.0, b.margin - (q - b.lower)), np.maximum(0.0, b.margin - (b.upper - q))


def _side(k: np.ndarray, m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Per joint, the integral of k min(s, m) ds from 0 to p [J]."""
    return np.where(p <= m, 0.5 * k * p ** 2, k * m * (p - 0.5 * m))


def barrier_potential(lim: Limits, q: np.ndarray) -> float:
    """V_barrier(q) [J]."""
    return _potential(lim, *_penetrations(lim, q))


def _potential(lim: Limits, p_lo: np.ndarray, p_hi: np.ndarray) -> float:
    b = lim.barrier
    return float((_side(b.stiffness, b.margin, p_lo) + _side(b.stiffness, b.margin, p_hi)).sum())


def barrier(lim: Limits, q: np.ndarray, dq: np.ndarray, M: np.ndarray, dt: float,
            damping_limit: float | None, Minv: np.ndarray | None = None) -> BarrierResult:
    """The barrier's torque, potential, damping power and active joints at (q, dq); `Minv`:
    M^-1 if the caller has it."""
    b = lim.barrier
    p_lo, p_hi = _penetrations(lim, q)
    inside = ((p_lo > 0) | (p_hi > 0)) & ((b.stiffness > 0) | (b.damping > 0))  # joints with a barrier
    d = b.damping.copy()
    if damping_limit is not None:  # a sampled damper on the joint's own mobility
        ratio = dt * d * (np.linalg.inv(M) if Minv is None else Minv).diagonal()
        d = np.where(ratio > damping_limit, damping_limit / np.where(ratio > 0, ratio, 1.0) * d, d)
    d = np.where(inside, d, 0.0)
    tau = b.stiffness * (np.minimum(p_lo, b.margin) - np.minimum(p_hi, b.margin)) - d * dq
    return BarrierResult(tau, _potential(lim, p_lo, p_hi), float((d * dq).dot(dq)), int(np.count_nonzero(inside)))


@dataclass(frozen=True)
class Command:
    tau: np.ndarray  # commanded torque [Nm]
    saturated: int
    rate_limited: int


def command(lim: Limits, tau_law: np.ndarray, tau_last: np.ndarray | None, dt: float) -> Command:
    """|tau| <= tau_max first, then |tau - tau_last| <= rate dt, then the bound again (it wins)."""
    tau, sat, rate = tau_law.copy(), 0, 0
    if lim.torque is not None:
        tau = np.minimum(np.maximum(tau_law, -lim.torque), lim.torque)
        sat = int(np.count_nonzero(tau != tau_law))
    if lim.torque_rate is not None:
        step = dt * lim.torque_rate
        limited = np.minimum(np.maximum(tau, tau_last - step), tau_last + step)
        rate = int(np.count_nonzero(limited != tau))
        tau = limited if lim.torque is None else np.minimum(np.maximum(limited, -lim.torque), lim.torque)
    return Command(tau, sat, rate)


def initial_command(lim: Limits, g0: np.ndarray) -> np.ndarray:
    """tau_command after init: gravity at q0 within the bound [Nm]."""
    return g0.copy() if lim.torque is None else np.clip(g0, -lim.torque, lim.torque)


@dataclass(frozen=True)
class Account:
    E: float  # tank energy after the clipping's work [J]
    energy: float  # w = dt dq^T (tau - tau_law) [J]
    used: float  # part of w the sample's dissipation paid [J]
    short: float  # part of w neither the dissipation nor the tank paid [J]
    discarded: float  # taken out beyond E_max: dissipated [J]


def account(tank: Tank | None, E: float, dq: np.ndarray, tau: np.ndarray, tau_law: np.ndarray,
            dt: float, dissipation: float = 0.0) -> Account:
    """Pay the clipping's booked work w > 0 from the sample's dissipation [J], then the tank
    above E_min; store w < 0 up to E_max. No tank (classical): all of w > 0 is short."""
    w = dt * float(dq @ (tau - tau_law))
    if tank is None:
        return Account(E, w, 0.0, max(w, 0.0), max(-w, 0.0))
    if w > 0.0:
        used = min(w, max(dissipation, 0.0))
        paid = min(w - used, max(E - tank.E_min, 0.0))
        return Account(E - paid, w, used, w - used - paid, 0.0)
    stored = min(-w, max(tank.E_max - E, 0.0))
    return Account(E + stored, w, 0.0, 0.0, -w - stored)


FLOOR = 1e-9  # no spring is softened below this fraction of the requested one (formulas stay finite)
MIN_PAYING_J = 1e-9  # a spring holding less than this pays nothing (it would be floored for a rounding)


def _mean_k(t) -> float:
    return float(t.K[0, 0]) if t.type == "orientation" else float(np.trace(t.K)) / t.K.shape[0]


def _floor(in_use, requested) -> float:
    """The least factor `soften` scales a spring by: never below FLOOR of the requested one."""
    return min(1.0, FLOOR * _mean_k(requested) / _mean_k(in_use))


def releasable(tasks: tuple, potentials, requested: tuple) -> float:
    """What `soften` can pay at most [J]: (1 - floor_i) V_i over the springs holding more than
    MIN_PAYING_J (a spring softened towards its floor keeps floor_i V_i)."""
    return sum((1.0 - _floor(t, r)) * float(V) for t, V, r in zip(tasks, potentials, requested)
               if float(V) > MIN_PAYING_J)


def soften(tasks: tuple, potentials, short: float, requested: tuple) -> tuple[tuple, float, float]:
    """Pay `short` [J] by scaling springs from the lowest priority up: K and the saturation
    bound scaled by f scale the potential by f (f >= FLOOR k_requested / k_in_use, in mean
    stiffness). Returns the tasks with the softened springs and what they could not pay [J]."""
    out, rest = list(tasks), max(short, 0.0)
    for i in range(len(tasks) - 1, -1, -1):
        V = float(potentials[i])
        if V <= MIN_PAYING_J or rest <= 0.0:
            continue
        f = max(1.0 - min(rest, V) / V, _floor(tasks[i], requested[i]))
        t = tasks[i]
        out[i] = dataclasses.replace(t, K=f * t.K, saturation=None if t.saturation is None else f * t.saturation)
        rest = max(rest - (1.0 - f) * V, 0.0)
    return tuple(out), rest


def command_box(lim: Limits, tau_last: np.ndarray | None, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) [Nm]: the set `command` maps into (the torque bound wins where the rate box
    lies outside it)."""
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    if lim.torque_rate is not None:
        lo, hi = tau_last - dt * lim.torque_rate, tau_last + dt * lim.torque_rate
    if lim.torque is not None:
        lo = np.clip(np.maximum(lo, -lim.torque), -lim.torque, lim.torque)
        hi = np.clip(np.minimum(hi, lim.torque), -lim.torque, lim.torque)
    return lo, hi


FIT_DAMPING_LIMIT = 1.8  # the braking damper's ratio when the spec's damping_limit is off


def damper_reach(lim: Limits, Minv_diag: np.ndarray, dq: np.ndarray, dt: float,
                 damping_limit: float | None, sample_time: float = 0.0) -> np.ndarray:
    """Per joint the torque the braking damper -mu dq may add at most [Nm]: without a torque
    bound |dq_j| c / (n max(dt, sample_time) (M^-1)_jj), c = damping_limit (FIT_DAMPING_LIMIT
    when off; the longer of the call's dt and the spec's sample time, so the torque stays
    bounded for any dt a call passes and its braking work shrinks with dt), so the
    damper diag(mu_j) on those joints has dt lambda_max(M^-1 D) <= dt sum_j mu_j (M^-1)_jj <= c
    < 2, a sampled damper that only takes kinetic energy out; with a bound, inf (the bound
    decides: a bounded torque, whose sampled error the settlements pay)."""
    c = damping_limit if damping_limit else FIT_DAMPING_LIMIT
    reach = np.abs(dq) * c / (len(dq) * max(dt, sample_time) * Minv_diag)
    if lim.torque is None:
        return reach
    return np.where(np.isfinite(lim.torque), np.inf, reach)


def narrowed(lo: np.ndarray, hi: np.ndarray, centre: np.ndarray, reach: np.ndarray,
             keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi] intersected with centre +- reach, each end clipped into [lo, hi] (the box wins
    where the two miss each other); `keep`: a torque the result must still contain [Nm]."""
    a, b = np.clip(centre - reach, lo, hi), np.clip(centre + reach, lo, hi)
    if keep is not None:
        a, b = np.minimum(a, keep), np.maximum(b, keep)
    return a, b


def fit(tau_law: np.ndarray, lo: np.ndarray, hi: np.ndarray, dq: np.ndarray, dt: float,
        budget: float) -> np.ndarray:
    """The torque clip(tau_law - mu dq, lo, hi) with the least mu >= 0 whose work
    dt dq^T (tau - tau_law) is at most `budget` [J]; the corner when none is. The box is
    finite (narrowed to the damper's reach).

    Walks the sorted breakpoints of the piecewise linear work (a joint enters or leaves the
    box) and solves the linear piece that crosses the budget."""
    def work(mu: float) -> float:
        return dt * float(dq @ (np.clip(tau_law - mu * dq, lo, hi) - tau_law))

    moving = dq != 0.0
    points = np.concatenate([(tau_law - lo)[moving] / dq[moving], (tau_law - hi)[moving] / dq[moving]])
    points = np.unique(np.concatenate([[0.0], np.maximum(points, 0.0)]))
    prev_mu, prev_w = 0.0, work(0.0)
    if prev_w <= budget:
        return np.clip(tau_law, lo, hi)
    for mu in points[1:]:
        w = work(mu)
        if w <= budget:  # the root is on this piece, where w is linear in mu
            mu_star = prev_mu + (prev_w - budget) / (prev_w - w) * (mu - prev_mu)
            return np.clip(tau_law - mu_star * dq, lo, hi)
        prev_mu, prev_w = mu, w
    return np.clip(tau_law - points[-1] * dq, lo, hi)  # the corner


YIELD_TOL_J = 1e-12  # a shortfall this small is a rounding, not a reason to leave the rate box


def yield_rate(lim: Limits, tau_box: np.ndarray, tau_law: np.ndarray, dq: np.ndarray, dt: float,
               budget: float, reach: np.ndarray, target: float | None = None) -> tuple[np.ndarray, int]:
    """rate_policy yield: `tau_box` is the rate box's best torque (its braking corner when
    nothing in the box fits). If its work dt dq^T (tau_box - tau_law) still exceeds `budget`
    [J], brake past the rate bound: tau_box - s dq with the least s >= 0 whose work fits
    `target` (default: budget; below it when a settled tank is in its reserve, so that the
    braking that leaves the box refills it), within |tau| <= tau_max and the damper's `reach`
    around tau_law [Nm]. Returns the command and how many joints left the rate box."""
    w_box = dt * float(dq @ (tau_box - tau_law))
    if w_box - budget <= YIELD_TOL_J:
        return tau_box, 0
    bound = np.full(len(dq), np.inf) if lim.torque is None else lim.torque
    lo, hi = narrowed(-bound, bound, tau_law, reach, keep=tau_box)
    tau = fit(tau_box, lo, hi, dq, dt, (budget if target is None else target) - w_box)
    return tau, int(np.count_nonzero(tau != tau_box))
