"""franky-sim's physics without its protocol: the same MJCF stepped in-process.

`franky_plant_xml()` is the simulator's arm (franky-sim's `fr3.xml`: MuJoCo Menagerie's FR3
with joint damping, armature and frictionloss, and the Franka hand) made standalone:
meshes dropped (every body has an explicit inertial; meshes only shape looks and
contacts), the finger joints removed so the fingers are part of the hand (the controller's
model locks them too), and the finger tendon, equality, actuators and keyframe removed.

`run_on_franky_plant(spec)` runs the spec's scenario on it the way `tankctl simulate` runs
its own plant: one controller step per 1 ms `mj_step`, the controller's torque (its own
g(q) included) applied directly, the file's integrator (implicitfast, as franky-sim).
Compared with the protocol run, what differs is only what the protocol and the robot
side add: one cycle of latency, the robot's gravity compensation (franky-sim's own model
of the arm and hand instead of the controller's g), torque clipping, the fingers'
servo, and the move to q0 before the run.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET

import numpy as np

from tankctl.errors import TankctlError
from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec

from ..scenario import schedule
from ..simulate import Run, make_controller


def _franky_mjcf_path():
    import importlib.util

    found = importlib.util.find_spec("franky_sim")
    if found is None or not found.submodule_search_locations:
        raise TankctlError("franky-sim is not installed; install it with pip install 'tankctl[franka]'")
    from pathlib import Path

    return Path(next(iter(found.submodule_search_locations))) / "assets" / "fr3.xml"


def franky_plant_xml() -> str:
    """The standalone plant MJCF (see the module docstring) as a string."""
    root = ET.parse(_franky_mjcf_path()).getroot()
    for parent in list(root.iter()):
        for child in list(parent):
            drop = (child.tag == "mesh" or (child.tag == "geom" and "mesh" in child.attrib)
                    or (child.tag == "joint" and child.get("class") == "finger")
                    or child.tag in ("actuator", "tendon", "equality", "keyframe"))
            if drop:
                parent.remove(child)
    compiler = root.find("compiler")
    if compiler is not None:
        compiler.attrib.pop("meshdir", None)
    return ET.tostring(root, encoding="unicode")


def franky_plant_model():
    """(MjModel, dof addresses of the spec's 7 arm joints fr3_joint1..7)."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(franky_plant_xml())
    m.opt.timestep = 0.001
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"fr3_joint{i}") for i in range(1, 8)]
    if min(ids) < 0 or m.nv != 7:
        raise TankctlError(f"franky-sim's fr3.xml changed: expected 7 joints fr3_joint1..7, got nv = {m.nv}")
    return m, np.array([m.jnt_dofadr[j] for j in ids])


def run_on_franky_plant(spec: Spec, duration: float | None = None, controller=None) -> Run:
    """The spec's scenario on franky-sim's plant, no protocol (see the module docstring)."""
    import mujoco

    if robot_for(spec.robot).joint_names != [f"fr3_joint{i}" for i in range(1, 8)]:
        raise TankctlError(f"spec {spec.name!r}: franky-sim's plant needs the joints fr3_joint1..7")
    ctrl = controller if controller is not None else make_controller(spec, "generated")
    m, dof = franky_plant_model()
    d = mujoco.MjData(m)
    d.qpos[dof], d.qvel[dof] = spec.q0, spec.scenario.dq0
    dt = spec.sample_time_s
    if abs(dt - m.opt.timestep) > 1e-12:
        raise TankctlError(f"spec {spec.name!r}: sample_time {dt} s; franky-sim steps at {m.opt.timestep} s")
    xd_of = schedule(spec)
    T = spec.scenario.duration_s if duration is None else float(duration)
    N, n = int(round(T / dt)), spec.n
    t = np.arange(N) * dt
    xd = np.array([xd_of(tk) for tk in t]).reshape(N, ctrl.nxd)
    q, dq, tau = np.empty((N, n)), np.empty((N, n)), np.empty((N, n))
    diag, states = np.empty((N, ctrl.ndiag)), np.empty((N, ctrl.nstate))
    status, failed = np.zeros(N, dtype=int), np.zeros(N, dtype=bool)
    state = ctrl.init(spec.q0)
    wall0 = time.perf_counter()
    for k in range(N):
        q[k], dq[k], states[k] = d.qpos[dof], d.qvel[dof], state
        tau[k], state, diag[k] = ctrl.step(q[k], dq[k], xd[k], dt, state)
        status[k] = getattr(ctrl, "last_status", 0)
        d.qfrc_applied[dof] = tau[k]
        mujoco.mj_step(m, d)
        if not np.all(np.isfinite(d.qpos)):
            raise TankctlError(f"franky-sim's plant became unstable at t = {t[k]:.4f} s ({spec.name} {spec.method})")
    return Run(spec, "franky-plant", t, q, dq, xd, tau, diag, status, failed, states, time.perf_counter() - wall0,
               xd_of.change_times)
