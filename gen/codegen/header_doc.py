"""The header's description of what a controller was generated with: joints, tasks, gains.

Everything a user needs to fill q and xd and to recognise the gains without the spec at
hand; text only (C comment lines), deterministic number formatting.
"""

from __future__ import annotations

import numpy as np

from ..spec.robot import robot_for
from ..spec.model import Spec, Task


def comment_safe(text: str) -> str:
    """Text that cannot end a C block comment (names come from user files)."""
    return str(text).replace("*/", "* /").replace("\n", " ")


def _num(x: float) -> str:
    """The exact value (shortest round-trip form), without a trailing .0."""
    text = repr(float(x))
    return text[:-2] if text.endswith(".0") else text


def _gain(M: np.ndarray) -> str:
    """k (k I), diag(a, b, ...) or the full matrix, row by row."""
    d = np.diag(M)
    if np.array_equal(M, np.diag(d)):
        return _num(d[0]) if np.all(d == d[0]) else "diag(" + ", ".join(map(_num, d)) + ")"
    return "[" + "; ".join(", ".join(map(_num, row)) for row in M) + "]"


def _units(task: Task) -> tuple[str, str]:
    """(stiffness, damping) units of a task."""
    if task.type == "orientation" or (task.type == "joint" and not task.prismatic):
        return "Nm/rad", "Nms/rad"
    return "N/m", "Ns/m"


def joint_lines(spec: Spec) -> list[str]:
    robot = robot_for(spec.robot)
    unit = {"revolute": "rad", "prismatic": "m"}
    return [f"{k}: {comment_safe(name)} ({kind}, {unit[kind]})"
            for k, (name, kind) in enumerate(zip(robot.joint_names, robot.joint_kinds))]


def task_lines(spec: Spec) -> list[str]:
    out = []
    for k, t in enumerate(spec.tasks):
        target = comment_safe(t.frame or t.joint)
        out.append(f"{k + 1}. {t.name}: {t.type} ({target}), m = {t.dim}")
        if t.type == "position":
            rows = "; ".join("(" + ", ".join(_num(v) for v in row) + ")" for row in t.axes)
            out.append(f"     axes (rows, world frame): {rows}")
        ku, du = _units(t)
        gains = f"     K = {_gain(t.K)} {ku}, D = {_gain(t.D)} {du}"
        if t.saturation is not None:
            gains += f", saturation = {_num(t.saturation)} {'Nm' if ku.startswith('Nm') else 'N'}"
        if spec.method == "previous" and t.K_P is not None and k > 0:
            gains += f", K_P = {_num(t.K_P)} 1/s"
        if spec.method != "classical" and t.beta:
            gains += f", beta = {_num(t.beta)}"
        out.append(gains)
    return out
