"""The table scene (gen/spec/scene.py) in MuJoCo: its geoms placed from the robot at q0, its
removal, and the force it exerts on the probe, read back from MuJoCo's contact solver.

Geoms: the probe, a sphere at the scene's frame (contype 1, conaffinity 0), and the table,
a box on the world body (contype 0, conaffinity 1), so the probe touches the table and
nothing else collides (the robot's own geoms have contype = conaffinity = 0). Both carry
the scene's solref (timeconst, dampratio) and friction; friction 0 is a frictionless
contact (condim 1). The table's top is `gap` below the probe's lowest point at q0 (Pinocchio's
forward kinematics of the controller's model), its centre under the probe.

Removal sets the table's conaffinity to 0 on the compiled model (and fades it):
from that sample on nothing touches it.

`contact_log` replays the run: at each sample k it sets (q_k, dq_k, tau_k) and calls
mj_forward, which solves the contacts exactly as the first RK4 stage of that sample's step
does; the force on the probe is the sum over its contacts of mj_contactForce, turned into
the world frame (MuJoCo's contact force acts on geom2 along the normal from geom1).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec
from tankctl.tools.sim.mjmodel import Attachments, _num

PROBE, TABLE = "tankctl_probe", "tankctl_table"
THICKNESS_M = 0.02
TABLE_RGBA, PROBE_RGBA = "0.55 0.45 0.35 1", "0.9 0.5 0.1 1"
REMOVED_ALPHA = 0.15


def probe_centre_q0(spec: Spec) -> np.ndarray:
    """World position of the scene's frame at q0 [m] (the probe's centre)."""
    robot = robot_for(spec.robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, spec.q0)
    return data.oMf[robot.frame_id(spec.scenario.scene.frame)].translation.copy()


def table_top_z(spec: Spec) -> float:
    """Height of the table's top in the world [m]."""
    sc = spec.scenario.scene
    return float(probe_centre_q0(spec)[2] - sc.probe_radius_m - sc.gap_m)


def table_box(spec: Spec) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(centre, half sizes) of the table's box in the world [m]: its top `gap` below the
    probe's lowest point at q0, centred under the probe."""
    sc = spec.scenario.scene
    p = probe_centre_q0(spec)
    centre = (float(p[0]), float(p[1]), table_top_z(spec) - THICKNESS_M / 2)
    return centre, (sc.size_m / 2, sc.size_m / 2, THICKNESS_M / 2)


def _contact(timeconst_s: float, dampratio: float, friction: float) -> str:
    return (f'solref="{_num((timeconst_s, dampratio))}" friction="{_num((friction, 0.005, 0.0001))}" '
            f'condim="{3 if friction > 0 else 1}"')


def table_geom(centre, half, timeconst_s: float, dampratio: float, friction: float) -> str:
    """The table's `<geom>` (contype 0, conaffinity 1: whatever has contype 1 touches it)."""
    return (f'<geom name="{TABLE}" type="box" pos="{_num(centre)}" size="{_num(half)}" contype="0" '
            f'conaffinity="1" group="0" rgba="{TABLE_RGBA}" {_contact(timeconst_s, dampratio, friction)}/>')


def attachments(spec: Spec) -> Attachments | None:
    """The scene's geoms for tankctl.tools.sim.mjmodel (None: the spec has no scene)."""
    sc = spec.scenario.scene
    if sc is None:
        return None
    probe = (f'<geom name="{PROBE}" type="sphere" size="{_num([sc.probe_radius_m])}" contype="1" conaffinity="0" '
             f'group="2" rgba="{PROBE_RGBA}" {_contact(sc.timeconst_s, sc.dampratio, sc.friction)}/>')
    table = table_geom(*table_box(spec), sc.timeconst_s, sc.dampratio, sc.friction)
    return Attachments(world=(table,), at_frames={sc.frame: [probe]}, contact=True)


def _geom(m, name: str) -> int:
    import mujoco

    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


def set_present(m, present: bool) -> None:
    """Put the table in (True) or take it out of (False) the compiled model `m`."""
    g = _geom(m, TABLE)
    m.geom_conaffinity[g] = 1 if present else 0
    m.geom_rgba[g, 3] = 1.0 if present else REMOVED_ALPHA


def removal_sample(spec: Spec) -> int | None:
    """The first sample k with t_k >= removed_at (the table is gone during its step), or None."""
    sc = spec.scenario.scene
    if sc is None or sc.removed_at_s is None:
        return None
    return int(np.ceil(sc.removed_at_s / spec.sample_time_s - 1e-9))


def force_on(m, d, table: int, other: int | None = None) -> np.ndarray:
    """(3,) the force of geom `table` on what it touches (only geom `other`, if given), world
    frame [N], at d's current mj_forward: the sum over those contacts of mj_contactForce
    (MuJoCo's contact force acts on geom2 along the normal from geom1)."""
    import mujoco

    total, f6 = np.zeros(3), np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if table not in (c.geom1, c.geom2) or (other is not None and other not in (c.geom1, c.geom2)):
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        world = np.asarray(c.frame).reshape(3, 3).T @ f6[:3]  # rows of frame: normal, tangents
        total += world if c.geom1 == table else -world
    return total


def probe_force(m, d) -> np.ndarray:
    """(3,) the table's force on the probe in the world frame [N], at d's current mj_forward."""
    return force_on(m, d, _geom(m, TABLE), _geom(m, PROBE))


def contact_log(spec: Spec, m, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """(N, 3) the table's force on the probe at each sample [N] (see the module docstring)."""
    import mujoco

    d = mujoco.MjData(m)
    k_off = removal_sample(spec)
    out = np.zeros((len(q), 3))
    set_present(m, True)
    try:
        for k in range(len(q)):
            if k_off is not None and k >= k_off:
                break
            d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q[k], dq[k], tau[k]
            mujoco.mj_forward(m, d)
            out[k] = probe_force(m, d)
    finally:
        set_present(m, k_off is None or len(q) < k_off)
    return out
