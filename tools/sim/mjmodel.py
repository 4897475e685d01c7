"""MuJoCo models written from a Pinocchio model, so both simulate the same dynamics.

`mjcf_from_model` turns a fixed-base Pinocchio model with 1-DoF joints into MJCF:

* one nested `<body>` per joint, placed at `model.jointPlacements[j]` (pos in m, quat
  w x y z) in the body of the parent joint; the MuJoCo body frame *is* Pinocchio's joint
  frame, so MuJoCo's qpos/qvel have Pinocchio's q/v order and meaning;
* a hinge or slide `<joint>` at the body origin along the joint axis (joint frame);
* `<inertial>` from `model.inertias[j]`: pos = lever (CoM in the joint frame, m), mass
  (kg), fullinertia (kg m^2, about the CoM, joint-frame axes, order ixx iyy izz ixy ixz iyz);
* every requested frame as a `<site>` on the body of its parent joint at the frame's
  placement (frames on the universe joint go on `<worldbody>`);
* visual-only capsules (radius `visual_radius`: 2 cm, thinner on a small arm) from each body
  origin to its children's origins (or to its sites for leaf bodies): group 1, no
  collisions, mass 0, and `inertiafromgeom="false"`, so they never change the dynamics;
* optionally (`visuals=`, tankctl.tools.see.visuals) the robot's own meshes in place of the
  capsules, under the same visual-only defaults;
* optionally (`attachments=`, e.g. tankctl.tools.sim.scene) geoms on the world body and at
  robot frames; with `attachments.contact` MuJoCo's contacts are on (only geoms that ask for
  it collide: the defaults above have contype = conaffinity = 0).

Options make MuJoCo integrate the same rigid-body model Pinocchio describes: timestep 1e-3 s
(tankctl.tools.sim.loop sets the spec's sample time), RK4,
gravity from `model.gravity`, contacts disabled (unless attachments ask for them), no joint limits, damping and frictionloss 0,
armature = `model.armature` (which Pinocchio's CRBA adds to M), no actuators (apply joint
torques/forces through `MjData.qfrc_applied`,
which MuJoCo never clamps). Numbers are written with 17 significant digits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence
from xml.sax.saxutils import quoteattr

import numpy as np
import pinocchio as pin

from tankctl.errors import TankctlError
from tankctl.robots import frame_id

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
VISUAL_RADIUS_M = 0.02
VISUAL_RADIUS_PER_REACH = 0.02  # a smaller arm gets thinner capsules and markers: 2 % of its reach


def visual_radius(model: pin.Model) -> float:
    """Radius of the capsules and site markers [m]: VISUAL_RADIUS_M, or 2 % of the longest
    chain of joint offsets from the base if that is less (the Panda keeps 2 cm)."""
    reach = np.zeros(model.njoints)
    for j in range(1, model.njoints):
        reach[j] = reach[model.parents[j]] + float(np.linalg.norm(model.jointPlacements[j].translation))
    return min(VISUAL_RADIUS_M, max(VISUAL_RADIUS_PER_REACH * float(reach.max()), 1e-3))


@dataclass(frozen=True)
class Attachments:
    """Extra MJCF elements: `world` lines on the world body, `at_frames` frame name -> geom
    lines (`<geom ...>` without pos or quat) placed at that frame, in the body of its parent
    joint; `contact`: contacts on."""

    world: tuple[str, ...] = ()
    at_frames: dict = field(default_factory=dict)
    contact: bool = False


def _num(values) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.ravel(values))


def _pose(placement: pin.SE3) -> str:
    """`pos` (m) and `quat` (w x y z) attributes of a placement."""
    x, y, z, w = pin.Quaternion(placement.rotation).coeffs()
    return f'pos="{_num(placement.translation)}" quat="{_num((w, x, y, z))}"'


def _armature(model: pin.Model, j: int) -> str:
    """The joint's reflected motor inertia, the same that Pinocchio's CRBA adds to M."""
    a = float(model.armature[model.joints[j].idx_v])
    return f' armature="{a:.17g}"' if a != 0.0 else ""


def _joint_kind(model: pin.Model, j: int) -> tuple[str, np.ndarray]:
    """MuJoCo joint type and unit axis (joint frame) of Pinocchio joint `j`."""
    short = model.joints[j].shortname()
    for prefix, kind in (("JointModelR", "hinge"), ("JointModelP", "slide")):
        if short in (prefix + "X", prefix + "Y", prefix + "Z"):
            return kind, np.array(_AXES[short[-1]])
    if short in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        kind = "hinge" if "Revolute" in short else "slide"
        axis = np.asarray(model.joints[j].extract().axis, dtype=float)
        return kind, axis / np.linalg.norm(axis)
    raise TankctlError(
        f"joint {model.names[j]!r} has Pinocchio type {short}; the MuJoCo model supports "
        "only revolute (RX, RY, RZ, RevoluteUnaligned) and prismatic (PX, PY, PZ, "
        "PrismaticUnaligned) joints"
    )


def _inertial(model: pin.Model, j: int) -> str:
    inertia = model.inertias[j]
    body = model.names[j]
    if not inertia.mass > 0.0:
        raise TankctlError(
            f"the body moved by joint {body!r} has mass {inertia.mass!r} kg; MuJoCo rejects "
            "massless moving bodies: give that link (or a link fixed to it) a mass and inertia"
        )
    I = np.asarray(inertia.inertia)
    if np.linalg.eigvalsh(I).min() <= 0.0:
        raise TankctlError(
            f"the body moved by joint {body!r} has a rotational inertia about its CoM that is "
            f"not positive definite ({_num(I)} kg m^2); MuJoCo rejects it: give every link "
            "a (possibly small) nonzero inertia on all three axes"
        )
    full = (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])
    return f'<inertial pos="{_num(inertia.lever)}" mass="{_num(inertia.mass)}" fullinertia="{_num(full)}"/>'


def _body_name(model: pin.Model, j: int, used: set[str]) -> str:
    """The link (BODY frame) directly after joint `j`, else the joint's name."""
    for frame in model.frames:
        if (
            frame.type == pin.FrameType.BODY
            and frame.parentJoint == j
            and model.frames[frame.parentFrame].type == pin.FrameType.JOINT
            and frame.name not in used
        ):
            return frame.name
    return model.names[j] if model.names[j] not in used else f"{model.names[j]}_body"


def _capsules(ends: list[np.ndarray], radius: float) -> list[str]:
    geoms = []
    for end in ends:
        if np.linalg.norm(end) > 1e-9:
            geoms.append(f'<geom type="capsule" fromto="0 0 0 {_num(end)}" size="{_num([radius])}"/>')
    return geoms or [f'<geom type="sphere" size="{_num([radius])}"/>']


def mjcf_from_model(model: pin.Model, sites: Sequence[str] = (), name: str = "robot", visuals=None,
                    attachments: Attachments | None = None) -> str:
    """MJCF text of `model` (see the module docstring) with a `<site>` per frame in `sites`;
    `visuals` (a tankctl.tools.see.visuals.Visuals) replaces the capsules of the bodies it covers;
    `attachments` adds geoms (and turns contacts on if it asks).

    Raises TankctlError for unknown frames, unsupported joint types, massless moving
    bodies, or a joint order that MuJoCo's depth-first numbering would change.
    """
    kinds = {j: _joint_kind(model, j) for j in range(1, model.njoints)}
    children: dict[int, list[int]] = {j: [] for j in range(model.njoints)}
    for j in range(1, model.njoints):
        children[model.parents[j]].append(j)
    order: list[int] = []
    stack = list(reversed(children[0]))
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    if order != list(range(1, model.njoints)) or any(
        model.joints[j].idx_v != j - 1 or model.joints[j].nv != 1 for j in order
    ):
        raise TankctlError(
            "the Pinocchio joints are not 1-DoF joints numbered in depth-first order; MuJoCo "
            "would number the degrees of freedom differently"
        )

    radius = visual_radius(model)
    site_lines: dict[int, list[str]] = {j: [] for j in range(model.njoints)}
    site_ends: dict[int, list[np.ndarray]] = {j: [] for j in range(model.njoints)}
    for site in sites:
        frame = model.frames[frame_id(model, site, "MuJoCo site")]
        site_lines[frame.parentJoint].append(
            f'<site name={quoteattr(site)} {_pose(frame.placement)} size="{_num([radius])}"/>'
        )
        site_ends[frame.parentJoint].append(np.asarray(frame.placement.translation))
    extra = attachments or Attachments()
    for fname, geoms in extra.at_frames.items():
        frame = model.frames[frame_id(model, fname, "MuJoCo geom")]
        for g in geoms:  # "<geom ...>" without pos/quat: it gets the frame's placement
            site_lines[frame.parentJoint].append(g.replace("<geom", f"<geom {_pose(frame.placement)}", 1))

    used: set[str] = set()

    def body(j: int, indent: str) -> list[str]:
        kind, axis = kinds[j]
        bname = _body_name(model, j, used)
        used.add(bname)
        ends = [np.asarray(model.jointPlacements[c].translation) for c in children[j]]
        lines = [
            f"{indent}<body name={quoteattr(bname)} {_pose(model.jointPlacements[j])}>",
            f"{indent}  {_inertial(model, j)}",
            f'{indent}  <joint name={quoteattr(model.names[j])} type="{kind}" pos="0 0 0" axis="{_num(axis)}"{_armature(model, j)}/>',
        ]
        mine = visuals.geoms.get(j, []) if visuals is not None else []
        if not mine or j in visuals.capsule_joints:
            lines += [f"{indent}  {g}" for g in _capsules(ends or site_ends[j], radius)]
        lines += [f"{indent}  {g}" for g in mine]
        lines += [f"{indent}  {s}" for s in site_lines[j]]
        for c in children[j]:
            lines += body(c, indent + "  ")
        return lines + [f"{indent}</body>"]

    world = [f"    {s}" for s in site_lines[0]] + [f"    {g}" for g in extra.world]
    world += [f"    {g}" for g in (visuals.geoms.get(0, []) if visuals is not None else [])]
    assets = ["  <asset>", *(f"    {a}" for a in visuals.assets), "  </asset>"] if visuals and visuals.assets else []
    for c in children[0]:
        world += body(c, "    ")
    return "\n".join(
        [
            f"<mujoco model={quoteattr(name)}>",
            '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
            f'  <option timestep="0.001" integrator="RK4" gravity="{_num(model.gravity.linear)}">',
            f'    <flag contact="{"enable" if extra.contact else "disable"}"/>',
            "  </option>",
            "  <default>",
            '    <joint damping="0" armature="0" frictionloss="0" stiffness="0"/>',
            '    <geom contype="0" conaffinity="0" group="1" mass="0" rgba="0.6 0.6 0.7 1"/>',
            "  </default>",
            *assets,
            "  <worldbody>",
            *world,
            "  </worldbody>",
            "</mujoco>",
            "",
        ]
    )


def mujoco_model(model: pin.Model, sites: Sequence[str] = (), name: str = "robot", visuals=None,
                 attachments: Attachments | None = None):
    """Compiled `mujoco.MjModel` of `mjcf_from_model(model, sites, name, visuals, attachments)`."""
    import mujoco

    xml = mjcf_from_model(model, sites, name, visuals, attachments)
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:  # MuJoCo's compiler errors
        raise TankctlError(f"MuJoCo rejected the model written from Pinocchio: {exc}") from None


def site_ids(mj_model, sites: Sequence[str]) -> list[int]:
    """MuJoCo site ids of `sites`, in order; TankctlError for a missing name."""
    import mujoco

    ids = []
    for site in sites:
        sid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid < 0:
            raise TankctlError(f"the MuJoCo model has no site {site!r}")
        ids.append(sid)
    return ids
