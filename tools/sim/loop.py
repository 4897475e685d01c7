"""Closed-loop simulation of a spec's scenario in MuJoCo, and the run log.

One controller call per `mj_step` (zero-order hold of tau over the four RK4 stages), at
`spec.sample_time_s`, from `spec.q0` and `scenario.dq0`, with xd(t) from
`tankctl.tools.sim.scenario`. Sample k (t_k = k dt) logs what the controller saw and did:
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

import numpy as np

from tankctl.errors import TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec

from .controller import control_step, make_controller, mujoco_warnings
from .record import Run, SimulationDiverged, divergence_message
from .scenario import Schedule, schedule, setpoint_tables


def run(spec: Spec, backend: str = "generated", duration: float | None = None, progress: bool = True,
        controller=None, substeps: int = 1, plant=None, params=None, native: bool | None = None,
        feedforward: bool = True, payload_events=()) -> Run:
    """Simulate spec's scenario for `duration` [s] (default scenario.duration_s).

    `substeps` RK4 steps of the plant per control sample (tau held over all of them): the
    controller is unchanged, only the plant's integration error shrinks.
    `plant`: a tankctl.tools.sim.plant.Plant that differs from the model (tankctl.tools.sim.plant.loop
    runs it); None or an exact plant: the controller's own model, as below.

    Raises SimulationDiverged (with the run up to that sample) if MuJoCo reports an
    unstable state (it would silently reset it).

    `params`: None (the spec's values) or a gain schedule t [s] -> runtime parameter vector
    (layout params_layout), read at every sample.

    `native`: run the loop in C (tankctl.tools.sim.native: the same calls on the same values,
    the same Run bit for bit) — None: whenever the controller is a compiled one, False: the
    Python loop, True: the C loop or an error.

    `feedforward`: pass the trajectories' set-point velocities to the controller (NAME_track);
    False gives it the moving xd alone (its dampers then brake the motion: for comparisons).

    `payload_events`: (t [s], payload) pairs, the plant's payload (parameter layout, in
    spec.payload.frame) from that sample on (tankctl.tools.sim.plant.payload): a pick-up or a
    drop. Telling the controller is `params`' job (a schedule of payload_mass, ...).
    """
    import mujoco

    from .mjmodel import mujoco_model
    from .plant.model import plant_pinocchio_model

    scene = spec.scenario.scene
    changes = spec.scenario.payload_changes
    if changes and not payload_events:  # the spec's pick-ups and drops, and when the controller hears of them
        from .plant.payload import told_params

        payload_events = [(c.t_s, c.value) for c in changes]
        if params is None:
            params = told_params(spec, controller)
    if plant is not None and not plant.exact:
        if payload_events:
            raise TankctlError("scenario.payload runs on the controller's own model; the plant section makes "
                               "another plant: remove one of the two")
        from tankctl.tools.sim.plant.loop import run_on_plant

        if scene is not None:
            raise TankctlError(f"scenario.scene ({scene.type}) runs on the controller's own model; the plant "
                               "section makes another plant: remove one of the two")

        if substeps != 1:
            raise TankctlError("substeps: a plant that is not the model runs one RK4 step per sample")

        return run_on_plant(spec, plant, backend, duration, progress, controller)
    ctrl = controller if controller is not None else make_controller(spec, backend)
    robot = robot_for(spec.robot)
    if scene is not None:
        from .scene import table

        m = mujoco_model(plant_pinocchio_model(spec), name=spec.name, attachments=table.attachments(spec))
        k_off = table.removal_sample(spec)
        events = {} if k_off is None else {k_off: lambda: table.set_present(m, False)}
    else:
        m, events = mujoco_model(plant_pinocchio_model(spec), name=spec.name), {}
    dt = spec.sample_time_s
    if payload_events:
        events = _merged(events, _payload_events(spec, m, payload_events, dt))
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
    xd, xd_dot = setpoint_tables(xd_of, spec, t, nxd)
    if not feedforward:
        xd_dot = None
    tau, diag, states = np.empty((N, n)), np.empty((N, ndiag)), np.empty((N, ctrl.nstate))
    status, failed = np.zeros(N, dtype=int), np.zeros(N, dtype=bool)
    state = ctrl.init(spec.q0)
    what = f"{spec.name} {spec.method} ({backend})"
    loop = _native(ctrl, m, n, native)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=N, desc=what, unit="step", leave=False, mininterval=0.5)
    wall0 = time.perf_counter()
    with mujoco_warnings() as warnings:
        if loop is not None:
            k_bad = _run_native(loop, ctrl, m, d, substeps, dt, t, xd, params, state, q, dq, states, tau, diag,
                                status, failed, bar, xd_dot, events)
        else:
            k_bad = _run_python(ctrl, m, d, substeps, dt, t, xd, params, state, q, dq, states, tau, diag,
                                status, failed, bar, warnings, xd_dot, events)
        if k_bad is not None:
            if bar is not None:
                bar.close()
            keep = slice(0, k_bad + 1)
            partial = Run(spec, backend, t[keep], q[keep], dq[keep], xd[keep], tau[keep], diag[keep],
                          status[keep], failed[keep], states[keep], time.perf_counter() - wall0,
                          xd_of.change_times, xd_dot=None if xd_dot is None else xd_dot[keep],
                          contact=_contact(spec, m, q[keep], dq[keep], tau[keep]))
            raise SimulationDiverged(divergence_message(what, spec, t[k_bad], dq[k_bad], warnings), partial)
    if bar is not None:
        bar.update(N - bar.n)
        bar.close()
    return Run(spec, backend, t, q, dq, xd, tau, diag, status, failed, states, time.perf_counter() - wall0,
               xd_of.change_times, xd_dot=xd_dot, contact=_contact(spec, m, q, dq, tau))


def _payload_events(spec: Spec, m, changes, dt: float) -> dict:
    """Sample -> the plant's payload change made before that sample's step."""
    from .plant.payload import set_payload

    if spec.payload is None:
        raise TankctlError("payload_events: the spec has no robot.payload (the frame the payload is fixed in)")
    from .plant.payload import sample_of

    out = {}
    for t_s, value in changes:
        out[sample_of(t_s, dt)] = (lambda v=np.asarray(value, dtype=float): set_payload(m, spec, v))
    return out


def _merged(a: dict, b: dict) -> dict:
    """Sample -> change: both where both have one (a's first), never one replacing the other."""
    out = dict(a)
    for k, f in b.items():
        out[k] = (lambda f0=out[k], f1=f: (f0(), f1())) if k in out else f
    return out


def _contact(spec: Spec, m, q, dq, tau):
    """The scene's force on the probe per sample (N, 3) [N], or None without a scene."""
    if spec.scenario.scene is None:
        return None
    from .scene import table

    return table.contact_log(spec, m, q, dq, tau)


def split_at(call, events: dict):
    """`call(k0, k1) -> end` that stops at each sample of `events` and runs its change first."""
    def split(k0: int, k1: int) -> int:
        for k in sorted(e for e in events if k0 <= e < k1):
            if k > k0:
                end = call(k0, k)
                if end < k:
                    return end
            events[k]()
            k0 = k
        return call(k0, k1)

    return split


def _native(ctrl, m, n: int, native: bool | None):
    """The compiled loop if it applies: a compiled controller on a model whose q and dq are
    the robot's joints."""
    from tankctl.runtime.controller import CompiledController

    from .native import choose

    return choose(native, isinstance(ctrl, CompiledController) and m.nq == n and m.nv == n,
                  f"a compiled controller (backend generated) on a model with nq = nv = {n}")


def _run_native(loop, ctrl, m, d, substeps, dt, t, xd, params, state, q, dq, states, tau, diag, status, failed, bar,
                xd_dot=None, events=None):
    """The loop in C, a chunk of samples per call (split at the samples of `events`: k -> a
    change of the model made before sample k's step); the index of the diverged sample or None."""
    N = len(t)
    p_all = None if params is None else np.ascontiguousarray([params(tk) for tk in t], dtype=np.float64)
    st = np.ascontiguousarray(state, dtype=np.float64)
    stat, fail = np.zeros(N, dtype=np.intc), np.zeros(N, dtype=np.uint8)
    addr, warn = ctrl.track_address, ctrl.WARN_SINGULAR
    from .native import run_chunks

    def call(k0: int, k1: int) -> int:
        return loop.run(m, d, addr, warn, k0, k1, substeps, dt, xd, p_all, st, q, dq, states, tau, diag, stat, fail,
                        xd_dot)

    try:
        return run_chunks(N, split_at(call, events or {}), bar)
    finally:
        status[:], failed[:] = stat, fail.astype(bool)


def _run_python(ctrl, m, d, substeps, dt, t, xd, params, state, q, dq, states, tau, diag, status, failed, bar,
                warnings, xd_dot=None, events=None):
    """The loop in Python, for any controller with the step API; the diverged sample or None."""
    import mujoco

    for k in range(len(t)):
        if events and k in events:
            events[k]()
        q[k], dq[k], states[k] = d.qpos, d.qvel, state
        p = None if params is None else params(t[k])
        v = None if xd_dot is None else xd_dot[k]
        tau[k], state, diag[k], status[k], failed[k] = control_step(ctrl, q[k], dq[k], xd[k], dt, state, p, v)
        d.qfrc_applied[:] = tau[k]
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        if warnings or not np.all(np.isfinite(d.qpos)):
            return k
        if bar is not None and k % 100 == 99:
            bar.update(100)
    return None
