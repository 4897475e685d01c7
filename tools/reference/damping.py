"""The sampled-damping limit, numerically (tools/docs/control-step.md, "Sampled damping").

Task i alone has mobility X_ii = J_i M^-1 J_i^T; its damper held over dt is stable for
the eigenvalues of dt X_ii D_i below 2. Above the spec's limit c the step scales D_i by
c / r_i with r_i = dt sqrt(tr((X_ii D_i)^2)).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from tankctl.spec.model import Task


def damper_ratio(J: np.ndarray, M: np.ndarray, D: np.ndarray, dt: float) -> float:
    """r = dt sqrt(tr((X D)^2)), X = J M^-1 J^T: an upper bound of dt lambda_max(X D) [1]."""
    return _ratio(J @ np.linalg.solve(M, J.T), D, dt)


def _ratio(X: np.ndarray, D: np.ndarray, dt: float) -> float:
    A = X.dot(D)
    return dt * float(np.sqrt(np.trace(A.dot(A))))


def damping_scales(tasks: tuple[Task, ...], Js, M: np.ndarray, dt: float, limit: float | None,
                   Minv: np.ndarray | None = None) -> list[float]:
    """Per task the factor in (0, 1] on D_i used this step; `Minv`: M^-1 if the caller has it."""
    if limit is None:
        return [1.0] * len(tasks)
    if Minv is None:
        Minv = np.linalg.inv(M)  # one inverse for every task's mobility X_ii
    out = []
    for t, J in zip(tasks, Js):
        r = _ratio(J.dot(Minv).dot(J.T), t.D, dt)
        out.append(limit / r if r > limit else 1.0)
    return out


def with_damping(tasks: tuple[Task, ...], scales) -> tuple[Task, ...]:
    """The tasks with D_i replaced by scale_i D_i (the damping in use)."""
    return tuple(t if f == 1.0 else dataclasses.replace(t, D=f * t.D) for t, f in zip(tasks, scales))
