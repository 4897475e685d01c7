"""Read, validate and parse a task spec. Every error names the field, the value and what is valid."""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pinocchio as pin

from ..errors import SpecError, TankctlError, UnknownNameError, count
from ..robots import Robot
from .model import (
    METHODS,
    ExtraFrameSpec,
    Payload,
    PayloadChange,
    RobotSpec,
    Scenario,
    SetpointStep,
    Spec,
    Tank,
    Task,
    c_macro,
    inertia_is_physical,
    macro_collision,
)
from .limits import parse_limits
from .robot import robot_for  # re-exported: callers read the model through the loader
from .scene import parse_scene
from .schema import NAME_MAX_LEN, SCHEMA
from .trajectory import parse_trajectories
from .yaml_io import read_yaml_file

DEFAULT_SPEC = "panda_paper"
DEFAULT_SINGULAR_THRESHOLD = 1e-3
# A sampled damper (explicit, zero-order hold) is stable for dt*d/m < 2; the default
# keeps each task's ratio 10 % inside (tools/docs/control-step.md, "Sampled damping").
DEFAULT_DAMPING_LIMIT = 1.8
_AXIS = {"x": 0, "y": 1, "z": 2}


def shipped_specs() -> dict[str, Path]:
    folder = resources.files("tankctl") / "data" / "specs"
    return {Path(str(p)).stem: Path(str(p)) for p in folder.iterdir() if str(p).endswith(".yaml")}


def resolve_spec_path(spec: str | Path | None) -> Path:
    """A shipped spec name (`panda_paper`) or a path to a YAML file."""
    if spec is None:
        spec = DEFAULT_SPEC
    shipped = shipped_specs()
    if str(spec) in shipped:
        return shipped[str(spec)]
    path = Path(spec)
    try:
        exists, is_dir = path.exists(), path.is_dir()
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        raise TankctlError(f"spec {str(spec)!r} is not a usable path: {exc}") from None
    if is_dir:
        raise TankctlError(f"spec {str(spec)!r} is a folder; expected a YAML file or one of: {', '.join(shipped)}")
    if exists:
        return path  # a regular file, or a device/pipe: read_yaml_file says what is wrong with it
    if path.suffix.lower() in (".yaml", ".yml") or len(path.parts) > 1:
        raise TankctlError(f"spec file {str(spec)!r} does not exist")
    raise UnknownNameError("spec", str(spec), list(shipped) + ["<path to a .yaml file>"])


def load_spec(spec: str | Path | None = None) -> Spec:
    path = resolve_spec_path(spec)
    return parse_spec(read_yaml_file(path), source=str(path))


# ------------------------------------------------------------------ helpers


def _field(path: Any) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "<spec>"


def _check_numbers(node: Any, path: tuple = ()) -> None:
    """Every number anywhere in the spec is finite (one rule for every field, present and future)."""
    if isinstance(node, dict):
        for k, v in node.items():
            _check_numbers(v, path + (k,))
    elif isinstance(node, list):
        for k, v in enumerate(node):
            _check_numbers(v, path + (k,))
    elif isinstance(node, (int, float)) and not isinstance(node, bool):
        try:
            finite = math.isfinite(float(node))
        except OverflowError:  # an integer beyond double range
            finite = False
        if not finite:
            raise SpecError(_field(path), node, "a finite number (NaN, Inf and values beyond 1.8e308 are not)")


_TYPE_WORDS = {"object": "a mapping", "array": "a list", "number": "a number", "string": "a string",
               "integer": "an integer", "boolean": "true or false"}


def _schema_check(raw: Any) -> None:
    _check_numbers(raw)
    validator = jsonschema.Draft202012Validator(SCHEMA)
    errors = sorted(validator.iter_errors(raw), key=lambda e: (len(e.absolute_path), e.path))
    if not errors:
        return
    err = errors[0]
    field = _field(err.absolute_path)
    schema = err.schema if isinstance(err.schema, dict) else {}
    if err.validator == "additionalProperties":
        allowed = sorted(schema.get("properties", {}))
        unknown = sorted(set(err.instance) - set(allowed))
        raise SpecError(_field(list(err.absolute_path) + [unknown[0]]), err.instance[unknown[0]],
                        f"no such key here; valid keys are {', '.join(allowed)}")
    if err.validator == "required":
        missing = err.message.split("'")[1] if "'" in err.message else err.message
        where = _field(list(err.absolute_path) + [missing])
        raise SpecError(where, "<missing>", schema.get("properties", {}).get(missing, {}).get("description", "a value"))
    if err.validator == "enum":
        raise SpecError(field, err.instance, " | ".join(map(str, err.validator_value)))
    if err.validator in ("pattern", "maxLength", "minLength", "minItems", "maxItems"):
        rule = {"pattern": f"matching {err.validator_value}", "maxLength": f"at most {err.validator_value} characters",
                "minLength": f"at least {err.validator_value} characters", "minItems": f"at least {err.validator_value} items",
                "maxItems": f"at most {err.validator_value} items"}[err.validator]
        raise SpecError(field, err.instance, f"{schema['description']}, {rule}" if "description" in schema else rule)
    if err.validator == "type":
        types = err.validator_value if isinstance(err.validator_value, list) else [err.validator_value]
        what = " or ".join(_TYPE_WORDS.get(t, t) for t in types)
        raise SpecError(field, err.instance, f"{what}: {schema['description']}" if "description" in schema else what)
    if "description" in schema:  # anyOf alternatives, types, sizes: say what the field is
        raise SpecError(field, err.instance, f"{schema['description']} ({err.message})" if not err.context else schema["description"])
    raise SpecError(field, err.instance, err.message)


def _gain_matrix(value: Any, m: int, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except ValueError:  # ragged nested lists
        raise SpecError(field, value, f"a scalar, {m} per-axis values or a {m}x{m} matrix (rows of equal length)") from None
    if arr.ndim == 0:
        mat = float(arr) * np.eye(m)
    elif arr.ndim == 1:
        if arr.shape[0] != m:
            raise SpecError(field, value, f"a scalar, {m} per-axis values or a {m}x{m} matrix")
        mat = np.diag(arr)
    elif arr.shape == (m, m):
        mat = arr
    else:
        raise SpecError(field, value, f"a scalar, {m} per-axis values or a {m}x{m} matrix")
    if not np.all(np.isfinite(mat)):
        raise SpecError(field, value, "finite numbers")
    if not np.allclose(mat, mat.T, rtol=0, atol=1e-12 * max(1.0, np.abs(mat).max())):
        raise SpecError(field, value, "a symmetric matrix")
    if np.linalg.eigvalsh(mat).min() <= 0:
        raise SpecError(field, value, "a symmetric positive definite gain (all eigenvalues > 0)")
    return mat


def _rotation_about(axis: str, angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    i = _AXIS[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    R = np.eye(3)
    R[j, j], R[j, k], R[k, j], R[k, k] = c, -s, s, c
    return R


def _position_axes(value: Any, field: str) -> np.ndarray:
    if value is None:
        return np.eye(3)
    if isinstance(value, dict):
        R = np.eye(3)
        if "rotation" in value:
            R = _rotation_about(value["rotation"]["axis"], float(value["rotation"]["angle_deg"]))
        select = value.get("select", ["x", "y", "z"])
        if len(set(select)) != len(select):
            raise SpecError(f"{field}.select", select, "distinct axes among x, y, z")
        # Coordinates in the rotated frame are R^T p: the rows are R's columns.
        return np.array([R[:, _AXIS[a]] for a in select])
    rows = np.asarray(value, dtype=float)
    norms = np.linalg.norm(rows, axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-6):
        raise SpecError(field, value, "unit row vectors in the base frame")
    rows = rows / norms[:, None]
    if np.linalg.matrix_rank(rows, tol=1e-6) < rows.shape[0]:
        raise SpecError(field, value, "linearly independent rows")
    return rows


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


def _positive(value: Any, field: str, what: str = "a number > 0") -> float:
    if value is None or not math.isfinite(float(value)) or float(value) <= 0:
        raise SpecError(field, value, what)
    return float(value)


def _parse_task(raw: dict, k: int, robot: Robot, method: str) -> Task:
    f = f"tasks[{k}]"
    kind = raw["type"]
    frame = joint = axes = None
    prismatic = False
    if kind in ("position", "orientation"):
        if "frame" not in raw:
            raise SpecError(f"{f}.frame", "<missing>", f"a frame name for a {kind} task")
        frame = raw["frame"]
        robot.frame_id(frame, f"{f}.frame")
        for bad in ("joint",) + (("axes",) if kind == "orientation" else ()):
            if bad in raw:
                raise SpecError(f"{f}.{bad}", raw[bad], f"no '{bad}' key in {_article(kind)} {kind} task")
        m = 3
        if kind == "position":
            axes = _position_axes(raw.get("axes"), f"{f}.axes")
            m = axes.shape[0]
    else:
        if "joint" not in raw:
            raise SpecError(f"{f}.joint", "<missing>", "a joint name for a joint task")
        for bad in ("frame", "axes"):
            if bad in raw:
                raise SpecError(f"{f}.{bad}", raw[bad], f"no '{bad}' key in a joint task")
        joint = raw["joint"]
        robot.joint_index_v(joint, f"{f}.joint")
        m = 1
        prismatic = robot.joint_kinds[robot.joint_names.index(joint)] == "prismatic"
    K = _gain_matrix(raw["K"], m, f"{f}.K")
    D = _gain_matrix(raw["D"], m, f"{f}.D")
    if kind == "orientation" and not np.allclose(K, K[0, 0] * np.eye(3), rtol=1e-12, atol=0):
        raise SpecError(f"{f}.K", raw["K"], "an isotropic orientation stiffness k*I (anisotropic orientation stiffness is not supported)")
    saturation = raw.get("saturation")
    if saturation is not None:
        saturation = _positive(saturation, f"{f}.saturation", "a saturation bound > 0 [N or Nm]")
        if kind != "orientation" and not np.allclose(K, np.diag(np.diag(K)), rtol=0, atol=0):
            raise SpecError(f"{f}.K", raw["K"], "a diagonal stiffness when saturation is set (elementwise saturation is a gradient only for diagonal K)")
    K_P = raw.get("K_P")
    if K_P is not None and (not math.isfinite(float(K_P)) or float(K_P) < 0):
        raise SpecError(f"{f}.K_P", K_P, "a drift gain >= 0 [1/s]")
    if method == "previous" and k > 0 and K_P is None:
        raise SpecError(f"{f}.K_P", "<missing>", "a drift gain >= 0 [1/s] for every task below the top one with method 'previous'")
    beta = float(raw.get("beta", 0.0))
    if not (0.0 <= beta <= 1.0):
        raise SpecError(f"{f}.beta", raw.get("beta"), "a damping refill coefficient in [0, 1]")
    shaping = raw.get("shaping", {})
    shape = {}
    for key in ("rate_limit", "time_constant"):
        v = float(shaping.get(key, 0.0))
        if not math.isfinite(v) or v < 0:
            raise SpecError(f"{f}.shaping.{key}", shaping.get(key), "a number >= 0 (0: off)")
        shape[key] = v
    force = None
    if "force" in raw:
        force = np.asarray(raw["force"], dtype=float)
        if force.shape != (K.shape[0],) or not np.all(np.isfinite(force)):
            raise SpecError(f"{f}.force", raw["force"], f"{count(K.shape[0], 'finite value')} (one per task coordinate) [N or Nm]")
        if method == "previous":
            raise SpecError(f"{f}.force", raw["force"], "no force for method 'previous' (commanded forces are "
                            "built for the proposed law, and the classical one for comparison)")
    return Task(raw["name"], kind, frame, joint, axes, K, D, saturation,
                None if K_P is None else float(K_P), beta, prismatic, **shape, force=force)


def _parse_tank(raw: dict | None, method: str) -> Tank | None:
    if method == "classical":
        if isinstance(raw, dict) and raw.get("pays_setpoints") is True:  # not a silent no-op
            raise SpecError("tank.pays_setpoints", True, "false for method 'classical' (it has no tank to pay "
                            "with; the energy-budget mode is built for the proposed law)")
        return None
    if raw is None:
        raise SpecError("tank", "<missing>", f"a tank section (E0, E_min, E_max, delta_alpha) for method {method!r}")
    E_min = _positive(raw["E_min"], "tank.E_min", "a lower tank limit > 0 [J]")
    E0 = float(raw["E0"])
    if not math.isfinite(E0) or E0 < E_min:
        raise SpecError("tank.E0", raw["E0"], f"an initial energy >= E_min = {E_min} [J]")
    E_max = float(raw["E_max"])
    if not math.isfinite(E_max) or E_max <= E_min:
        raise SpecError("tank.E_max", raw["E_max"], f"an overflow level > E_min = {E_min} [J]")
    if E0 > E_max:
        raise SpecError("tank.E0", raw["E0"], f"an initial energy <= E_max = {E_max} [J] (E_max is the tank's upper limit)")
    delta = float(raw["delta_alpha"])
    if not math.isfinite(delta) or delta < 0:
        raise SpecError("tank.delta_alpha", raw["delta_alpha"], "a valve width >= 0 [J]")
    settle = raw.get("settle", False)
    if not isinstance(settle, bool):
        raise SpecError("tank.settle", settle, "true or false")
    pays = raw.get("pays_setpoints", False)
    if not isinstance(pays, bool):
        raise SpecError("tank.pays_setpoints", pays, "true or false")
    if pays and method != "proposed":
        raise SpecError("tank.pays_setpoints", pays, f"false for method {method!r} (the energy-budget mode is "
                        "built for the proposed law only)")
    reserve = raw.get("reserve", 0.5)
    if isinstance(reserve, bool) or not isinstance(reserve, (int, float)) or not (0.0 <= reserve < 1.0):
        raise SpecError("tank.reserve", reserve, "a fraction of E_min in [0, 1) that settled samples may draw below E_min")
    return Tank(E0, E_min, E_max, delta, settle, pays, float(reserve))


def task_jacobians_numeric(robot: Robot, tasks: tuple[Task, ...], q: np.ndarray) -> list[np.ndarray]:
    """Task Jacobians at q with Pinocchio's numeric algorithms (for validation only)."""
    model = robot.model
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    out = []
    for t in tasks:
        if t.type == "joint":
            J = np.zeros((1, model.nv))
            J[0, robot.joint_index_v(t.joint)] = 1.0
        else:
            J6 = pin.getFrameJacobian(model, data, robot.frame_id(t.frame), pin.LOCAL_WORLD_ALIGNED)
            J = t.axes @ J6[:3] if t.type == "position" else J6[3:]
        out.append(J)
    return out


def task_values_numeric(robot: Robot, tasks: tuple[Task, ...], q: np.ndarray) -> list[np.ndarray]:
    """Flat xd-layout entries of every task's value at q (orientation: R row-major), Pinocchio's numeric FK."""
    model = robot.model
    data = model.createData()
    q = np.asarray(q, dtype=float)
    pin.framesForwardKinematics(model, data, q)
    out = []
    for t in tasks:
        if t.type == "joint":
            out.append(np.array([q[robot.joint_index_v(t.joint)]]))
            continue
        oMf = data.oMf[robot.frame_id(t.frame)]
        if t.type == "position":
            out.append(t.axes @ np.asarray(oMf.translation))
        else:
            out.append(np.asarray(oMf.rotation).reshape(-1).copy())
    return out


def _check_hierarchy(robot: Robot, tasks: tuple[Task, ...], q0: np.ndarray) -> None:
    n = robot.nv
    dims = [t.dim for t in tasks]
    if sum(dims) != n:
        listed = ", ".join(f"{t.name}={t.dim}" for t in tasks)
        raise SpecError("tasks", listed, f"task dimensions summing to the robot's n = {n} (they sum to {sum(dims)})")
    Js = task_jacobians_numeric(robot, tasks, q0)
    if not all(np.all(np.isfinite(J)) for J in Js):
        raise SpecError("q0", q0.tolist(), "a configuration where every task Jacobian is finite "
                        "(check the magnitudes of q0 and of robot.frames translations)")
    for k in range(1, len(tasks) + 1):
        stacked = np.vstack(Js[:k])
        s = np.linalg.svd(stacked, compute_uv=False)
        if s[-1] < 1e-6 * max(1.0, s[0]):
            names = ", ".join(t.name for t in tasks[:k])
            raise SpecError("tasks", names, f"tasks whose stacked Jacobian is non-singular at q0; "
                            f"[{names}] has smallest singular value {s[-1]:.3g} at q0")


ROTATION_TOL = 1e-6  # |R R^T - I| and |det R - 1| allowed in a given R_d (row-major input rounding)


def _rotation(value: np.ndarray, field: str) -> None:
    R = value.reshape(3, 3)
    if np.abs(R @ R.T - np.eye(3)).max() > ROTATION_TOL or abs(np.linalg.det(R) - 1.0) > ROTATION_TOL:
        raise SpecError(field, value.tolist(), f"a rotation matrix R_d, row-major (R R^T = I, det R = +1, "
                        f"within {ROTATION_TOL:g})")


def _check_joint_targets(robot: Robot, tasks: tuple[Task, ...], trajectories, steps: list[SetpointStep],
                         initial: list[np.ndarray]) -> None:
    """A trajectory may not command a joint task beyond its joint's limits (URDF). Called by
    the trajectory parser before it times the waypoints: a target out of reach is named as
    such, not as a move too fast for its time."""
    if not any(tasks[tr.task].type == "joint" for tr in trajectories):
        return
    from .limits import _model_limits
    from .trajectory import targets

    lo, hi = _model_limits(robot)
    for k, field, x in targets(trajectories, list(steps), list(initial)):
        t = tasks[k]
        if t.type != "joint":
            continue
        j = robot.joint_index_v(t.joint)
        if not lo[j] <= float(x[0]) <= hi[j]:
            unit = "m" if t.prismatic else "rad"
            raise SpecError(field, round(float(x[0]), 6), f"a set-point of joint {t.joint} within its limits "
                            f"[{lo[j]:.4g}, {hi[j]:.4g}] {unit}")


def _parse_scenario(raw: dict | None, tasks: tuple[Task, ...], n: int, sample_time: float,
                    task_values: Callable[[], list[np.ndarray]], check_targets=None) -> Scenario:
    """`task_values()`: every task's value at q0 (the default initial set-points), computed only
    if needed; `check_targets(trajectories, steps, initial set-points)`: see parse_trajectories."""
    raw = raw or {}
    index = {t.name: k for k, t in enumerate(tasks)}
    dq0 = np.asarray(raw.get("dq0", [0.0] * n), dtype=float)
    if dq0.shape != (n,) or not np.all(np.isfinite(dq0)):
        raise SpecError("scenario.dq0", raw.get("dq0"), f"{n} finite joint velocities [rad/s]")
    duration = _positive(raw.get("duration", 5.0), "scenario.duration", "a duration > 0 [s]")
    if duration < sample_time:
        raise SpecError("scenario.duration", raw.get("duration", 5.0),
                        f"a duration >= sample_time = {sample_time} s (at least one control step)")

    def task_of(name: str, field: str) -> int:
        if name not in index:
            raise UnknownNameError("task", name, index, field)
        return index[name]

    initial = {}
    for name, value in (raw.get("initial") or {}).items():
        k = task_of(name, f"scenario.initial.{name}")
        arr = np.asarray(value, dtype=float)
        if arr.shape != (tasks[k].xd_size,):
            raise SpecError(f"scenario.initial.{name}", value, count(tasks[k].xd_size, "value"))
        if tasks[k].type == "orientation":
            _rotation(arr, f"scenario.initial.{name}")
        initial[k] = arr
    steps = []
    for j, st in enumerate(raw.get("steps") or []):
        f = f"scenario.steps[{j}]"
        k = task_of(st["task"], f"{f}.task")
        if ("offset" in st) == ("value" in st):
            raise SpecError(f, st, "exactly one of 'offset' and 'value'")
        t = tasks[k]
        size = 3 if (t.type == "orientation" and "offset" in st) else t.xd_size
        arr = np.asarray(st.get("offset", st.get("value")), dtype=float)
        if arr.shape != (size,):
            raise SpecError(f"{f}.{'offset' if 'offset' in st else 'value'}", arr.tolist(), count(size, "value"))
        if t.type == "orientation" and "value" in st:
            _rotation(arr, f"{f}.value")
        if not 0 <= float(st["t"]) < duration:
            raise SpecError(f"{f}.t", st["t"], f"a time in [0, scenario.duration = {duration}) [s]")
        steps.append(SetpointStep(float(st["t"]), k, arr if "offset" in st else None, arr if "value" in st else None))

    def setpoints_at_0() -> list[np.ndarray]:
        return [initial.get(k, v) for k, v in enumerate(task_values())]

    # before the sort: messages name steps by their place in the file
    trajectories = parse_trajectories(raw.get("trajectories"), tasks, steps, duration, sample_time, setpoints_at_0,
                                      check_targets)
    steps.sort(key=lambda s: s.t_s)
    return Scenario(dq0, duration, tuple(steps), initial, trajectories=trajectories)


def _keep(robot_name: str, keep: list[str], lock: dict[str, float]) -> dict[str, float]:
    """robot.keep as a lock of every other joint: at its robot.lock value, else at 0 clipped
    into the joint's limits."""
    full = robot_for(RobotSpec(robot_name, {}, ()))
    names = full.joint_names
    for k, name in enumerate(keep):
        if name not in names:
            raise UnknownNameError("joint", name, names, f"robot.keep[{k}]")
        if name in lock:
            raise SpecError(f"robot.keep[{k}]", name, "a joint that robot.lock does not also fix")
    if len(set(keep)) != len(keep):
        raise SpecError("robot.keep", keep, "joint names without repeats")
    for name in lock:
        if name not in names:
            raise UnknownNameError("joint", name, names, "robot.lock")
    lo, hi = full.model.lowerPositionLimit, full.model.upperPositionLimit
    return {name: lock.get(name, float(np.clip(0.0, lo[j], hi[j]))) for j, name in enumerate(names) if name not in keep}


LIMIT_TOL = 1e-9  # [rad or m]: a q0 written with rounded digits at a limit is still at it


def _check_limits(robot: Robot, q0: np.ndarray) -> None:
    """q0 within the model's joint limits (URDF <limit>; unlimited joints have infinite bounds)."""
    lo, hi = np.asarray(robot.model.lowerPositionLimit), np.asarray(robot.model.upperPositionLimit)
    for j, name in enumerate(robot.joint_names):
        if q0[j] < lo[j] - LIMIT_TOL or q0[j] > hi[j] + LIMIT_TOL:
            raise SpecError(f"q0[{j}]", float(q0[j]), f"a value within the limits of joint {name}: "
                            f"[{lo[j]:.6g}, {hi[j]:.6g}] [rad or m]")


def _check_names(raw: dict) -> None:
    """Names are C identifiers: a full match (JSON Schema's pattern lets a trailing newline through)."""
    if not re.fullmatch(r"[a-z][a-z0-9_]*", raw["name"]) or len(raw["name"]) > NAME_MAX_LEN:
        raise SpecError("name", raw["name"], f"a C identifier prefix [a-z][a-z0-9_]* of at most {NAME_MAX_LEN} characters")
    for k, t in enumerate(raw["tasks"]):
        if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", t["name"]) or len(t["name"]) > NAME_MAX_LEN:
            raise SpecError(f"tasks[{k}].name", t["name"], f"an identifier [A-Za-z][A-Za-z0-9_]* of at most "
                            f"{NAME_MAX_LEN} characters")


def _payload_body(raw: dict, field: str) -> tuple[float, tuple, tuple]:
    """(mass, com, inertia entries) of a payload mapping: mass >= 0, the inertia a body's."""
    mass = float(raw["mass"])
    if not (math.isfinite(mass) and mass >= 0.0):
        raise SpecError(f"{field}.mass", raw["mass"], "a mass >= 0 [kg]")
    com = tuple(float(c) for c in raw.get("com", (0.0, 0.0, 0.0)))
    if not all(math.isfinite(c) for c in com):
        raise SpecError(f"{field}.com", raw["com"], "three finite coordinates in the frame [m]")
    inertia = [float(v) for v in raw.get("inertia", (0.0, 0.0, 0.0))]
    if len(inertia) == 3:  # principal moments along the frame's axes
        inertia = [inertia[0], 0.0, 0.0, inertia[1], 0.0, inertia[2]]
    if not inertia_is_physical(inertia):
        raise SpecError(f"{field}.inertia", raw.get("inertia"),
                        "the inertia of a body about its centre of mass [kg m^2], [xx, xy, xz, yy, yz, zz] or "
                        "[xx, yy, zz]: positive semidefinite, with I_xx + I_yy >= I_zz and permutations")
    return mass, com, tuple(inertia)


def _parse_payload(raw: dict | None, robot) -> Payload | None:
    """robot.payload: the frame must exist, the mass be >= 0 and the inertia a body's."""
    if raw is None:
        return None
    robot.frame_id(raw["frame"], "robot.payload.frame")
    return Payload(raw["frame"], *_payload_body(raw, "robot.payload"))


def _parse_payload_changes(raw: list | None, payload: Payload | None, duration: float) -> tuple:
    """scenario.payload: each change's body, its time in the run, and when the controller is told."""
    if not raw:
        return ()
    if payload is None:
        raise SpecError("scenario.payload", raw, "changes of a payload declared in robot.payload (its frame)")
    out = []
    for j, ch in enumerate(raw):
        f = f"scenario.payload[{j}]"
        t = float(ch["t"])
        if not 0.0 <= t < duration:
            raise SpecError(f"{f}.t", ch["t"], f"a time in [0, scenario.duration = {duration}) [s]")
        mass, com, inertia = _payload_body(ch, f)
        tell = ch.get("tell", True)
        if isinstance(tell, bool):
            tell_s = t if tell else None
        elif math.isfinite(float(tell)) and float(tell) >= 0.0:
            tell_s = t + float(tell)
        else:
            raise SpecError(f"{f}.tell", tell, "true, false or a delay >= 0 [s]")
        out.append(PayloadChange(t, np.array([mass, *com, *inertia]), tell_s))
    return tuple(sorted(out, key=lambda c: c.t_s))


def parse_spec(raw: Any, source: str = "<spec>") -> Spec:
    if not isinstance(raw, dict):
        raise SpecError("<spec>", raw, "a YAML mapping with the keys name, robot, method, sample_time, tasks, q0")
    _schema_check(raw)
    _check_names(raw)
    method = raw["method"]
    if method not in METHODS:  # also enforced by the schema
        raise SpecError("method", method, " | ".join(METHODS))
    r = raw["robot"]
    lock = r.get("lock", [])
    lock = {name: 0.0 for name in lock} if isinstance(lock, list) else {k: float(v) for k, v in lock.items()}
    if "keep" in r:
        lock = _keep(r["name"], r["keep"], lock)
    frames = tuple(
        ExtraFrameSpec(f["name"], f["parent"], tuple(map(float, f.get("translation", (0, 0, 0)))),
                       tuple(math.radians(a) for a in f.get("rpy_deg", (0, 0, 0))))
        for f in r.get("frames", [])
    )
    arm = r.get("armature")
    if isinstance(arm, dict):
        arm = tuple(sorted((k, float(v)) for k, v in arm.items()))
    elif isinstance(arm, list):
        arm = tuple(float(a) for a in arm)
    elif arm is not None:
        arm = float(arm)
    robot_spec = RobotSpec(r["name"], lock, frames, arm)
    robot = robot_for(robot_spec)
    sample_time = _positive(raw["sample_time"], "sample_time", "a sample time > 0 [s]")
    tank = _parse_tank(raw.get("tank"), method)
    names = [t["name"] for t in raw["tasks"]]
    for k, name in enumerate(names):
        # The header's macros are upper case: x1 and X1 would define NAME_XD_X1 twice.
        earlier = [other for other in names[:k] if other.upper() == name.upper()]
        if earlier:
            raise SpecError(f"tasks[{k}].name", name, f"a task name not used by an earlier task, ignoring case "
                            f"(the C macros are upper case; {earlier[0]!r} is taken)")
    tasks = tuple(_parse_task(t, k, robot, method) for k, t in enumerate(raw["tasks"]))
    q0 = np.asarray(raw["q0"], dtype=float)
    if q0.shape != (robot.nv,):
        raise SpecError("q0", raw["q0"], f"{robot.nv} joint values for joints {robot.joint_names}")
    _check_limits(robot, q0)
    _check_hierarchy(robot, tasks, q0)
    scenario = _parse_scenario(raw.get("scenario"), tasks, robot.nv, sample_time,
                               lambda: task_values_numeric(robot, tasks, q0),
                               lambda trajs, steps, initial: _check_joint_targets(robot, tasks, trajs, steps, initial))
    scene = parse_scene((raw.get("scenario") or {}).get("scene"), robot, tasks, scenario.duration_s, sample_time,
                        raw.get("plant"))
    if scene is not None:
        scenario = dataclasses.replace(scenario, scene=scene)
    eps = float(raw.get("singular_threshold", DEFAULT_SINGULAR_THRESHOLD))
    if not (0.0 < eps < 0.5):
        raise SpecError("singular_threshold", raw.get("singular_threshold"), "a number in (0, 0.5)")
    damping_limit = raw.get("damping_limit", DEFAULT_DAMPING_LIMIT)
    if damping_limit is not None:
        damping_limit = float(damping_limit)
        if not (0.0 < damping_limit < 2.0):
            raise SpecError("damping_limit", raw["damping_limit"], "a number in (0, 2), or null to turn the limit off")
    limits = parse_limits(raw.get("limits"), robot, q0)
    payload = _parse_payload(r.get("payload"), robot)
    changes = _parse_payload_changes((raw.get("scenario") or {}).get("payload"), payload, scenario.duration_s)
    if changes:
        scenario = dataclasses.replace(scenario, payload_changes=changes)
    spec = Spec(raw["name"], robot_spec, method, sample_time, tank, tasks, q0, scenario, eps, damping_limit, raw,
                limits, payload)
    clash = macro_collision(spec)
    if clash:
        kind, a, b = clash
        raise SpecError("tasks[].name", ", ".join(t.name for t in tasks),
                        f"task names whose C macros differ: {spec.name.upper()}_{kind}_{c_macro(b.name)} would name "
                        f"both {a.name} ({a.doc}) and {b.name} ({b.doc}); rename a task")
    if raw.get("plant"):  # the whole spec at load, by every command: the plant's per-joint values too
        from .plant import plant_of

        src = Path(source)
        plant_of(spec, base_dir=src.parent if src.is_file() else None)
    return spec


def with_method(spec: Spec, method: str) -> Spec:
    """The same robot, tasks and scenario under another method (for comparisons): the spec's
    own content parsed again, so every method-dependent default (the tank's) is the parser's."""
    return parse_spec({**spec.raw, "method": method}, source=f"{spec.name} ({method})")
