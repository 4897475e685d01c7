"""The spec's payload as a Franka arm's load: set with `set_load`, read back before any torque.

A Franka robot compensates gravity itself, with its own model of the arm, the hand and the
load set by `Robot.set_load(m, F_x_Cload, I_load)`: mass [kg], centre of mass in the flange
frame F [m], inertia about the centre of mass in F's axes [kg m^2], 9 entries column-major.
`tankctl franka` sends τ − g(q), g of the controller's model carrying the spec's payload
(robot.payload), so the robot's gravity and the one taken out agree only if the robot's load
is the spec's payload. Both are set from the spec: `flange_load(spec)` writes robot.payload
in the flange frame (a spec without a payload gives the zero load), `set_and_verify` sends it
and reads the robot state until it reports it, refusing (nothing is sent in torque) when it
does not.

The flange is the frame named `*link8` of the spec's robot (libfranka's F: fr3_link8 /
panda_link8); the payload's frame must be fixed to the same joint (joint 7) — a frame fixed
elsewhere moves relative to the flange and is no load libfranka can carry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tankctl.errors import TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec

FLANGE_SUFFIX = "link8"
# The robot state carries the load as float32: relative error <= 6e-8; the readback must agree
# to READBACK_REL of the value's size, plus READBACK_ABS for entries that are zero.
READBACK_REL, READBACK_ABS = 1e-6, 1e-7
READBACK_STATES = 100  # states read after set_load before a load that never shows is refused


@dataclass(frozen=True)
class FrankaLoad:
    mass_kg: float
    com_flange_m: tuple[float, float, float]  # F_x_Cload: centre of mass in the flange frame
    inertia_flange_kgm2: tuple[float, ...]  # I_load: about the com, flange axes, column-major 3 x 3
    flange: str  # the flange frame's name in the spec's model

    def summary(self) -> str:
        c = ", ".join(f"{x:.4g}" for x in self.com_flange_m)
        return f"{self.mass_kg:g} kg, centre of mass ({c}) m in {self.flange}"


def flange_frame(spec: Spec) -> tuple[int, str]:
    """(frame id, name) of the spec's flange frame (the one frame named *link8)."""
    model = robot_for(spec.robot).model
    names = [f.name for f in model.frames if f.name.endswith(FLANGE_SUFFIX)]
    if len(names) != 1:
        found = ", ".join(names) or "none"
        raise TankctlError(f"spec {spec.name!r}: the robot needs exactly one flange frame named '*{FLANGE_SUFFIX}' "
                           f"(libfranka's F) to set its load; found {found}")
    return model.getFrameId(names[0]), names[0]


def flange_load(spec: Spec) -> FrankaLoad:
    """robot.payload in the flange frame (zero without a payload)."""
    pl = spec.payload
    if pl is None or pl.mass_kg == 0.0:  # the zero load is the same in every frame
        return FrankaLoad(0.0, (0.0, 0.0, 0.0), (0.0,) * 9, "the flange")
    fid, fname = flange_frame(spec)
    robot = robot_for(spec.robot)
    model = robot.model
    flange, frame = model.frames[fid], model.frames[robot.frame_id(pl.frame)]
    if frame.parentJoint != flange.parentJoint:
        raise TankctlError(f"robot.payload.frame {pl.frame!r} is fixed to joint {frame.parentJoint}, the flange "
                           f"{fname!r} to joint {flange.parentJoint}: a Franka load must be fixed to the flange; "
                           f"use {fname!r} or a frame fixed to it")
    # Both placements are in the same joint's frame: F_X_P = (J_X_F)^-1 J_X_P.
    F_X_P = flange.placement.inverse() * frame.placement
    xx, xy, xz, yy, yz, zz = pl.inertia_kgm2
    I_P = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    R = F_X_P.rotation
    com_F = F_X_P.act(np.asarray(pl.com_m, dtype=float))
    I_F = R @ I_P @ R.T
    return FrankaLoad(float(pl.mass_kg), tuple(float(x) for x in com_F),
                      tuple(float(x) for x in I_F.flatten(order="F")), fname)


def _close(robot_value, ours) -> bool:
    a, b = np.asarray(robot_value, dtype=float).ravel(), np.asarray(ours, dtype=float).ravel()
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= READBACK_REL * np.abs(b) + READBACK_ABS))


def state_has_load(state, load: FrankaLoad) -> bool:
    """True if the robot state reports `load` (m_load, F_x_Cload, I_load) to float32 rounding."""
    return (_close([state.m_load], [load.mass_kg]) and _close(state.F_x_Cload, load.com_flange_m)
            and _close(state.I_load, load.inertia_flange_kgm2))


def describe_state_load(state) -> str:
    c = ", ".join(f"{x:.4g}" for x in state.F_x_Cload)
    return f"{float(state.m_load):.4g} kg at ({c}) m"


def set_and_verify(robot, load: FrankaLoad, command_errors: tuple = ()) -> FrankaLoad:
    """`robot.set_load(load)`, then read states until one reports it; returns the load as that
    state reports it (float32). Raises if the robot refuses the command or never reports the
    load (READBACK_STATES states)."""
    try:
        robot.set_load(load.mass_kg, list(load.com_flange_m), list(load.inertia_flange_kgm2))
    except command_errors as exc:
        raise TankctlError(f"the robot refused the load {load.summary()}: {exc}; nothing was sent") from None
    state = None
    for _ in range(READBACK_STATES):  # the first state may predate the command
        state = robot.read_once()
        if state_has_load(state, load):
            return FrankaLoad(float(state.m_load), tuple(map(float, state.F_x_Cload)),
                              tuple(map(float, state.I_load)), load.flange)
    raise TankctlError(f"the robot reports a load of {describe_state_load(state)}, not the spec's payload "
                       f"({load.summary()}): its gravity compensation and the controller's would differ; "
                       "nothing was sent")


# The flange in fr3_link7's frame (franka_description's fr3_joint8, the MJCF's hand position).
FLANGE_IN_LINK7_M = (0.0, 0.0, 0.107)


def server_args(load: FrankaLoad) -> list[str]:
    """tankctl.tools.franka.serve's --payload arguments: the physical body in its MuJoCo arm."""
    return ["--payload", *(repr(float(x)) for x in (load.mass_kg, *load.com_flange_m, *load.inertia_flange_kgm2))]


def merge_into_link7(root, link7_name: str, mass_kg: float, com_flange_m, inertia_flange_kgm2) -> None:
    """Add the load to the `<inertial>` of the MJCF body `link7_name` in the tree `root`: the
    body's inertia and the load's, placed at the flange, summed (Pinocchio's inertia algebra)
    and written back as pos + fullinertia. One body, so a point mass (zero inertia, which MuJoCo
    refuses for a body of its own) is exact. No load: nothing changes."""
    import mujoco
    import pinocchio as pin

    if mass_kg <= 0.0:
        return
    link7 = next((b for b in root.iter("body") if b.get("name") == link7_name), None)
    inertial = None if link7 is None else link7.find("inertial")
    if inertial is None:
        raise TankctlError(f"the MJCF has no body {link7_name!r} with an <inertial> to add the payload to")
    other = [k for k in ("euler", "axisangle", "xyaxes", "zaxis") if k in inertial.attrib]
    if other or "mass" not in inertial.attrib:
        why = f"its orientation is given as {other[0]!r}" if other else "it has no mass"
        raise TankctlError(f"the MJCF body {link7_name!r}'s <inertial> cannot take the payload: {why}; "
                           "expected mass, pos and quat with diaginertia or fullinertia")
    vec = lambda key, default: np.array([float(x) for x in inertial.get(key, default).split()])  # noqa: E731
    R = np.eye(3)
    if "quat" in inertial.attrib:
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, vec("quat", "1 0 0 0"))
        R = mat.reshape(3, 3)
    if "fullinertia" in inertial.attrib:
        xx, yy, zz, xy, xz, yz = vec("fullinertia", "")
        I_axes = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    else:
        I_axes = np.diag(vec("diaginertia", ""))
    own = pin.Inertia(float(inertial.get("mass")), vec("pos", "0 0 0"), R @ I_axes @ R.T)
    load = pin.Inertia(float(mass_kg), np.asarray(com_flange_m, dtype=float),
                       np.asarray(inertia_flange_kgm2, dtype=float).reshape(3, 3, order="F"))
    merged = own + pin.SE3(np.eye(3), np.array(FLANGE_IN_LINK7_M)).act(load)
    I = np.asarray(merged.inertia)
    for key in ("quat", "diaginertia", "fullinertia"):
        inertial.attrib.pop(key, None)
    inertial.set("pos", " ".join(repr(float(x)) for x in merged.lever))
    inertial.set("mass", repr(float(merged.mass)))
    inertial.set("fullinertia", " ".join(repr(float(x)) for x in (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2],
                                                                      I[1, 2])))
