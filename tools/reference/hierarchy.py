"""The strict hierarchy at one sample: projectors N_i, null-space bases Z_i, J_bar, Lambda,
mu, tau_mu and the velocity split kappa_i / w_i (control-law.md sections 1-2).

Basis: Z_1 = Lambda_1 J_1 M^-1, Z_i = J_i N_i^T M^-1 (i >= 2), optionally left-multiplied
by invertible T_i (with rate dT_i/dt) to test basis invariance. Then
J_bar_i = (Z_i M Z_i^T)^-1 Z_i M, J_bar^-1 = [Z_1^T ... Z_r^T], Lambda = Z M Z^T.

dZ/dt is propagated analytically with the product and inverse rules through these
formulas, from dM/dt = C + C^T, d(M^-1)/dt = -M^-1 dM/dt M^-1 and Pinocchio's dJ_i/dt;
no solve is differentiated numerically. mu = Lambda (J_bar M^-1 C - dJ_bar/dt) J_bar^-1
is evaluated as Z C Z^T + Z M dZ^T: with J_bar^-1 = Z^T, dJ_bar J_bar^-1 = -J_bar dZ^T and
Lambda J_bar = Z M, the two are equal (tests/test_reference.py holds them equal with
dJ_bar/dt from `jbar_rate`, and that rate against finite differences).
Each m x m system is inverted once and its inverse reused for the value and the rate.
Units: task velocities [m/s, rad/s], torques [Nm].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


def _inv_times(A: np.ndarray, dA: np.ndarray, B: np.ndarray, dB: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """X = A^-1 B and dX/dt = A^-1 (dB - dA X), with one inverse of the small matrix A."""
    A_inv = np.linalg.inv(A)
    X = A_inv @ B
    return X, A_inv @ (dB - dA @ X)


@dataclass(frozen=True)
class Hierarchy:
    dims: tuple[int, ...]  # m_i
    N: tuple[np.ndarray, ...]  # (n, n) projectors N_i (N_1 = I)
    Z: np.ndarray  # (n, n) stacked Z_i rows = J_bar^-T
    dZ: np.ndarray  # (n, n) dZ/dt
    Jbar: np.ndarray  # (n, n) stacked J_bar_i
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


def hierarchy(
    M: np.ndarray,
    C: np.ndarray,
    Js: Sequence[np.ndarray],
    dJs: Sequence[np.ndarray],
    dq: np.ndarray,
    basis: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
    Minv: np.ndarray | None = None,
) -> Hierarchy:
    """Build the hierarchy from M, C (dM/dt = C + C^T), task Jacobians J_i and dJ_i/dt.

    `basis`, if given, is one (T_i, dT_i/dt) per level: Z_i is replaced by T_i Z_i.
    `Minv`: M^-1 if the caller has it (symmetric).

    Level by level with P_i = N_i^T M^-1 (symmetric; P_1 = M^-1): Z~_i = J_i P_i and
    P_i+1 = P_i - Z~_i^T (Z~_i J_i^T)^-1 Z~_i, the block form of the augmented projector
    N_i+1 = I - Ja^T (Ja M^-1 Ja^T)^-1 Ja M^-1 of the stacked Jacobians Ja of levels 1..i
    (tests/test_reference.py checks N_i against that definition). Z_1 = (Z~_1 J_1^T)^-1 Z~_1
    = Lambda_1 J_1 M^-1, Z_i = Z~_i for i >= 2; N_i = M P_i. Without a basis, J_bar_i has
    a closed form: J_bar_1 = J_1 and J_bar_i = (Z~_i J_i^T)^-1 Z~_i M, since P_i M P_i = P_i
    makes Z_i M Z_i^T = Z~_i J_i^T (tests/test_reference.py checks J_bar J_bar^-1 = I and
    Lambda block diagonal; a basis takes the general solve). ndarray.dot: half the call
    overhead of @ on matrices this small.
    """
    n = M.shape[0]
    dims = tuple(J.shape[0] for J in Js)
    if sum(dims) != n:
        raise ValueError(f"task dimensions {dims} must sum to n = {n}")
    dM = C + C.T
    if Minv is None:
        Minv = np.linalg.inv(M)
        Minv = 0.5 * (Minv + Minv.T)
    P, dP = Minv, -Minv.dot(dM).dot(Minv)  # P_1 = M^-1 and its rate
    Z, dZ, Jbar = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    Ns, kap, ws, start = [], [], [], 0
    for i, (J, dJ) in enumerate(zip(Js, dJs)):
        rows = slice(start, start + dims[i])
        N = np.eye(n) if i == 0 else M.dot(P)
        Zt, dZt = J.dot(P), dJ.dot(P) + J.dot(dP)  # J_i P_i and its rate
        A, dA = Zt.dot(J.T), dZt.dot(J.T) + Zt.dot(dJ.T)
        B, dB = _inv_times(A, dA, Zt, dZt)  # (J_i P_i J_i^T)^-1 J_i P_i
        Z_i, dZ_i = (B, dB) if i == 0 else (Zt, dZt)
        kappa = J.dot(dq) if i == 0 else Zt.dot(M.dot(dq))  # J_i N_i^T dq
        if i + 1 < len(Js):
            P, dP = P - Zt.T.dot(B), dP - dZt.T.dot(B) - Zt.T.dot(dB)
        if basis is None:  # J_bar_i = (Z_i M Z_i^T)^-1 Z_i M in closed form: J_1, and B M for i >= 2 (P M P = P)
            Jbar[rows] = J if i == 0 else B.dot(M)
        else:
            T, dT = basis[i]
            Z_i, dZ_i = T.dot(Z_i), dT.dot(Z_i) + T.dot(dZ_i)
            ZM = Z_i.dot(M)
            Jbar[rows] = np.linalg.solve(ZM.dot(Z_i.T), ZM)
        Z[rows], dZ[rows] = Z_i, dZ_i
        Ns.append(N)
        kap.append(kappa)
        ws.append(J.dot(dq) - kappa)
        start += dims[i]
    ZM = Z.dot(M)
    Lambda = ZM.dot(Z.T)
    mu = Z.dot(C).dot(Z.T) + ZM.dot(dZ.T)  # = Lambda (J_bar M^-1 C - dJ_bar/dt) J_bar^-1, see the module docstring
    v = Jbar.dot(dq)
    tau_mu = Jbar.T.dot((mu - blkdiag(mu, dims)).dot(v))
    return Hierarchy(dims, tuple(Ns), Z, dZ, Jbar, Lambda, mu, v, tau_mu, tuple(kap), tuple(ws))


def augmented_projector(M: np.ndarray, Ja: np.ndarray) -> np.ndarray:
    """N = I - Ja^T (Ja M^-1 Ja^T)^-1 Ja M^-1 straight from its definition, for the tests."""
    Minv = np.linalg.inv(M)
    return np.eye(M.shape[0]) - Ja.T @ np.linalg.solve(Ja @ Minv @ Ja.T, Ja @ Minv)


def jbar_rate(h: Hierarchy, M: np.ndarray, C: np.ndarray) -> np.ndarray:
    """dJ_bar/dt (n x n) by the product and inverse rules through J_bar_i = G_i^-1 Z_i M,
    G_i = Z_i M Z_i^T: for the tests, which check it against finite differences and mu's
    first form."""
    dM = C + C.T
    rows = []
    for b in h.blocks:
        Z, dZ = h.Z[b], h.dZ[b]
        G = Z @ M @ Z.T
        dG = dZ @ M @ Z.T + Z @ dM @ Z.T + Z @ M @ dZ.T
        rows.append(_inv_times(G, dG, Z @ M, dZ @ M + Z @ dM)[1])
    return np.vstack(rows)
