"""Closed loop on a plant that is not the model (tankctl.tools.sim.plant): each feature does
what it says, the energy accounting closes, the exact model is unchanged.

Runs are short (0.3-2.3 s of the Panda (IV-B) or the double pendulum (IV-A), generated
controller, ~2000 steps/s on a loaded 2-core machine), so the whole module takes ~1 min.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tankctl.cli import main
from tankctl.errors import SpecError, TankctlError
from tankctl.spec.load import load_spec, parse_spec, robot_for
from tankctl.tools.sim.controller import make_controller
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.metrics import max_rise
from tankctl.tools.sim.mjmodel import mjcf_from_model
from tankctl.tools.sim.plant import accounting as ac
from tankctl.spec.plant import plant_of
from tankctl.tools.sim.plant.loop import run_on_plant
from tankctl.tools.sim.plant.perturb import perturbed_model

# The plant's own energy balance closes up to the RK4 error, relative to the energy that
# flowed (sum over steps of |work| of every force). Measured over 2.3 s of the Panda:
# exact model 9e-13, armature 2e-13, Coulomb friction 8e-11, clipped torques (the arm
# sags, 142 J flow) 4e-9, joint limits (a stiff soft constraint) 6e-8. Bounds ~16-25x
# the largest measured value of each kind.
BALANCE_REL = 1e-7
BALANCE_LIMIT_REL = 1e-6


def _balance(r) -> float:
    """max |plant energy balance residual| / energy that flowed."""
    flowed = sum(np.abs(w).sum() for w in r.plant.work.values())
    return float(np.abs(ac.balance_residual(r)).max() / flowed)


@pytest.fixture(scope="module")
def panda():
    return load_spec("panda_paper")


@pytest.fixture(scope="module")
def pendulum():
    return load_spec("double_pendulum_paper")


@pytest.fixture(scope="module")
def ctrl(panda):
    return make_controller(panda, "generated")


def _run(spec, ctrl=None, duration=2.3, **plant):
    return run(spec, "generated", duration=duration, progress=False, controller=ctrl, plant=plant_of(spec, plant))


def test_exact_plant_is_the_model_bit_for_bit(panda, ctrl):
    """The plant loop's own RK4 on an exact plant equals simulate's mj_step, bit for bit."""
    exact = plant_of(panda)
    assert exact.exact
    ref = run(panda, "generated", duration=2.3, progress=False, controller=ctrl)
    on_plant = run_on_plant(panda, exact, "generated", 2.3, progress=False, controller=ctrl)
    assert np.array_equal(ref.q, on_plant.q) and np.array_equal(ref.tau, on_plant.tau)
    assert np.array_equal(ref.diag, on_plant.diag)
    assert _balance(on_plant) < BALANCE_REL
    assert run(panda, "generated", duration=0.1, progress=False, controller=ctrl, plant=exact).plant is None


def test_torque_limit_clips_and_books_the_difference(panda, ctrl):
    r = _run(panda, ctrl, torque_limit=20.0)  # joint 2 holds ~29 Nm of gravity at q0
    log = r.plant
    assert np.abs(log.tau_applied).max() <= 20.0
    expect = np.any(np.abs(log.tau_cmd) > 20.0, axis=1)
    assert log.torque_clipped.sum() == expect.sum() > 1000
    assert np.array_equal(log.tau_applied, np.clip(log.tau_cmd, -20.0, 20.0))
    dq = np.diff(np.vstack([log.q_plant, log.q_plant[-1:]]), axis=0)
    clip_work = np.sum((log.tau_applied - log.tau_cmd) * dq, axis=1)
    assert np.allclose(log.work_clip[:-1], clip_work[:-1], rtol=0, atol=1e-15)
    assert _balance(r) < BALANCE_REL
    # With the clipping booked, the passive law's S net of flows does not rise (measured
    # 8e-10 J; the proposed law's discretisation on the exact model is 7e-14 J) although
    # the clipped torques moved the arm by 142 J of flow.
    assert ac.net_max_rise(r) < 1e-6


def test_torque_rate_limit(panda, ctrl):
    rate = 1000.0  # Nm/s, libfranka's: the set-point step at t = 2 s jumps tau by ~10 Nm
    r = _run(panda, ctrl, torque_rate_limit=rate)
    step = np.abs(np.diff(r.plant.tau_applied, axis=0)).max()
    assert step <= rate * panda.sample_time_s * (1 + 1e-12)
    assert np.abs(np.diff(r.plant.tau_cmd, axis=0)).max() > 5 * rate * panda.sample_time_s
    assert r.plant.rate_clipped.sum() >= 5  # measured 10-24 samples after the step
    assert not r.plant.torque_clipped.any()
    assert _balance(r) < BALANCE_REL


@pytest.mark.parametrize("delay", [1, 3])
def test_delay_shifts_the_measurement_by_whole_samples(pendulum, delay):
    r = _run(pendulum, duration=0.3, delay=delay)
    assert np.array_equal(r.q[delay:], r.plant.q_plant[:-delay])
    assert np.array_equal(r.q[:delay], np.repeat(r.plant.q_plant[:1], delay, axis=0))
    undelayed = _run(pendulum, duration=0.3)
    assert np.abs(r.plant.q_plant - undelayed.q).max() > 1e-3  # the response changes


def test_friction_dissipates_exactly_the_logged_energy(panda, ctrl):
    c, b = 0.5, 0.1  # Nm, Nms/rad on every joint
    r = _run(panda, ctrl, friction={"coulomb": c, "viscous": b})
    log, w = r.plant, ac.totals(r)
    assert w["coulomb"] < -0.1 and w["damping"] < -0.01
    # Viscous work from the samples (trapezoid of -b |dq|^2) agrees to the quadrature error.
    power = -b * np.sum(log.dq_plant ** 2, axis=1)
    trap = 0.5 * (power[1:] + power[:-1]).sum() * panda.sample_time_s
    assert abs(log.work["damping"][:-1].sum() - trap) < 1e-3 * abs(trap)
    # Coulomb: |tau_f| <= c, so its power is bounded by c |dq|_1.
    assert abs(w["coulomb"]) <= c * np.abs(log.dq_plant).sum() * panda.sample_time_s * 1.01
    # Everything the plant lost is in the log.
    assert _balance(r) < BALANCE_REL
    # The passive law's S net of the flows does not rise (exact model + friction).
    assert ac.net_max_rise(r) < 1e-5


def test_joint_limits_act_and_are_booked(panda, ctrl):
    q0 = panda.q0
    lower, upper = q0 - 2.0, q0 + 2.0
    upper[3] = q0[3] + 0.002  # the step at t = 2 s moves joint 4 up by 3 mrad
    r = _run(panda, ctrl, joint_limits={"lower": lower.tolist(), "upper": upper.tolist()})
    log = r.plant
    assert log.limit_active.sum() > 10
    assert log.q_plant[:, 3].max() < upper[3] + 2e-3  # soft constraint: small penetration
    assert ac.totals(r)["limit"] != 0.0
    assert _balance(r) < BALANCE_LIMIT_REL
    assert ac.net_max_rise(r) < 1e-6  # the limit's work booked (measured 0)


def test_noise_is_seeded_and_quantisation_rounds(pendulum):
    sigma, step = 1e-3, 1e-4
    a = _run(pendulum, duration=0.3, noise={"q": sigma}, seed=4)
    b = _run(pendulum, duration=0.3, noise={"q": sigma}, seed=4)
    c = _run(pendulum, duration=0.3, noise={"q": sigma}, seed=5)
    assert np.array_equal(a.q, b.q) and not np.array_equal(a.q, c.q)
    err = (a.q - a.plant.q_plant).ravel()
    assert abs(err.std() / sigma - 1) < 0.1  # 600 samples: std within ~6 % (3 sigma)
    qz = _run(pendulum, duration=0.3, quantisation={"q": step, "dq": step})
    assert np.allclose(qz.q / step, np.round(qz.q / step), rtol=0, atol=1e-6)
    assert np.abs(qz.q - qz.plant.q_plant).max() <= step / 2 * (1 + 1e-9)


def test_perturbation_is_consistent_and_seeded(panda):
    model = robot_for(panda.robot).model
    p = 10.0
    a, b, c = (perturbed_model(model, p, s) for s in (1, 1, 2))
    assert all(np.array_equal(a.inertias[j].matrix(), b.inertias[j].matrix()) for j in range(1, model.njoints))
    assert any(not np.array_equal(a.inertias[j].matrix(), c.inertias[j].matrix()) for j in range(1, model.njoints))
    for j in range(1, model.njoints):
        m0, m1 = model.inertias[j].mass, a.inertias[j].mass
        assert abs(m1 / m0 - 1) <= p / 100 + 1e-12
        k = np.linalg.eigvalsh(np.asarray(a.inertias[j].inertia))
        assert k.min() > 0 and k[0] + k[1] >= k[2] * (1 - 1e-12)  # triangle inequality
        ratio = np.asarray(a.inertias[j].lever) / np.where(model.inertias[j].lever == 0, 1, model.inertias[j].lever)
        assert np.all(np.abs(ratio[np.asarray(model.inertias[j].lever) != 0] - 1) <= p / 100 + 1e-12)
    same = perturbed_model(model, 0.0, 3)
    assert all(np.allclose(same.inertias[j].matrix(), model.inertias[j].matrix(), rtol=1e-14, atol=1e-15)
               for j in range(1, model.njoints))


def test_external_mjcf_of_the_same_robot(panda, ctrl, tmp_path):
    """A second MJCF (written with perturbed inertias) as the plant equals the perturbed plant."""
    plant = plant_of(panda, {"perturbation": 10.0, "seed": 7})
    xml = mjcf_from_model(perturbed_model(robot_for(panda.robot).model, 10.0, plant.seeds[0]))
    path = tmp_path / "panda_perturbed.xml"
    path.write_text(xml)
    ext = run(panda, "generated", duration=2.3, progress=False, controller=ctrl, plant=plant_of(panda, {"mjcf": str(path)}))
    ref = run(panda, "generated", duration=2.3, progress=False, controller=ctrl, plant=plant)
    assert ext.plant.source.startswith(f"{path} (the model's robot: joint positions within ")  # the identity check
    assert _run(panda, ctrl, duration=0.01, delay=2, armature=0.1).plant.source == "model + armature, delay 2 samples"
    assert np.array_equal(ext.q, ref.q)
    assert np.abs(ext.q - run(panda, "generated", duration=2.3, progress=False, controller=ctrl).q).max() > 1e-4
    # Joints matched by name, not by order: a file with the joints renamed fails clearly.
    bad = tmp_path / "renamed.xml"
    bad.write_text(xml.replace('"panda_joint3"', '"joint3"'))
    with pytest.raises(TankctlError, match=r"no joint named 'panda_joint3'.*'joint3'"):
        run(panda, "generated", duration=0.01, progress=False, controller=ctrl, plant=plant_of(panda, {"mjcf": str(bad)}))


def test_external_mjcf_actuators_are_disabled(panda, ctrl, tmp_path):
    """Motors in the file (here a stiff position servo) must not act on the plant."""
    xml = mjcf_from_model(robot_for(panda.robot).model)
    servo = "".join(f'<position joint="panda_joint{j}" kp="5000"/>' for j in range(1, 8))
    path = tmp_path / "servo.xml"
    path.write_text(xml.replace("</mujoco>", f"<actuator>{servo}</actuator>\n</mujoco>"))
    ext = run(panda, "generated", duration=2.3, progress=False, controller=ctrl, plant=plant_of(panda, {"mjcf": str(path)}))
    ref = run(panda, "generated", duration=2.3, progress=False, controller=ctrl)
    assert np.array_equal(ext.q, ref.q)


def test_external_mjcf_keeps_its_own_joint_properties(panda, ctrl, tmp_path):
    """The file's damping and frictionloss are the plant's, and their work is booked."""
    xml = mjcf_from_model(robot_for(panda.robot).model).replace(
        '<joint damping="0" armature="0" frictionloss="0"', '<joint damping="0.5" armature="0.1" frictionloss="0.3"')
    path = tmp_path / "menagerie_like.xml"
    path.write_text(xml)
    r = run(panda, "generated", duration=2.3, progress=False, controller=ctrl, plant=plant_of(panda, {"mjcf": str(path)}))
    w = ac.totals(r)
    assert w["damping"] < -1e-3 and w["coulomb"] < -1e-3
    assert _balance(r) < BALANCE_REL
    # The plant section replaces the file's values for the joints it sets.
    r0 = run(panda, "generated", duration=2.3, progress=False, controller=ctrl,
             plant=plant_of(panda, {"mjcf": str(path), "damping": 0.0, "friction": {"coulomb": 0.0}}))
    assert ac.totals(r0)["damping"] == 0.0 and ac.totals(r0)["coulomb"] == 0.0


def test_external_mjcf_with_extra_joints_is_an_error(panda, tmp_path):
    xml = mjcf_from_model(robot_for(panda.robot).model)
    extra = '<body name="box" pos="1 0 0"><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/><joint name="slider" type="slide"/></body>'
    path = tmp_path / "extra.xml"
    path.write_text(xml.replace("  </worldbody>", f"    {extra}\n  </worldbody>"))
    with pytest.raises(TankctlError, match=r"joints 'slider' are not in the controller's model"):
        run(panda, "generated", duration=0.01, progress=False, plant=plant_of(panda, {"mjcf": str(path)}))


@pytest.mark.parametrize("plant, field", [
    ({"delay": -1}, "plant.delay"),
    ({"torque_limit": [87, 87]}, "plant.torque_limit"),
    ({"friction": {"coulomb": -0.1}}, "plant.friction.coulomb"),
    ({"joint_limits": {"lower": [0] * 7, "upper": [1] * 7}}, "plant.joint_limits"),  # q0 outside
    ({"mjcf": "no/such/file.xml"}, "plant.mjcf"),
    ({"perturbation": 100}, "plant.perturbation"),
    ({"friction": {"stiction": 1}}, "plant.friction.stiction"),
])
def test_bad_plant_sections_name_the_field(panda, plant, field):
    with pytest.raises(SpecError) as exc:
        plant_of(parse_spec({**panda.raw, "plant": plant}, source="bad plant"))
    assert exc.value.field == field


def test_cli_plant_errors_exit_2(capsys):
    assert main(["simulate", "panda_paper", "--plant-mjcf", "no/such.xml", "--duration", "0.01"]) == 2
    assert "plant.mjcf" in capsys.readouterr().err
    assert main(["simulate", "panda_paper", "--torque-limit", "lots", "--duration", "0.01"]) == 2
    assert main(["simulate", "--interaction", "--delay", "2"]) == 2
    assert "--interaction" in capsys.readouterr().err


def test_armature_changes_the_plant_not_the_controller(panda, ctrl):
    r = _run(panda, ctrl, armature=0.2)
    ref = run(panda, "generated", duration=2.3, progress=False, controller=ctrl)
    assert np.array_equal(r.q[:1], ref.q[:1]) and np.abs(r.q - ref.q).max() > 1e-4
    # With the model's M lacking the armature, S net of the flows is not the plant's energy:
    # the balance still closes on the plant's side.
    assert _balance(r) < BALANCE_REL


def test_external_torque_is_booked(panda, ctrl):
    """An environment's joint torque (a 3 Nm push on joint 1 for 0.5 s) is booked as
    external work, exactly tau_ext . dq over each step; the passive law stays passive net of it."""
    def push(t, q, dq):
        tau = np.zeros(7)
        tau[0] = 3.0 if 0.5 <= t < 1.0 else 0.0
        return tau

    r = run_on_plant(panda, plant_of(panda), "generated", 1.5, progress=False, controller=ctrl, external=push)
    log = r.plant
    dq = np.diff(np.vstack([log.q_plant, log.q_plant[-1:]]), axis=0)
    expect = np.where((r.t >= 0.5) & (r.t < 1.0), 3.0 * dq[:, 0], 0.0)
    assert np.allclose(log.work["external"][:-1], expect[:-1], rtol=1e-9, atol=1e-15)
    assert ac.totals(r)["external"] > 1e-3
    assert _balance(r) < BALANCE_REL
    assert ac.net_max_rise(r) < 1e-6
    assert max_rise(r) > 1e-3  # S itself rises: the push put energy in


def test_simulate_cli_on_a_plant_writes_the_accounting(bridge, tmp_path):
    """`tankctl simulate` with plant flags: the run goes through the plant loop and
    results.md carries the energy accounting; the plant figures are written."""
    from tankctl.cli import main

    out = tmp_path / "sim"
    assert main(["simulate", "double_pendulum_paper", "--method", "proposed", "--duration", "0.5",
                 "--coulomb", "0.2", "--torque-limit", "50", "--out", str(out)]) == 0
    text = (out / "results.md").read_text()
    assert "Energy accounting on the plant" in text and "Coulomb friction" in text
    assert (out / "plant_tank.png").is_file()


def test_plant_mjcf_of_another_robot_is_refused_unless_meant(tmp_path, bridge, capsys):
    """A UR5 file (the same joint names) as the plant of a UR10 spec: refused in one line
    naming the largest difference (the joint positions, 381 mm); with --allow-plant-mismatch it
    runs and the plant's description carries the measured mismatch. The same robot written
    independently (Menagerie's FR3 for fr3_paper) and perturbed inertias (test above) pass."""
    from tankctl.tools.franka.plant import write_franky_plant
    from tankctl.tools.sim.plant.external import load_plant_mjcf
    from tankctl.tools.sim.plant.identity import compare

    ur10 = str(Path(__file__).parent / "specs" / "ur10_light_wrist.yaml")
    raw = load_spec(ur10).raw
    ur5 = parse_spec({**raw, "robot": {**raw["robot"], "name": "ur5"}})
    path = tmp_path / "ur5.xml"
    path.write_text(mjcf_from_model(robot_for(ur5.robot).model))
    args = ["simulate", ur10, "--method", "proposed", "--duration", "0.6", "--out", str(tmp_path / "o"),
            "--plant-mjcf", str(path)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not the spec's robot (ur10): joint wrist_3_joint is 38" in err[0]
    assert "--allow-plant-mismatch" in err[0]
    assert main(args + ["--allow-plant-mismatch"]) == 0
    assert "another robot (allow_mismatch): joint positions within 38" in (tmp_path / "o" / "results.md").read_text()
    fr3 = load_spec("fr3_paper")
    menagerie = tmp_path / "fr3.xml"
    write_franky_plant(menagerie)
    same = compare(fr3, load_plant_mjcf(fr3, menagerie))
    assert same.same_robot and same.kinematics_m < 1e-6 and same.mass_rel < 0.3


def test_identity_counts_the_armature_once(tmp_path):
    """fr3_paper has armature (0.195 / 0.074 kg m^2): its own MJCF (armature written in) is
    the same robot to rounding. CRBA already holds the armature; adding it again made the
    file look 19 % off."""
    from tankctl.tools.sim.plant.external import load_plant_mjcf
    from tankctl.tools.sim.plant.identity import compare

    fr3 = load_spec("fr3_paper")
    assert robot_for(fr3.robot).model.armature.max() > 0.1
    own = tmp_path / "own.xml"
    own.write_text(mjcf_from_model(robot_for(fr3.robot).model))
    same = compare(fr3, load_plant_mjcf(fr3, own))
    assert same.mass_rel < 1e-9 and same.gravity_rel < 1e-9 and same.kinematics_m < 1e-9
