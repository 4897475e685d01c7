"""Before any torque reaches a Franka arm: is the spec's robot the one on the other end?

- `check_q0(spec)`: q0 inside the FR3's joint ranges (Franka's datasheet values, the same as
  MuJoCo Menagerie's fr3.xml), before anything is sent; the move to q0 would otherwise stop
  at the range silently and the run go on from the wrong pose.
- `check_model(spec, robot)`: at the arm's current q, libfranka's own model (pylibfranka's
  `Robot.load_model()`: the mass matrix, and gravity when the robot provides it, both with the
  load the robot reports) against the spec's (Pinocchio, armature and robot.payload included;
  the load is set from the spec before, tankctl.tools.franka.load); refused beyond the MJCF check's tolerances
  (tankctl.tools.sim.plant.identity: 50 % relative), naming the largest difference. Measured on franky-sim (q = (0, 0, 0, -pi/2, 0, pi/2, pi/4)):
  panda_paper 3.6 %, fr3_paper 8.5 % (its armature, which the simulator's model leaves out),
  an xArm7 spec 302 %; franky-sim returns zero gravity, which is reported as not provided.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tankctl.errors import TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec
from tankctl.tools.sim.plant.model import plant_pinocchio_model
from tankctl.tools.sim.plant.identity import GRAVITY_TOL, MASS_TOL, model_dynamics, relative_differences

FR3_Q_MIN = np.array([-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159])  # [rad]
FR3_Q_MAX = np.array([2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159])


@dataclass(frozen=True)
class ModelMatch:
    q: np.ndarray  # where it was measured [rad]
    mass_rel: float
    gravity_rel: float | None  # None: the robot provides no gravity (all zeros)

    def summary(self) -> str:
        g = "gravity not provided by the robot" if self.gravity_rel is None else \
            f"gravity within {100 * self.gravity_rel:.3g} %"
        return f"libfranka's model against the spec's at the arm's q: mass matrix within {100 * self.mass_rel:.3g} %, {g}"


def check_q0(spec: Spec) -> None:
    """Refuse a q0 outside the FR3's joint ranges, naming the first such joint."""
    q0 = np.asarray(spec.q0, dtype=float)
    names = robot_for(spec.robot).joint_names
    for j in range(7):
        if not FR3_Q_MIN[j] <= q0[j] <= FR3_Q_MAX[j]:
            raise TankctlError(f"q0[{j}] = {q0[j]:.4g} rad ({names[j]}) is outside the FR3's joint {j + 1} range "
                               f"[{FR3_Q_MIN[j]:g}, {FR3_Q_MAX[j]:g}] rad: the arm cannot reach the spec's start; "
                               "nothing was sent")


def check_model(spec: Spec, robot) -> ModelMatch:
    """libfranka's model at the current state against the spec's; raises beyond the tolerances."""
    state = robot.read_once()
    lf = robot.load_model()
    q = np.asarray(state.q, dtype=float)
    M_robot = np.asarray(lf.mass(state), dtype=float).reshape(7, 7)
    g_robot = np.asarray(lf.gravity(state), dtype=float)
    model = plant_pinocchio_model(spec)  # with the spec's payload: the load set_load gave the robot
    mass, grav = relative_differences(M_robot, g_robot, *model_dynamics(model, model.createData(), q))
    match = ModelMatch(q, mass, grav if np.any(g_robot) else None)  # all zeros: the robot gives no gravity
    grav = match.gravity_rel
    if mass > MASS_TOL or (grav is not None and grav > GRAVITY_TOL):
        worst = (f"the mass matrix differs by {100 * mass:.3g} % (tolerance {100 * MASS_TOL:g} %)"
                 if grav is None or mass / MASS_TOL >= grav / GRAVITY_TOL
                 else f"gravity differs by {100 * grav:.3g} % (tolerance {100 * GRAVITY_TOL:g} %)")
        raise TankctlError(f"spec {spec.name!r} ({spec.robot.name}) is not the robot this talks to: {worst} at its "
                           f"current q; nothing was sent")
    return match
