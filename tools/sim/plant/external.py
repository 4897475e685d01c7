"""An independently written MJCF of the robot as the plant (e.g. MuJoCo Menagerie's arm).

`load_plant_mjcf(spec, path)` compiles the file and matches the controller's joints
(`robot_for(spec.robot).joint_names`, the order of q) to the file's joints by name.
So that only the controller's torque acts on the joints (through `qfrc_applied`):
- actuation is disabled (`mjDSBL_ACTUATION`): the file's motors, position servos and
  their feedback produce no force;
- gravity compensation of bodies (`body_gravcomp`) is set to 0;
- contacts are disabled, as in the model-derived plant.
The file's joint damping, armature, frictionloss, springs and limits stay: they are the
plant. Every joint of the file must be one of the controller's (a gripper's finger
joints: remove them, or lock them in the robot model too and drop them from the file).
The integrator is RK4 at the spec's sample time, like the model-derived plant.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tankctl.errors import TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec


def load_plant_mjcf(spec: Spec, path: str | Path):
    """A PlantModel of the MJCF at `path` for `spec`'s robot (see the module docstring).

    Raises TankctlError when the file does not compile, a controller joint is missing
    or of another kind, or the file has joints the controller does not know.
    """
    import mujoco

    from .records import PlantModel

    path = Path(path)
    try:
        m = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        raise TankctlError(f"plant MJCF {path}: MuJoCo rejected it: {exc}") from None
    robot = robot_for(spec.robot)
    names = robot.joint_names
    file_joints = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
    missing = [nm for nm in names if nm not in file_joints]
    if missing:
        raise TankctlError(
            f"plant MJCF {path}: no joint named {', '.join(map(repr, missing))}; its joints are "
            f"{', '.join(map(repr, file_joints)) or 'none'}, the controller's are {', '.join(map(repr, names))} "
            "(joints are matched by name)")
    extra = [nm for nm in file_joints if nm not in names]
    if extra:
        raise TankctlError(
            f"plant MJCF {path}: joints {', '.join(map(repr, extra))} are not in the controller's model "
            f"({', '.join(map(repr, names))}); remove them from the file or add them to the robot")
    jnt = np.array([file_joints.index(nm) for nm in names])
    kinds = {0: None, 1: None, 2: "slide", 3: "hinge"}  # mjtJoint: free, ball, slide, hinge
    model = robot.model
    for j, nm in zip(jnt, names):
        want = "slide" if model.joints[model.getJointId(nm)].shortname().startswith("JointModelP") else "hinge"
        got = kinds[int(m.jnt_type[j])]
        if got != want:
            raise TankctlError(f"plant MJCF {path}: joint {nm!r} is {got or 'a free/ball joint'}, "
                               f"the controller's is {want}")
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION) | int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    m.body_gravcomp[:] = 0.0
    m.opt.integrator = int(mujoco.mjtIntegrator.mjINT_RK4)
    return PlantModel(m, np.asarray(m.jnt_dofadr[jnt]), np.asarray(m.jnt_qposadr[jnt]), jnt, str(path))
