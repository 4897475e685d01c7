"""Limits inside the step, numerically (tools/docs/control-step.md, "Limits").

Written from the contract, independently of tankctl.symbolic: the joint-limit barrier
(V = 1/2 k p^2 with p the penetration of the layer of width `margin` inside a limit, its
force -dV/dq and damping inside the layer, limited against the joint's mobility (M^-1)_jj
like any sampled damper), the torque and rate clip of the command, and the tank's account
of the clipping's work. Units: q [rad], tau [Nm], E [J], P [W], dt [s].
"""

from __future__ import annotations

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
    b = lim.barrier
    with np.errstate(invalid="ignore"):
        p_lo = np.where(np.isfinite(b.lower), np.maximum(0.0, b.margin - (q - b.lower)), 0.0)
        p_hi = np.where(np.isfinite(b.upper), np.maximum(0.0, b.margin - (b.upper - q)), 0.0)
    return p_lo, p_hi


def barrier_potential(lim: Limits, q: np.ndarray) -> float:
    """V_barrier(q) [J]."""
    p_lo, p_hi = _penetrations(lim, q)
    return float(0.5 * np.sum(lim.barrier.stiffness * (p_lo ** 2 + p_hi ** 2)))


def barrier(lim: Limits, q: np.ndarray, dq: np.ndarray, M: np.ndarray, dt: float,
            damping_limit: float | None) -> BarrierResult:
    b = lim.barrier
    p_lo, p_hi = _penetrations(lim, q)
    inside = ((p_lo > 0) | (p_hi > 0)) & ((b.stiffness > 0) | (b.damping > 0))  # joints with a barrier
    d = b.damping.copy()
    if damping_limit is not None:  # a sampled damper on the joint's own mobility
        ratio = dt * d * np.diag(np.linalg.inv(M))
        d = np.where(ratio > damping_limit, damping_limit / np.where(ratio > 0, ratio, 1.0) * d, d)
    d = np.where(inside, d, 0.0)
    tau = b.stiffness * (p_lo - p_hi) - d * dq
    return BarrierResult(tau, barrier_potential(lim, q), float(np.sum(d * dq * dq)), int(np.sum(inside)))


@dataclass(frozen=True)
class Command:
    tau: np.ndarray  # commanded torque [Nm]
    saturated: int
    rate_limited: int


def command(lim: Limits, tau_law: np.ndarray, tau_last: np.ndarray | None, dt: float) -> Command:
    """|tau| <= tau_max first, then |tau - tau_last| <= rate dt, then the bound again (it wins)."""
    tau, sat, rate = tau_law.copy(), 0, 0
    if lim.torque is not None:
        tau = np.clip(tau_law, -lim.torque, lim.torque)
        sat = int(np.sum(tau != tau_law))
    if lim.torque_rate is not None:
        step = dt * lim.torque_rate
        limited = np.minimum(np.maximum(tau, tau_last - step), tau_last + step)
        rate = int(np.sum(limited != tau))
        tau = limited if lim.torque is None else np.clip(limited, -lim.torque, lim.torque)
    return Command(tau, sat, rate)


def initial_command(lim: Limits, g0: np.ndarray) -> np.ndarray:
    """tau_command after init: gravity at q0 within the bound [Nm]."""
    return g0.copy() if lim.torque is None else np.clip(g0, -lim.torque, lim.torque)


@dataclass(frozen=True)
class Account:
    E: float  # tank energy after the clipping's work [J]
    energy: float  # dt dq^T (tau - tau_law) [J]
    unaccounted: float  # the tank could not pay it above E_min [J]
    discarded: float  # taken out beyond E_max: dissipated [J]


def account(tank: Tank | None, E: float, dq: np.ndarray, tau: np.ndarray, tau_law: np.ndarray,
            dt: float) -> Account:
    """Draw the clipping's booked work from the tank; store what it takes out, up to E_max."""
    w = dt * float(dq @ (tau - tau_law))
    if tank is None:  # classical: no tank to pay
        return Account(E, w, max(w, 0.0), max(-w, 0.0))
    if w > 0.0:
        paid = min(w, max(E - tank.E_min, 0.0))
        return Account(E - paid, w, w - paid, 0.0)
    stored = min(-w, max(tank.E_max - E, 0.0))
    return Account(E + stored, w, 0.0, -w - stored)
