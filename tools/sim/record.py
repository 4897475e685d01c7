"""The record of a closed-loop run (`Run`) and the divergence error: what the loops produce and
every consumer reads (metrics, plots, studies), in a module of their own so that
neither loop imports the other."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from tankctl.errors import RunFailedError, TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Slot, Spec, diag_layout


def _columns(slots: tuple[Slot, ...]) -> list[tuple[str, str]]:
    """(column name, unit) per entry of a layout; multi-entry slots get name[j]."""
    out = []
    for s in slots:
        out += [(s.name, s.unit)] if s.size == 1 else [(f"{s.name}[{j}]", s.unit) for j in range(s.size)]
    return out


@dataclass
class Run:
    """A simulated scenario. Arrays have one row per control sample k = 0..N-1."""

    spec: Spec
    backend: str
    t: np.ndarray  # (N,) [s]
    q: np.ndarray  # (N, n) [rad]
    dq: np.ndarray  # (N, n) [rad/s]
    xd: np.ndarray  # (N, nxd) desired values (layout xd_layout)
    tau: np.ndarray  # (N, n) [Nm]
    diag: np.ndarray  # (N, ndiag) (layout diag_layout)
    status: np.ndarray  # (N,) int controller status, 0 = ok (warnings are non-zero too)
    failed: np.ndarray  # (N,) bool: the step raised; its fallback torque was applied
    state: np.ndarray  # (N, nstate) controller state given to step k (layout state_layout)
    wall_s: float = 0.0  # wall-clock seconds of the loop
    setpoint_times: tuple[float, ...] = field(default=())
    plant: object = None  # tankctl.tools.sim.plant.loop.PlantLog on a plant that is not the model, else None
    xd_dot: np.ndarray | None = None  # (N, nxd_dot) set-point velocities (layout xd_dot_layout); None: at rest
    contact: np.ndarray | None = None  # (N, 3) the scene's force on the probe, world frame [N]; None: no scene

    @property
    def method(self) -> str:
        return self.spec.method

    @property
    def diag_slots(self) -> tuple[Slot, ...]:
        return diag_layout(self.spec)

    @property
    def diag_columns(self) -> list[str]:
        return [c for c, _ in _columns(self.diag_slots)]

    def col(self, name: str) -> np.ndarray:
        """The diag slot `name` (e.g. "storage", "err_x1"): (N,) or (N, size)."""
        for s in self.diag_slots:
            if s.name == name:
                block = self.diag[:, s.offset:s.offset + s.size]
                return block[:, 0] if s.size == 1 else block
        raise TankctlError(f"unknown diag slot {name!r}; valid slots are: {', '.join(s.name for s in self.diag_slots)}")

    def task_error(self, k: int) -> np.ndarray:
        """(N,) error magnitude of task k: |x - x_d| [m, rad] (orientation: angle [rad])."""
        e = self.col(f"err_{self.spec.tasks[k].name}")
        return np.abs(e) if e.ndim == 1 else np.linalg.norm(e, axis=1)

    @property
    def ok(self) -> bool:
        """No step failed (warnings such as WARN_SINGULAR do not count)."""
        return not bool(self.failed.any())


class SimulationDiverged(RunFailedError):
    """The closed loop blew up; `run` holds the samples up to the divergence (None where
    the loop does not keep them)."""

    def __init__(self, message: str, partial: "Run | None"):
        super().__init__(message)
        self.run = partial


def divergence_message(what: str, spec: Spec, t_s: float, dq: np.ndarray, warnings: list[str],
                       fallback: str = "non-finite q") -> str:
    """One line: which run, when, the fastest joint (last finite sample) and where to look."""
    joints = robot_for(spec.robot).joint_names
    dq = np.where(np.isfinite(dq), dq, np.inf)  # a non-finite speed is the fastest
    j = int(np.argmax(np.abs(dq)))

    def named(text: str) -> str:  # MuJoCo counts DOFs from 0 in q's order: give each its joint's name
        return re.sub(r"\bDOF (\d+)\b", lambda m: f"DOF {m.group(1)} (joint {joints[int(m.group(1))]})"
                      if int(m.group(1)) < len(joints) else m.group(0), text)

    said = "; ".join(named(w.strip()) for w in warnings) or fallback
    return (f"{what} diverged at t = {t_s:.4f} s (dt = {spec.sample_time_s:g} s): joint {joints[j]} at "
            f"{dq[j]:.3g} rad/s ({said}); "
            "the sampled loop is likely unstable: `tankctl check` on this spec says why")
