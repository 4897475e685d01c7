"""The parsed `plant:` section of a spec: per-joint arrays in the order of q, SI units.

`plant_of(spec, overrides)` reads `spec.raw["plant"]` (validated by the spec schema),
merges `overrides` (the `simulate` flags, same keys) over it and checks every value,
raising SpecError("plant.<key>", value, what is valid). An absent section, or one that
sets nothing, is the exact model: `Plant.exact` is True and the simulation is unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SpecError
from .model import Spec
from .robot import robot_for


@dataclass(frozen=True, eq=False)
class Plant:
    """What the simulated plant adds to (or changes in) the controller's model."""

    n: int
    mjcf: Path | None = None  # an external MJCF as the plant
    coulomb_Nm: np.ndarray | None = None  # (n,) MuJoCo frictionloss
    viscous_Nms: np.ndarray | None = None  # (n,) friction.viscous + damping
    armature_kgm2: np.ndarray | None = None  # (n,) plant-only rotor inertia
    q_lower: np.ndarray | None = None  # (n,) joint limits [rad] (None: unlimited)
    q_upper: np.ndarray | None = None
    torque_limit_Nm: np.ndarray | None = None  # (n,) |tau applied| <= limit
    torque_rate_Nm_s: float | None = None  # |tau_k - tau_{k-1}| <= rate dt
    noise_q: np.ndarray | None = None  # (n,) std [rad]
    noise_dq: np.ndarray | None = None  # (n,) std [rad/s]
    quant_q: np.ndarray | None = None  # (n,) step [rad]
    quant_dq: np.ndarray | None = None  # (n,) step [rad/s]
    delay: int = 0  # samples between measurement and torque
    perturbation_pct: float = 0.0  # +-p % on mass, CoM, second moments
    seed: int = 0
    allow_mismatch: bool = False  # accept an MJCF that is measurably another robot (identity.py)

    @property
    def exact(self) -> bool:
        """True if nothing differs from the controller's model."""
        return (self.mjcf is None and self.delay == 0 and self.perturbation_pct == 0.0
                and self.torque_rate_Nm_s is None and self.q_lower is None
                and self.torque_limit_Nm is None
                and not any(_sets(getattr(self, f)) for f in (
                    "coulomb_Nm", "viscous_Nms", "armature_kgm2", "noise_q", "noise_dq", "quant_q", "quant_dq")))

    @property
    def features(self) -> list[str]:
        """What the plant sets, in words (for titles and tables)."""
        names = (("coulomb_Nm", "Coulomb friction"), ("viscous_Nms", "viscous friction"), ("armature_kgm2", "armature"),
                 ("q_lower", "joint limits"), ("torque_limit_Nm", "torque limits"),
                 ("torque_rate_Nm_s", "torque-rate limit"), ("noise_q", "noise on q"), ("noise_dq", "noise on dq"),
                 ("quant_q", "quantised q"), ("quant_dq", "quantised dq"))
        out = [label for attr, label in names if _sets(getattr(self, attr))]
        return out + ([f"delay {self.delay} samples"] if self.delay else [])

    @property
    def seeds(self) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
        """Independent streams for (perturbation, noise) from `seed`."""
        pert, noise = np.random.SeedSequence(self.seed).spawn(2)
        return pert, noise


def _per_joint(value: Any, n: int, field: str, what: str, allow_zero: bool = True) -> np.ndarray | None:
    """A scalar or n values, finite and >= 0 (> 0 if not allow_zero); None if absent."""
    if value is None:
        return None
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0) or (not allow_zero and np.any(arr <= 0)):
        sign = ">= 0" if allow_zero else "> 0"
        raise SpecError(field, value, f"{what} {sign}: a scalar or {n} values (one per joint)")
    return arr


def _limits(value: Any, spec: Spec) -> tuple[np.ndarray | None, np.ndarray | None]:
    if value is None or value is False:
        return None, None
    n = spec.n
    if value is True:
        model = robot_for(spec.robot).model
        lo, hi = np.asarray(model.lowerPositionLimit, float), np.asarray(model.upperPositionLimit, float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise SpecError("plant.joint_limits", True, "{lower, upper} per joint [rad]: the robot's URDF "
                            f"gives no finite limits (lower {lo.tolist()}, upper {hi.tolist()})")
    else:
        lo, hi = np.asarray(value["lower"], float), np.asarray(value["upper"], float)
        if lo.shape != (n,) or hi.shape != (n,) or not np.all(lo < hi):
            raise SpecError("plant.joint_limits", value, f"{n} lower and {n} upper limits with lower < upper [rad]")
    if np.any(spec.q0 <= lo) or np.any(spec.q0 >= hi):
        raise SpecError("plant.joint_limits", {"lower": lo.tolist(), "upper": hi.tolist()},
                        f"limits that contain q0 = {spec.q0.tolist()} strictly")
    return lo, hi


def _torque_limit(value: Any, spec: Spec) -> np.ndarray | None:
    if value is None:
        return None
    if value == "urdf":
        effort = np.asarray(robot_for(spec.robot).model.effortLimit, float)
        if not np.all(np.isfinite(effort)) or np.any(effort <= 0):
            raise SpecError("plant.torque_limit", "urdf", f"explicit limits [Nm]: the URDF's effort limits are {effort.tolist()}")
        return effort
    return _per_joint(value, spec.n, "plant.torque_limit", "torque limits [Nm]", allow_zero=False)


def _pair(raw: dict, key: str, n: int, unit_q: str, unit_dq: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    sub = raw.get(key) or {}
    return (_per_joint(sub.get("q"), n, f"plant.{key}.q", f"values [{unit_q}]", allow_zero=True),
            _per_joint(sub.get("dq"), n, f"plant.{key}.dq", f"values [{unit_dq}]", allow_zero=True))


def _sets(value) -> bool:
    """A plant value that changes something: given, and (arrays) not all zero. An explicit 0
    still matters on an external MJCF, where it replaces the file's value."""
    return value is not None and (not isinstance(value, np.ndarray) or bool(np.any(value)))


def plant_of(spec: Spec, overrides: dict | None = None, base_dir: Path | None = None) -> Plant:
    """The plant of `spec` with `overrides` (same keys as the section) applied on top."""
    raw = {**(spec.raw.get("plant") or {}), **{k: v for k, v in (overrides or {}).items() if v is not None}}
    n = spec.n
    mjcf = raw.get("mjcf")
    if mjcf is not None:
        mjcf = Path(mjcf)
        if not mjcf.is_absolute() and base_dir is not None:
            mjcf = base_dir / mjcf
        if not mjcf.is_file():
            raise SpecError("plant.mjcf", str(mjcf), "the path of an existing MJCF (.xml) file")
    fr = raw.get("friction") or {}
    coulomb = _per_joint(fr.get("coulomb"), n, "plant.friction.coulomb", "Coulomb friction torques [Nm]")
    viscous = _per_joint(fr.get("viscous"), n, "plant.friction.viscous", "viscous friction [Nms/rad]")
    damping = _per_joint(raw.get("damping"), n, "plant.damping", "joint damping [Nms/rad]")
    if damping is not None:
        viscous = damping if viscous is None else viscous + damping
    armature = _per_joint(raw.get("armature"), n, "plant.armature", "armature [kg m^2]")
    lo, hi = _limits(raw.get("joint_limits"), spec)
    rate = raw.get("torque_rate_limit")
    if rate is not None and not (math.isfinite(float(rate)) and float(rate) > 0):
        raise SpecError("plant.torque_rate_limit", rate, "a torque rate limit > 0 [Nm/s]")
    noise_q, noise_dq = _pair(raw, "noise", n, "rad", "rad/s")
    quant_q, quant_dq = _pair(raw, "quantisation", n, "rad", "rad/s")
    delay = raw.get("delay", 0)
    if isinstance(delay, bool) or not isinstance(delay, int) or delay < 0:
        raise SpecError("plant.delay", delay, "a whole number of samples >= 0")
    pct = raw.get("perturbation", 0.0)
    if not (math.isfinite(float(pct)) and 0.0 <= float(pct) < 100.0):
        raise SpecError("plant.perturbation", pct, "a percentage in [0, 100)")
    if mjcf is not None and float(pct) > 0:
        raise SpecError("plant.perturbation", pct, "0 with plant.mjcf (an external MJCF brings its own inertias)")
    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SpecError("plant.seed", seed, "an integer >= 0")
    allow = raw.get("allow_mismatch", False)
    if not isinstance(allow, bool):
        raise SpecError("plant.allow_mismatch", allow, "true or false")
    return Plant(n, mjcf, coulomb, viscous, armature, lo, hi,
                 _torque_limit(raw.get("torque_limit"), spec), None if rate is None else float(rate),
                 noise_q, noise_dq, quant_q, quant_dq, delay, float(pct), seed, allow)


