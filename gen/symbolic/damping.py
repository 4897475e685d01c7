"""Sampled-damping limit on SX (tools/docs/control-step.md, "Sampled damping").

An explicit damper held over a sample, on a mass m, is stable only for dt d / m < 2. Per
task the mass seen by F_i is the inverse of its mobility X_ii = J_i M^-1 J_i^T (exact
when the hierarchy is ceded, conservative under it, where the decoupled mobility is
smaller). The step measures r_i = dt |X_ii D_i|_F (>= the largest eigenvalue of
dt X_ii D_i) and, above the limit c, uses D_i c / r_i instead of D_i. A smaller damping
only dissipates less: passivity is untouched.
"""

from __future__ import annotations

import casadi as ca



def limited_damping(Ds: list[ca.SX], mobility: list[ca.SX], dt: ca.SX,
                    limit: ca.SX) -> tuple[list[ca.SX], list[ca.SX]]:
    """Per task the damping matrix in use [Ns/m, Nms/rad] and its factor in (0, 1]
    (limit <= 0: off)."""
    out, scales = [], []
    for D, X in zip(Ds, mobility):
        A = X @ D
        ratio = dt * ca.sqrt(ca.sum1(ca.sum2(A * A.T)))  # dt sqrt(tr((X D)^2))
        f = ca.if_else(ca.logic_and(limit > 0, ratio > limit), limit / ratio, 1.0)
        out.append(f * D)
        scales.append(f)
    return out, scales
