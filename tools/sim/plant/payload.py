"""The simulated plant's payload changed during a run: a pick-up or a drop.

The plant written from the Pinocchio model merges the payload into the body of its frame's
parent joint (tankctl.tools.sim.plant.model.plant_pinocchio_model). A change at runtime writes
the merged body's mass, centre of mass and principal inertia into the compiled MuJoCo model
(body_mass, body_ipos, body_inertia, body_iquat) before a sample: MuJoCo's dynamics read them at
every step. The joints' velocities are kept, so the plant's kinetic energy jumps by
1/2 dq^T (M_after - M_before) dq, the energy a pick-up in motion takes (the object is brought to
the hand's speed at once).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec


def payload_vector(mass_kg: float, com_m=(0.0, 0.0, 0.0), inertia_kgm2=(0.0,) * 6) -> np.ndarray:
    """(mass, com [3], inertia xx, xy, xz, yy, yz, zz): the parameters' layout."""
    return np.array([float(mass_kg), *map(float, com_m), *map(float, inertia_kgm2)])


def body_inertia(payload: np.ndarray) -> pin.Inertia:
    """The payload (parameter layout) as a Pinocchio inertia in its frame."""
    p = np.asarray(payload, dtype=float)
    xx, xy, xz, yy, yz, zz = p[4:10]
    return pin.Inertia(float(p[0]), p[1:4].copy(), np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]))


def set_payload(mj_model, spec: Spec, payload: np.ndarray) -> None:
    """Make the plant carry `payload` (parameter layout) in spec.payload.frame from now on."""
    import mujoco

    robot = robot_for(spec.robot)
    model = robot.model
    frame = model.frames[robot.frame_id(spec.payload.frame)]
    j = frame.parentJoint
    merged = model.inertias[j] + frame.placement.act(body_inertia(payload))
    jid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, model.names[j])
    b = mj_model.jnt_bodyid[jid]
    moments, axes = np.linalg.eigh(np.asarray(merged.inertia))  # columns: principal axes in the body frame
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1.0
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(axes).reshape(-1))
    mj_model.body_mass[b] = merged.mass
    mj_model.body_ipos[b] = np.asarray(merged.lever)
    mj_model.body_inertia[b] = np.maximum(moments, 0.0)
    mj_model.body_iquat[b] = quat
    mujoco.mj_setConst(mj_model, mujoco.MjData(mj_model))  # derived constants (subtree masses), on scratch data


def sample_of(t_s: float, dt: float) -> int:
    """The control sample a scenario time falls on (the plant's events and the controller's
    parameters use this one rounding, so they change at the same sample)."""
    return int(round(float(t_s) / dt))


def told_params(spec: Spec, controller=None):
    """t [s] -> the parameter vector whose payload entries are those of the latest change of
    scenario.payload (in plant time) the controller has been told of by t (the spec's payload
    before any), the rest the spec's values (or the controller's defaults)."""
    from tankctl.spec.model import default_params, params_layout

    defaults = getattr(controller, "default_params", None)
    base = np.asarray(defaults() if callable(defaults) else default_params(spec), dtype=float)
    at = {s.name: s.offset for s in params_layout(spec)}["payload_mass"]
    dt = spec.sample_time_s
    told = []  # (sample it is told at, sample it happened at, the parameter vector)
    for c in spec.scenario.payload_changes:
        if c.tell_s is not None:
            p = base.copy()
            p[at:at + 10] = c.value
            told.append((sample_of(c.tell_s, dt), sample_of(c.t_s, dt), p))

    def params_at(t: float) -> np.ndarray:
        k = sample_of(t, dt)
        known = [(happened, p) for tell, happened, p in told if tell <= k]
        return max(known, key=lambda e: e[0])[1] if known else base  # a stale late tell never wins

    return params_at


def untold(spec: Spec) -> bool:
    """Some payload change of the scenario reaches the controller a sample late or never: over
    that time the plant is not the controller's model."""
    dt = spec.sample_time_s
    return any(c.tell_s is None or sample_of(c.tell_s, dt) > sample_of(c.t_s, dt) for c in spec.scenario.payload_changes)
