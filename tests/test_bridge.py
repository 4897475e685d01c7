"""The bridge's symbolic primitives against Pinocchio's numeric algorithms.

Tolerance 1e-10 absolute on quantities of order 1-100 (measured: ~1e-14).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from tankctl.bridge.primitives import robot_primitives
from tankctl.robots import ExtraFrame, load_robot
from tankctl.tools.sim.mjmodel import mjcf_from_model

from .conftest import PANDA_LOCK

N_STATES = 50
TOL = 1e-10

ROBOTS = {
    "panda": (lambda: load_robot("panda", PANDA_LOCK), ["panda_hand_tcp", "panda_link4"]),
    "ur5": (lambda: load_robot("ur5"), ["tool0", "wrist_2_link"]),
    "double_pendulum": (lambda: load_robot("double_pendulum"), ["tip"]),
    # Beyond the named ones: a 7-DoF xArm with a TCP added at an offset.
    "xarm7_tcp": (
        lambda: load_robot("xarm7", frames=[ExtraFrame("tcp", "link7", (0.01, -0.02, 0.15), (0.3, -0.2, 0.1))]),
        ["tcp"],
    ),
    # Continuous joints (as revolute angles) and a frame name Pinocchio holds twice.
    "kinova": (lambda: load_robot("kinova"), ["j2s6s200_end_effector"]),
    "z1": (lambda: load_robot("z1", ["jointGripper"]), ["gripperStator"]),
}


def _random_state(robot, rng):
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    lo = np.where(np.isfinite(lo) & (lo > -10), lo, -np.pi)
    hi = np.where(np.isfinite(hi) & (hi < 10), hi, np.pi)
    return rng.uniform(lo, hi), rng.normal(size=robot.nv)


@pytest.fixture(scope="module", params=list(ROBOTS))
def robot_and_prims(request, bridge):
    make, frames = ROBOTS[request.param]
    robot = make()
    return robot, frames, robot_primitives(robot, frames)


def test_primitives_match_pinocchio(robot_and_prims, rng):
    robot, frames, prim = robot_and_prims
    model, data = robot.model, robot.model.createData()
    worst = 0.0
    for _ in range(N_STATES):
        q, v = _random_state(robot, rng)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, v)
        g = pin.computeGeneralizedGravity(model, data, q)
        errs = [
            np.abs(prim.M(q).full() - M).max(),
            np.abs(prim.C(q, v).full() - C).max(),
            np.abs(prim.g(q).full().ravel() - g).max(),
        ]
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        for name in frames:
            fid = robot.frame_id(name)
            p, R, J, dJ = (x.full() for x in prim.frames[name].function(q, v))
            errs += [
                np.abs(p.ravel() - data.oMf[fid].translation).max(),
                np.abs(R - data.oMf[fid].rotation).max(),
                np.abs(J - pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)).max(),
                np.abs(dJ - pin.getFrameJacobianTimeVariation(model, data, fid, pin.LOCAL_WORLD_ALIGNED)).max(),
            ]
        worst = max(worst, *errs)
    assert worst < TOL, f"{robot.name}: worst |symbolic - numeric| = {worst:.3g}"


def test_mdot_equals_c_plus_ct(robot_and_prims, rng):
    """dM/dt along v (exact forward AD of the symbolic M) equals C + C^T."""
    robot, _, prim = robot_and_prims
    q_sym, v_sym = ca.SX.sym("q", robot.nv), ca.SX.sym("v", robot.nv)
    Mdot = ca.Function("Mdot", [q_sym, v_sym], [ca.jtimes(prim.M(q_sym), q_sym, v_sym)])
    for _ in range(N_STATES):
        q, v = _random_state(robot, rng)
        C = prim.C(q, v).full()
        assert np.abs(Mdot(q, v).full() - (C + C.T)).max() < TOL


def test_jacobian_time_variation_by_finite_differences(robot_and_prims, rng):
    """dJ/dt against a central difference of J along q(t) = q + t v (h = 1e-6: error ~1e-9)."""
    robot, frames, prim = robot_and_prims
    h = 1e-6
    for _ in range(10):
        q, v = _random_state(robot, rng)
        for name in frames:
            f = prim.frames[name].function
            J_plus = f(q + h * v, v)[2].full()
            J_minus = f(q - h * v, v)[2].full()
            fd = (J_plus - J_minus) / (2 * h)
            dJ = f(q, v)[3].full()
            assert np.abs(dJ - fd).max() < 1e-7 * max(1.0, np.abs(dJ).max())


def test_mjcf_file_loads_to_the_same_dynamics(bridge, tmp_path, rng):
    """A robot given as an MJCF path goes through Pinocchio's parser and the bridge intact."""
    panda = load_robot("panda", PANDA_LOCK)
    path = tmp_path / "panda.xml"
    path.write_text(mjcf_from_model(panda.model, sites=["panda_hand_tcp"], name="panda"))
    from_mjcf = load_robot(str(path))
    prim = robot_primitives(from_mjcf, [])
    data = panda.model.createData()
    for _ in range(10):
        q, _ = _random_state(panda, rng)
        M = pin.crba(panda.model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        assert np.abs(prim.M(q).full() - M).max() < 1e-9
        g = pin.computeGeneralizedGravity(panda.model, data, q)
        assert np.abs(prim.g(q).full().ravel() - g).max() < 1e-9


def test_model_built_in_code(bridge, rng):
    """A model that never was a file: Pinocchio's sample manipulator, serialized across."""
    from tankctl.robots import Robot

    model = pin.buildSampleModelManipulator()
    robot = Robot("sample", "<code>", model)
    frame = model.frames[-1].name
    prim = robot_primitives(robot, [frame])
    data = model.createData()
    q, v = pin.randomConfiguration(model), rng.normal(size=model.nv)
    M = pin.crba(model, data, q)
    assert np.abs(prim.M(q).full() - (np.triu(M) + np.triu(M, 1).T)).max() < TOL
    assert np.abs(prim.C(q, v).full() - pin.computeCoriolisMatrix(model, data, q, v)).max() < TOL
