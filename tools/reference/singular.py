"""Conditioning of the hierarchy and the singularity valve (tools/docs/control-step.md).

rho = min_j d_j / X_jj over the pivots d_j of the scalar LDL^T of X = J M^-1 J^T in task
order: the fraction of task row j's mobility left once the rows above it are served.
"""

from __future__ import annotations

import math

import numpy as np


def conditioning(M: np.ndarray, Js, Minv: np.ndarray | None = None) -> float:
    """rho in [0, 1] (negative or NaN pivots give 0); `Minv`: M^-1 if the caller has it.

    For a positive definite X the LDL^T pivots are the squared diagonal of its Cholesky
    factor (LAPACK, one call); a matrix Cholesky refuses goes through the scalar LDL^T,
    which reports where a pivot fails."""
    J = np.vstack(Js)
    X = J.dot(np.linalg.solve(M, J.T) if Minv is None else Minv.dot(J.T))
    X = 0.5 * (X + X.T)
    try:
        d = np.linalg.cholesky(X).diagonal() ** 2
    except np.linalg.LinAlgError:
        d = _ldl_pivots(X)
    ratios = d / np.maximum(X.diagonal(), 1e-300)
    rho = float(ratios.min())
    return rho if rho > 0 else 0.0  # NaN compares False: 0


def _ldl_pivots(X: np.ndarray) -> np.ndarray:
    """Pivots d_j of the scalar LDL^T of X in row order (NaN after a zero pivot)."""
    n = X.shape[0]
    L, d = np.eye(n), np.zeros(n)
    for j in range(n):
        d[j] = X[j, j] - np.sum(L[j, :j] ** 2 * d[:j])
        for i in range(j + 1, n):
            L[i, j] = (X[i, j] - np.sum(L[i, :j] * L[j, :j] * d[:j])) / d[j] if d[j] != 0 else math.nan
    return d


def valve(rho: float, eps: float) -> float:
    """sigma: 0 for rho <= eps, 1 for rho >= 2 eps, a cosine blend between."""
    if rho >= 2 * eps:
        return 1.0
    if rho > eps:
        return 0.5 * (1.0 - math.cos(math.pi * (rho - eps) / eps))
    return 0.0


# The decoupling torque tau_mu as the laws apply it (control-step.md, "Near singularities"): scaled by
# s_mu so that dt ||tau_mu||_{M^-1} <= C_MU ||dq||_M. tau_mu does no work in continuous time
# (dq^T tau_mu = 0), so the factor keeps passivity; held over a sample near a singular hierarchy
# at speed, unscaled, it turns the velocity within the sample and does work no tank pays.
C_MU = 0.2


def coupling_scale(tau_mu: np.ndarray, M: np.ndarray, dq: np.ndarray, dt: float) -> float:
    """s_mu in (0, 1]: 1 unless dt^2 tau_mu^T M^-1 tau_mu > C_MU^2 dq^T M dq, then the factor
    that makes the two equal."""
    need = dt * dt * float(tau_mu @ np.linalg.solve(M, tau_mu))
    allowed = C_MU * C_MU * float(dq @ M @ dq)
    return math.sqrt(allowed / need) if need > allowed else 1.0
