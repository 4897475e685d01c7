"""The robot's own geometry in the MuJoCo model (tankctl.tools.see.visuals): which geometry
each link gets, the mesh geom count against the URDF, every mesh vertex where Pinocchio
places it, physics bit-for-bit unchanged, and a render that differs from the capsule one."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from tankctl.robots import load_robot
from tankctl.spec.load import load_spec, robot_for
from tankctl.tools.see.visuals import robot_mjcf, robot_visuals
from tankctl.tools.sim.mjmodel import mjcf_from_model, mujoco_model
from tests.test_robots import ARMS

PANDA_LOCK = ("panda_finger_joint1", "panda_finger_joint2")


def _urdf_meshes(urdf: str, element: str) -> int:
    """Independent count: <element><geometry><mesh> entries of the URDF with a .stl/.obj file."""
    root = ET.parse(urdf).getroot()
    return sum(1 for link in root.iter("link") for e in link.findall(element) for m in e.iter("mesh")
               if m.get("filename", "").lower().endswith((".stl", ".obj")))


def _n_mesh_geoms(m) -> int:
    return int(np.sum(m.geom_type == mujoco.mjtGeom.mjGEOM_MESH))


def test_dae_visuals_go_in_as_pinocchio_loaded_them():
    """Panda's visuals are COLLADA (MuJoCo has no decoder): every link still takes its
    visual geometry, as the triangles Pinocchio loaded (cached STL files): 11 mesh geoms
    (links 0-7, hand, two fingers sharing one file) and no collision geometry."""
    robot = load_robot("panda", PANDA_LOCK)
    vis = robot_visuals(robot.model, robot.source)
    assert len(vis.kinds["visual"]) == 11 and not vis.kinds["collision"] and not vis.kinds["capsules"]
    m = mujoco_model(robot.model, name="panda", visuals=vis)
    root = ET.parse(robot.source).getroot()
    dae = sum(1 for link in root.iter("link") for e in link.findall("visual") for mesh in e.iter("mesh")
              if mesh.get("filename", "").lower().endswith(".dae"))
    assert _n_mesh_geoms(m) == vis.n_mesh_geoms == dae == 11 and m.nmesh == 10
    assert "11 visual" in vis.summary("panda")


def test_xarm_uses_its_visual_meshes():
    robot = load_robot("xarm7")
    vis = robot_visuals(robot.model, robot.source)
    assert len(vis.kinds["visual"]) == 8 and not vis.kinds["collision"]
    m = mujoco_model(robot.model, name="xarm7", visuals=vis)
    assert _n_mesh_geoms(m) == _urdf_meshes(robot.source, "visual") == 8


def test_links_without_a_visual_are_not_drawn_unless_the_urdf_has_no_visuals(tmp_path):
    """TIAGo's hand_safety_box has collision geometry and no visual: drawing its box would
    hide the hand, so it is left out (and said so). A URDF with collision geometry only is
    drawn from it."""
    tiago = load_robot("tiago")
    vis = robot_visuals(tiago.model, tiago.source)
    assert "hand_safety_box" in vis.kinds["undrawn"] and not vis.kinds["collision"]
    assert "without a visual (not drawn)" in vis.summary("tiago")
    ur5 = load_robot("ur5")
    share = Path(ur5.source).parents[4]  # .../share, which holds example-robot-data/
    root = ET.parse(ur5.source)
    for link in root.getroot().iter("link"):
        for v in link.findall("visual"):
            link.remove(v)
    for mesh in root.getroot().iter("mesh"):  # package:// paths, resolved from the file's new place
        mesh.set("filename", mesh.get("filename").replace("package://", f"{share}/"))
    urdf = tmp_path / "ur5_collision_only.urdf"
    root.write(urdf)
    only = robot_visuals(ur5.model, urdf)
    assert only.kinds["collision"] and not only.kinds["visual"] and not only.kinds["undrawn"]
    assert only.n_mesh_geoms == _urdf_meshes(str(urdf), "collision")


def _random_q(model: pin.Model, rng) -> np.ndarray:
    lo, hi = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
    free = ~(np.isfinite(lo) & np.isfinite(hi)) | (hi - lo > 2 * np.pi)
    lo[free], hi[free] = -np.pi, np.pi
    return rng.uniform(lo, hi)


def _pinocchio_geometry(robot, kind) -> dict[str, tuple]:
    """Geometry name -> (geometry model, object index) of the meshes of one kind, read by
    Pinocchio from the URDF."""
    dirs = [str(p) for p in Path(robot.source).resolve().parents][:6]
    gm = pin.buildGeomFromUrdf(robot.model, robot.source, kind, package_dirs=dirs)
    return {obj.name: (gm, k) for k, obj in enumerate(gm.geometryObjects)
            if hasattr(obj.geometry, "vertices") and obj.geometry.num_tris > 0}


def _placed(robot, entry, q, rng, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(all vertices, `n` vertices of random triangles) of `entry` in the world frame at q,
    placed by Pinocchio (forwardKinematics + updateGeometryPlacements). The sample comes from
    triangles: a vertex no triangle uses is not drawn by anyone."""
    gm, k = entry
    g = gm.geometryObjects[k].geometry
    data, gd = robot.model.createData(), pin.GeometryData(gm)
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, gm, gd)
    local = np.asarray(g.vertices())
    corners = [g.tri_indices(int(t))[int(c)] for t, c in zip(rng.integers(g.num_tris, size=n), rng.integers(3, size=n))]
    world = local @ gd.oMg[k].rotation.T + gd.oMg[k].translation
    return world, world[corners]


def _max_nearest(points: np.ndarray, cloud: np.ndarray) -> float:
    """Largest distance from `points` to their nearest point of `cloud` [m]."""
    sq = (points**2).sum(1)[:, None] + (cloud**2).sum(1)[None, :] - 2.0 * points @ cloud.T
    return float(np.sqrt(max(sq.min(axis=1).max(), 0.0)))


_MESHED = [n for n in ARMS if n not in ("double_pendulum_simple",)]  # the one arm with primitives only


@pytest.mark.parametrize("name", _MESHED)
def test_mesh_vertices_sit_where_pinocchio_places_them(name):
    """At two random joint angles, every mesh geom's vertices in MuJoCo's world (after
    MuJoCo re-centres and rotates each mesh to its own frame) match Pinocchio's placement of
    the same geometry's vertices, both ways (64 sampled points each), within 10 um (float32
    storage: ~1e-7 m at 1 m; a misplaced origin or a dropped scale is millimetres or more)."""
    robot = load_robot(name)
    vis = robot_visuals(robot.model, robot.source)
    m = mujoco_model(robot.model, name=name, visuals=vis)
    meshes = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    assert meshes and len(meshes) == vis.n_mesh_geoms
    d = mujoco.MjData(m)
    rng = np.random.default_rng(11)
    reference = _pinocchio_geometry(robot, pin.GeometryType.VISUAL)
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in meshes]
    if any(n not in reference for n in names):  # links drawn with their collision geometry
        collision = _pinocchio_geometry(robot, pin.GeometryType.COLLISION)
        reference |= {f"{n}_collision": e for n, e in collision.items()} | {
            n: e for n, e in collision.items() if n not in reference}
    worst = 0.0
    for _ in range(2):
        q = _random_q(robot.model, rng)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        for g, gname in zip(meshes, names):
            mesh = m.geom_dataid[g]
            start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
            mj_world = m.mesh_vert[start:start + count].astype(float) @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
            pin_world, pin_sample = _placed(robot, reference[gname], q, rng, 64)
            mj_sample = mj_world[rng.integers(len(mj_world), size=64)]
            worst = max(worst, _max_nearest(mj_sample, pin_world), _max_nearest(pin_sample, mj_world))
    assert worst < 1e-5, worst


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


_FLAT_DAE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="meter" meter="1"/><up_axis>Z_UP</up_axis></asset>
  <library_geometries><geometry id="quad"><mesh>
    <source id="pos"><float_array id="pos-a" count="12">0 0 0 0.1 0 0 0.1 0.1 0 0 0.1 0</float_array>
      <technique_common><accessor source="#pos-a" count="4" stride="3"><param name="X" type="float"/>
      <param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>
    <vertices id="v"><input semantic="POSITION" source="#pos"/></vertices>
    <triangles count="2"><input semantic="VERTEX" source="#v" offset="0"/><p>0 1 2 0 2 3</p></triangles>
  </mesh></geometry></library_geometries>
  <library_visual_scenes><visual_scene id="s"><node id="n"><instance_geometry url="#quad"/></node>
  </visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#s"/></scene>
</COLLADA>"""
_INERTIAL = ('<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/>'
             '</inertial>')


def test_flat_meshes_compile(tmp_path):
    """A flat (zero-volume) visual, as COLLADA (converted) and as STL (as it is): MuJoCo
    refuses such a mesh's volume unless its inertia is a shell; the geoms are massless, so
    both compile and keep their vertices."""
    from tankctl.tools.see.meshes import stl_bytes

    (tmp_path / "flat.dae").write_text(_FLAT_DAE)
    quad = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], dtype=float)
    (tmp_path / "flat.stl").write_bytes(stl_bytes(quad, np.array([[0, 1, 2], [0, 2, 3]])))
    urdf = tmp_path / "flat.urdf"
    urdf.write_text(
        '<robot name="flat"><link name="base"/>'
        f'<link name="l1">{_INERTIAL}<visual><geometry><mesh filename="{tmp_path}/flat.dae"/></geometry></visual></link>'
        f'<link name="l2">{_INERTIAL}<visual><geometry><mesh filename="{tmp_path}/flat.stl"/></geometry></visual></link>'
        '<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
        '<joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.5"/>'
        '<axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>')
    robot = load_robot(str(urdf))
    vis = robot_visuals(robot.model, urdf)
    assert vis.kinds["visual"] == ["l1", "l2"]
    m = mujoco_model(robot.model, name="flat", visuals=vis)
    assert _n_mesh_geoms(m) == 2 and m.nmeshvert == 8


def test_an_unwritable_mesh_cache_falls_back(tmp_path):
    """A cache that cannot be written: no STL, the link falls back like any geometry MuJoCo
    cannot draw, and nothing is left behind."""
    from tankctl.tools.see.meshes import cached_stl

    robot = load_robot("z1")
    dirs = [str(p) for p in Path(robot.source).resolve().parents][:6]
    g = pin.buildGeomFromUrdf(robot.model, robot.source, pin.GeometryType.VISUAL, package_dirs=dirs).geometryObjects[0]
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    assert cached_stl(g.geometry, blocked / "meshes") is None
    assert cached_stl(g.geometry, tmp_path / "meshes").is_file() and not list((tmp_path / "meshes").glob("*.tmp"))
