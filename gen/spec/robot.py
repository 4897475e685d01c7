"""The Robot a spec's `robot:` section describes, cached per process. The loader, the plant
parser and everything downstream read the model from here, so no spec module needs the loader."""

from __future__ import annotations

from ..robots import ExtraFrame, Robot, load_robot
from .model import RobotSpec

_robot_cache: dict[str, Robot] = {}


def robot_for(spec_robot: RobotSpec) -> Robot:
    """The Robot a spec describes (cached per process: models are immutable here)."""
    key = repr(spec_robot)
    if key not in _robot_cache:
        frames = [ExtraFrame(f.name, f.parent, f.translation_m, f.rpy_rad) for f in spec_robot.frames]
        arm = spec_robot.armature
        if isinstance(arm, tuple) and arm and isinstance(arm[0], tuple):
            arm = dict(arm)
        _robot_cache[key] = load_robot(spec_robot.name, spec_robot.lock, frames, armature=arm)
    return _robot_cache[key]
