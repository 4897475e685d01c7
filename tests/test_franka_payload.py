"""A payload on the libfranka path: the robot's load set from robot.payload with set_load and
read back, its gravity compensation and the controller's g carrying the same load, and the
run on franky-sim (whose MuJoCo arm carries the body) agreeing with `tankctl simulate` on the
same MJCF. Every server is started and stopped by its process id (tests.test_franka)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
import yaml

from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec, parse_spec, resolve_spec_path, robot_for, with_method
from tankctl.tools.franka.load import FrankaLoad, flange_load, set_and_verify
from tankctl.tools.franka.loop import run_torque_loop
from tankctl.tools.franka.plant import simulate_on_franky_plant, write_franky_plant
from tankctl.tools.franka.server import ROBOT_PORT, _port_free, sim_server
from tankctl.tools.franka.study import carried_load_args
from tankctl.tools.sim.metrics import final_errors
from tests.test_franka import FINAL_ERROR_BOUNDS, _gone

DURATION_S = 4.0  # fr3_paper's scenario: hold, the set-point step at 1 s, 3 s to settle
PAYLOAD = {"frame": "fr3_hand_tcp", "mass": 1.0, "com": [0.0, 0.01, -0.02], "inertia": [2e-3, 0.0, 0.0, 2e-3, 0.0, 1e-3]}


def _spec(tmp_path, name="fr3_payload", payload=PAYLOAD, **extra):
    raw = yaml.safe_load(resolve_spec_path("fr3_paper").read_text())
    raw["name"] = name
    if payload is not None:
        raw["robot"]["payload"] = payload
    raw.update(extra)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return with_method(load_spec(path), "proposed")


def _run(spec, server_spec, tmp_path, tag):
    """The protocol run of `spec` on a server whose arm carries server_spec's payload."""
    with sim_server(log_path=tmp_path / f"server_{tag}.log", lockstep=True,
                    extra=tuple(carried_load_args(server_spec))) as server:
        pid, host = server.pid, server.host
        result = run_torque_loop(spec, host, DURATION_S, progress=False)
    server.process.wait(timeout=10)
    assert _gone(pid) and _port_free(host, ROBOT_PORT)
    return result


@pytest.fixture(scope="module")
def payload_runs(bridge, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("franka_payload")
    told, bare = _spec(tmp), _spec(tmp, "fr3_bare", payload=None)
    return {"told": _run(told, told, tmp, "told"), "untold": _run(bare, told, tmp, "untold")}


def test_flange_load_is_the_payload_seen_from_the_flange(tmp_path):
    """robot.payload in fr3_hand_tcp (0.1034 m beyond the flange, turned -45 deg about z) in the
    flange frame, checked through world coordinates at a random q: the centre of mass as a
    world point, the inertia rotated through the world."""
    spec = _spec(tmp_path)
    load = flange_load(spec)
    robot = robot_for(spec.robot)
    model, data = robot.model, robot.model.createData()
    q = pin.randomConfiguration(model)
    pin.framesForwardKinematics(model, data, q)
    oMt, oMf = data.oMf[robot.frame_id("fr3_hand_tcp")], data.oMf[model.getFrameId("fr3_link8")]
    com_world = oMt.act(np.array(PAYLOAD["com"]))
    np.testing.assert_allclose(load.com_flange_m, oMf.actInv(com_world), atol=1e-12)
    xx, xy, xz, yy, yz, zz = PAYLOAD["inertia"]
    I_tcp = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    I_world = oMt.rotation @ I_tcp @ oMt.rotation.T
    I_flange = oMf.rotation.T @ I_world @ oMf.rotation
    np.testing.assert_allclose(np.reshape(load.inertia_flange_kgm2, (3, 3), order="F"), I_flange, atol=1e-15)
    assert load.mass_kg == 1.0 and load.flange == "fr3_link8"
    assert flange_load(_spec(tmp_path, "fr3_none", payload=None)).mass_kg == 0.0  # no payload: the zero load


def test_a_payload_not_fixed_to_the_flange_is_refused(tmp_path):
    spec = _spec(tmp_path, payload={**PAYLOAD, "frame": "fr3_link5"})
    with pytest.raises(TankctlError, match="'fr3_link5' is fixed to joint 5.*must be fixed to the flange"):
        flange_load(spec)


def test_a_runtime_payload_change_is_refused_before_connecting(tmp_path):
    spec = _spec(tmp_path, scenario={**yaml.safe_load(resolve_spec_path("fr3_paper").read_text())["scenario"],
                                     "payload": [{"t": 2.0, "mass": 0.0}]})
    # nothing listens at this address: the refusal comes before any connection
    with pytest.raises(TankctlError, match="scenario.payload changes the payload during the run"):
        run_torque_loop(spec, "127.0.0.254", 1.0, progress=False)


def test_a_load_the_robot_does_not_report_is_refused():
    """The refusal path alone: a robot that takes set_load but keeps reporting another load
    (a stand-in object: franky-sim always applies the load it is sent)."""
    load = FrankaLoad(1.0, (0.0, 0.0, 0.08), (1e-3, 0, 0, 0, 1e-3, 0, 0, 0, 1e-3), "fr3_link8")
    stale = SimpleNamespace(m_load=0.5, F_x_Cload=(0.0, 0.0, 0.08), I_load=load.inertia_flange_kgm2)
    robot = SimpleNamespace(set_load=lambda *a: None, read_once=lambda: stale)
    with pytest.raises(TankctlError, match="reports a load of 0.5 kg.*not the spec's payload.*nothing was sent"):
        set_and_verify(robot, load)
    echo = SimpleNamespace(m_load=np.float32(1.0), F_x_Cload=np.float32([0, 0, 0.08]),
                           I_load=np.float32(load.inertia_flange_kgm2))
    assert set_and_verify(SimpleNamespace(set_load=lambda *a: None, read_once=lambda: echo), load).mass_kg == 1.0


def test_robot_compensates_the_load_it_was_set_with(payload_runs, tmp_path):
    """Told: the robot reports the spec's load (float32), and its gravity model with that load
    is the controller's with the payload: tau_J - tau_J_d - g stays within the 0.3 Nm that
    franky-sim's hand model differs by without a payload (tests.test_franka), while the
    payload's own weight moves g by several Nm (had the load not been set, the difference)."""
    run, trace = payload_runs["told"]
    expected = flange_load(run.spec)
    assert abs(trace.robot_load.mass_kg - 1.0) < 1e-6
    np.testing.assert_allclose(trace.robot_load.com_flange_m, expected.com_flange_m, atol=1e-7)
    robot_minus_ours = trace.tau_J[1:] - trace.tau_J_d[1:] - trace.gravity[1:]
    assert np.abs(robot_minus_ours).max() < 0.3, np.abs(robot_minus_ours).max(axis=0)
    bare = robot_for(run.spec.robot).model
    data = bare.createData()
    g_bare = np.array([pin.computeGeneralizedGravity(bare, data, q) for q in run.q[::100]])
    assert np.abs(trace.gravity[::100] - g_bare).max() > 3.0


def test_told_holds_the_set_points_untold_sags(payload_runs):
    """Told, the set-points are reached as without a payload (FINAL_ERROR_BOUNDS, the no-payload
    run's bounds); untold, 1 kg against K = 100 N/m on x2 (vertical in the rotated frame)
    leaves several centimetres (measured 4.5 cm against 1.9 cm told)."""
    told, untold = (dict(zip([t.name for t in r.spec.tasks], final_errors(r))) for r, _ in
                    (payload_runs["told"], payload_runs["untold"]))
    for name, bound in FINAL_ERROR_BOUNDS.items():
        assert told[name] <= bound, (name, told[name], bound)
    assert untold["x2"] > 0.035 and untold["x2"] > 1.8 * told["x2"], (told, untold)
    run, _ = payload_runs["told"]
    assert np.nanmin(run.col("tank_energy")) >= run.spec.tank.E_min - 1e-12


def test_told_protocol_run_agrees_with_simulate_carrying_the_payload(payload_runs, tmp_path):
    """The same law in `tankctl simulate --plant-mjcf` on franky-sim's MJCF carrying the payload
    at its flange: the bounds of the no-payload comparison (tests.test_franka)."""
    run, _ = payload_runs["told"]
    mjcf = write_franky_plant(tmp_path / "fr3_payload_plant.xml", flange_load(run.spec))
    plant = simulate_on_franky_plant(run.spec, mjcf, DURATION_S)
    assert plant.ok
    assert np.abs(run.q - plant.q).max() < 0.015
    for k, (a, b) in enumerate(zip(final_errors(run), final_errors(plant))):
        bound = math.radians(0.5) if run.spec.tasks[k].type == "orientation" else 0.005
        assert abs(a - b) < bound, (run.spec.tasks[k].name, a, b)


def test_franky_plant_takes_a_panda_specs_joint_names(tmp_path):
    """`tankctl franka panda_paper --sim --compare` on the FR3's MJCF: plants match joints by
    name, so the written plant calls fr3_joint1..7 by the spec's names (panda_joint1..7); it
    exited 2 before ("no joint named 'panda_joint1'"). The Panda spec with a payload's body at
    the flange is the same robot to the identity check."""
    from tankctl.spec.plant import plant_of
    from tankctl.tools.sim.plant.model import build_plant_model

    base = load_spec("panda_paper")
    spec = parse_spec({**base.raw, "name": "panda_payload",
                       "robot": {**base.raw["robot"], "payload": {"frame": "panda_hand_tcp", "mass": 0.8}}})
    mjcf = write_franky_plant(tmp_path / "plant.xml", flange_load(spec), list(robot_for(spec.robot).joint_names))
    pm = build_plant_model(spec, plant_of(spec, {"mjcf": str(mjcf)}))
    assert "the model's robot" in pm.source, pm.source


def test_merged_payload_is_mujocos_own_composition():
    """merge_into_link7 sums the payload into fr3_link7's inertial (Pinocchio's algebra); MuJoCo
    composes the same body fixed at the flange as a child of its own: the mass matrices and the
    gravity torques of the two compiled models agree at random poses (to 1e-9 of their largest
    entry: MuJoCo diagonalises each fullinertia at compile time; measured 3.6e-12 absolute)."""
    import xml.etree.ElementTree as ET

    import mujoco

    from tankctl.tools.franka.load import merge_into_link7
    from tankctl.tools.franka.plant import franky_plant_xml

    m, com, I = 1.3, (0.02, -0.01, 0.05), np.array([[3e-3, 2e-4, -1e-4], [2e-4, 2e-3, 3e-4], [-1e-4, 3e-4, 1.5e-3]])
    merged = ET.fromstring(franky_plant_xml())
    merge_into_link7(merged, "fr3_link7", m, com, I.flatten(order="F"))
    child = ET.fromstring(franky_plant_xml())
    link7 = next(b for b in child.iter("body") if b.get("name") == "fr3_link7")
    body = ET.SubElement(link7, "body", name="payload", pos="0 0 0.107")  # the flange: fr3.xml's hand position
    ET.SubElement(body, "inertial", pos=" ".join(map(repr, com)), mass=repr(m),
                  fullinertia=" ".join(repr(float(x)) for x in (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])))
    models = [mujoco.MjModel.from_xml_string(ET.tostring(r, encoding="unicode")) for r in (merged, child)]
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, 7)
        out = []
        for model in models:
            d = mujoco.MjData(model)
            d.qpos[:7] = q
            mujoco.mj_forward(model, d)
            M = np.zeros((model.nv, model.nv))
            mujoco.mj_fullM(model, d, M)
            out.append((M[:7, :7], d.qfrc_bias[:7].copy()))
        (Ma, ga), (Mb, gb) = out
        np.testing.assert_allclose(Ma, Mb, rtol=0, atol=1e-9 * np.abs(Mb).max())
        np.testing.assert_allclose(ga, gb, rtol=0, atol=1e-9 * np.abs(gb).max())
