"""The MJCF written by tankctl.tools.sim.mjmodel simulates Pinocchio's dynamics.

Tolerance: every comparison uses `_close`, i.e. max |mujoco - pinocchio| <= TOL * max(1,
max |pinocchio|): absolute 1e-9 for quantities of order one or smaller, relative to the
largest entry (the max norm of the vector/matrix) for larger ones.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from tankctl.errors import TankctlError
from tankctl.robots import load_robot
from tankctl.tools.sim.mjmodel import mjcf_from_model, mujoco_model, site_ids

TOL = 1e-9
N_STATES = 50

ROBOTS = {
    "panda": (("panda_finger_joint1", "panda_finger_joint2"), "panda_hand_tcp"),
    "ur5": ((), "tool0"),
    "double_pendulum": ((), "tip"),
}


def _err(actual, expected) -> float:
    """Scaled error: max abs difference / max(1, max abs expected)."""
    expected = np.asarray(expected)
    return float(np.abs(np.asarray(actual) - expected).max() / max(1.0, np.abs(expected).max()))


@pytest.fixture(scope="module", params=list(ROBOTS))
def pair(request):
    locked, site = ROBOTS[request.param]
    robot = load_robot(request.param, locked)
    m = mujoco_model(robot.model, [site], robot.name)
    return request.param, robot.model, m, site


def _states(model: pin.Model, rng: np.random.Generator, n: int = N_STATES):
    lo = np.maximum(model.lowerPositionLimit, -math.pi)
    hi = np.minimum(model.upperPositionLimit, math.pi)
    for _ in range(n):
        yield rng.uniform(lo, hi), rng.normal(size=model.nv), rng.normal(scale=10.0, size=model.nv)


def _set(m, d, q, v, tau=None):
    mujoco.mj_resetData(m, d)
    d.qpos[:] = q
    d.qvel[:] = v
    d.qfrc_applied[:] = 0.0 if tau is None else tau
    mujoco.mj_forward(m, d)


def test_dynamics_kinematics_match(pair, request):
    name, model, m, site = pair
    rng = np.random.default_rng(20240611)
    data, d = model.createData(), mujoco.MjData(m)
    fid, sid = model.getFrameId(site), site_ids(m, [site])[0]
    M = np.zeros((m.nv, m.nv))
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    worst = dict.fromkeys(["M", "bias", "gravity", "site_pos", "jac_lin", "jac_ang", "qacc"], 0.0)
    for q, v, tau in _states(model, rng):
        _set(m, d, q, v, tau)
        mujoco.mj_fullM(m, d, M)  # MuJoCo 4.0 signature: (m, d, dst), not (m, dst, qM)
        mujoco.mj_jacSite(m, d, jacp, jacr, sid)
        pin.computeJointJacobians(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        M_pin = pin.crba(model, data, q)  # upper triangle only
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        worst["M"] = max(worst["M"], _err(M, M_pin))
        worst["bias"] = max(worst["bias"], _err(d.qfrc_bias, pin.nonLinearEffects(model, data, q, v)))
        worst["site_pos"] = max(worst["site_pos"], _err(d.site_xpos[sid], data.oMf[fid].translation))
        worst["jac_lin"] = max(worst["jac_lin"], _err(jacp, J[:3]))
        worst["jac_ang"] = max(worst["jac_ang"], _err(jacr, J[3:]))
        worst["qacc"] = max(worst["qacc"], _err(d.qacc, pin.aba(model, data, q, v, tau)))
        _set(m, d, q, np.zeros(m.nv))
        worst["gravity"] = max(worst["gravity"], _err(d.qfrc_bias, pin.computeGeneralizedGravity(model, data, q)))
    print(f"\n{name}: " + ", ".join(f"{k} {e:.1e}" for k, e in worst.items()))
    bad = {k: e for k, e in worst.items() if not e <= TOL}
    assert not bad, f"{name}: errors above {TOL}: {bad}"


def test_rk4_step_matches_aba(pair):
    """qacc after mj_forward equals aba; one RK4 mj_step equals classical RK4 on Pinocchio's
    aba with tau held (zero-order hold) over the four stages."""
    name, model, m, _ = pair
    rng = np.random.default_rng(7)
    data, d = model.createData(), mujoco.MjData(m)
    for q, v, tau in _states(model, rng, 10):
        _set(m, d, q, v, tau)
        a0 = pin.aba(model, data, q, v, tau)
        assert _err(d.qacc, a0) <= TOL
        mujoco.mj_step(m, d)  # RK4; qfrc_applied is held over the four stages

        h = m.opt.timestep
        f = lambda x: np.concatenate([x[model.nv :], pin.aba(model, data, x[: model.nv], x[model.nv :], tau)])
        x0 = np.concatenate([q, v])
        k1 = f(x0)
        k2 = f(x0 + h / 2 * k1)
        k3 = f(x0 + h / 2 * k2)
        k4 = f(x0 + h * k3)
        x1 = x0 + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        assert d.time == pytest.approx(h)
        assert _err(d.qpos, x1[: model.nv]) <= TOL
        assert _err(d.qvel, x1[model.nv :]) <= TOL
        # After an RK4 mj_step, d.qacc is the RK4-weighted mean of the four stage
        # accelerations, not the start-state qacc: read qacc after mj_forward instead.
        assert _err(d.qacc, (k1 + 2 * k2 + 2 * k3 + k4)[model.nv :] / 6) <= TOL


def test_model_settings(pair):
    name, model, m, site = pair
    assert m.opt.timestep == 1e-3
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    np.testing.assert_array_equal(m.opt.gravity, model.gravity.linear)
    assert m.nu == 0 and not m.jnt_limited.any()
    assert not m.dof_damping.any() and not m.dof_armature.any() and not m.dof_frictionloss.any()
    assert [m.joint(k).name for k in range(m.njnt)] == list(model.names)[1:]
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    np.testing.assert_allclose(m.body_mass[1:], [model.inertias[j].mass for j in range(1, model.njoints)], rtol=1e-15)


def test_double_pendulum_tip_at_zero():
    """The URDF header: at q = 0 both links point along +x, tip at (2, 0, 0) m."""
    robot = load_robot("double_pendulum")
    m = mujoco_model(robot.model, ["tip"])
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(d.site_xpos[site_ids(m, ["tip"])[0]], [2.0, 0.0, 0.0], atol=1e-15)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.zeros(2))
    np.testing.assert_allclose(data.oMf[robot.frame_id("tip")].translation, [2.0, 0.0, 0.0], atol=1e-15)
    # Positive angles lift the links towards +z (axis 0 -1 0): tip = (c1 + c12, 0, s1 + s12).
    q = np.array([0.4, -1.1])
    pin.framesForwardKinematics(robot.model, data, q)
    expected = [math.cos(q[0]) + math.cos(q.sum()), 0.0, math.sin(q[0]) + math.sin(q.sum())]
    np.testing.assert_allclose(data.oMf[robot.frame_id("tip")].translation, expected, atol=1e-14)
    # Uniform 1 kg, 1 m rods: gravity torque at q = 0 is g (0.5 + 1.5, 0.5) N m.
    g = pin.computeGeneralizedGravity(robot.model, data, np.zeros(2))
    np.testing.assert_allclose(g, [9.81 * 2.0, 9.81 * 0.5], rtol=1e-14)


def test_errors():
    model = load_robot("double_pendulum").model
    with pytest.raises(TankctlError, match="no_such_frame"):
        mjcf_from_model(model, ["no_such_frame"])
    massless = model.copy()
    massless.inertias[2] = pin.Inertia.Zero()
    with pytest.raises(TankctlError, match="joint2"):
        mjcf_from_model(massless)
    sphere = pin.Model()
    sphere.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(TankctlError, match="ball"):
        mjcf_from_model(sphere)
    m = mujoco_model(model, ["tip"])
    with pytest.raises(TankctlError, match="nope"):
        site_ids(m, ["nope"])


def test_prismatic_and_unaligned_joints():
    """A synthetic chain with every supported joint type matches Pinocchio (M, bias, qacc)."""
    rng = np.random.default_rng(3)
    model = pin.Model()
    joints = [
        pin.JointModelRX(),
        pin.JointModelPZ(),
        pin.JointModelPrismaticUnaligned(*(rng.normal(size=3))),
        pin.JointModelRevoluteUnaligned(*(rng.normal(size=3))),
        pin.JointModelPY(),
    ]
    parent = 0
    for k, joint in enumerate(joints):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(scale=0.3, size=3))
        parent = model.addJoint(parent, joint, placement, f"j{k}")
        box = pin.Inertia.FromBox(rng.uniform(0.5, 2.0), *rng.uniform(0.05, 0.5, size=3))
        R = pin.exp3(rng.normal(size=3))  # physical (triangle inequality), rotated, offset CoM
        inertia = pin.Inertia(box.mass, rng.normal(scale=0.2, size=3), R @ box.inertia @ R.T)
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
    model.addFrame(pin.Frame("end", parent, 0, pin.SE3.Random(), pin.FrameType.OP_FRAME))
    m = mujoco_model(model, ["end"])
    data, d = model.createData(), mujoco.MjData(m)
    M = np.zeros((m.nv, m.nv))
    for _ in range(10):
        q, v, tau = rng.normal(size=m.nv), rng.normal(size=m.nv), rng.normal(size=m.nv)
        _set(m, d, q, v, tau)
        mujoco.mj_fullM(m, d, M)
        M_pin = pin.crba(model, data, q)
        assert _err(M, np.triu(M_pin) + np.triu(M_pin, 1).T) <= TOL
        assert _err(d.qfrc_bias, pin.nonLinearEffects(model, data, q, v)) <= TOL
        assert _err(d.qacc, pin.aba(model, data, q, v, tau)) <= TOL
        pin.framesForwardKinematics(model, data, q)
        assert _err(d.site_xpos[0], data.oMf[model.getFrameId("end")].translation) <= TOL


def test_capsules_and_markers_are_thinner_on_a_small_arm():
    """2 cm on the Panda (as before), 2 % of the reach on the SO-101 (about 1 cm): a marker
    no longer hides a small gripper."""
    import re

    from tankctl.robots import load_robot
    from tankctl.tools.sim.mjmodel import VISUAL_RADIUS_M, mjcf_from_model, visual_radius

    assert visual_radius(load_robot("panda").model) == VISUAL_RADIUS_M
    small = load_robot("so101").model
    r = visual_radius(small)
    assert 0.005 < r < 0.015
    sizes = {float(x) for x in re.findall(r'<(?:geom|site)[^>]* size="([^"]+)"', mjcf_from_model(small))}
    assert sizes and all(abs(x - r) < 1e-12 for x in sizes)  # every capsule (no site here) has it
