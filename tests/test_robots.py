"""Robots by name: every example-robot-data arm, continuous joints, duplicate frame names, `tankctl robot`."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from tankctl.cli import main
from tankctl.errors import TankctlError
from tankctl.robots import (
    ExtraFrame,
    _erd_robots_dir,
    frame_id,
    load_robot,
    robot_catalog,
    robot_names,
    unbounded_as_revolute,
    unbounded_joints,
)
from tankctl.spec.load import parse_spec
from tankctl.tools.sim.mjmodel import mjcf_from_model

# Every fixed-base arm (or arm-like chain) example-robot-data 6.0.0 ships, by the name a spec
# uses. Mobile manipulators load with their base joints (wheels, torso lift) as joints.
ARMS = [
    "baxter", "borinot_flying_arm_2", "double_pendulum_continuous", "double_pendulum_simple",
    "double_pendulum_description/double_pendulum", "finger_edu", "hextilt_flying_arm_5", "kinova",
    "panda", "panda_collision", "pr2", "so100", "so101", "talos_left_arm", "tiago", "tiago_dual",
    "tiago_no_hand", "tiago_pro", "twodofs", "ur3", "ur3_gripper", "ur3_joint_limited", "ur5",
    "ur5_gripper", "ur5_joint_limited", "ur10", "ur10_joint_limited", "xarm7", "z1",
]
# Robots with continuous joints, for the equivalence check: RUBZ, RUBX, RUBX among 30 joints,
# RUBZ wheels; "unaligned" is a URDF written below (a continuous joint about a skew axis).
CONTINUOUS = ["kinova", "double_pendulum_continuous", "pr2", "tiago_no_hand", "unaligned"]
_LINK = ('<link name="{0}"><inertial><origin xyz="0.1 0.05 0.3" rpy="0.2 0.1 0"/><mass value="1.5"/>'
         '<inertia ixx="0.02" iyy="0.03" izz="0.01" ixy="0.001" ixz="0" iyz="0.002"/></inertial></link>')
UNALIGNED_URDF = (
    '<robot name="unaligned"><link name="base"/>' + _LINK.format("l1") + _LINK.format("l2")
    + '<joint name="spin" type="continuous"><parent link="base"/><child link="l1"/>'
    '<origin xyz="0 0 0.2"/><axis xyz="0.3 0.5 0.8"/><limit effort="5" velocity="2"/></joint>'
    '<joint name="elbow" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.4 0 0"/>'
    '<axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="5" velocity="2"/></joint></robot>'
)


def _urdf_joints(path) -> dict[str, str]:
    """Moving joints of a URDF by name -> URDF type, read from the XML (not through Pinocchio)."""
    root = ET.parse(path).getroot()
    return {j.get("name"): j.get("type") for j in root.findall("joint") if j.get("type") != "fixed"}


@pytest.mark.parametrize("name", ARMS)
def test_every_example_robot_data_arm_loads_by_name(name):
    robot = load_robot(name)
    urdf = _urdf_joints(robot.source)
    model = robot.model
    # one coordinate per URDF moving joint, in angles: the controller's q
    assert model.nq == model.nv == len(urdf), (model.nq, model.nv, len(urdf))
    assert set(robot.joint_names) == set(urdf)
    assert pin.computeTotalMass(model) > 0
    for j, jname in enumerate(robot.joint_names, start=1):
        assert model.joints[j].nq == model.joints[j].nv == 1
        if urdf[jname] == "continuous":
            q = model.joints[j].idx_q
            assert model.lowerPositionLimit[q] == -math.inf and model.upperPositionLimit[q] == math.inf


def test_every_catalogued_name_loads():
    names = robot_names()
    assert set(ARMS) <= set(names)
    # every non-empty URDF the package ships has exactly one entry
    shipped = {p for p in _erd_robots_dir().rglob("*.urdf") if "<link" in p.read_text(errors="replace")}
    assert {e.path for e in robot_catalog() if e.origin == "example-robot-data"} == shipped
    for name in names:
        load_robot(name)


def test_names_wherever_the_urdf_lies_and_shared_stems():
    assert str(robot_names()["kinova"]).endswith("kinova_description/robots/kinova.urdf")
    # ur3.urdf is an empty <robot> in example-robot-data 6.0.0: ur3 is ur3_robot.urdf
    assert str(robot_names()["ur3"]).endswith("ur_description/urdf/ur3_robot.urdf")
    assert load_robot("ur_description/ur5").nv == load_robot("ur5").nv == 6
    # the shipped double pendulum keeps its name; example-robot-data's goes by its qualified one
    assert load_robot("double_pendulum").source != load_robot("double_pendulum_description/double_pendulum").source
    with pytest.raises(TankctlError, match="ambiguous.*anymal_b_simple_description/anymal, anymal_c_simple_description/anymal"):
        load_robot("anymal")
    b = load_robot("anymal_b_simple_description/anymal")
    c = load_robot("anymal_c_simple_description/anymal")
    assert b.source != c.source


def _original_q(original: pin.Model, theta: np.ndarray) -> np.ndarray:
    """The original model's q for angles theta: (cos, sin) at each continuous joint."""
    q = np.zeros(original.nq)
    for j in range(1, original.njoints):
        jm = original.joints[j]
        a = theta[jm.idx_v]
        q[jm.idx_q:jm.idx_q + jm.nq] = (math.cos(a), math.sin(a)) if jm.nq == 2 else (a,)
    return q


@pytest.mark.parametrize("name", CONTINUOUS)
def test_continuous_joints_as_angles_have_the_same_dynamics(name, rng, tmp_path):
    if name == "unaligned":
        (tmp_path / "unaligned.urdf").write_text(UNALIGNED_URDF)
        name = str(tmp_path / "unaligned.urdf")
    path = robot_names().get(name, name)
    original = pin.buildModelFromUrdf(str(path))
    assert original.nq > original.nv and unbounded_joints(original)
    model = load_robot(name).model
    assert model.nq == model.nv == original.nv
    d0, d1 = original.createData(), model.createData()
    # Same algorithms on the same numbers, only cos/sin rounding differs: 1e-10 relative
    # to each quantity's size bounds what 10-100 joint recursions accumulate.
    def close(a, b):
        assert np.abs(a - b).max() <= 1e-10 * max(1.0, np.abs(a).max()), np.abs(a - b).max()

    for _ in range(5):
        theta = rng.uniform(-math.pi, math.pi, model.nv) * 2  # beyond +-pi: unbounded angles
        v = rng.normal(size=model.nv)
        q0 = _original_q(original, theta)
        close(pin.crba(original, d0, q0), pin.crba(model, d1, theta))
        close(pin.computeCoriolisMatrix(original, d0, q0, v), pin.computeCoriolisMatrix(model, d1, theta, v))
        close(pin.computeGeneralizedGravity(original, d0, q0), pin.computeGeneralizedGravity(model, d1, theta))
        pin.computeJointJacobians(original, d0, q0)
        pin.computeJointJacobians(model, d1, theta)
        pin.updateFramePlacements(original, d0)
        pin.updateFramePlacements(model, d1)
        for f in range(original.nframes):
            close(d0.oMf[f].homogeneous, d1.oMf[f].homogeneous)
            close(pin.getFrameJacobian(original, d0, f, pin.LOCAL_WORLD_ALIGNED),
                  pin.getFrameJacobian(model, d1, f, pin.LOCAL_WORLD_ALIGNED))


def test_continuous_conversion_copies_frames_limits_and_armature():
    original = pin.buildModelFromUrdf(str(robot_names()["kinova"]))
    original.armature = np.linspace(0.1, 0.6, original.nv)
    model = unbounded_as_revolute(original)
    assert [(f.name, f.type, f.parentJoint, f.parentFrame) for f in model.frames] == \
        [(f.name, f.type, f.parentJoint, f.parentFrame) for f in original.frames]
    assert list(model.names) == list(original.names)
    for vec in ("armature", "velocityLimit", "effortLimit", "damping"):
        assert np.array_equal(getattr(model, vec), getattr(original, vec)), vec
    for j in range(1, model.njoints):
        assert model.inertias[j] == original.inertias[j]
        jm, jo = model.joints[j], original.joints[j]
        if jo.nq == 1:  # bounded joints keep their limits
            assert model.lowerPositionLimit[jm.idx_q] == original.lowerPositionLimit[jo.idx_q]
            assert model.upperPositionLimit[jm.idx_q] == original.upperPositionLimit[jo.idx_q]


def test_continuous_joints_can_be_locked():
    name, angle = "j2s6s200_joint_6", 0.7  # kinova's last joint is continuous
    full = load_robot("kinova")
    locked = load_robot("kinova", {name: angle})
    assert locked.nv == full.nv - 1 and name not in locked.joint_names
    theta = np.array([0.3, 2.0, 1.5, -0.4, 2.5, angle])
    frame = "j2s6s200_end_effector"
    placements = []
    for robot, q in ((full, theta), (locked, theta[:-1])):
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, q)
        placements.append(data.oMf[robot.frame_id(frame)].homogeneous)
    assert np.abs(placements[0] - placements[1]).max() <= 1e-12  # same chain, rounding only
    tiago = load_robot("tiago_no_hand", {"wheel_left_joint": 0.3, "wheel_right_joint": -0.2})
    assert tiago.nv == 10


def test_a_joint_with_several_coordinates_cannot_be_locked_and_says_why(tmp_path):
    urdf = tmp_path / "planar.urdf"
    urdf.write_text(
        '<robot name="p"><link name="a"/><link name="b"><inertial><mass value="1"/>'
        '<inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        '<joint name="slide" type="planar"><parent link="a"/><child link="b"/></joint></robot>'
    )
    with pytest.raises(TankctlError, match=r"robot\.lock\.slide: joint 'slide' is a JointModelPlanar joint with 4 position coordinates"):
        load_robot(str(urdf), {"slide": 0.0})


def test_a_frame_name_held_twice_resolves_to_the_body_frame():
    z1 = load_robot("z1")
    model = z1.model
    held = [i for i, f in enumerate(model.frames) if f.name == "gripperStator"]
    assert len(held) == 2
    with pytest.raises(ValueError, match="Several frames match"):  # what Pinocchio does alone
        model.getFrameId("gripperStator")
    fid = z1.frame_id("gripperStator")
    assert model.frames[fid].type == pin.FrameType.BODY
    # as a parent of an added frame, and as a MuJoCo site
    tcp = load_robot("z1", frames=[ExtraFrame("tcp", "gripperStator", (0.1, 0, 0))]).model
    assert tcp.frames[tcp.getFrameId("tcp")].parentFrame == fid
    assert 'site name="gripperStator"' in mjcf_from_model(model, ["gripperStator"])


def test_a_frame_name_with_no_preferred_frame_lists_the_candidates():
    model = load_robot("z1").model.copy()
    # Pinocchio keeps one frame per (name, type); a sensor and a fixed-joint frame of one
    # name leave nothing to prefer
    for kind in (pin.FrameType.SENSOR, pin.FrameType.FIXED_JOINT):
        model.addFrame(pin.Frame("twin", 6, 0, pin.SE3.Identity(), kind), False)
    with pytest.raises(TankctlError, match=r"tasks\[0\]\.frame: frame name 'twin' is held by 2 frames "
                       r"\(SENSOR frame on joint 'joint6'; FIXED_JOINT frame on joint 'joint6'\)"):
        frame_id(model, "twin", "tasks[0].frame")


def _json_of(capsys, *argv) -> object:
    assert main(["robot", *argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_robot_listing_names_every_robot_and_its_file(capsys):
    rows = _json_of(capsys)
    by_name = {r["name"]: r for r in rows}
    assert set(ARMS) <= set(by_name)
    assert by_name["kinova"]["file"] == "kinova_description/robots/kinova.urdf"
    assert by_name["kinova"]["dof"] == 6 and by_name["double_pendulum"]["origin"] == "tankctl"
    assert by_name["ur5"]["qualified_name"] == "ur_description/ur5"


def _spec(robot: dict, q0: list[float], tasks: list[dict]) -> dict:
    return {"name": "t", "robot": robot, "method": "classical", "sample_time": 0.001, "q0": q0,
            "tasks": tasks}


def test_robot_json_names_are_what_a_spec_accepts(capsys):
    info = _json_of(capsys, "kinova")
    assert set(info) >= {"name", "source", "dof", "joints", "frames", "total_mass_kg", "moving_mass_kg", "units"}
    assert set(info["joints"][0]) >= {"name", "type", "position_min", "position_max", "velocity_max",
                                      "effort_max", "armature"}
    assert set(info["frames"][0]) >= {"name", "type", "parent_frame", "parent_joint"}
    assert info["dof"] == len(info["joints"]) == 6
    kinds = [j["type"] for j in info["joints"]]
    assert kinds.count("continuous") == 3 and info["joints"][0]["position_min"] is None
    model = load_robot("kinova").model
    assert info["total_mass_kg"] == pytest.approx(sum(i.mass for i in model.inertias), rel=1e-12)
    # the names as printed: lock the last (continuous) joint, a position task on the last
    # body frame and joint tasks on two joints make a valid 5-DoF spec
    joints = [j["name"] for j in info["joints"]]
    frame = [f["name"] for f in info["frames"] if f["type"] == "body"][-1]
    spec = parse_spec(_spec({"name": "kinova", "lock": {joints[5]: 0.5}}, [0.3, 2.0, 1.5, -0.4, 2.5], [
        {"name": "p", "type": "position", "frame": frame, "K": 100, "D": 10},
        {"name": "j1", "type": "joint", "joint": joints[3], "K": 10, "D": 1},
        {"name": "j2", "type": "joint", "joint": joints[4], "K": 10, "D": 1},
    ]))
    assert spec.n == 5


def test_robot_output_for_z1_marks_the_duplicate_frame(capsys):
    assert main(["robot", "z1"]) == 0
    text = capsys.readouterr().out
    assert "gripperStator      fixed_joint  link06  (name held twice: a spec gets the body frame)" in text
    info = _json_of(capsys, "z1")
    stator = [f for f in info["frames"] if f["name"] == "gripperStator"]
    assert [(f["type"], f["resolved"]) for f in stator] == [("fixed_joint", False), ("body", True)]
    spec = parse_spec(_spec({"name": "z1", "lock": ["jointGripper"]}, [0.3, 1.0, -1.2, 0.4, 0.5, 0.3], [
        {"name": "p", "type": "position", "frame": "gripperStator", "K": 100, "D": 10},
        {"name": "r", "type": "orientation", "frame": "gripperStator", "K": 10, "D": 1},
    ]))
    assert spec.n == 6


def test_robot_command_takes_a_file_path(capsys):
    path = robot_names()["xarm7"]
    info = _json_of(capsys, str(path))
    assert info["name"] == "xarm7" and info["dof"] == 7 and info["source"] == str(path)
    assert [j["name"] for j in info["joints"]] == load_robot("xarm7").joint_names


def test_robot_command_bad_name_is_one_line_exit_2(capsys):
    assert main(["robot", "no_such_robot"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown robot 'no_such_robot'" in err and "kinova" in err
