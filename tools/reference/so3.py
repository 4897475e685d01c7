"""Rotation helpers on SO(3), numpy only.

Conventions: R maps vectors from a body frame to the world frame; angular velocities
are world-frame (spatial) vectors w with dR/dt = [w]x R. Angles in rad.
"""

from __future__ import annotations

import math

import numpy as np


def skew(w: np.ndarray) -> np.ndarray:
    """[w]x, the 3x3 skew matrix with [w]x a = w x a."""
    x, y, z = (float(c) for c in w)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vex(S: np.ndarray) -> np.ndarray:
    """w with S = [w]x for a skew S (the skew part of S is used: vex((S - S^T)/2))."""
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def sin_axis_and_cos(R_e: np.ndarray) -> tuple[np.ndarray, float]:
    """u = vex((R_e - R_e^T)/2) (= sin(theta) * axis) and c = (tr R_e - 1)/2 (= cos(theta))."""
    return vex(R_e), 0.5 * (float(np.trace(R_e)) - 1.0)


def angle(R_e: np.ndarray) -> float:
    """Rotation angle theta in [0, pi] of R_e, as atan2(|u|, c)."""
    u, c = sin_axis_and_cos(R_e)
    return math.atan2(math.sqrt(float(u.dot(u))), c)


def exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([phi]x) = I + a [phi]x + b [phi]x^2, theta = |phi|,
    a = sin(theta)/theta, b = 2 sin^2(theta/2)/theta^2 (a = 1, b = 1/2 at theta = 0)."""
    theta = float(np.linalg.norm(phi))
    if theta == 0.0:
        a, b = 1.0, 0.5
    else:
        a = math.sin(theta) / theta
        b = 2.0 * math.sin(0.5 * theta) ** 2 / theta**2
    P = skew(phi)
    return np.eye(3) + a * P + b * (P @ P)
