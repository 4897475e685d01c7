"""What `tankctl robot` prints: the loadable robots, or one robot's joints, frames and mass.

Names are the ones a spec uses: `robot.name` (a listed name or a file path), joint names for
`robot.lock` and joint tasks, frame names for position/orientation tasks and for
`robot.frames[].parent`. The robot is shown as `load_robot` builds it (continuous joints as
revolute angles with infinite limits, nothing locked), so every joint listed can be locked.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pinocchio as pin

from .robots import FRAME_NAME_PREFERENCE, Robot, frame_id, load_robot, robot_catalog

UNITS = {
    "revolute, continuous": "position rad, velocity rad/s, effort Nm, armature kg m^2",
    "prismatic": "position m, velocity m/s, effort N, armature kg",
    "null": "no limit in the robot file",
}


def _finite_or_none(x: float) -> float | None:
    """JSON has no infinity: an absent limit is null."""
    return float(x) if math.isfinite(x) else None


def _joint_type(model: pin.Model, j: int) -> tuple[str, list[float]]:
    """("revolute" | "continuous" | "prismatic", unit axis in the joint frame)."""
    jm = model.joints[j]
    short = jm.shortname()
    if short in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(jm.extract().axis, dtype=float)
        kind = "revolute" if "Revolute" in short else "prismatic"
    else:  # JointModelRX ... JointModelPZ: load_robot admits only these and the unaligned ones
        axis = np.eye(3)["XYZ".index(short[-1])]
        kind = "revolute" if short.startswith("JointModelR") else "prismatic"
    q = jm.idx_q
    if kind == "revolute" and math.isinf(model.lowerPositionLimit[q]) and math.isinf(model.upperPositionLimit[q]):
        kind = "continuous"
    return kind, [float(a) for a in axis / np.linalg.norm(axis)]


def describe(robot: Robot) -> dict[str, Any]:
    """DoF, joints, frames and mass of `robot` (JSON-ready; absent limits are None)."""
    model = robot.model
    joints = []
    for j in range(1, model.njoints):
        q, v = model.joints[j].idx_q, model.joints[j].idx_v
        kind, axis = _joint_type(model, j)
        joints.append({
            "name": model.names[j],
            "type": kind,
            "axis": axis,
            "index": v,
            "position_min": _finite_or_none(model.lowerPositionLimit[q]),
            "position_max": _finite_or_none(model.upperPositionLimit[q]),
            "velocity_max": _finite_or_none(model.upperVelocityLimit[v]),
            "effort_max": _finite_or_none(model.upperEffortLimit[v]),
            "armature": float(model.armature[v]),
        })
    frames = []
    for i, f in enumerate(model.frames):
        if i == 0:
            continue  # the universe frame: the world, not a frame of the robot
        frames.append({
            "name": f.name,
            "type": f.type.name.lower(),
            "parent_frame": model.frames[f.parentFrame].name,
            "parent_joint": model.names[f.parentJoint],
            # which of a name's frames a spec gets (names Pinocchio holds twice)
            "resolved": frame_id(model, f.name) == i,
        })
    moving = float(pin.computeTotalMass(model))
    return {
        "name": robot.name,
        "source": robot.source,
        "dof": model.nv,
        "joints": joints,
        "frames": frames,
        "moving_mass_kg": moving,
        "total_mass_kg": moving + float(model.inertias[0].mass),
        "units": UNITS,
    }


def catalog() -> list[dict[str, Any]]:
    """Every loadable robot: name, qualified name, origin, file (relative for packages), DoF."""
    return [{"name": e.name, "qualified_name": e.qualified, "origin": e.origin, "file": e.file,
             "dof": load_robot(e.name).nv} for e in robot_catalog()]


def _limit(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def render_catalog(rows: list[dict[str, Any]]) -> str:
    width = max(len(r["name"]) for r in rows)
    lines = [f"{'name':<{width}}  dof  origin              file"]
    lines += [f"{r['name']:<{width}}  {r['dof']:>3}  {r['origin']:<18}  {r['file']}" for r in rows]
    lines.append("")
    lines.append("A spec's robot.name takes a name above, <package>/<name> (e.g. ur_description/ur5), "
                 "or a .urdf/.xml/.mjcf path. `tankctl robot NAME` lists its joints and frames.")
    return "\n".join(lines) + "\n"


def render_robot(info: dict[str, Any]) -> str:
    lines = [f"robot {info['name']} ({info['source']})",
             f"dof: {info['dof']}, moving mass {info['moving_mass_kg']:.4g} kg, "
             f"total mass {info['total_mass_kg']:.4g} kg (with links fixed to the base)",
             "", "joints (in the order of q; names for robot.lock and joint tasks):"]
    width = max([len(j["name"]) for j in info["joints"]] + [4])
    lines.append(f"  {'name':<{width}}  type        min      max      vel max  effort max  armature")
    for j in info["joints"]:
        lines.append(f"  {j['name']:<{width}}  {j['type']:<10}  {_limit(j['position_min']):>7}  "
                     f"{_limit(j['position_max']):>7}  {_limit(j['velocity_max']):>7}  "
                     f"{_limit(j['effort_max']):>10}  {j['armature']:.4g}")
    lines += ["", "  (rad, rad/s, Nm for revolute and continuous joints; m, m/s, N for prismatic; '-' = no limit)",
              "", "frames (names for task frames and robot.frames[].parent):"]
    width = max([len(f["name"]) for f in info["frames"]] + [4])
    lines.append(f"  {'name':<{width}}  {'type':<11}  parent frame")
    resolved = {f["name"]: f["type"] for f in info["frames"] if f["resolved"]}
    for f in info["frames"]:
        mark = "" if f["resolved"] else f"  (name held twice: a spec gets the {resolved[f['name']]} frame)"
        lines.append(f"  {f['name']:<{width}}  {f['type']:<11}  {f['parent_frame']}{mark}")
    if not all(f["resolved"] for f in info["frames"]):
        kinds = ", else the ".join(k.name.lower() for k in FRAME_NAME_PREFERENCE)
        lines += ["", f"  A name held by several frames means the {kinds} frame."]
    return "\n".join(lines) + "\n"


def main_robot(name: str | None, as_json: bool) -> int:
    if name is None:
        rows = catalog()
        print(json.dumps(rows, indent=2) if as_json else render_catalog(rows), end="\n" if as_json else "")
        return 0
    info = describe(load_robot(name))
    print(json.dumps(info, indent=2) if as_json else render_robot(info), end="\n" if as_json else "")
    return 0
