"""The payload as a runtime parameter (spec key robot.payload, tools/docs/control-step.md,
"A payload"): the bridge carries it as symbols on the frame's parent joint, so M, C and g of
the generated step follow payload_mass, payload_com and payload_inertia; the reference writes
it into its own Pinocchio model; NAME_check_params and the reference's check agree on what a
physical payload is.

The bridge's dynamics are checked against physics that shares nothing with Pinocchio's
inertia algebra: a rigid body at the frame adds -J_c^T m g0 to g (J_c the Jacobian of its
centre of mass) and J_c^T m J_c + J_w^T R I_c R^T J_w to M.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from tankctl.bridge.primitives import robot_primitives
from tankctl.errors import SpecError, TankctlError
from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, parse_spec, robot_for
from tankctl.spec.model import diag_layout, params_layout, state_layout
from tankctl.tools.reference import NumericController

# A tool of 1.2 kg whose centre of mass sits 6 cm out and 2 cm aside, a realistic gripper inertia.
TOOL = {"mass": 1.2, "com": [0.02, -0.01, 0.06], "inertia": [4e-3, 1e-4, -2e-4, 5e-3, 3e-4, 2e-3]}


def with_payload(spec_path: str, frame: str, payload: dict | None = None, **extra):
    spec = load_spec(spec_path)
    raw = {**spec.raw, **extra, "robot": {**spec.raw["robot"], "payload": {"frame": frame, **(payload or TOOL)}}}
    return parse_spec(raw, source=f"{spec.name} with a payload")


def random_inertia(rng) -> np.ndarray:
    """A body's inertia about its centre of mass (3 x 3): principal moments that satisfy the
    triangle inequality, turned by a random rotation (off-diagonal entries too)."""
    a, b = rng.uniform(1e-4, 1e-2, 2)
    c = rng.uniform(abs(a - b), a + b)
    R = pin.exp3(rng.normal(size=3))
    return R @ np.diag([a, b, c]) @ R.T


def _vector(p: dict) -> np.ndarray:
    return np.array([p["mass"], *p["com"], *p["inertia"]], dtype=float)


@pytest.mark.parametrize("robot_name, frame", [("panda", "panda_hand_tcp"), ("ur5", "tool0")])
def test_bridge_dynamics_carry_the_payload(robot_name, frame, bridge):
    """M(q, p) - M(q, 0) and g(q, p) - g(q, 0) are the rigid body's own terms, to 1e-10."""
    lock = ["panda_finger_joint1", "panda_finger_joint2"] if robot_name == "panda" else []
    from tankctl.robots import load_robot

    robot = load_robot(robot_name, {j: 0.0 for j in lock}, [])
    prim = robot_primitives(robot, [frame], payload_frame=frame)
    model, data = robot.model, robot.model.createData()
    fid = robot.frame_id(frame)
    p = _vector(TOOL)
    m, c = p[0], p[1:4]
    xx, xy, xz, yy, yz, zz = p[4:]
    I_c = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    g0 = np.asarray(model.gravity.linear)
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = pin.randomConfiguration(model)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        R = data.oMf[fid].rotation
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        J_c = J[:3] - pin.skew(R @ c) @ J[3:]  # the centre of mass's velocity: v + w x (R c)
        dM = m * J_c.T @ J_c + J[3:].T @ R @ I_c @ R.T @ J[3:]
        dg = -J_c.T @ (m * g0)
        zero = np.zeros(10)
        M_p = prim.M(q, p).full() - prim.M(q, zero).full()
        g_p = prim.g(q, p).full().ravel() - prim.g(q, zero).full().ravel()
        assert np.abs(M_p - dM).max() < 1e-10
        assert np.abs(g_p - dg).max() < 1e-10
        # a zero payload is the robot's own model
        assert np.abs(prim.g(q, zero).full().ravel() - pin.computeGeneralizedGravity(model, data, q)).max() < 1e-10
        # Coriolis with the payload keeps dM/dt = C + C^T
        v = rng.normal(size=model.nv)
        qs = ca.SX.sym("q", model.nv)
        dMdt = ca.Function("dMdt", [qs], [ca.jtimes(prim.M(qs, p), qs, ca.DM(v))])(q).full()
        C = prim.C(q, v, p).full()
        assert np.abs(dMdt - (C + C.T)).max() < 1e-9


@pytest.mark.parametrize("path, frame, extra", [
    ("panda_paper", "panda_hand_tcp", {}),
    ("panda_paper", "panda_link8", {"limits": {"preset": "franka"}, "tank": None}),
    ("tests/specs/ur5_mixed.yaml", "tool0", {"tank": None}),
    ("tests/specs/ur5_mixed.yaml", "tool0", {"method": "previous"}),
    ("tests/specs/ur5_mixed.yaml", "tool0", {"method": "classical"}),
])
def test_generated_equals_numeric_with_a_payload(path, frame, extra, bridge):
    """Random states and a change between two random payloads (0-3 kg, com up to 10 cm out),
    with tanks that afford it and tanks at E_min that blend it: the generated step equals the
    reference at 1e-9 of each output's largest entry; settled samples on the Panda with limits
    and on the UR5, so the payload's potential is in the settlements too."""
    base = load_spec(path)
    if "tank" in extra:  # settled samples
        extra = {**extra, "tank": {**base.raw["tank"], "settle": True}}
    spec = with_payload(path, frame, **extra)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng(len(path) + len(frame))
    slots = {s.name: s for s in params_layout(spec)}
    slots_d = {s.name: s for s in diag_layout(spec)}
    worst, blends = 0.0, []

    def random_params():
        return gen.params(payload_mass=rng.uniform(0.0, 3.0), payload_com=rng.uniform(-0.1, 0.1, 3),
                          payload_inertia=random_inertia(rng))

    for k in range(40):
        before, params = random_params(), random_params()  # the step changes the payload in use
        q, dq = spec.q0 + rng.uniform(-0.5, 0.5, spec.n), rng.normal(0.0, 1.5, spec.n)
        xd = num.desired_at_q(spec.q0 + rng.uniform(-0.3, 0.3, spec.n))
        tank = spec.method != "classical"  # the classical law applies a change directly
        state = num.init(spec.q0)
        if tank:
            state[0] = rng.uniform(spec.tank.E_min, spec.tank.E_max)
        _, state, _ = num.step(q - 1e-3 * dq, dq, xd, 1e-3, state, before)
        if tank:
            state[0] = rng.choice([state[0], spec.tank.E_min, spec.tank.E_min + 1e-3])  # the tank may not afford it
        out_gen, out_num = gen.step(q, dq, xd, 1e-3, state, params), num.step(q, dq, xd, 1e-3, state, params)
        for a, b in zip(out_gen, out_num):
            worst = max(worst, np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))
        if tank:
            blends.append(out_num[2][slots_d["payload_blend"].offset])
    print(f"{spec.name}: worst {worst:.2g}, payload blends < 1: {sum(b < 1 for b in blends)} of {len(blends)}")
    assert "payload_mass" in slots and slots["payload_inertia"].size == 6
    assert worst < 1e-9
    if spec.method != "classical":  # both paths of the change ran
        assert any(b < 1.0 for b in blends) and any(b == 1.0 for b in blends)


def test_the_payload_moves_gravity_compensation_by_its_weight(bridge):
    """At rest on its set-point, the step's torque with the payload differs from the one without
    by exactly -J_c^T m g0: the controller holds the tool's weight, nothing else changes."""
    spec = with_payload("panda_paper", "panda_hand_tcp")
    gen = compiled_controller(spec)
    robot = robot_for(spec.robot)
    q = spec.q0
    xd = gen.task_values(q)
    state = gen.init(q)
    zero = gen.params(payload_mass=0.0, payload_inertia=[0.0] * 6)
    tau_p = gen.step(q, np.zeros(spec.n), xd, 1e-3, state.copy(), gen.default_params())[0]
    tau_0 = gen.step(q, np.zeros(spec.n), xd, 1e-3, state.copy(), zero)[0]
    model, data = robot.model, robot.model.createData()
    fid = robot.frame_id("panda_hand_tcp")
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
    J_c = J[:3] - pin.skew(data.oMf[fid].rotation @ np.array(TOOL["com"])) @ J[3:]
    expected = -J_c.T @ (TOOL["mass"] * np.asarray(model.gravity.linear))
    assert np.abs((tau_p - tau_0) - expected).max() < 1e-9


BAD = [
    ("payload_mass", -0.5),
    ("payload_inertia", [1e-3, 0.0, 0.0, 1e-3, 0.0, 5e-3]),  # zz > xx + yy: no body has it
    ("payload_inertia", [-1e-3, 0.0, 0.0, 1e-3, 0.0, 1e-3]),
    ("payload_inertia", [1e-3, 2e-3, 0.0, 1e-3, 0.0, 1e-3]),  # not positive semidefinite
    ("payload_com", [0.0, float("nan"), 0.0]),
]


@pytest.mark.parametrize("name, value", BAD)
def test_check_params_refuses_an_unphysical_payload(name, value, bridge):
    """NAME_check_params and the reference name the same entry and rule; the Python API says it."""
    spec = with_payload("panda_paper", "panda_hand_tcp")
    gen, num = compiled_controller(spec), NumericController(spec)
    p = gen.default_params()
    s = {sl.name: sl for sl in params_layout(spec)}[name]
    p[s.offset:s.offset + s.size] = value
    code_c, code_ref = gen.check_params(p), num.check_params(p)
    assert code_c[0] == code_ref[0] != 0
    assert code_c[1].startswith(name)
    with pytest.raises(TankctlError, match=name):
        gen.params(**{name: value})


def test_check_params_accepts_point_masses_and_rods(bridge):
    """The edge of the physical set is physical: a point mass (I = 0), a thin rod along z."""
    spec = with_payload("panda_paper", "panda_hand_tcp")
    gen, num = compiled_controller(spec), NumericController(spec)
    for inertia in ([0.0] * 6, [1e-3, 0.0, 0.0, 1e-3, 0.0, 0.0], [[2e-3, 0, 0], [0, 3e-3, 0], [0, 0, 1e-3]]):
        p = gen.params(payload_inertia=inertia)
        assert gen.check_params(p)[0] == 0 == num.check_params(p)[0]


@pytest.mark.parametrize("payload, field", [
    ({"frame": "no_such_frame", "mass": 1.0}, "robot.payload.frame"),
    ({"frame": "panda_hand_tcp", "mass": -1.0}, "robot.payload.mass"),
    ({"frame": "panda_hand_tcp", "mass": 1.0, "inertia": [1e-3, 1e-3, 5e-3]}, "robot.payload.inertia"),
    ({"frame": "panda_hand_tcp", "mass": 1.0, "colour": "red"}, "robot.payload"),
])
def test_spec_refuses_a_bad_payload_in_one_line(payload, field):
    spec = load_spec("panda_paper")
    raw = {**spec.raw, "robot": {**spec.raw["robot"], "payload": payload}}
    with pytest.raises((SpecError, TankctlError)) as err:
        parse_spec(raw)
    assert field in str(err.value) and "\n" not in str(err.value)


def test_no_payload_keeps_the_parameter_layout():
    """Without robot.payload there are no payload parameters (the C is what it was)."""
    assert not any(s.name.startswith("payload_") for s in params_layout(load_spec("panda_paper")))


# ----------------------------------------------------------------- closed loop, the plant carries it

ONE_KG = np.array([1.0, 0.0, 0.0, 0.04, 1e-3, 0.0, 0.0, 1e-3, 0.0, 1e-3])
NONE = np.zeros(10)


def _plant_model(robot, frame: str, p: np.ndarray) -> pin.Model:
    """The test's own plant model with payload p: Pinocchio's appendBodyToJoint."""
    model = robot.model.copy()
    f = model.frames[robot.frame_id(frame)]
    xx, xy, xz, yy, yz, zz = p[4:]
    model.appendBodyToJoint(f.parentJoint, pin.Inertia(p[0], p[1:4], np.array([[xx, xy, xz], [xy, yy, yz],
                                                                               [xz, yz, zz]])), f.placement)
    return model


def outside_storage(r, frame: str, payload_at) -> tuple[np.ndarray, np.ndarray]:
    """S_k = T_k + sum V_k + E_k with T from the plant's own payload at sample k (the test's
    model, not the controller's), and eps_k, the plant's integration error over sample k
    (T, U and the held torque's work on the model of sample k at both ends)."""
    robot = robot_for(r.spec.robot)
    models = {}

    def model_at(k):
        p = payload_at(r.t[k])
        key = p.tobytes()
        if key not in models:
            models[key] = _plant_model(robot, frame, p)
        return models[key]

    def T(model, q, v):
        M = pin.crba(model, model.createData(), q)
        return 0.5 * v @ (np.triu(M) + np.triu(M, 1).T) @ v

    S = np.array([T(model_at(k), r.q[k], r.dq[k]) for k in range(len(r.t))]) + r.col("potential") + r.col("tank_energy")
    eps = np.empty(len(r.t) - 1)
    for k in range(len(r.t) - 1):
        model = model_at(k)
        data = model.createData()
        U0, U1 = (pin.computePotentialEnergy(model, data, r.q[i]) for i in (k, k + 1))
        eps[k] = (T(model, r.q[k + 1], r.dq[k + 1]) - T(model, r.q[k], r.dq[k])
                  - (r.tau[k] @ (r.q[k + 1] - r.q[k]) - (U1 - U0)))
    return S, eps


def _pick_up_spec(settle: bool, path="panda_paper", frame="panda_hand_tcp"):
    """The spec, no payload at start, released at q0 with 0.4 rad/s on every joint (it moves)."""
    base = load_spec(path)
    return with_payload(path, frame, {"mass": 0.0}, tank={**base.raw["tank"], "settle": settle},
                        scenario={"duration": 1.0, "dq0": [0.4] * base.n})


@pytest.mark.parametrize("path, frame", [("panda_paper", "panda_hand_tcp"), ("tests/specs/ur5_mixed.yaml", "tool0")])
def test_a_pick_up_and_a_drop_in_motion_create_nothing_when_told(path, frame, bridge):
    """The plant picks up 1 kg at 0.25 s while the arm, released with 0.4 rad/s on every joint,
    swings back to its set-points, and drops it at 0.6 s; the controller is told at the same samples. With the outside S
    (the plant's own T with the payload it carries), settled: S_k+1 - S_k - eps_k <= 1e-9 J
    at every sample, the pick-up and the drop included (the tank paid the payload's kinetic
    energy), so no window rises by more than 1e-6 J."""
    from tankctl.tools.sim.loop import run

    spec = _pick_up_spec(True, path, frame)
    gen = compiled_controller(spec)
    p_none, p_one = gen.params(), gen.params(payload_mass=1.0, payload_com=ONE_KG[1:4], payload_inertia=ONE_KG[4:])

    def carried(t):  # the same samples for the plant's events and the controller's parameters
        return 0.25 - 1e-9 <= t < 0.6 - 1e-9

    def payload_at(t):
        return ONE_KG if carried(t) else NONE

    r = run(spec, "generated", duration=0.9, progress=False, controller=gen,
            params=lambda t: p_one if carried(t) else p_none, payload_events=[(0.25, ONE_KG), (0.6, NONE)])
    S, eps = outside_storage(r, frame, payload_at)
    from tankctl.tools.sim.metrics import setpoint_change_samples

    keep = np.ones(len(eps), dtype=bool)
    keep[setpoint_change_samples(r) - 1] = False
    rise = (np.diff(S) - eps)[keep]
    k_up = int(round(0.25 / spec.sample_time_s))
    speed = np.linalg.norm(r.dq[k_up])
    print(f"{spec.name}: |dq| at the pick-up {speed:.3f} rad/s, largest rise {rise.max():.3g} J, "
          f"payload_blend min {r.col('payload_blend').min():.3f}")
    assert speed > 0.05  # it is a pick-up in motion
    assert rise.max() <= 1e-9
    assert np.cumsum(rise).max() <= 1e-6


def test_an_untold_payload_sags_and_a_told_one_does_not(bridge):
    """The Panda holding 1 kg through the paper's scenario (8 s): told, its steady errors equal
    the no-payload run's (to 1e-5 m); not told (the controller's payload 0, the plant carries
    1 kg), the arm sags by the weight over the stiffness: 9.8 cm along z (K = 100 N/m)."""
    from tankctl.tools.sim.loop import run

    spec = with_payload("panda_paper", "panda_hand_tcp", {"mass": 1.0, "com": [0.0, 0.0, 0.04],
                                                          "inertia": [1e-3, 1e-3, 1e-3]})
    gen = compiled_controller(spec)
    told = run(spec, "generated", progress=False, controller=gen)
    untold = run(spec, "generated", progress=False, controller=gen,
                 params=lambda t, p=gen.params(payload_mass=0.0, payload_inertia=[0.0] * 6): p)
    bare = run(load_spec("panda_paper"), "generated", progress=False)
    for k, t in enumerate(spec.tasks[:2]):
        e_told, e_bare, e_untold = (r.task_error(k)[-1] for r in (told, bare, untold))
        print(f"{t.name}: steady error told {e_told:.3g}, without payload {e_bare:.3g}, untold {e_untold:.3g}")
        # the heavier arm settles a little slower: at 8 s ~1 um of a decaying transient is left
        assert abs(e_told - e_bare) < 1e-5
        assert e_untold > 10 * max(e_bare, 1e-4)
    # z (task x2, K = 100 N/m, unsaturated at 15 N): the sag is the weight over the stiffness
    assert untold.task_error(1)[-1] == pytest.approx(9.81 * 1.0 / 100.0, rel=0.02)


def test_the_fast_path_holds_the_payload_in_use_bit_for_bit(bridge):
    """NAME_step takes the fast path only where the payload in use is the requested one, and
    gives the general kernel's result bit for bit (-DNAME_NO_FAST_PATH) with or without a change."""
    spec = with_payload("panda_paper", "panda_hand_tcp")
    fast = compiled_controller(spec)
    general = compiled_controller(spec, flags=(f"-D{spec.name.upper()}_NO_FAST_PATH",))
    num = NumericController(spec)
    st = {s.name: s for s in state_layout(spec)}["payload_used"]
    rng = np.random.default_rng(33)
    for k in range(20):
        p = fast.params(payload_mass=rng.uniform(0.0, 3.0), payload_inertia=random_inertia(rng))
        q, dq = spec.q0 + rng.uniform(-0.4, 0.4, spec.n), rng.normal(0.0, 1.0, spec.n)
        xd = num.desired_at_q(spec.q0)
        state = num.init(spec.q0)
        if k % 2 == 0:  # the payload in use is the requested one: the fast path's condition
            pr = {s.name: s for s in params_layout(spec)}["payload_mass"]
            state[st.offset:st.offset + 10] = p[pr.offset:pr.offset + 10]
        for a, b in zip(fast.step(q, dq, xd, 1e-3, state, p), general.step(q, dq, xd, 1e-3, state, p)):
            assert np.array_equal(a, b)


def _pendulum_with_payload(tmp_path, mass: float = 0.5):
    import yaml

    raw = load_spec("double_pendulum_paper").raw
    raw = {**raw, "robot": {**raw["robot"], "payload": {"frame": "tip", "mass": mass}}}
    path = tmp_path / "pendulum_payload.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_check_reports_stability_over_a_payload_range(tmp_path, capsys, bridge):
    """`tankctl check --payload-mass 0,3`: one report per mass, the damper ratio follows the
    payload (a heavier tip lowers X = J M^-1 J^T), and a summary line; exit 0 when all hold."""
    from tankctl.cli import main

    code = main(["check", str(_pendulum_with_payload(tmp_path)), "--payload-mass", "0,3", "--q0-only",
                 "--json", str(tmp_path / "check.json")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "== payload 0 kg in tip" in out and "== payload 3 kg in tip" in out
    assert "payload range 0, 3 kg: stable at every mass" in out
    import json

    reports = json.loads((tmp_path / "check.json").read_text())
    ratios = [r["tasks"]["x1"]["damper_ratio"] for r in reports]
    assert [r["payload_mass_kg"] for r in reports] == [0.0, 3.0] and ratios[1] < ratios[0]


@pytest.mark.parametrize("value, needs", [("-1", "payload masses >= 0"), ("a,b", "payload masses >= 0")])
def test_check_refuses_a_bad_payload_range_in_one_line(value, needs, tmp_path, capsys):
    from tankctl.cli import EXIT_BAD_INPUT, main

    assert main(["check", str(_pendulum_with_payload(tmp_path)), "--payload-mass", value]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert "--payload-mass" in err and needs in err and "\n" not in err


def test_check_payload_range_needs_a_payload_frame(capsys):
    from tankctl.cli import EXIT_BAD_INPUT, main

    assert main(["check", "panda_paper", "--payload-mass", "1"]) == EXIT_BAD_INPUT
    assert "robot.payload" in capsys.readouterr().err


def _scenario_payload(changes, settle=True):
    base = load_spec("panda_paper")
    return with_payload("panda_paper", "panda_hand_tcp", {"mass": 0.0},
                        tank={**base.raw["tank"], "settle": settle},
                        scenario={"duration": 1.0, "dq0": [0.4] * base.n, "payload": changes})


def test_scenario_payload_is_the_api_run(bridge):
    """scenario.payload's pick-up (told at once) and drop (told 0.1 s late) run exactly as the
    Python API's payload_events with the parameter schedule written by hand."""
    from tankctl.tools.sim.loop import run

    spec = _scenario_payload([{"t": 0.25, "mass": 1.0, "com": [0, 0, 0.04], "inertia": [1e-3, 1e-3, 1e-3]},
                              {"t": 0.6, "mass": 0.0, "tell": 0.1}])
    gen = compiled_controller(spec)
    from_spec = run(spec, "generated", progress=False, controller=gen)
    held = gen.params(payload_mass=1.0, payload_com=[0, 0, 0.04], payload_inertia=[1e-3] * 3)
    none = gen.params()
    bare = parse_spec({**spec.raw, "scenario": {k: v for k, v in spec.raw["scenario"].items() if k != "payload"}})
    by_hand = run(bare, "generated", progress=False, controller=gen,
                  params=lambda t: held if 0.25 - 1e-9 <= t < 0.7 - 1e-9 else none,
                  payload_events=[(0.25, [1.0, 0, 0, 0.04, 1e-3, 0, 0, 1e-3, 0, 1e-3]), (0.6, NONE)])
    assert np.array_equal(from_spec.q, by_hand.q) and np.array_equal(from_spec.tau, by_hand.tau)


@pytest.mark.parametrize("changes, field", [
    ([{"t": 2.0, "mass": 1.0}], "scenario.payload[0].t"),
    ([{"t": 0.1, "mass": -1.0}], "scenario.payload[0].mass"),
    ([{"t": 0.1, "mass": 1.0, "tell": -0.5}], "scenario.payload[0].tell"),
    ([{"t": 0.1, "mass": 1.0, "inertia": [1e-3, 1e-3, 5e-3]}], "scenario.payload[0].inertia"),
])
def test_scenario_payload_refuses_bad_changes_in_one_line(changes, field):
    with pytest.raises(SpecError) as err:
        _scenario_payload(changes)
    assert field in str(err.value) and "\n" not in str(err.value)


def test_scenario_payload_needs_robot_payload():
    raw = load_spec("panda_paper").raw
    with pytest.raises(SpecError, match="robot.payload"):
        parse_spec({**raw, "scenario": {"duration": 1.0, "payload": [{"t": 0.1, "mass": 1.0}]}})


def test_the_controller_follows_the_latest_change_it_has_heard_of():
    """told_params: a pick-up told 1 s late never overrides a later drop told at once; two
    changes told at the same time are fine; an off-grid time rounds to the plant's sample."""
    from tankctl.tools.sim.plant.payload import told_params, untold

    at = {s.name: s.offset for s in params_layout(_scenario_payload([]))}["payload_mass"]
    late_pick = _scenario_payload([{"t": 0.5, "mass": 1.0, "tell": 1.0}, {"t": 0.8, "mass": 0.0}])
    mass = told_params(late_pick)
    assert [mass(t)[at] for t in (0.4, 0.79, 0.8, 0.9, 1.5, 1.6)] == [0.0] * 6
    same = _scenario_payload([{"t": 0.5, "mass": 1.0, "tell": 0.5}, {"t": 1.0 - 1e-12, "mass": 2.0, "tell": 0.0}])
    assert told_params(same)(1.0)[at] == 2.0
    off_grid = _scenario_payload([{"t": 0.2504, "mass": 1.0}])  # the plant changes at sample 250
    p = told_params(off_grid)
    assert p(0.249)[at] == 0.0 and p(0.250)[at] == 1.0 and not untold(off_grid)
    assert untold(late_pick) and not untold(_scenario_payload([{"t": 0.5, "mass": 1.0}]))


def test_a_payload_change_keeps_the_tables_removal_at_the_same_sample():
    from tankctl.tools.sim.loop import _merged

    calls = []
    events = _merged({5: lambda: calls.append("table")}, {5: lambda: calls.append("payload"), 7: lambda: None})
    events[5]()
    assert calls == ["table", "payload"] and set(events) == {5, 7}


def test_check_names_a_bound_only_the_payload_exceeds():
    """The torque-bound-below-gravity check counts the payload's weight."""
    from tankctl.tools.check.gravity import gravity_shortfalls

    base = load_spec("tests/specs/ur5_mixed.yaml")
    robot = robot_for(base.robot)
    g = np.abs(pin.computeGeneralizedGravity(robot.model, robot.model.createData(), base.q0))
    bounds = {name: float(1.05 * gj + 0.5) for name, gj in zip(robot.joint_names, g)}
    raw = {**base.raw, "limits": {"torque": bounds}}
    bare = parse_spec(raw)
    heavy = parse_spec({**raw, "robot": {**raw["robot"], "payload": {"frame": "tool0", "mass": 5.0}}})
    assert gravity_shortfalls(bare, [("q0", base.q0)]) == []
    assert {s.joint for s in gravity_shortfalls(heavy, [("q0", base.q0)])} >= {"shoulder_lift_joint"}
