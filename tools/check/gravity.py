"""Torque bounds below gravity: a joint whose `limits.torque` bound is smaller than the
gravity torque |g_j(q)| it must hold cannot keep the arm at q, whatever the tasks ask.

The sampled-loop check sees such a joint only as an unstable mode (its clipped torque has
no derivative), and a run shows it as a collapse; this names the joint, the configuration
and both torques instead. g(q) is the model's (Pinocchio's computeGeneralizedGravity),
the torque the step's gravity compensation commands; a payload or a plant that is not the
model moves it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec


@dataclass(frozen=True)
class Shortfall:
    joint: str
    where: str  # "q0", "end of scenario segment 1", ...
    gravity_Nm: float  # |g_j(q)|
    bound_Nm: float  # limits.torque of the joint

    def line(self) -> str:
        return (f"joint {self.joint}'s torque bound {self.bound_Nm:.4g} Nm is below its gravity torque "
                f"{self.gravity_Nm:.4g} Nm at {self.where}")


def gravity_shortfalls(spec: Spec, configurations: list[tuple[str, np.ndarray]]) -> list[Shortfall]:
    """Per labelled configuration, the joints whose bound is below |g_j(q)| (none without a torque bound)."""
    bound = None if spec.limits is None else spec.limits.torque
    if bound is None:
        return []
    from tankctl.tools.sim.plant.model import plant_pinocchio_model

    robot = robot_for(spec.robot)
    model = plant_pinocchio_model(spec)  # with the spec's payload, if any: its weight counts
    data = model.createData()
    out = []
    for where, q in configurations:
        g = np.abs(pin.computeGeneralizedGravity(model, data, np.asarray(q, dtype=float)))
        out += [Shortfall(robot.joint_names[j], where, float(g[j]), float(bound[j]))
                for j in np.nonzero(g > bound)[0]]
    return out


def remedy(shortfalls: list[Shortfall]) -> str:
    """One line: the joints, their worst shortfall, and what to change."""
    worst: dict[str, Shortfall] = {}
    for s in shortfalls:
        if s.joint not in worst or s.gravity_Nm - s.bound_Nm > worst[s.joint].gravity_Nm - worst[s.joint].bound_Nm:
            worst[s.joint] = s
    what = "; ".join(s.line() for s in worst.values())
    return (f"{what}: the arm cannot hold itself there and sags whatever the tasks ask; "
            "raise limits.torque of " + ", ".join(worst) + " (the drive's datasheet value) or start from a q0 "
            "that needs less")
