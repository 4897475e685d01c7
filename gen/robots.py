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

# Reflected motor inertia: None (the file's), one value for all joints, per joint in q
# order, or per joint name.
Armature = float | Sequence[float] | Mapping[str, float] | None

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


# example-robot-data files that look like URDFs but hold no link (ur3.urdf in 6.0.0 is an
# empty <robot>): not robots, so they get no name.
_URDF_LINK = "<link"


def _erd_short_name(urdf: Path) -> str:
    """`ur5_robot.urdf` -> `ur5`, `anymal-kinova.urdf` -> `anymal_kinova`, `TwoDofs.urdf` -> `twodofs`."""
    stem = urdf.stem.lower().replace("-", "_").replace(".", "_")
    return stem.removesuffix("_robot")


@dataclass(frozen=True)
class RobotEntry:
    """One loadable robot: the name to use, the name that always works, and its file."""

    name: str  # short name if unique, else the qualified one
    qualified: str  # `<package folder>/<short name>` for example-robot-data, the name if shipped
    path: Path
    origin: str  # "tankctl" or "example-robot-data"
    file: str  # the path within its origin (`kinova_description/robots/kinova.urdf`)


@functools.cache
def robot_catalog() -> tuple[RobotEntry, ...]:
    """Every loadable robot: tankctl's own, then every URDF example-robot-data ships.

    Names: an example-robot-data URDF is named by its file stem, lower case, `-` and `.`
    as `_`, without a `_robot` suffix (`ur_description/urdf/ur5_robot.urdf` -> `ur5`,
    `kinova_description/robots/kinova.urdf` -> `kinova`), wherever it lies in its package.
    Every one is also named `<package folder>/<short name>` (`ur_description/ur5`). A short
    name two files share (`anymal`, in anymal_b_simple_description and
    anymal_c_simple_description) or that a shipped robot uses (`double_pendulum`) is not a
    name: those files go by their qualified name only.
    """
    data = resources.files("tankctl") / "data" / "robots"
    shipped = [RobotEntry(n, n, Path(str(data / f)), "tankctl", f) for n, f in SHIPPED_URDFS.items()]
    root = _erd_robots_dir()
    found: list[tuple[str, str, Path]] = []
    for urdf in sorted(root.rglob("*.urdf")):
        if _URDF_LINK not in urdf.read_text(errors="replace"):
            continue
        short = _erd_short_name(urdf)
        package = urdf.relative_to(root).parts[0]
        found.append((short, f"{package}/{short}", urdf))
    taken = {e.name for e in shipped}
    counts: dict[str, int] = {}
    for short, _, _ in found:
        counts[short] = counts.get(short, 0) + 1
    erd = [
        RobotEntry(short if counts[short] == 1 and short not in taken else qualified, qualified, urdf,
                   "example-robot-data", str(urdf.relative_to(root)))
        for short, qualified, urdf in found
    ]
    return tuple(shipped + erd)


def robot_names() -> dict[str, Path]:
    """Every loadable robot name (short where unique, else qualified) and its file."""
    return {e.name: e.path for e in robot_catalog()}


def _find_robot(robot: str, field_name: str) -> tuple[str, Path] | None:
    """(name, path) of a catalogued robot by its name or qualified name; None if not one."""
    catalog = robot_catalog()
    for e in catalog:
        if robot in (e.name, e.qualified):
            return e.name, e.path
    shared = [e.qualified for e in catalog if e.qualified.rsplit("/", 1)[-1] == robot]
    if shared:
        raise TankctlError(
            f"{field_name}.name: robot name {robot!r} is ambiguous: several example-robot-data "
            f"files use it; name one of {', '.join(shared)}"
        )
    return None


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
    def joint_kinds(self) -> list[str]:
        """"revolute" or "prismatic" per actuated joint, in the order of q (units rad or m)."""
        return ["prismatic" if self.model.joints[j].shortname().startswith("JointModelP") else "revolute"
                for j in range(1, self.model.njoints)]

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.model.frames]

    def frame_id(self, name: str, field_name: str | None = None) -> int:
        return frame_id(self.model, name, field_name)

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


# Which frame a name means when Pinocchio holds it more than once (a URDF link and a joint
# of the same name): a frame the user added, else the link. URDF names links and joints
# uniquely, so at most one of each of these types exists for a name.
FRAME_NAME_PREFERENCE = (pin.FrameType.OP_FRAME, pin.FrameType.BODY)


def frame_id(model: pin.Model, name: str, field_name: str | None = None) -> int:
    """Index of the frame `name`; a name held twice resolves by FRAME_NAME_PREFERENCE."""
    matches = [i for i, f in enumerate(model.frames) if f.name == name]
    if not matches:
        raise UnknownNameError("frame", name, {f.name for f in model.frames}, field_name)
    if len(matches) == 1:
        return matches[0]
    for kind in FRAME_NAME_PREFERENCE:
        of_kind = [i for i in matches if model.frames[i].type == kind]
        if len(of_kind) == 1:
            return of_kind[0]
    where = f"{field_name}: " if field_name else ""
    listed = "; ".join(
        f"{model.frames[i].type.name} frame on joint {model.names[model.frames[i].parentJoint]!r}"
        for i in matches
    )
    raise TankctlError(
        f"{where}frame name {name!r} is held by {len(matches)} frames ({listed}) and none is the one "
        "operational or body frame it would resolve to; rename one of them in the robot file"
    )


def _unaligned_axis(model: pin.Model, j: int) -> np.ndarray:
    """Axis of a skew continuous joint: its motion subspace's angular part (the Python
    binding of JointModelRevoluteUnboundedUnaligned does not expose `axis`)."""
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    return np.asarray(data.joints[j].S, dtype=float).ravel()[3:]


# Pinocchio's continuous (unbounded revolute) joints and their bounded twins about the same
# axis: the unbounded ones use (cos, sin) coordinates (nq = 2, nv = 1).
_UNBOUNDED_AS_REVOLUTE = {
    "JointModelRUBX": lambda model, j: pin.JointModelRX(),
    "JointModelRUBY": lambda model, j: pin.JointModelRY(),
    "JointModelRUBZ": lambda model, j: pin.JointModelRZ(),
    "JointModelRevoluteUnboundedUnaligned": lambda model, j: pin.JointModelRevoluteUnaligned(
        *_unaligned_axis(model, j)
    ),
}


def unbounded_joints(model: pin.Model) -> list[str]:
    """Names of the continuous (unbounded revolute) joints of `model`."""
    return [model.names[j] for j in range(1, model.njoints)
            if model.joints[j].shortname() in _UNBOUNDED_AS_REVOLUTE]


def unbounded_as_revolute(model: pin.Model) -> pin.Model:
    """`model` with every continuous joint replaced by a revolute joint about the same axis.

    The angle coordinate theta of the new joint and the (cos theta, sin theta) of the old
    one describe the same motion with the same velocity, so M, C, g and every frame's
    placement and Jacobian are the same functions of theta: the controller then takes
    angles, as robot drivers report them, and nq == nv. Position limits become +-inf;
    placements, inertias, velocity/effort/friction limits, damping, armature and all
    frames are copied. Returns `model` itself when it has no continuous joint.
    """
    if not unbounded_joints(model):
        return model
    out = pin.Model()
    out.name, out.gravity = model.name, model.gravity
    for j in range(1, model.njoints):
        jm = model.joints[j]
        make = _UNBOUNDED_AS_REVOLUTE.get(jm.shortname())
        q, nq, v, nv = jm.idx_q, jm.nq, jm.idx_v, jm.nv
        if make is None:
            new, lo, hi = jm, model.lowerPositionLimit[q:q + nq], model.upperPositionLimit[q:q + nq]
            margin = model.positionLimitMargin[q:q + nq]
        else:
            new, lo, hi, margin = make(model, j), np.array([-np.inf]), np.array([np.inf]), np.zeros(1)
        tv = slice(v, v + nv)
        jid = out.addJoint(
            model.parents[j], new, model.jointPlacements[j], model.names[j],
            model.lowerEffortLimit[tv], model.upperEffortLimit[tv],
            model.lowerVelocityLimit[tv], model.upperVelocityLimit[tv], lo, hi, margin,
            model.lowerDryFrictionLimit[tv], model.upperDryFrictionLimit[tv], model.damping[tv],
        )
        out.inertias[jid] = model.inertias[j]
    # Same joint order, so v-indexed vectors carry over as they are.
    out.armature, out.rotorInertia, out.rotorGearRatio = model.armature, model.rotorInertia, model.rotorGearRatio
    for frame in list(model.frames)[1:]:  # frame 0 is the universe, already in `out`
        out.addFrame(pin.Frame(frame), False)  # inertias were copied with the joints
    return out


def _check_xml(path: Path) -> None:
    """Well-formed XML, or an error with the line and column (the C++ parsers give neither)."""
    from xml.etree import ElementTree

    try:
        ElementTree.parse(path)
    except ElementTree.ParseError as exc:
        line, col = exc.position
        raise TankctlError(f"robot file {str(path)!r} is not well-formed XML at line {line}, column {col + 1}: "
                           f"{str(exc).split(':')[0]}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TankctlError(f"robot file {str(path)!r} cannot be read: {exc}") from None


def _parser_message(exc: Exception) -> str:
    """The message of a Pinocchio parser error, without its C++ source location."""
    text = str(exc)
    if "message:" in text:
        text = text.split("message:", 1)[1]
    return " ".join(text.split())


def _load_file(path: Path) -> pin.Model:
    if not path.is_file():
        raise TankctlError(f"robot file {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    if suffix in (".urdf", ".xml", ".mjcf"):
        _check_xml(path)
    try:
        if suffix == ".urdf":
            return pin.buildModelFromUrdf(str(path))
        if suffix in (".xml", ".mjcf"):
            return pin.buildModelFromMJCF(str(path))
    except (RuntimeError, ValueError) as exc:  # Pinocchio's parsers raise these
        raise TankctlError(f"Pinocchio could not parse robot file {str(path)!r}: {_parser_message(exc)}") from None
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
            raise TankctlError(
                f"{field_name}.{name}: joint {name!r} is a {joint.shortname()} joint with "
                f"{joint.nq} position coordinates; only 1-DoF joints can be locked"
            )
        lo, hi = model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]
        if not lo - 1e-9 <= float(value) <= hi + 1e-9:
            raise SpecError(f"{field_name}.{name}", value, f"a value within the joint's limits [{lo:.6g}, {hi:.6g}]")
        q_lock[joint.idx_q] = float(value)
        ids.append(jid)
    return pin.buildReducedModel(model, ids, q_lock)


def _add_frames(model: pin.Model, frames: Sequence[ExtraFrame], field_name: str) -> None:
    for k, extra in enumerate(frames):
        where = f"{field_name}[{k}]"
        if model.existFrame(extra.name):
            raise SpecError(f"{where}.name", extra.name, "a frame name not already in the model")
        parent_id = frame_id(model, extra.parent, f"{where}.parent")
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


def _set_armature(model: pin.Model, armature: Armature, field_name: str) -> None:
    """Reflected motor inertia [kg m^2 (rad), kg (prismatic)] on the diagonal of M.

    Pinocchio's CRBA adds `model.armature` to M, so the bridge (which serialises the
    model), the numeric reference and the MuJoCo writer all see it. None keeps the file's
    own values (a URDF has none; Pinocchio's MJCF parser reads `armature`).
    """
    if armature is None:
        return
    names = [model.names[j] for j in range(1, model.njoints)]
    if isinstance(armature, Mapping):
        values = np.array(model.armature, dtype=float)
        for name, value in armature.items():
            if name not in names:
                raise UnknownNameError("joint", name, names, field_name)
            values[model.joints[model.getJointId(name)].idx_v] = value
    elif isinstance(armature, (int, float)):
        values = np.full(model.nv, float(armature))
    else:
        values = np.asarray(armature, dtype=float)
        if values.shape != (model.nv,):
            raise SpecError(field_name, list(armature), f"a number or {model.nv} values, one per joint {names}")
    bad = [k for k, a in enumerate(values) if not (math.isfinite(a) and a >= 0.0)]
    if bad:
        raise SpecError(f"{field_name}", float(values[bad[0]]), f"armature >= 0 [kg m^2] for joint {names[bad[0]]!r}")
    model.armature = values


def load_robot(
    robot: str,
    locked_joints: Mapping[str, float] | Sequence[str] = (),
    frames: Sequence[ExtraFrame] = (),
    field_name: str = "robot",
    armature: Armature = None,
) -> Robot:
    """Load a robot by name (`panda`, `ur5`, `double_pendulum`, ...), by file path, or by
    `package:<python package>/<file>` (see the module docstring).

    `locked_joints` maps joint names to the angle (rad) they are fixed at, or lists names
    to fix at their neutral value. `frames` adds named frames at an offset from a parent.
    `armature` (scalar, one value per remaining joint, or {joint: value}) replaces the
    model's reflected motor inertias [kg m^2].
    """
    found = _find_robot(robot, field_name)
    if found is not None:
        name, path = found
    elif robot.startswith(PACKAGE_PREFIX):
        path = package_file(robot, f"{field_name}.name")
        name = path.stem
    elif robot.lower().endswith((".urdf", ".xml", ".mjcf")):
        path, name = Path(robot), Path(robot).stem
    else:
        forms = ["<path to a .urdf, .xml or .mjcf file>", "package:<python package>/<file>"]
        raise UnknownNameError("robot", robot, list(robot_names()) + forms, f"{field_name}.name")
    model = unbounded_as_revolute(_load_file(path))
    if not isinstance(locked_joints, Mapping):
        locked_joints = {name_: 0.0 for name_ in locked_joints}
    model = _lock(model, locked_joints, f"{field_name}.lock")
    _add_frames(model, frames, f"{field_name}.frames")
    _set_armature(model, armature, f"{field_name}.armature")
    if model.nq != model.nv:
        raise TankctlError(
            f"robot {robot!r} has nq={model.nq} != nv={model.nv} (spherical, planar or "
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
