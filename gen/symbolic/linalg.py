"""Small dense linear algebra on CasADi SX, written out so that every step is plain arithmetic.

CasADi's own `solve` on SX expands a symbolic QR; a Cholesky factor written here is
cheaper, and keeps `jtimes` (forward AD) through it simple.
"""

from __future__ import annotations

import casadi as ca


def reciprocal(d: ca.SX) -> ca.SX:
    """1/d, to multiply by: one division per pivot instead of one per entry.

    Written 2/(2d) (exactly 1/d in floating point) because CasADi folds s * (1/d) back into
    s / d, and a division costs several products.
    """
    return 2.0 / (d + d)


def cholesky(A: ca.SX, pivots: list | None = None) -> ca.SX:
    """Lower-triangular L with A = L L^T, for a symmetric positive definite SX matrix.

    If `pivots` is a list, the values under each square root (L_jj^2, negative when A
    is not positive definite) are appended to it.
    """
    n = A.shape[0]
    L = ca.SX.zeros(n, n)
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if pivots is not None:
            pivots.append(s)
        L[j, j] = ca.sqrt(s)
        inv = reciprocal(L[j, j])
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s * inv
    return L


def forward_solve(L: ca.SX, B: ca.SX) -> ca.SX:
    """L^-1 B for lower-triangular L (forward substitution)."""
    n, cols = L.shape[0], B.shape[1]
    inv = [reciprocal(L[i, i]) for i in range(n)]  # shared by every column
    Y = ca.SX.zeros(n, cols)
    for c in range(cols):
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * Y[k, c]
            Y[i, c] = s * inv[i]
    return Y


def back_solve(L: ca.SX, Y: ca.SX) -> ca.SX:
    """L^-T Y for lower-triangular L (back substitution)."""
    n, cols = L.shape[0], Y.shape[1]
    inv = [reciprocal(L[i, i]) for i in range(n)]
    X = ca.SX.zeros(n, cols)
    for c in range(cols):
        for i in reversed(range(n)):
            s = Y[i, c]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, c]
            X[i, c] = s * inv[i]
    return X


def chol_solve(L: ca.SX, B: ca.SX) -> ca.SX:
    """Solve (L L^T) X = B by forward and back substitution."""
    return back_solve(L, forward_solve(L, B))


def gram(G: ca.SX) -> ca.SX:
    """G^T G, each entry below the diagonal computed once and mirrored (exactly symmetric)."""
    n = G.shape[1]
    X = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(i + 1):
            X[i, j] = ca.dot(G[:, i], G[:, j])
            X[j, i] = X[i, j]
    return X


def vex(S: ca.SX) -> ca.SX:
    """w with S = [w]x for the skew part of a 3x3 matrix S (assumed skew)."""
    return ca.vertcat(S[2, 1], S[0, 2], S[1, 0])


def skew(w: ca.SX) -> ca.SX:
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def so3_exp(phi: ca.SX) -> ca.SX:
    """Rodrigues: exp([phi]x) = I + a [phi]x + b [phi]x^2, a = sin t / t, b = 2 sin^2(t/2) / t^2."""
    theta = ca.sqrt(ca.dot(phi, phi))
    safe = ca.if_else(theta > 0, theta, 1.0)
    a = ca.if_else(theta > 0, ca.sin(theta) / safe, 1.0)
    b = ca.if_else(theta > 0, 2.0 * ca.sin(0.5 * theta) ** 2 / (safe * safe), 0.5)
    W = skew(phi)
    return ca.SX.eye(3) + a * W + b * (W @ W)
