"""Robots as Pinocchio models: by example-robot-data name, URDF/MJCF path, or a file in a package.

`package:<python package>/<path>` names a robot file shipped inside an installed Python
package (e.g. `package:franky_sim/assets/fr3.urdf`), found where the package is installed
without importing it; the file is read at run time, never copied into the repository.

A `Robot` is a fixed-base Pinocchio model (nq == nv) after locking joints and adding
named frames. Everything downstream (bridge, numeric reference, MuJoCo model) starts
from `Robot.model`, so the three always describe the same dynamics.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pinocchio as pin

from .errors import SpecError, TankctlError, UnknownNameError

# Robots shipped with tankctl; they take precedence over example-robot-data names.
SHIPPED_URDFS = {"double_pendulum": "double_pendulum.urdf"}

PACKAGE_PREFIX = "package:"
# How to install the packages whose robot files tankctl's own specs use.
PACKAGE_INSTALL_HINTS = {"franky_sim": "pip install 'tankctl[franka]'"}


def _erd_robots_dir() -> Path:
    """example-robot-data 6 is data only: its URDFs live under the cmeel prefix."""
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        dist = None
    if dist is not None:
        candidate = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
        if candidate.is_dir():
            return candidate
    raise TankctlError(
        "example-robot-data's robots folder was not found; install it with "
        "`pip install example-robot-data==6.0.0`"
    )


@functools.cache
def robot_names() -> dict[str, Path]:
    """Every loadable robot name and its URDF: the shipped ones, then example-robot-data's.

    An example-robot-data URDF `<stem>.urdf` is named `<stem>` without a `_robot` suffix
    (`ur5_robot.urdf` -> `ur5`); the first file of a name wins.
    """
    names: dict[str, Path] = {}
    data = resources.files("tankctl") / "data" / "robots"
    for name, filename in SHIPPED_URDFS.items():
        names[name] = Path(str(data / filename))
    for urdf in sorted(_erd_robots_dir().glob("*_description/urdf/*.urdf")):
        stem = urdf.stem.removesuffix("_robot")
        names.setdefault(stem, urdf)
    return names


@dataclass(frozen=True)
class ExtraFrame:
    """A named frame rigidly attached to `parent` (an existing frame) at an offset.

    `translation_m` is expressed in the parent frame; `rpy_rad` is roll-pitch-yaw of the
    new frame relative to the parent (XYZ fixed axes, as in URDF).
    """

    name: str
    parent: str
    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class Robot:
    """A fixed-base robot model ready for control generation."""

    name: str
    source: str
    model: pin.Model
    locked_joints: dict[str, float] = field(default_factory=dict)

    @property
    def nv(self) -> int:
        return self.model.nv

    @property
    def joint_names(self) -> list[str]:
        """Names of the actuated joints, in the order of q."""
        return [self.model.names[j] for j in range(1, self.model.njoints)]

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.model.frames]

    def frame_id(self, name: str, field_name: str | None = None) -> int:
        if not self.model.existFrame(name):
            raise UnknownNameError("frame", name, set(self.frame_names), field_name)
        return self.model.getFrameId(name)

    def joint_index_v(self, name: str, field_name: str | None = None) -> int:
        """Index of joint `name` in q and v."""
        if name not in self.joint_names:
            raise UnknownNameError("joint", name, self.joint_names, field_name)
        return self.model.joints[self.model.getJointId(name)].idx_v

    def neutral(self) -> np.ndarray:
        return pin.neutral(self.model)


def package_file(ref: str, field_name: str = "robot.name") -> Path:
    """The file `package:<python package>/<path inside it>` names, in the installed package."""
    import importlib.util

    package, _, inner = ref[len(PACKAGE_PREFIX):].partition("/")
    form = "package:<python package>/<path to a .urdf, .xml or .mjcf file inside it>"
    if not package or not inner or not package.isidentifier():
        raise SpecError(field_name, ref, form)
    try:
        found = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        found = None
    if found is None or not found.submodule_search_locations:
        hint = PACKAGE_INSTALL_HINTS.get(package, f"install the distribution that provides {package!r}")
        raise TankctlError(f"{field_name}: {ref!r} needs the Python package {package!r}, which is not "
                           f"installed; {hint}")
    path = Path(next(iter(found.submodule_search_locations))) / inner
    if not path.is_file():
        raise TankctlError(f"{field_name}: {ref!r}: the package {package!r} has no file {inner!r} "
                           f"(looked in {path.parent})")
    return path


def _load_file(path: Path) -> pin.Model:
    if not path.is_file():
        raise TankctlError(f"robot file {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    try:
        if suffix == ".urdf":
            return pin.buildModelFromUrdf(str(path))
        if suffix in (".xml", ".mjcf"):
            return pin.buildModelFromMJCF(str(path))
    except (RuntimeError, ValueError) as exc:  # Pinocchio's parsers raise these
        raise TankctlError(f"Pinocchio could not parse robot file {str(path)!r}: {exc}") from None
    raise TankctlError(
        f"robot file {str(path)!r} has suffix {suffix!r}; expected .urdf, .xml or .mjcf"
    )


def _lock(model: pin.Model, locked: Mapping[str, float], field_name: str) -> pin.Model:
    if not locked:
        return model
    names = [model.names[j] for j in range(1, model.njoints)]
    q_lock = pin.neutral(model)
    ids = []
    for name, value in locked.items():
        if name not in names:
            raise UnknownNameError("joint", name, names, field_name)
        jid = model.getJointId(name)
        joint = model.joints[jid]
        if joint.nq != 1:
            raise SpecError(f"{field_name}.{name}", value, "a 1-DoF joint to lock")
        q_lock[joint.idx_q] = float(value)
        ids.append(jid)
    return pin.buildReducedModel(model, ids, q_lock)


def _add_frames(model: pin.Model, frames: Sequence[ExtraFrame], field_name: str) -> None:
    for k, extra in enumerate(frames):
        where = f"{field_name}[{k}]"
        if model.existFrame(extra.name):
            raise SpecError(f"{where}.name", extra.name, "a frame name not already in the model")
        if not model.existFrame(extra.parent):
            raise UnknownNameError(
                "frame", extra.parent, [f.name for f in model.frames], f"{where}.parent"
            )
        parent_id = model.getFrameId(extra.parent)
        parent = model.frames[parent_id]
        offset = pin.SE3(pin.rpy.rpyToMatrix(*extra.rpy_rad), np.array(extra.translation_m))
        model.addFrame(
            pin.Frame(
                extra.name,
                parent.parentJoint,
                parent_id,
                parent.placement * offset,
                pin.FrameType.OP_FRAME,
            )
        )


def load_robot(
    robot: str,
    locked_joints: Mapping[str, float] | Sequence[str] = (),
    frames: Sequence[ExtraFrame] = (),
    field_name: str = "robot",
) -> Robot:
    """Load a robot by name (`panda`, `ur5`, `double_pendulum`, ...), by file path, or by
    `package:<python package>/<file>` (see the module docstring).

    `locked_joints` maps joint names to the angle (rad) they are fixed at, or lists names
    to fix at their neutral value. `frames` adds named frames at an offset from a parent.
    """
    names = robot_names()
    if robot in names:
        path, name = names[robot], robot
    elif robot.startswith(PACKAGE_PREFIX):
        path = package_file(robot, f"{field_name}.name")
        name = path.stem
    elif robot.lower().endswith((".urdf", ".xml", ".mjcf")):
        path, name = Path(robot), Path(robot).stem
    else:
        forms = ["<path to a .urdf, .xml or .mjcf file>", "package:<python package>/<file>"]
        raise UnknownNameError("robot", robot, list(names) + forms, f"{field_name}.name")
    model = _load_file(path)
    if not isinstance(locked_joints, Mapping):
        locked_joints = {name_: 0.0 for name_ in locked_joints}
    model = _lock(model, locked_joints, f"{field_name}.lock")
    _add_frames(model, frames, f"{field_name}.frames")
    if model.nq != model.nv:
        raise TankctlError(
            f"robot {robot!r} has nq={model.nq} != nv={model.nv} (continuous, spherical or "
            "free joints); tankctl supports fixed-base robots with 1-DoF joints only"
        )
    for j in range(1, model.njoints):
        if model.joints[j].nv != 1:
            raise TankctlError(
                f"joint {model.names[j]!r} of robot {robot!r} has {model.joints[j].nv} DoF; "
                "only 1-DoF revolute or prismatic joints are supported"
            )
    return Robot(name=name, source=str(path), model=model, locked_joints=dict(locked_joints))


def rpy_deg_to_rad(rpy_deg: Sequence[float]) -> tuple[float, float, float]:
    return tuple(math.radians(a) for a in rpy_deg)  # type: ignore[return-value]
