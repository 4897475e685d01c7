"""The strict hierarchy on SX as a block LDL^T factorisation, with tau_mu in closed form.

With the stacked task Jacobian J (n x n, invertible since sum m_i = n), B = J M^-1 and

    X = J M^-1 J^T = L D L^T      (L unit block-lower, D = blkdiag(D_i), blocks m_i)

the recursive null-space construction is block Gaussian elimination of X: with the
basis Jbar = D^-1 L^-1 J one gets

    sum_i N_i J_i^T F_i = J^T L^-T F,      kappa = L^-1 xdot,      Lambda = D.

Substituting dM/dt = C + C^T into mu = Lambda (Jbar M^-1 C - dJbar/dt) Jbar^-1 gives
mu = Y - blkdiag(Y + Y^T) - strictlower(Y + Y^T) with Y = L^-1 (B C - dJ/dt) B^T L^-T,
so the part of mu that tau_mu uses needs no time derivative of L, D or M at all:

    mu - blkdiag(mu) = U - U^T,  U = strictly-upper blocks of Y = (Bt C - dJt) Bt^T,
    Bt = L^-1 B, dJt = L^-1 dJ,
    tau_mu = J^T L^-T D^-1 (U - U^T) D^-1 kappa.

Only m_i x m_i inverses, one Cholesky of M, and n x n products.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .linalg import back_solve, chol_solve, cholesky, forward_solve, gram


@dataclass
class Hierarchy:
    blocks: list[slice]  # rows of each task in the stacked vectors
    kappa: list[ca.SX]  # kappa_i = J_i N_i^T dq  [m_i]
    tau_mu: ca.SX  # [n]
    tau_mu_norm2: ca.SX  # tau_mu^T M^-1 tau_mu = y^T D y (tau_mu = J^T L^-T y, J M^-1 J^T = L D L^T) [Nm^2/(kg m^2)]
    kinetic: ca.SX  # 1/2 dq^T M dq [J]
    conditioning: ca.SX  # rho = min_j pivot_j / X_jj of X = J M^-1 J^T, in task order
    mobility: list[ca.SX]  # X_ii = J_i M^-1 J_i^T, the inverse task inertia of each task alone
    _L: ca.SX  # unit block-lower factor of J M^-1 J^T
    _J: ca.SX  # stacked task Jacobian

    def projected(self, F: list[ca.SX]) -> ca.SX:
        """sum_i N_i J_i^T F_i for per-task forces F_i: J^T L^-T F."""
        return self._J.T @ _unit_lower_solve_T(self._L, ca.vertcat(*F), self.blocks)


# The decoupling torque tau_mu does no work in continuous time (dq^T tau_mu = 0), so any factor
# on it keeps passivity; held over a sample it does: near a singular hierarchy it grows as the
# inverse of the pivots and, at speed, turns the velocity within one sample (a sampled-loop
# instability the tank cannot pay). The step applies s_mu tau_mu with
# dt ||tau_mu||_{M^-1} <= C_MU ||dq||_M (tools/docs/control-step.md, "Near singularities").
C_MU = 0.2


def sampled_coupling_scale(H: Hierarchy, dt: ca.SX) -> ca.SX:
    """s_mu in (0, 1]: 1 unless dt^2 tau_mu^T M^-1 tau_mu > C_MU^2 dq^T M dq, then the factor
    that makes the two equal."""
    need, allowed = dt * dt * H.tau_mu_norm2, C_MU * C_MU * 2.0 * H.kinetic
    return ca.if_else(need > allowed, ca.sqrt(allowed / need), 1.0)


def _unit_lower_solve(L: ca.SX, b: ca.SX, blocks: list[slice]) -> ca.SX:
    """L^-1 b for unit block-lower L (forward substitution by blocks)."""
    out = []
    for i, bi in enumerate(blocks):
        acc = b[bi, :]
        for k in range(i):
            acc = acc - L[bi, blocks[k]] @ out[k]
        out.append(acc)
    return ca.vertcat(*out)


def _unit_lower_solve_T(L: ca.SX, b: ca.SX, blocks: list[slice]) -> ca.SX:
    """L^-T b (back substitution by blocks)."""
    r = len(blocks)
    out: list = [None] * r
    for i in reversed(range(r)):
        acc = b[blocks[i], :]
        for k in range(i + 1, r):
            acc = acc - L[blocks[k], blocks[i]].T @ out[k]
        out[i] = acc
    return ca.vertcat(*out)


def block_ldlt(X: ca.SX, blocks: list[slice]) -> tuple[ca.SX, list[ca.SX], list[ca.SX], ca.SX]:
    """X = L D L^T: L unit block-lower, D_i^-1 per block, and rho = min_j pivot_j / X_jj.

    The pivots are those of the Cholesky factor of each D_i, i.e. of the scalar LDL^T of
    X in task order: the fraction of row j's mobility left after the rows above it.
    """
    n = X.shape[0]
    L = ca.SX.eye(n)
    D, Dinv, ratios = [], [], []
    for i, bi in enumerate(blocks):
        Di = X[bi, bi]
        for k in range(i):
            Di = Di - L[bi, blocks[k]] @ D[k] @ L[bi, blocks[k]].T
        Di = 0.5 * (Di + Di.T)
        piv: list = []
        Li = cholesky(Di, piv)
        D.append(Di)
        Dinv.append(chol_solve(Li, ca.SX.eye(Di.shape[0])))
        for j, p in enumerate(piv):
            row = bi.start + j
            ratios.append(p / ca.fmax(X[row, row], 1e-300))
        for j in range(i + 1, len(blocks)):
            bj = blocks[j]
            Xji = X[bj, bi]
            for k in range(i):
                Xji = Xji - L[bj, blocks[k]] @ D[k] @ L[bi, blocks[k]].T
            L[bj, bi] = Xji @ Dinv[i]
    rho = ratios[0]
    for r in ratios[1:]:
        rho = ca.fmin(rho, r)
    return L, D, Dinv, rho


def hierarchy(M: ca.SX, C: ca.SX, Js: list[ca.SX], dJs: list[ca.SX], dq: ca.SX) -> Hierarchy:
    """Projectors and tau_mu for tasks with Jacobians Js and their time derivatives dJs."""
    blocks, k = [], 0
    for J in Js:
        blocks.append(slice(k, k + J.shape[0]))
        k += J.shape[0]
    J, dJ = ca.vertcat(*Js), ca.vertcat(*dJs)
    LM = cholesky(M)
    G = forward_solve(LM, J.T)  # L_M^-1 J^T: X = G^T G needs only this half of M^-1 J^T
    B = back_solve(LM, G).T  # J M^-1
    X = gram(G)  # J M^-1 J^T
    L, _, Dinv, rho = block_ldlt(X, blocks)
    xdot = J @ dq
    kappa = _unit_lower_solve(L, xdot, blocks)
    # Y = L^-1 (B C - dJ) B^T L^-T = (Bt C - dJt) Bt^T with Bt = L^-1 B, dJt = L^-1 dJ; only
    # its strictly upper blocks U are used, so only those are formed.
    Bt, dJt = _unit_lower_solve(L, B, blocks), _unit_lower_solve(L, dJ, blocks)
    P = [Bt[b, :] @ C - dJt[b, :] for b in blocks[:-1]]  # block rows of Bt C - dJt
    U = {(i, j): P[i] @ Bt[bj, :].T for i in range(len(P)) for j, bj in enumerate(blocks) if j > i}
    # (U - U^T) D^-1 kappa
    Dk = [Dinv[i] @ kappa[b] for i, b in enumerate(blocks)]
    y, accs = [], []
    for i, bi in enumerate(blocks):
        acc = ca.SX.zeros(bi.stop - bi.start)
        for j in range(len(blocks)):
            if j > i:
                acc += U[i, j] @ Dk[j]
            elif j < i:
                acc -= U[j, i].T @ Dk[j]
        accs.append(acc)
        y.append(Dinv[i] @ acc)
    tau_mu = J.T @ _unit_lower_solve_T(L, ca.vertcat(*y), blocks)
    # tau_mu^T M^-1 tau_mu = y^T L^-1 X L^-T y = y^T D y = sum_i acc_i^T D_i^-1 acc_i = sum_i acc_i^T y_i
    norm2 = sum((ca.dot(a, yi) for a, yi in zip(accs, y)), ca.SX(0.0))
    return Hierarchy(blocks, [kappa[b] for b in blocks], tau_mu, norm2, 0.5 * ca.dot(dq, M @ dq), rho,
                     [X[b, b] for b in blocks], L, J)
