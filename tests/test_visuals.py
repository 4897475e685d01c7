"""The robot's own geometry in the MuJoCo model (tankctl.tools.see.visuals): which geometry
each link gets, the mesh geom count against the URDF, physics bit-for-bit unchanged, and
a render that differs from the capsule one."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from tankctl.robots import load_robot
from tankctl.spec.load import load_spec, robot_for
from tankctl.tools.see.visuals import robot_mjcf, robot_visuals
from tankctl.tools.sim.mjmodel import mjcf_from_model, mujoco_model

PANDA_LOCK = ("panda_finger_joint1", "panda_finger_joint2")


def _urdf_meshes(urdf: str, element: str) -> int:
    """Independent count: <element><geometry><mesh> entries of the URDF with a .stl/.obj file."""
    root = ET.parse(urdf).getroot()
    return sum(1 for link in root.iter("link") for e in link.findall(element) for m in e.iter("mesh")
               if m.get("filename", "").lower().endswith((".stl", ".obj")))


def _n_mesh_geoms(m) -> int:
    return int(np.sum(m.geom_type == mujoco.mjtGeom.mjGEOM_MESH))


def test_panda_falls_back_to_collision_meshes():
    """Panda's visuals are DAE (MuJoCo has no decoder): every link takes its collision
    geometry, 9 STL meshes (links 0-7, hand) and 8 boxes (fingers), as in the URDF."""
    robot = load_robot("panda", PANDA_LOCK)
    vis = robot_visuals(robot.model, robot.source)
    assert len(vis.kinds["collision"]) == 11 and not vis.kinds["visual"] and not vis.kinds["capsules"]
    m = mujoco_model(robot.model, name="panda", visuals=vis)
    assert _n_mesh_geoms(m) == vis.n_mesh_geoms == _urdf_meshes(robot.source, "collision") == 9
    assert "11 collision" in vis.summary("panda")


def test_xarm_uses_its_visual_meshes():
    robot = load_robot("xarm7")
    vis = robot_visuals(robot.model, robot.source)
    assert len(vis.kinds["visual"]) == 8 and not vis.kinds["collision"]
    m = mujoco_model(robot.model, name="xarm7", visuals=vis)
    assert _n_mesh_geoms(m) == _urdf_meshes(robot.source, "visual") == 8


def test_robot_without_geometry_keeps_capsules():
    robot = load_robot("double_pendulum")
    vis = robot_visuals(robot.model, robot.source)
    assert not vis.geoms
    assert mjcf_from_model(robot.model, (), "dp", vis) == mjcf_from_model(robot.model, (), "dp")


@pytest.mark.parametrize("name,locked", [("panda", PANDA_LOCK), ("ur5", ())])
def test_physics_bit_for_bit_unchanged(name, locked):
    """Same masses, inertias and 200 RK4 steps with random torques: exactly equal (the
    geoms are massless, contact-free and inertiafromgeom is off, so nothing may change)."""
    robot = load_robot(name, locked)
    plain = mujoco_model(robot.model, name=name)
    meshed = mujoco_model(robot.model, name=name, visuals=robot_visuals(robot.model, robot.source))
    assert meshed.ngeom > plain.ngeom
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos", "body_quat"):
        assert np.array_equal(getattr(plain, field), getattr(meshed, field)), field
    rng = np.random.default_rng(7)
    datas = [mujoco.MjData(plain), mujoco.MjData(meshed)]
    for d in datas:
        d.qpos[:] = np.linspace(-0.5, 0.5, plain.nq)
    for _ in range(200):
        tau = rng.normal(scale=5.0, size=plain.nv)
        for mm, d in zip((plain, meshed), datas):
            d.qfrc_applied[:] = tau
            mujoco.mj_step(mm, d)
        assert np.array_equal(datas[0].qpos, datas[1].qpos) and np.array_equal(datas[0].qvel, datas[1].qvel)


def test_mesh_render_differs_from_capsules():
    """Same pose, same camera: the mesh render differs from the capsule one in a large part
    of the image (measured: ~9 % of the pixels by more than 30/255; threshold 3 %)."""
    from tankctl.tools.see.render import render_frames

    spec = load_spec("panda_paper")
    robot = robot_for(spec.robot)
    qs = np.array([spec.q0])
    meshes = render_frames(robot_mjcf(robot), qs)[0].astype(int)
    capsules = render_frames(mjcf_from_model(robot.model), qs)[0].astype(int)
    changed = np.mean(np.abs(meshes - capsules).max(axis=2) > 30)
    assert changed > 0.03, changed


def test_missing_meshes_fall_back_to_capsules_and_say_why(tmp_path):
    """A URDF whose mesh files are gone: capsules, and the one-line summary says why."""
    robot = load_robot("ur5")
    urdf = tmp_path / "ur5.urdf"
    urdf.write_text(open(robot.source).read().replace("package://", "package://missing/"))
    vis = robot_visuals(robot.model, urdf)
    assert not vis.geoms
    line = vis.summary("ur5")
    assert line.startswith("ur5: geometry per link: none (capsules) (") and "unreadable" in line and "\n" not in line
