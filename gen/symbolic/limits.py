"""Limits inside the step, on SX (tools/docs/control-step.md, "Limits").

- Joint-limit barrier: per joint with limits lo < hi, penetrations of the layer
  p_lo = max(0, m - (q - lo)), p_hi = max(0, m - (hi - q)), potential V = 1/2 k (p_lo^2 + p_hi^2),
  force k (p_lo - p_hi) (exactly -dV/dq) and damping -f d dq inside the layer, with f the
  sampled-damping factor against the joint's own mobility (M^-1)_jj. Added to the law's
  torque outside the hierarchy.
- Command: tau = clip(rate(clip(tau_law, +-tau_max)), +-tau_max), rate = clip around the
  previous command by +-rate dt. The clipping's work dt dq^T (tau - tau_law) is drawn from
  the tank (stored when negative, up to E_max); what the tank cannot pay is reported.
Compile-time constants from the spec (they can join a runtime parameter vector as they are).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..spec.model import Spec
from .linalg import cholesky


@dataclass
class BarrierTerms:
    tau: ca.SX  # (n,) barrier torque [Nm]
    V: ca.SX  # potential [J]
    dissipation: ca.SX  # damping power it dissipates, >= 0 [W]
    active: ca.SX  # number of joints inside their layer


def _dm(a: np.ndarray) -> ca.DM:
    return ca.DM(np.asarray(a, dtype=float))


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


def barrier(spec: Spec, M: ca.SX, q: ca.SX, dq: ca.SX, dt: ca.SX) -> BarrierTerms:
    n, b = q.shape[0], spec.limits.barrier
    joints = [j for j in range(n) if (np.isfinite(b.lower[j]) or np.isfinite(b.upper[j]))
              and (b.stiffness[j] > 0 or b.damping[j] > 0)]
    tau, V, P, active = ca.SX.zeros(n), ca.SX(0.0), ca.SX(0.0), ca.SX(0.0)
    if not joints:
        return BarrierTerms(tau, V, P, active)
    mobility = None
    if spec.damping_limit is not None and any(b.damping[j] > 0 for j in joints):
        mobility = _inverse_diagonal(M)
    for j in joints:
        m, k, d = float(b.margin[j]), float(b.stiffness[j]), float(b.damping[j])
        p_lo = ca.fmax(0.0, m - (q[j] - float(b.lower[j]))) if np.isfinite(b.lower[j]) else ca.SX(0.0)
        p_hi = ca.fmax(0.0, m - (float(b.upper[j]) - q[j])) if np.isfinite(b.upper[j]) else ca.SX(0.0)
        inside = ca.logic_or(p_lo > 0, p_hi > 0)
        V += 0.5 * k * (p_lo * p_lo + p_hi * p_hi)
        d_used = ca.SX(d)
        if mobility is not None and d > 0:
            ratio = dt * d * mobility[j]
            d_used = ca.if_else(ratio > spec.damping_limit, spec.damping_limit / ratio * d, d)
        damp = ca.if_else(inside, d_used, 0.0)
        tau[j] = k * (p_lo - p_hi) - damp * dq[j]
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
    energy: ca.SX  # dt dq^T (tau - tau_law) [J]
    unaccounted: ca.SX  # what the tank could not pay above E_min [J]
    discarded: ca.SX  # what the clipping took out beyond E_max (dissipated) [J]


def account(spec: Spec, E: ca.SX | None, dq: ca.SX, tau: ca.SX, tau_law: ca.SX, dt: ca.SX) -> ClipAccount:
    """The tank pays the clipping's booked work (E None: no tank, nothing can pay)."""
    draw = dt * ca.dot(dq, tau - tau_law)
    if E is None:
        return ClipAccount(ca.SX(0.0), draw, ca.fmax(draw, 0.0), ca.fmax(-draw, 0.0))
    tank = spec.tank
    paid = ca.fmin(draw, ca.fmax(E - tank.E_min, 0.0))
    stored = ca.fmin(-draw, ca.fmax(tank.E_max - E, 0.0))
    pos = draw > 0
    return ClipAccount(ca.if_else(pos, E - paid, E + stored), draw,
                       ca.if_else(pos, draw - paid, 0.0), ca.if_else(pos, 0.0, -draw - stored))
