"""Passivity in contact: the Panda study (IV-B) against a wall, a spring-damper and force
pulses (tankctl.tools.sim.interaction), audited with the exact work of the environment; and the
tank floor E_t >= E_min in every run, including the paper studies.

margin(t) = S(t) - S(0) - W_ext(t), S the controller's own storage (diag), the set-point
jumps of S removed, W_ext = sum tau_ext,k^T (q_{k+1} - q_k) (exact: tau_ext is held over each
RK4 step). A passive law never lets margin rise (from t = 0: max_margin; from any t:
max_rise); the residue it shows is discretisation, tested below by halving dt.

Every number in the comments was measured with the generated backend on this machine (the
numeric backend gives the same runs: max |q_gen - q_num| <= 4e-15 rad, margins within 3e-13 J).
None was tuned to make a test pass.

Cost: 9 runs at 1 ms (~0.5-0.9 s each), 4 at 0.5 ms (~1 s each), the 4 tank runs of the
paper studies (~0.3 s each); ~20 s in all.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tankctl.spec.load import load_spec, robot_for, with_method
from tankctl.tools.sim import interaction as it
from tankctl.tools.sim.loop import run

SCENES = ("wall", "spring", "pulse")
PASSIVE = ("previous", "proposed")

# Allowed rise of margin for the passive laws at dt = 1 ms [J] (it.PASSIVE_TOL_J). Measured,
# largest over the three scenes, of max_margin / max_rise:
#   previous: 1.50e-8 / 1.18e-7 J. max_margin is the one step after the set-point step
#     (1.50e-8 in the wall and spring scenes, 9.35e-10 at dt/2, 5.85e-11 at dt/4: x16, O(dt^4)
#     per step with x_hat and the tank at the mid-sample velocity; the explicit update gave
#     3.08e-6, x4 per halving); max_rise is the first step of the second pulse (t = 4 s, law
#     inactive: the prediction of dq_m does not see tau_ext): 1.18e-7, 1.10e-8, 9.2e-14 J at
#     dt, dt/2, dt/4 (the explicit update: 2.28e-5 J, an accumulation over ~20 ms).
#   proposed: 6.28e-9 / 6.28e-9 J, the first step of the pulse at t = 1 s from rest (the held
#     torque does not see the acceleration: O(dt^4), 3.9e-10 at dt/2, 2.5e-11 at dt/4); in the
#     other scenes max_margin = 0 and max_rise <= 2.1e-10 J (spring, shrinking x2.4 per halving).
# Tolerances: previous 3e-7 J (2.5x), proposed 2e-8 J (3.2x); the classical law's violations
# below are >= 1.2e5x / 1.9e6x larger.
PASSIVE_TOL_J = it.PASSIVE_TOL_J
# The classical law's max_margin must exceed these [J]. Measured (dt-independent to 1.2 %:
# dt/2 and dt/4 give 0.438/0.436, 0.0371/0.0366, 0.995/0.992 J): wall 0.443 J at t = 2.12 s,
# spring 0.0381 J at 2.07 s (both: the IV-B step, as in free space where it is 0.537 J: the
# wall and the spring take part of it away), pulse 1.00 J at 1.21 s (the push at t = 1 s;
# the one at 4 s makes it rise by 1.26 J again). Thresholds: about half of each.
CLASSICAL_MIN_J = {"wall": 0.2, "spring": 0.015, "pulse": 0.5}


@pytest.fixture(scope="module")
def runs():
    """get(scene, method, dt=None) -> InteractionRun of panda_paper, cached for the module."""
    base, cache = load_spec("panda_paper"), {}
    scenes = it.scenes(base)

    def get(scene, method, dt=None):
        key = (scene, method, dt)
        if key not in cache:
            cache[key] = it.simulate(with_method(base, method), scenes[scene], dt=dt)
        return cache[key]

    return get


# ----------------------------------------------------------------- the scenes themselves


def test_site_jacobian_is_the_controllers():
    """tau_ext uses MuJoCo's site Jacobian; the controller uses Pinocchio's LOCAL_WORLD_ALIGNED
    one of the same frame. Measured max difference 4.4e-16 (q0) and 5.6e-16 (random q)."""
    import mujoco

    from tankctl.tools.sim.mjmodel import mujoco_model, site_ids

    spec = load_spec("panda_paper")
    robot = robot_for(spec.robot)
    m = mujoco_model(robot.model, sites=(it.SITE,))
    d, sid = mujoco.MjData(m), site_ids(m, (it.SITE,))[0]
    data = robot.model.createData()
    for q in (spec.q0, spec.q0 + np.random.default_rng(0).uniform(-0.5, 0.5, spec.n)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, sid)
        pin.computeJointJacobians(robot.model, data, q)
        pin.updateFramePlacements(robot.model, data)
        J = pin.getFrameJacobian(robot.model, data, robot.frame_id(it.SITE), pin.LOCAL_WORLD_ALIGNED)
        assert np.abs(jacp - J[:3]).max() < 1e-12 and np.abs(jacr - J[3:]).max() < 1e-12
        assert np.abs(d.site_xpos[sid] - data.oMf[robot.frame_id(it.SITE)].translation).max() < 1e-12


def test_controller_kinetic_energy_is_the_plants(runs):
    """The audit uses the controller's S; its kinetic part must be the simulated robot's
    1/2 dq^T M dq (MuJoCo's M). Measured relative difference <= 3.9e-15 (wall, proposed)."""
    import mujoco

    from tankctl.tools.sim.mjmodel import mujoco_model

    ir = runs("wall", "proposed")
    r = ir.run
    m = mujoco_model(robot_for(r.spec.robot).model)
    d, Mdq = mujoco.MjData(m), np.zeros(m.nv)
    kin, worst = r.col("kinetic"), 0.0
    for k in range(0, len(r.t), 97):
        d.qpos[:], d.qvel[:] = r.q[k], r.dq[k]
        mujoco.mj_forward(m, d)
        mujoco.mj_mulM(m, d, Mdq, r.dq[k])
        T = 0.5 * r.dq[k] @ Mdq
        worst = max(worst, abs(kin[k] - T) / max(T, 1e-3))
    assert worst < 1e-10


def test_the_environment_is_passive(runs):
    """-W_ext(t) >= stored energy of the environment(t): the spring and the wall only give back
    what they stored. In discrete time, up to their own zero-order hold: measured min of
    -W_ext - E_env = -4.1e-9 J (spring, every law), -1.03e-4 J (wall k_w = 1e4 N/m, classical;
    -7.8e-5 previous, -4.2e-5 proposed). These are the environment's, not the controllers':
    the audit charges the robot with the exact work tau_ext^T dq whatever the wall does."""
    for method in ("classical", *PASSIVE):
        ir = runs("spring", method)
        s = ir.scene.elements[0]
        E_env = 0.5 * s.k * np.sum((ir.p - s.anchor) ** 2, axis=1)
        assert (-it.external_work(ir) - E_env).min() > -1e-8
        ir = runs("wall", method)
        w = ir.scene.elements[0]
        pen = np.maximum(0.0, -(ir.p - w.point) @ w.normal)
        assert pen.max() > 1e-3  # the step does drive the TCP into the wall (measured 3.6-4.4 mm)
        assert (-it.external_work(ir) - 0.5 * w.k * pen**2).min() > -3e-4
        assert (ir.wrench[:, :3] @ w.normal).min() >= 0.0  # pushes only


def test_pulse_work_is_force_times_displacement(runs):
    """Over each pulse, W_ext = F . (p(t1) - p(t0)) up to the curvature of p(q) (measured relative
    difference <= 8.6e-4); the velocity-sampled sum dt sum dq_k^T tau_ext,k would be off by
    1.2e-3..2.7e-3 relative (~3e-3 J, 60x the previous law's tolerance): why the audit uses
    tau_ext^T (q_{k+1} - q_k)."""
    ir = runs("pulse", "proposed")
    W, dt = it.external_work(ir), ir.run.spec.sample_time_s
    for pulse in ir.scene.elements:
        k0, k1 = int(round(pulse.t0 / dt)), int(round((pulse.t0 + pulse.duration) / dt))
        assert np.all(np.linalg.norm(ir.wrench[k0:k1, :3] - pulse.force, axis=1) == 0.0)
        assert np.all(ir.wrench[k1:k1 + 1, :3] == 0.0) and np.all(ir.wrench[k0 - 1, :3] == 0.0)
        Fdp = float(pulse.force @ (ir.p[k1] - ir.p[k0]))
        assert abs(W[k1] - W[k0] - Fdp) < 2e-3 * abs(Fdp)


# ----------------------------------------------------------------- the audit


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("method", PASSIVE)
def test_passive_laws_pass_the_audit(runs, scene, method):
    a = it.audit(runs(scene, method))
    tol = PASSIVE_TOL_J[method]
    assert a.min_sigma == 1.0  # the paper's law throughout, not the near-singular fallback
    assert a.max_margin <= tol, f"S(t) - S(0) - W_ext(t) reached {a.max_margin:.3g} J at t = {a.t_max_margin} s"
    assert a.max_rise <= tol, f"the margin rose by {a.max_rise:.3g} J over an interval"


def test_audit_residue_is_discretisation(runs):
    """Halving dt shrinks the passive laws' residue (measured: previous max_rise x10.7 (pulse),
    max_margin x16 (wall); proposed max_margin x16 (pulse)); the classical violation is the
    law's (max_margin -0.5 % pulse, -1.1 % wall)."""
    def ratio(scene, method, what):
        coarse, fine = (getattr(it.audit(runs(scene, method, dt)), what) for dt in (None, 5e-4))
        return coarse / max(fine, 1e-300)

    assert ratio("pulse", "previous", "max_rise") > 5.0
    assert ratio("wall", "previous", "max_margin") > 8.0
    assert ratio("pulse", "proposed", "max_margin") > 4.0
    assert abs(ratio("pulse", "classical", "max_margin") - 1.0) < 0.05


@pytest.mark.parametrize("scene", SCENES)
def test_classical_law_generates_energy(runs, scene):
    a = it.audit(runs(scene, "classical"))
    assert a.min_sigma == 1.0  # a violation of the law itself, far from singularities (rho >= 0.066)
    assert a.max_margin > CLASSICAL_MIN_J[scene], f"max margin {a.max_margin:.3g} J"


# ----------------------------------------------------------------- the tank floor

# The laws clamp E+ = max(E+, E_min) whenever E >= E_min (tools/docs/control-step.md), and E0 >=
# E_min: E_t >= E_min holds exactly, no tolerance.


def _tank_values(r, tank_end=None):
    """E_t at every sample (diag and the state given to the step), and after the last step."""
    return np.concatenate([r.col("tank_energy"), r.state[:, 0]] + ([[tank_end]] if tank_end is not None else []))


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("method", PASSIVE)
def test_tank_never_below_E_min_in_contact(runs, scene, method):
    ir = runs(scene, method)
    E = _tank_values(ir.run, ir.tank_end)
    assert E.min() >= ir.run.spec.tank.E_min, f"E_t - E_min = {E.min() - ir.run.spec.tank.E_min:.3g} J"


@pytest.mark.parametrize("method", PASSIVE)
def test_tank_floor_is_reached_in_contact(runs, method):
    """Not vacuous: against the wall the tank goes down to E_min + 9.0e-6 J (previous) and
    E_min + 3.6e-3 J (proposed, held off E_min by the valve's smoothing layer delta_alpha)."""
    ir = runs("wall", method)
    assert _tank_values(ir.run, ir.tank_end).min() - ir.run.spec.tank.E_min < 0.01


@pytest.mark.parametrize("study", ("double_pendulum_paper", "panda_paper"))
@pytest.mark.parametrize("method", PASSIVE)
def test_tank_never_below_E_min_in_the_paper_studies(study, method):
    """Measured min E_t - E_min: pendulum 4.7e-3 J (previous), exactly 0 (proposed: 9952 of
    its 10000 logged values sit at E_min, held there by the guard and the clamp); Panda
    1.5e-4 J (previous), 8.2e-3 J (proposed)."""
    r = run(with_method(load_spec(study), method), progress=False)
    assert r.ok
    E = _tank_values(r)
    assert E.min() >= r.spec.tank.E_min, f"E_t - E_min = {E.min() - r.spec.tank.E_min:.3g} J"


def test_the_wall_stands_across_the_path_of_the_step_on_another_arm(bridge):
    """On a UR10 spec (a 6-axis arm, its own tasks and a step at 0.5 s) the wall is placed along
    the way the scenario moves the frame and the step drives the frame into it: the wall pushes."""
    from pathlib import Path

    spec = load_spec(str(Path(__file__).parent / "specs" / "ur10_light_wrist.yaml"))
    scenes = it.scenes(spec, free=True)
    ir, free = it.simulate(spec, scenes["wall"]), it.simulate(spec, scenes["free"])
    assert np.abs(ir.wrench[:, :3]).max() > 1.0  # [N]: in contact, not a free run
    # passive up to the sampled loop's own rise on this arm (the held torque after the step)
    rise_free = it.audit(free).max_rise
    assert rise_free > it.PASSIVE_TOL_J["proposed"]  # the Panda-fitted figure alone would fail it
    assert it.audit(ir).max_rise <= it.audit_tolerance("proposed", rise_free)


def test_a_scene_that_never_touches_is_reported(bridge, tmp_path):
    """No set-point step (the frame never moves): the wall never acts, and the report says so
    instead of passing free rows as contact; the pulse is placed within the short run and acts."""
    import io

    import yaml

    from tankctl.tools.studies.interaction import main_interaction

    raw = load_spec("panda_paper").raw
    raw = {**raw, "scenario": {**raw["scenario"], "duration": 0.4, "steps": []}}
    path = tmp_path / "still.yaml"
    path.write_text(yaml.safe_dump(raw))
    out = io.StringIO()
    assert main_interaction(tmp_path / "out", str(path), stream=out) == 0
    text = out.getvalue()
    assert "tankctl: note: scene wall never touched the arm" in text
    assert "scene pulse never touched" not in text
    assert "Scene wall: the environment never acted" in (tmp_path / "out" / "interaction.md").read_text()


def test_pulses_are_placed_in_the_scenario_around_its_steps():
    """The paper's IV-B keeps its pulses at 1 s and 4 s; a 1.5 s scenario with its step at
    0.5 s gets them before and after that step, both ending within the run."""
    from tankctl.spec.load import parse_spec
    from tankctl.tools.sim.interaction import PULSE_S, pulse_times

    paper = load_spec("panda_paper")
    assert pulse_times(paper) == (1.0, 4.0)
    step = {**paper.raw["scenario"]["steps"][0], "t": 0.5}
    short = parse_spec({**paper.raw, "scenario": {"duration": 1.5, "steps": [step]}})
    t1, t2 = pulse_times(short)
    assert t1 + PULSE_S <= 0.5 < t2 and t2 + PULSE_S <= 1.5


def test_pulse_force_follows_the_arms_mass():
    """The paper's Panda takes the full 20 N; the SO-101's gripper (0.04 kg along z at q0)
    gets PULSE_MAX_ACCEL times its mass, not a 500 m/s^2 kick."""
    from tankctl.spec.load import parse_spec
    from tankctl.tools.sim.interaction import PULSE_MAX_ACCEL, PULSE_N, pulse_force

    assert pulse_force(load_spec("panda_paper"), "panda_hand_tcp") == PULSE_N
    so101 = parse_spec({
        "name": "so101_pulse", "robot": {"name": "so101", "lock": ["gripper"]}, "method": "proposed",
        "sample_time": 0.001, "q0": [0.0, -0.5, 0.5, 0.5, 0.0],
        "tank": {"E0": 1.5, "E_min": 1.0, "E_max": 10.0, "delta_alpha": 0.05},
        "tasks": [{"name": "p", "type": "position", "frame": "gripper_frame_link", "K": 100, "D": 5},
                  {"name": "wf", "type": "joint", "joint": "wrist_flex", "K": 2, "D": 0.1},
                  {"name": "wr", "type": "joint", "joint": "wrist_roll", "K": 2, "D": 0.1}],
        "scenario": {"duration": 1.5}})
    f = pulse_force(so101, "gripper_frame_link")
    assert 0.1 < f < 1.0 and f < PULSE_N
    pulse = it.scenes(so101)["pulse"]  # (the scenes run the scenario once to place the wall)
    assert pulse.elements[0].force[2] == -f and f"{f:.3g} N along -z" in pulse.title
    assert f / PULSE_MAX_ACCEL < 0.1  # the effective mass [kg] behind that force


def test_pulse_on_a_frame_that_cannot_move_along_z_keeps_its_force():
    """The base frame has no mobility along z: the pulse keeps its nominal force (it will not
    move the frame; the scene then reports that it never acted) instead of dividing by zero."""
    from tankctl.tools.sim.interaction import PULSE_N, pulse_force

    assert pulse_force(load_spec("panda_paper"), "panda_link0") == PULSE_N


def test_pulse_times_skip_what_does_not_fit():
    """A step at 0.3 s leaves no room for a pulse before it: only the one after; a run shorter
    than one pulse gets a single pulse at t = 0."""
    from tankctl.spec.load import parse_spec
    from tankctl.tools.sim.interaction import pulse_times

    paper = load_spec("panda_paper")
    early = parse_spec({**paper.raw, "scenario": {"duration": 2.0,
                                                  "steps": [{**paper.raw["scenario"]["steps"][0], "t": 0.3}]}})
    (t,) = pulse_times(early)
    assert t > 0.3
    assert pulse_times(parse_spec({**paper.raw, "scenario": {"duration": 0.2}})) == (0.0,)


def test_the_push_can_be_asked_for_from_the_command_line(bridge, tmp_path, capsys):
    """--push-force/--push-direction/--push-duration set the pulse scene's push (a harder one
    sideways here, on the xArm7); bad values and the flags without --interaction are one line,
    exit 2; a spec's own table is left out of --interaction with a note."""
    from tankctl.cli import main
    from tankctl.tools.sim.interaction import PushOptions
    from tankctl.tools.studies.interaction import scene_note

    spec = load_spec("tests/specs/xarm7_light_wrist.yaml")
    pulse = it.scenes(spec, push=PushOptions(40.0, (0.0, 2.0, 0.0), 0.1))["pulse"]
    assert np.array_equal(pulse.elements[0].force, [0.0, 40.0, 0.0]) and pulse.elements[0].duration == 0.1
    assert "40 N along +y for 0.1 s" in pulse.title
    for args, fragment in ((["--push-force", "0"], "--push-force 0.0 is not valid; expected a force > 0"),
                           (["--push-direction", "1,0"], "--push-direction (1.0, 0.0) is not valid; expected three"),
                           (["--push-direction", "a,b,c"], "--push-direction 'a,b,c' is not valid"),
                           (["--push-duration", "-1"], "--push-duration -1.0 is not valid")):
        assert main(["simulate", "--interaction", *args, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and fragment in err[0], err
    assert main(["simulate", "--push-force", "30", "--out", str(tmp_path / "o")]) == 2
    assert "--push-force applies only with --interaction" in capsys.readouterr().err
    assert "scenario.scene (table) is not part of these runs" in scene_note(load_spec("tools/examples/panda_press.yaml"))
    assert scene_note(spec) == ""


LIGHT_ARMS = {"so101": "tests/specs/so101_light.yaml", "ur10": "tests/specs/ur10_light_wrist.yaml"}


@pytest.mark.parametrize("arm,scene", [("so101", "wall"), ("so101", "spring"), ("ur10", "spring")])
def test_the_previous_law_in_sustained_contact_on_light_arms(arm, scene, bridge):
    """The previous law, not settled, against the wall and the spring on the light arms: the
    held damper force does work on x_hat at every sample of the contact (the mid-sample
    prediction misses tau_ext, d_i < 0), and the tank now pays that negative part
    (control-step.md, "Previous"). The margin rises by no more than the audit allows
    (PASSIVE_TOL_J + 3x the law's own free-space rise). Measured at 1 ms: SO-101 wall 2.94e-7 J,
    spring 7.23e-7 J (free 2.94e-7 J; allowed 1.18e-6 J), UR10 spring 2.76e-6 J (free
    2.76e-6 J; allowed 8.6e-6 J). Before, with d_i clipped at 0: 1.75e-5, 1.97e-4 and 8.83e-5 J.
    The tank stays at or above E_min."""
    from pathlib import Path

    from tankctl.spec.load import load_spec as load

    spec = with_method(load(str(Path(__file__).parents[1] / LIGHT_ARMS[arm])), "previous")
    sc = it.scenes(spec, free=True)
    free, contact = (it.audit(it.simulate(spec, sc[name])) for name in ("free", scene))
    allowed = it.audit_tolerance("previous", free.max_rise)
    assert contact.W_ext < -1e-4, contact  # the environment took energy: it was touched
    assert contact.max_rise <= allowed, (contact.max_rise, allowed)
    assert contact.min_tank >= -1e-12, contact
