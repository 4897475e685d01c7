"""The strict hierarchy on SX: recursive projectors and the decoupling torque tau_mu.

Basis (control-law.md §2): P_1 = I, A_i = J_i P_i M^-1 J_i^T, Jbar_i = A_i^-1 J_i P_i,
Z_i = J_i P_i M^-1, P_{i+1} = P_i - M^-1 P_i^T J_i^T Jbar_i, N_i = P_i^T. With this
basis the block-diagonal inertia has blocks Z_i M Z_i^T = A_i, so Jbar_i^T A_i = N_i J_i^T
and

    tau_mu = sum_i N_i J_i^T [Jbar_i M^-1 C r_i - (dJbar_i/dt) r_i],  r_i = dq - Z_i^T Jbar_i dq

needs only one directional derivative of Jbar_i per task (forward AD along dq), never the
full dJbar/dt.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .linalg import chol_solve, cholesky, spd_inverse


@dataclass
class Hierarchy:
    N: list[ca.SX]  # N_i [n x n]
    kappa: list[ca.SX]  # kappa_i = J_i N_i^T dq  [m_i]
    tau_mu: ca.SX  # [n]
    kinetic: ca.SX  # 1/2 dq^T M dq [J]


def hierarchy(M: ca.SX, C: ca.SX, Js: list[ca.SX], q: ca.SX, dq: ca.SX) -> Hierarchy:
    n = M.shape[0]
    L = cholesky(M)
    Minv = chol_solve(L, ca.SX.eye(n))
    Minv = 0.5 * (Minv + Minv.T)
    P = ca.SX.eye(n)
    w = ca.SX.sym("w", n)  # stand-in for r_i while differentiating Jbar_i(q) w along dq
    Ns, kappas = [], []
    tau_mu = ca.SX.zeros(n)
    for J in Js:
        JP = J @ P
        Z = JP @ Minv
        Jbar = spd_inverse(Z @ J.T) @ JP
        v = Jbar @ dq
        r = dq - Z.T @ v
        dJbar_r = ca.substitute(ca.jtimes(Jbar @ w, q, dq), w, r)
        N = P.T
        tau_mu += N @ (J.T @ (Jbar @ (Minv @ (C @ r)) - dJbar_r))
        Ns.append(N)
        kappas.append(JP @ dq)
        P = P - Minv @ (P.T @ (J.T @ Jbar))
    return Hierarchy(Ns, kappas, tau_mu, 0.5 * ca.dot(dq, M @ dq))
