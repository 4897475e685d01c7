"""The strict hierarchy at one sample: projectors N_i, null-space bases Z_i, J_bar, Lambda,
mu, tau_mu and the velocity split kappa_i / w_i (control-law.md sections 1-2).

Basis: Z_1 = Lambda_1 J_1 M^-1, Z_i = J_i N_i^T M^-1 (i >= 2), optionally left-multiplied
by invertible T_i (with rate dT_i/dt) to test basis invariance. Then
J_bar_i = (Z_i M Z_i^T)^-1 Z_i M, J_bar^-1 = [Z_1^T ... Z_r^T], Lambda = Z M Z^T.

dJ_bar/dt is propagated analytically with the product and inverse rules through these
formulas, from dM/dt = C + C^T, d(M^-1)/dt = -M^-1 dM/dt M^-1 and Pinocchio's dJ_i/dt;
no solve is differentiated numerically. Units: task velocities [m/s, rad/s], torques [Nm].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


def _inv_times(A: np.ndarray, dA: np.ndarray, B: np.ndarray, dB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """X = A^-1 B and dX/dt = A^-1 (dB - dA X), by solves (no explicit inverse)."""
    X = np.linalg.solve(A, B)
    return X, np.linalg.solve(A, dB - dA @ X)


@dataclass(frozen=True)
class Hierarchy:
    dims: tuple[int, ...]  # m_i
    N: tuple[np.ndarray, ...]  # (n, n) projectors N_i (N_1 = I)
    Z: np.ndarray  # (n, n) stacked Z_i rows = J_bar^-T
    dZ: np.ndarray  # (n, n) dZ/dt
    Jbar: np.ndarray  # (n, n) stacked J_bar_i
    dJbar: np.ndarray  # (n, n) dJ_bar/dt
    Lambda: np.ndarray  # (n, n) J_bar^-T M J_bar^-1 (block diagonal up to rounding)
    mu: np.ndarray  # (n, n) Lambda (J_bar M^-1 C - dJ_bar/dt) J_bar^-1
    v: np.ndarray  # (n,) J_bar dq
    tau_mu: np.ndarray  # (n,) J_bar^T (mu - blkdiag mu) v  [Nm]
    kappa: tuple[np.ndarray, ...]  # J_i N_i^T dq
    w: tuple[np.ndarray, ...]  # J_i dq - kappa_i (w_1 = 0)

    @property
    def blocks(self) -> list[slice]:
        """Row/column slices of each level in J_bar, Lambda, mu, v."""
        out, k = [], 0
        for m in self.dims:
            out.append(slice(k, k + m))
            k += m
        return out

    def blkdiag(self, A: np.ndarray) -> np.ndarray:
        """A with everything outside the level diagonal blocks set to zero."""
        return blkdiag(A, self.dims)

    @property
    def Jbar_inv(self) -> np.ndarray:
        return self.Z.T

    def projected(self, i: int, J_i: np.ndarray, F_i: np.ndarray) -> np.ndarray:
        """N_i J_i^T F_i [Nm]."""
        return self.N[i] @ (J_i.T @ F_i)


def blkdiag(A: np.ndarray, dims: Sequence[int]) -> np.ndarray:
    """A with everything outside the diagonal blocks of sizes `dims` set to zero."""
    out, k = np.zeros_like(A), 0
    for m in dims:
        out[k:k + m, k:k + m] = A[k:k + m, k:k + m]
        k += m
    return out


def _augmented_projector(Minv, dMinv, Ja, dJa):
    """N = I - Ja^T Lambda_a Ja M^-1 and dN/dt, Lambda_a = (Ja M^-1 Ja^T)^-1."""
    n = Minv.shape[0]
    A = Ja @ Minv @ Ja.T
    dA = dJa @ Minv @ Ja.T + Ja @ dMinv @ Ja.T + Ja @ Minv @ dJa.T
    B, dB = _inv_times(A, dA, Ja, dJa)  # Lambda_a Ja and its rate
    N = np.eye(n) - Ja.T @ B @ Minv
    dN = -(dJa.T @ B @ Minv + Ja.T @ dB @ Minv + Ja.T @ B @ dMinv)
    return N, dN


def hierarchy(
    M: np.ndarray,
    C: np.ndarray,
    Js: Sequence[np.ndarray],
    dJs: Sequence[np.ndarray],
    dq: np.ndarray,
    basis: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
) -> Hierarchy:
    """Build the hierarchy from M, C (dM/dt = C + C^T), task Jacobians J_i and dJ_i/dt.

    `basis`, if given, is one (T_i, dT_i/dt) per level: Z_i is replaced by T_i Z_i.
    """
    n = M.shape[0]
    dims = tuple(J.shape[0] for J in Js)
    if sum(dims) != n:
        raise ValueError(f"task dimensions {dims} must sum to n = {n}")
    dM = C + C.T
    Minv = np.linalg.solve(M, np.eye(n))
    Minv = 0.5 * (Minv + Minv.T)
    dMinv = -Minv @ dM @ Minv
    Ns, Zs, dZs, Jb, dJb, kap, ws = [], [], [], [], [], [], []
    for i, (J, dJ) in enumerate(zip(Js, dJs)):
        if i == 0:
            N, dN = np.eye(n), np.zeros((n, n))
            A = J @ Minv @ J.T
            dA = dJ @ Minv @ J.T + J @ dMinv @ J.T + J @ Minv @ dJ.T
            B, dB = _inv_times(A, dA, J, dJ)  # Lambda_1 J_1
            Z, dZ = B @ Minv, dB @ Minv + B @ dMinv
        else:
            N, dN = _augmented_projector(Minv, dMinv, np.vstack(Js[:i]), np.vstack(dJs[:i]))
            Z = J @ N.T @ Minv
            dZ = dJ @ N.T @ Minv + J @ dN.T @ Minv + J @ N.T @ dMinv
        if basis is not None:
            T, dT = basis[i]
            Z, dZ = T @ Z, dT @ Z + T @ dZ
        G = Z @ M @ Z.T
        dG = dZ @ M @ Z.T + Z @ dM @ Z.T + Z @ M @ dZ.T
        Jbar_i, dJbar_i = _inv_times(G, dG, Z @ M, dZ @ M + Z @ dM)
        kappa = J @ (N.T @ dq)
        Ns.append(N)
        Zs.append(Z)
        dZs.append(dZ)
        Jb.append(Jbar_i)
        dJb.append(dJbar_i)
        kap.append(kappa)
        ws.append(J @ dq - kappa)
    Z, dZ, Jbar, dJbar = np.vstack(Zs), np.vstack(dZs), np.vstack(Jb), np.vstack(dJb)
    Jbar_inv = Z.T
    Lambda = Z @ M @ Jbar_inv
    mu = Lambda @ (Jbar @ Minv @ C - dJbar) @ Jbar_inv
    v = Jbar @ dq
    tau_mu = Jbar.T @ ((mu - blkdiag(mu, dims)) @ v)
    return Hierarchy(dims, tuple(Ns), Z, dZ, Jbar, dJbar, Lambda, mu, v, tau_mu, tuple(kap), tuple(ws))
