"""Parse the spec's `limits` section (control-step.md, "Limits"), with the Franka preset.

Per-joint values are one number (every joint), a list in q order, or {joint: value} (the
joints not named get no limit of that kind: inf bound, zero barrier gains). Joint limits
come from the robot model (Pinocchio's lower/upperPositionLimit, from the URDF) unless
given; continuous joints (infinite or unset limits) get no barrier.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from ..errors import SpecError, count
from ..robots import Robot
from .model import Barrier, Limits

# Franka Emika Panda / FR3, libfranka's documented limits: joint torque tau_J_max [Nm] and
# torque rate dtau_J_max [Nm/s] (1 Nm per 1 ms sample); the joint limits are the URDF's.
# The barrier's layer is the 0.1 rad users already put before each limit; its stiffness
# keeps the force at the limit (k * margin: 50 Nm, 10 Nm at the wrists) below tau_J_max, so
# torque saturation alone never cuts it, and the energy it stores at the limit (2.5 J,
# 0.5 J) is above what the paper's tasks hold (their springs are saturated at 10-15 N/Nm).
PRESETS: dict[str, dict] = {
    "franka": {
        "torque": [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0],
        "torque_rate": 1000.0,
        "barrier": {"margin": 0.1, "stiffness": [500.0, 500.0, 500.0, 500.0, 100.0, 100.0, 100.0],
                    "damping": [10.0, 10.0, 10.0, 10.0, 2.0, 2.0, 2.0]},
    },
}
# The preset is the arm's own drives: a robot is a Franka arm by its joints' names (the
# example-robot-data panda, the shipped fr3, or a user's URDF that keeps Franka's names).
_FRANKA_JOINT = re.compile(r"(panda|fr3)_joint[1-7]")
# What the rate bound does where no command inside it fits the stores (derivations.md, section 9).
RATE_POLICIES = ("yield", "absolute")
_NO_LIMIT = 1e10  # a model limit beyond this is "none" (Pinocchio's defaults for unbounded joints)


def _per_joint(value: Any, robot: Robot, field: str, what: str, absent: float, lo: float = 0.0,
               strict: bool = True) -> np.ndarray:
    """A per-joint vector from a number, a list in q order or a {joint: value} mapping."""
    n = robot.nv
    if isinstance(value, dict):
        out = np.full(n, absent)
        for name, v in value.items():
            out[robot.joint_index_v(name, f"{field}.{name}")] = _number(v, f"{field}.{name}", what, lo, strict)
        return out
    if isinstance(value, list):
        if len(value) != n:
            raise SpecError(field, value, f"{count(n, 'value')} ({what}) for joints {robot.joint_names}")
        return np.array([_number(v, f"{field}[{j}]", what, lo, strict) for j, v in enumerate(value)])
    return np.full(n, _number(value, field, what, lo, strict))


def _number(v: Any, field: str, what: str, lo: float, strict: bool) -> float:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (v > lo if strict else v >= lo)
    if not ok:
        raise SpecError(field, v, what)
    return float(v)


def _model_limits(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """The model's joint limits in v order (revolute/prismatic joints: nq = nv); none -> inf."""
    model = robot.model
    lo, hi = np.full(robot.nv, -np.inf), np.full(robot.nv, np.inf)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq != 1 or jm.nv != 1:
            continue
        a, b = float(model.lowerPositionLimit[jm.idx_q]), float(model.upperPositionLimit[jm.idx_q])
        if math.isfinite(a) and abs(a) < _NO_LIMIT and math.isfinite(b) and abs(b) < _NO_LIMIT and a < b:
            lo[jm.idx_v], hi[jm.idx_v] = a, b
    return lo, hi


def _limit_vector(value: Any, default: np.ndarray, robot: Robot, field: str) -> np.ndarray:
    if value is None:
        return default
    n = robot.nv
    if isinstance(value, dict):
        out = default.copy()
        for name, v in value.items():
            out[robot.joint_index_v(name, f"{field}.{name}")] = _number(v, f"{field}.{name}", "a joint limit [rad or m]", -math.inf, True)
        return out
    if not isinstance(value, list) or len(value) != n:
        raise SpecError(field, value, f"{n} joint limits [rad or m] for joints {robot.joint_names}, or {{joint: limit}}")
    return np.array([_number(v, f"{field}[{j}]", "a joint limit [rad or m]", -math.inf, True) for j, v in enumerate(value)])


def _barrier(raw: dict, robot: Robot, q0: np.ndarray) -> Barrier:
    f = "limits.barrier"
    lo0, hi0 = _model_limits(robot)
    lower = _limit_vector(raw.get("lower"), lo0, robot, f"{f}.lower")
    upper = _limit_vector(raw.get("upper"), hi0, robot, f"{f}.upper")
    for j in range(robot.nv):
        if lower[j] >= upper[j]:
            raise SpecError(f"{f}.lower", float(lower[j]), f"a lower limit below the upper one ({upper[j]:g}) "
                            f"of joint {robot.joint_names[j]}")
    if "margin" not in raw:
        raise SpecError(f"{f}.margin", "<missing>", "the width of the layer inside each limit [rad or m], > 0")
    margin = _per_joint(raw["margin"], robot, f"{f}.margin", "a margin > 0 [rad or m]", 1.0)
    stiffness = _per_joint(raw.get("stiffness", 0.0), robot, f"{f}.stiffness", "a stiffness >= 0 [Nm/rad]", 0.0,
                           strict=False)
    damping = _per_joint(raw.get("damping", 0.0), robot, f"{f}.damping", "a damping >= 0 [Nms/rad]", 0.0,
                         strict=False)
    for j in range(robot.nv):
        if np.isfinite(lower[j]) and np.isfinite(upper[j]) and 2 * margin[j] > upper[j] - lower[j]:
            raise SpecError(f"{f}.margin", float(margin[j]), f"a margin below half the range "
                            f"({(upper[j] - lower[j]) / 2:g}) of joint {robot.joint_names[j]}")
        if not (lower[j] <= q0[j] <= upper[j]):
            raise SpecError("q0", q0.tolist(), f"joint {robot.joint_names[j]} within its limits "
                            f"[{lower[j]:g}, {upper[j]:g}] when limits.barrier is set")
    return Barrier(lower, upper, margin, stiffness, damping)


def parse_limits(raw: dict | None, robot: Robot, q0: np.ndarray) -> Limits | None:
    """The `limits` section, a preset's values overridden key by key by the spec's own."""
    if raw is None:
        return None
    preset = raw.get("preset")
    base: dict = {}
    if preset is not None:
        if preset not in PRESETS:
            raise SpecError("limits.preset", preset, " | ".join(PRESETS))
        base = PRESETS[preset]
        if robot.nv != len(base["torque"]) or not all(_FRANKA_JOINT.fullmatch(name) for name in robot.joint_names):
            raise SpecError("limits.preset", preset, f"a preset for this robot: 'franka' is libfranka's bounds for a "
                            f"Panda/FR3 (joints panda_joint1..7 or fr3_joint1..7), and {robot.name} has joints "
                            f"{robot.joint_names}; write limits.torque and limits.torque_rate from its datasheet")
    merged = {**base, **{k: v for k, v in raw.items() if k != "preset"}}
    if isinstance(base.get("barrier"), dict) and isinstance(raw.get("barrier"), dict):
        merged["barrier"] = {**base["barrier"], **raw["barrier"]}
    torque = rate = barrier = None
    if merged.get("torque") is not None:
        torque = _per_joint(merged["torque"], robot, "limits.torque", "a torque bound > 0 [Nm]", math.inf)
    if merged.get("torque_rate") is not None:
        rate = _per_joint(merged["torque_rate"], robot, "limits.torque_rate", "a torque-rate bound > 0 [Nm/s]",
                          math.inf)
    if merged.get("barrier") is not None:
        barrier = _barrier(merged["barrier"], robot, q0)
    policy = merged.get("rate_policy", "yield")
    if policy not in RATE_POLICIES:
        raise SpecError("limits.rate_policy", policy, " | ".join(RATE_POLICIES))
    if torque is None and rate is None and barrier is None:
        return None
    return Limits(torque, rate, barrier, preset, policy)
