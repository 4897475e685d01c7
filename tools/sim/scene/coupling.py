"""How far a press on a lower-priority task moves the tasks above it, at rest (the static
coupling of the hierarchy; tools/docs/control-step.md, "Commanded forces").

The step applies task i's force through its null-space projector, P_i J_i^T F_i (P_1 = I;
P_i = I - J_A^T (J_A M^-1 J_A^T)^-1 J_A M^-1 with J_A the tasks above i stacked), so the
controller's own command never pushes a higher task. The table's reaction is not projected:
it acts as J_c^T f on the joints. At rest the torques balance,

    sum_i P_i J_i^T F_i + J_c^T f = 0,

and since P_c J_c^T F_c differs from J_c^T F_c by terms in the higher tasks' rows, the
higher tasks' springs take the difference: they deflect, by e_i = -K_i^-1 F_i, whatever
the gains of the pressing task. With the stacked Jacobian square and regular (the tasks'
dimensions sum to n, the hierarchy's own condition) the balance is n equations in the
other tasks' forces and the reaction f, given the pressing task's force F_c (spring plus
command: at rest, minus the reaction along its coordinates).

The prediction holds for frictionless contact along the pressing task's own coordinates, a
full hierarchy (alpha = sigma = 1), springs inside their linear range and the model's
dynamics; the panda_press example measures 2.74 mm against 2.74 mm predicted.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from tankctl.spec.load import robot_for, task_jacobians_numeric
from tankctl.spec.model import Spec
from tankctl.tools.reference.hierarchy import augmented_projector


def static_coupling(spec: Spec, q: np.ndarray, pressing: int, F_pressing: np.ndarray) -> dict[str, np.ndarray]:
    """{task name: predicted x - x_d [task units]} of every other task when task `pressing`
    is held still by a frictionless contact along its coordinates with total task force
    F_pressing (spring + command) [N or Nm], at rest at q; the model's M and Jacobians."""
    robot = robot_for(spec.robot)
    model, data = robot.model, robot.model.createData()
    M = pin.crba(model, data, np.asarray(q, dtype=float))
    M = np.triu(M) + np.triu(M, 1).T
    Js = task_jacobians_numeric(robot, spec.tasks, np.asarray(q, dtype=float))
    P = [augmented_projector(M, np.vstack(Js[:i])) if i else np.eye(M.shape[0]) for i in range(len(Js))]
    others = [i for i in range(len(Js)) if i != pressing]
    # unknowns: the other tasks' forces, then the reaction along the pressing task's coordinates
    A = np.hstack([P[i] @ Js[i].T for i in others] + [Js[pressing].T])
    b = -P[pressing] @ Js[pressing].T @ np.asarray(F_pressing, dtype=float)
    x = np.linalg.solve(A, b)
    out, k = {}, 0
    for i in others:
        m = Js[i].shape[0]
        out[spec.tasks[i].name] = -np.linalg.solve(spec.tasks[i].K, x[k:k + m])
        k += m
    return out
