"""Closed-loop simulation of a spec's scenario in MuJoCo, and the run log.

One controller call per `mj_step` (zero-order hold of tau over the four RK4 stages), at
`spec.sample_time_s`, from `spec.q0` and `scenario.dq0`, with xd(t) from
`tankctl.tools.scenario`. Sample k (t_k = k dt) logs what the controller saw and did:
q_k, dq_k, xd_k, tau_k, diag_k (at this sample, layout `diag_layout`) and the status.

Backends: "generated" (the compiled C, `tankctl.pipeline.compiled_controller`) and
"numeric" (`tankctl.tools.reference.NumericController`); anything else with the same
`init(q0)` / `step(q, dq, xd, dt, state)` API can be passed as `controller=`.
Status per sample: the controller's return code (0 ok; the generated controller's
warning WARN_SINGULAR, outputs valid, comes from `last_status`). On a ControllerStatusError
the step's fallback torque (if the error carries one, else zeros) is applied, the state is
kept, diag is NaN, the status is logged and the sample is marked `failed`.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tankctl.errors import ControllerStatusError, TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Slot, Spec, diag_layout, state_layout, xd_layout

from .scenario import Schedule, schedule

BACKENDS = ("generated", "numeric")


def make_controller(spec: Spec, backend: str):
    """The controller of `spec` (its method) from `backend` ("generated" or "numeric")."""
    if backend == "generated":
        from tankctl.pipeline import compiled_controller

        return compiled_controller(spec)
    if backend == "numeric":
        try:
            from tankctl.tools.reference import NumericController
        except ImportError as exc:
            raise TankctlError(f"the numeric backend is not available ({exc})") from None
        return NumericController(spec)
    raise TankctlError(f"unknown backend {backend!r}; valid backends are: {', '.join(BACKENDS)}")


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
    plant: object = None  # tankctl.tools.plant.loop.PlantLog on a plant that is not the model, else None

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


def control_step(ctrl, q: np.ndarray, dq: np.ndarray, xd: np.ndarray, dt: float, state: np.ndarray,
                 params=None):
    """One controller call: (tau, state, diag, status, failed); on a ControllerStatusError the
    error's fallback torque (else zeros), the state kept and a NaN diag. params: None (the
    spec's values) or a runtime parameter vector."""
    try:
        tau, state, diag = ctrl.step(q, dq, xd, dt, state, params=params)
        return tau, state, diag, getattr(ctrl, "last_status", 0), False
    except ControllerStatusError as exc:
        return getattr(exc, "fallback_tau", np.zeros(len(q))), state, np.nan, exc.status, True


@contextmanager
def mujoco_warnings():
    """Collect MuJoCo's warnings (instead of printing them and writing MUJOCO_LOG.TXT)."""
    import mujoco

    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)


class SimulationDiverged(TankctlError):
    """The closed loop blew up; `run` holds the samples up to the divergence (None where
    the loop does not keep them, as on a plant that is not the model)."""

    def __init__(self, message: str, partial: "Run | None"):
        super().__init__(message)
        self.run = partial


def _divergence_message(what: str, spec: Spec, t_s: float, dq: np.ndarray, warnings: list[str]) -> str:
    """One line: which run, when, the fastest joint (last finite sample) and where to look."""
    joints = robot_for(spec.robot).joint_names
    j = int(np.argmax(np.abs(dq)))
    return (f"{what} diverged at t = {t_s:.4f} s (dt = {spec.sample_time_s:g} s): joint {joints[j]} at "
            f"{dq[j]:.3g} rad/s before MuJoCo gave up ({'; '.join(w.strip() for w in warnings) or 'non-finite q'}); "
            "the sampled loop is likely unstable: `tankctl check` on this spec says why")


def run(spec: Spec, backend: str = "generated", duration: float | None = None, progress: bool = True,
        controller=None, substeps: int = 1, plant=None, params=None) -> Run:
    """Simulate spec's scenario for `duration` [s] (default scenario.duration_s).

    `substeps` RK4 steps of the plant per control sample (tau held over all of them): the
    controller is unchanged, only the plant's integration error shrinks.
    `plant`: a tankctl.tools.plant.Plant that differs from the model (tankctl.tools.plant.loop
    runs it); None or an exact plant: the controller's own model, as below.

    Raises SimulationDiverged (with the run up to that sample) if MuJoCo reports an
    unstable state (it would silently reset it).

    `params`: None (the spec's values) or a gain schedule t [s] -> runtime parameter vector
    (layout params_layout), read at every sample.
    """
    import mujoco

    from .mjmodel import mujoco_model

    if plant is not None and not plant.exact:
        from .plant.loop import run_on_plant

        if substeps != 1:
            raise TankctlError("substeps: a plant that is not the model runs one RK4 step per sample")

        return run_on_plant(spec, plant, backend, duration, progress, controller)
    ctrl = controller if controller is not None else make_controller(spec, backend)
    robot = robot_for(spec.robot)
    m = mujoco_model(robot.model, name=spec.name)
    dt = spec.sample_time_s
    if not (isinstance(substeps, int) and substeps >= 1):
        raise TankctlError(f"substeps: expected an integer >= 1, got {substeps!r}")
    m.opt.timestep = dt / substeps
    d = mujoco.MjData(m)
    d.qpos[:] = spec.q0
    d.qvel[:] = spec.scenario.dq0
    xd_of: Schedule = schedule(spec)
    T = spec.scenario.duration_s if duration is None else float(duration)
    if not (math.isfinite(T) and T >= dt):
        raise TankctlError(f"duration {T!r} is not valid; expected a finite duration >= the sample time {dt} s")
    N = int(round(T / dt))
    n, nxd, ndiag = spec.n, ctrl.nxd, ctrl.ndiag
    t, q, dq = np.arange(N) * dt, np.empty((N, n)), np.empty((N, n))
    xd = np.array([xd_of(tk) for tk in t]).reshape(N, nxd)
    tau, diag, states = np.empty((N, n)), np.empty((N, ndiag)), np.empty((N, ctrl.nstate))
    status, failed = np.zeros(N, dtype=int), np.zeros(N, dtype=bool)
    state = ctrl.init(spec.q0)
    what = f"{spec.name} {spec.method} ({backend})"
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=N, desc=what, unit="step", leave=False, mininterval=0.5)
    wall0 = time.perf_counter()
    with mujoco_warnings() as warnings:
        for k in range(N):
            q[k], dq[k], states[k] = d.qpos, d.qvel, state
            p = None if params is None else params(t[k])
            tau[k], state, diag[k], status[k], failed[k] = control_step(ctrl, q[k], dq[k], xd[k], dt, state, p)
            d.qfrc_applied[:] = tau[k]
            for _ in range(substeps):
                mujoco.mj_step(m, d)
            if warnings or not np.all(np.isfinite(d.qpos)):
                if bar is not None:
                    bar.close()
                keep = slice(0, k + 1)
                partial = Run(spec, backend, t[keep], q[keep], dq[keep], xd[keep], tau[keep], diag[keep],
                              status[keep], failed[keep], states[keep], time.perf_counter() - wall0,
                              xd_of.change_times)
                raise SimulationDiverged(_divergence_message(what, spec, t[k], dq[k], warnings), partial)
            if bar is not None and k % 100 == 99:
                bar.update(100)
    if bar is not None:
        bar.update(N - bar.n)
        bar.close()
    return Run(spec, backend, t, q, dq, xd, tau, diag, status, failed, states, time.perf_counter() - wall0,
               xd_of.change_times)


# ------------------------------------------------------------------------ the log


def log_columns(spec: Spec) -> list[tuple[str, str]]:
    """(name, unit) of every CSV column, in order."""
    joints = robot_for(spec.robot).joint_names
    cols = [("t", "s")]
    cols += [(f"q_{j}", "rad") for j in joints]
    cols += [(f"dq_{j}", "rad/s") for j in joints]
    cols += [(f"tau_{j}", "Nm") for j in joints]
    cols += [(f"xd_{c}", u) for c, u in _columns(xd_layout(spec))]
    cols += _columns(diag_layout(spec))
    cols += [(f"state_{c}", u) for c, u in _columns(state_layout(spec))]
    cols += [("status", "1"), ("failed", "1")]
    return cols


def log_stem(r: Run) -> str:
    return f"{r.spec.name}_{r.method}_{r.backend}"


def write_log(r: Run, out_dir: Path) -> tuple[Path, Path]:
    """Write `<spec>_<method>_<backend>.csv` (commented header with columns and units)
    and a `.npz` with the same arrays; return both paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = out_dir / log_stem(r)
    cols = log_columns(r.spec)
    table = np.column_stack([r.t, r.q, r.dq, r.tau, r.xd, r.diag, r.state, r.status, r.failed])
    if r.plant is not None:  # q, dq are then the measurement; the plant's own columns follow
        from .plant.accounting import log_columns as plant_columns

        extra, extra_table = plant_columns(r)
        cols, table = cols + extra, np.column_stack([table, extra_table])
    header = [
        f"tankctl closed-loop run: spec {r.spec.name} (sha256 {r.spec.sha256[:16]}), method {r.method}, "
        f"backend {r.backend}",
        f"MuJoCo RK4, dt = {r.spec.sample_time_s} s, zero-order hold; one row per control sample; "
        f"diag columns follow diag_layout (storage = S at this sample)",
        *([] if r.plant is None else [f"plant: {r.plant.source}; q, dq = the controller's measurement; "
                                      "W_* = work into the robot up to this sample"]),
        "columns (unit): " + ", ".join(f"{c} ({u})" for c, u in cols),
    ]
    csv = stem.with_suffix(".csv")
    with csv.open("w") as fh:
        fh.write("".join(f"# {line}\n" for line in header))
        fh.write(",".join(c for c, _ in cols) + "\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.17g")
    npz = stem.with_suffix(".npz")
    extra = {} if r.plant is None else {"plant": table[:, len(log_columns(r.spec)):]}
    np.savez_compressed(npz, t=r.t, q=r.q, dq=r.dq, tau=r.tau, xd=r.xd, diag=r.diag, state=r.state,
                        status=r.status, failed=r.failed, columns=np.array([c for c, _ in cols]),
                        units=np.array([u for _, u in cols]), wall_s=r.wall_s, **extra)
    return csv, npz
