"""The sampled loop: the stability check, the sampled-damping limit, armature, divergence.

Light-wrist specs (tests/specs/*_light_wrist.yaml): gains stable in continuous time whose
1 kHz loop diverges without the sampled-damping limit (dt |X D| of the orientation task
7-10, where a sampled damper needs < 2).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tankctl.cli import main
from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, parse_spec, with_method
from tankctl.tools.check.stability import RADIUS_TOL, check, radius, without_damping_limit
from tankctl.tools.reference import NumericController
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.record import SimulationDiverged

SPECS = Path(__file__).parent / "specs"
UR10 = str(SPECS / "ur10_light_wrist.yaml")
XARM7 = str(SPECS / "xarm7_light_wrist.yaml")


def _scale_cols(r, spec):
    return np.column_stack([r.col(f"damping_scale_{t.name}") for t in spec.tasks])


# ------------------------------------------------------------------ the remedy


@pytest.mark.parametrize("path", [UR10, XARM7])
def test_light_wrist_diverges_without_the_limit_and_settles_with_it(path, bridge):
    spec = load_spec(path)
    with pytest.raises(SimulationDiverged) as exc:
        run(without_damping_limit(spec), "generated", progress=False)
    assert exc.value.run.t[-1] < 0.1  # diverges within the first 100 samples, before the step
    long = parse_spec({**spec.raw, "scenario": {**spec.raw["scenario"], "duration": 3.0}})
    r = run(long, "generated", progress=False)
    scales = _scale_cols(r, long)
    assert scales.min() < 0.5  # the limit acts (orientation D scaled to ~0.2-0.25)
    assert scales.max() == 1.0  # and leaves the well-damped tasks alone
    # Settling after the 0.5 s step: the peak joint speed decays window by window.
    peaks = [np.abs(r.dq[k:k + 500]).max() for k in range(1000, 3000, 500)]
    assert all(b < 0.8 * a for a, b in zip(peaks, peaks[1:])), peaks
    assert r.task_error(0)[-1] < 1e-3  # position task within 1 mm after 2.5 s


@pytest.mark.parametrize("name", ["panda_paper", "double_pendulum_paper"])
def test_limit_leaves_the_paper_studies_unchanged(name, bridge):
    """The limit never acts on the paper's runs: every damping scale is exactly 1, so the
    torques equal those of the same law without the limit, bit for bit."""
    spec = load_spec(name)
    r = run(spec, "generated", progress=False)
    assert np.all(_scale_cols(r, spec) == 1.0)
    r_off = run(without_damping_limit(spec), "generated", progress=False)
    assert np.array_equal(r.tau, r_off.tau)


def test_generated_equals_numeric_with_the_limit_acting(bridge):
    """Random states on the xArm7 spec, where the limit acts at every sample; tolerance as
    in test_equivalence (1e-9 relative, measured ~1e-13)."""
    spec = load_spec(XARM7)
    rng = np.random.default_rng(7)
    for method in ("classical", "previous", "proposed"):
        s = with_method(spec, method)
        gen, num = compiled_controller(s), NumericController(s)
        acted = 0
        for _ in range(60):
            q = s.q0 + rng.uniform(-0.5, 0.5, s.n)
            dq = rng.normal(0.0, 1.0, s.n)
            xd = num.desired_at_q(s.q0 + rng.uniform(-0.3, 0.3, s.n))
            dt = float(rng.choice([1e-3, 2e-3, 5e-4]))
            state = gen.init(s.q0 + rng.uniform(-0.2, 0.2, s.n))
            out_g, out_n = gen.step(q, dq, xd, dt, state), num.step(q, dq, xd, dt, state)
            for a, b in zip(out_g, out_n):
                assert np.abs(a - b).max() <= 1e-9 * max(np.abs(b).max(), 1e-12)
            k = [sl.offset for sl in num.diag_slots if sl.name == "damping_scale_rot"][0]
            acted += out_n[2][k] < 1.0
        assert acted == 60


def test_damping_only_decreases_and_the_limit_is_met(bridge):
    """The scale is in (0, 1] and dt |X D_used|_F equals the limit wherever it acts."""
    from tankctl.tools.reference.damping import damper_ratio

    spec = load_spec(UR10)
    num = NumericController(spec)
    rng = np.random.default_rng(3)
    for _ in range(30):
        q = spec.q0 + rng.uniform(-0.5, 0.5, spec.n)
        dt = float(rng.uniform(2e-4, 3e-3))
        d = num.details(q, np.zeros(spec.n), num.desired_at_q(q), dt, num.init(q))
        for t, t_used, J in zip(spec.tasks, d.sample.tasks, d.snap.J):
            f = t_used.D[0, 0] / t.D[0, 0]
            assert 0.0 < f <= 1.0
            r_used = damper_ratio(J, d.snap.M, t_used.D, dt)
            assert r_used <= spec.damping_limit * (1 + 1e-12)
            if f < 1.0:
                assert r_used == pytest.approx(spec.damping_limit, rel=1e-12)


# ------------------------------------------------------------------ tankctl check


@pytest.mark.parametrize("name", ["panda_paper", "double_pendulum_paper"])
def test_check_passes_on_the_paper_specs(name, bridge, tmp_path, capsys):
    out = tmp_path / "check.json"
    assert main(["check", name, "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    for key in ("spectral_radius", "stable", "max_stable_sample_time_s", "dominant_joints", "tasks"):
        assert key in rep
    assert rep["stable"] and rep["spectral_radius"] <= 1 + RADIUS_TOL
    assert rep["max_stable_sample_time_s"] > 1e-3
    spec = load_spec(name)
    assert set(rep["tasks"]) == {t.name for t in spec.tasks}
    for t in rep["tasks"].values():
        assert t["max_stable_D_scale"] >= 1.0 and t["max_stable_K_scale"] >= 1.0


def test_panda_paper_is_stable_at_1ms_and_not_at_2ms(bridge):
    """The paper's Panda: its orientation damper has dt |X D| = 1.5 at 1 ms (stable) and
    3.0 at 2 ms, where a sampled damper is not (the limit off, as the paper's law)."""
    spec = without_damping_limit(load_spec("panda_paper"))
    rep = check(spec, along_scenario=False, progress=False)
    assert rep.stable
    assert 1e-3 < rep.max_stable_sample_time_s < 2e-3
    rep2 = check(parse_spec({**spec.raw, "sample_time": 2e-3}), along_scenario=False, progress=False)
    assert not rep2.stable and rep2.dominant.dominant_task == "x3"
    assert rep2.dominant.eigenvalue.real < -1.0  # period-2 chatter


def test_check_names_the_cause_of_an_unstable_loop(bridge, tmp_path, capsys):
    spec_file = tmp_path / "ur10_off.yaml"
    import yaml

    raw = yaml.safe_load(Path(UR10).read_text())
    raw["damping_limit"] = None
    spec_file.write_text(yaml.safe_dump(raw))
    out = tmp_path / "check.json"
    assert main(["check", str(spec_file), "--json", str(out), "--q0-only"]) == 3
    rep = json.loads(out.read_text())
    assert not rep["stable"] and rep["spectral_radius"] > 2
    assert rep["dominant_task"] == "rot" and rep["dominant_joints"][0] == "wrist_3_joint"
    assert rep["dominant_eigenvalue"][0] < -1  # real, negative: period-2 chatter
    assert rep["max_stable_sample_time_s"] < 1e-3
    s_D = rep["tasks"]["rot"]["max_stable_D_scale"]
    assert 0 < s_D < 1
    # The reported scales bracket the boundary: 10 % below is stable, 10 % above is not.
    spec = load_spec(str(spec_file))
    for factor, stable in ((0.9, True), (1.1, False)):
        from tankctl.tools.check.stability import _scaled

        s = _scaled(spec, 1, "D", s_D * factor)
        r = max(radius(s, NumericController(s), spec.q0, E) for E in (s.tank.E0, s.tank.E_min))
        assert (r <= 1 + RADIUS_TOL) == stable, (factor, r)
    # The same spec with sample time below the reported bound is stable.
    s = parse_spec({**raw, "sample_time": 0.9 * rep["max_stable_sample_time_s"]})
    assert check(s, backend="numeric", along_scenario=False, progress=False).stable


def test_generate_and_simulate_warn_about_an_unstable_loop(bridge, tmp_path, capsys):
    import yaml

    raw = yaml.safe_load(Path(UR10).read_text())
    raw["damping_limit"] = None
    raw["scenario"]["duration"] = 0.6  # the loop diverges within 0.1 s
    spec_file = tmp_path / "ur10_off.yaml"
    spec_file.write_text(yaml.safe_dump(raw))
    assert main(["generate", str(spec_file), "-o", str(tmp_path / "gen")]) == 0
    err = capsys.readouterr().err
    warning = [ln for ln in err.splitlines() if "unstable" in ln]
    assert len(warning) == 1 and "'rot'" in warning[0] and "wrist_3_joint" in warning[0]
    assert "damping_limit" in warning[0]
    # simulate: one warning and one divergence line per method; every method is run and
    # its log up to the divergence written; the exit status says a run failed.
    code = main(["simulate", str(spec_file), "--out", str(tmp_path / "sim")])
    err = capsys.readouterr().err
    assert code == 3  # the controller failed a check (tankctl's exit codes)
    for m in ("classical", "previous", "proposed"):
        lines = [ln for ln in err.splitlines() if f"{m} (generated) diverged" in ln]
        assert len(lines) == 1, err
        assert "joint " in lines[0] and "rad/s" in lines[0] and "tankctl check" in lines[0]
        log = tmp_path / "sim" / f"ur10_light_wrist_{m}_generated.csv"
        assert log.is_file() and len(log.read_text().splitlines()) > 10


# ------------------------------------------------------------------ armature


def test_armature_enters_M_everywhere(bridge):
    """robot.armature adds to M's diagonal in the reference (Pinocchio's CRBA), in the
    generated controller (through the bridge) and in the MuJoCo plant."""
    import mujoco

    from tankctl.spec.load import robot_for
    from tankctl.tools.sim.mjmodel import mujoco_model

    base = load_spec("panda_paper")
    arm = [0.3, 0.3, 0.3, 0.3, 0.11, 0.11, 0.11]
    spec = parse_spec({**base.raw, "robot": {**base.raw["robot"], "armature": arm}})
    q = base.q0 + 0.1
    M0 = NumericController(base).kin.evaluate(q, np.zeros(7)).M
    M1 = NumericController(spec).kin.evaluate(q, np.zeros(7)).M
    np.testing.assert_allclose(M1 - M0, np.diag(arm), atol=1e-12)
    m = mujoco_model(robot_for(spec.robot).model)
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    M_mj = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, M_mj)
    np.testing.assert_allclose(M_mj, M1, atol=1e-10)
    # the generated step sees it too: equal to the numeric one with armature
    gen, num = compiled_controller(spec), NumericController(spec)
    dq = np.linspace(-1, 1, 7)
    xd = num.desired_at_q(base.q0)
    for a, b in zip(gen.step(q, dq, xd, 1e-3, gen.init(base.q0)), num.step(q, dq, xd, 1e-3, num.init(base.q0))):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * max(np.abs(b).max(), 1))


def test_armature_makes_a_light_wrist_stable_without_the_limit(bridge):
    """The UR10's wrist is light in the URDF; with a realistic reflected motor inertia
    (0.05 kg m^2 per joint, a tenth of Menagerie's Franka values) in the model the
    orientation damper's ratio falls below 2 and the loop holds without the limit."""
    base = without_damping_limit(load_spec(UR10))
    raw = {**base.raw, "robot": {**base.raw["robot"], "armature": 0.05}}
    spec = parse_spec(raw)
    rep = check(spec, backend="numeric", along_scenario=False, progress=False)
    assert rep.stable, rep.summary()
    assert rep.tasks["rot"]["damper_ratio"] < 2.0


def test_armature_from_an_mjcf_file_and_bad_values(tmp_path):
    from tankctl.errors import SpecError
    from tankctl.robots import load_robot

    xml = tmp_path / "arm.xml"
    xml.write_text(
        '<mujoco><worldbody><body name="b1"><joint name="j1" type="hinge" axis="0 0 1" armature="0.3"/>'
        '<inertial pos="0.1 0 0" mass="1" diaginertia="0.01 0.01 0.01"/><body name="b2" pos="0.2 0 0">'
        '<joint name="j2" type="hinge" axis="0 1 0"/><inertial pos="0.1 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>'
        "</body></body></worldbody></mujoco>")
    assert list(load_robot(str(xml)).model.armature) == [0.3, 0.0]
    assert list(load_robot(str(xml), armature={"j2": 0.5}).model.armature) == [0.3, 0.5]
    assert list(load_robot(str(xml), armature=0.2).model.armature) == [0.2, 0.2]
    with pytest.raises(SpecError, match=r"robot.armature: \[1.0, 2.0, 3.0\] .* 2 values, one per joint"):
        load_robot(str(xml), armature=[1.0, 2.0, 3.0])
    with pytest.raises(SpecError, match="armature >= 0"):
        load_robot(str(xml), armature=-1.0)
    with pytest.raises(Exception, match="unknown joint 'j3'"):
        load_robot(str(xml), armature={"j3": 0.1})


def test_the_damping_limit_is_reported_where_it_acts(bridge, tmp_path, capsys):
    """UR10's light wrist: the limit cuts D of `rot` to ~0.19 (dt |X D| = 9.5 against 1.8);
    check, generate and simulate each say so, per task, at q0 and at least along the run.
    On the paper's Panda it does not act and nothing is said."""
    from tankctl.tools.sim.metrics import results_markdown, summarize

    spec = load_spec(UR10)
    rep = check(spec, progress=False)
    assert 0.15 < rep.damping_scale_q0["rot"] < 0.25 and rep.damping_scale_q0["pos"] == 1.0
    assert rep.damping_scale_min["rot"] <= rep.damping_scale_q0["rot"] + 1e-12
    assert any("damping limit: the step scales task rot's D by 0.1" in line for line in rep.summary().splitlines())
    # a heavy cut names the sample time at which the full D passes the limit: dt |X D| <= 1.8 there
    (line,) = [ln for ln in rep.damping_lines() if "task rot's" in ln]
    dt_full_s = float(line.split("the full D needs dt <= ")[1].split(" ms")[0]) * 1e-3
    ratio_there = rep.tasks["rot"]["damper_ratio"] * dt_full_s / spec.sample_time_s
    assert 0.95 * spec.damping_limit < ratio_there <= 1.01 * spec.damping_limit
    assert rep.to_json()["damping_scale_q0"]["rot"] == rep.damping_scale_q0["rot"]
    assert main(["generate", UR10, "-o", str(tmp_path / "g")]) == 0
    assert "the sampled-damping limit (damping_limit = 1.8) scales D at q0: rot x 0.1" in capsys.readouterr().err
    text = results_markdown(spec, [summarize(run(_short(spec), "generated", progress=False))])
    assert "- rot (proposed, generated): D scaled by 0.1" in text
    paper = load_spec("panda_paper")
    assert check(paper, along_scenario=False, progress=False).damping_lines() == []
    assert "sampled-damping limit" not in results_markdown(paper, [summarize(run(_short(paper), "generated",
                                                                                  progress=False))])


def _short(spec):
    return parse_spec({**spec.raw, "scenario": {**spec.raw["scenario"], "duration": 0.3, "steps": []}})


def test_advice_matches_the_cause_and_divergence_names_one_joint(bridge):
    """The paper's Panda gains at 0.1 s: unstable because of the sample time, and the
    advice says so (stable below ~15 ms), not "lower its gains". A divergence line names
    MuJoCo's DOF by its joint, the same joint the line names as the fastest."""
    slow = parse_spec({**load_spec("panda_paper").raw, "sample_time": 0.1, "name": "panda_slow"})
    line = check(slow, along_scenario=False, progress=False).warning()
    assert "sample faster than" in line and "lower its gains" not in line, line
    with pytest.raises(SimulationDiverged) as exc:
        run(without_damping_limit(load_spec(UR10)), "generated", progress=False)
    text = str(exc.value)
    assert "joint wrist_3_joint at" in text and "DOF 5 (joint wrist_3_joint)" in text, text


# ------------------------------------------------------------------ a torque bound below gravity


def _weak(tmp_path, path, bounds):
    import yaml

    raw = yaml.safe_load(Path(path).read_text())
    raw["limits"] = {"torque": bounds}
    out = tmp_path / f"{raw['name']}_weak.yaml"
    out.write_text(yaml.safe_dump(raw))
    return out


def test_a_torque_bound_below_gravity_is_named_and_the_run_fails(bridge, tmp_path, capsys):
    """A new user's UR5 with a 30 Nm shoulder bound against 30.85 Nm of gravity at q0: check,
    generate and simulate name the joint and both torques instead of blaming a task's gains;
    the collapse the bound causes is not passive and simulate exits 3 saying why."""
    spec_file = _weak(tmp_path, SPECS / "ur5_mixed.yaml", {"shoulder_lift_joint": 30})
    out = tmp_path / "check.json"
    assert main(["check", str(spec_file), "--q0-only", "--json", str(out)]) == 3
    text = capsys.readouterr().out
    assert "GRAVITY: joint shoulder_lift_joint's torque bound 30 Nm is below its gravity torque 30.85 Nm at q0" in text
    rep = json.loads(out.read_text())
    assert [g["joint"] for g in rep["gravity_above_torque_bound"]] == ["shoulder_lift_joint"]
    assert abs(rep["gravity_above_torque_bound"][0]["gravity_Nm"] - 30.85) < 0.01
    code = main(["simulate", str(spec_file), "--method", "proposed", "--duration", "1.2", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert "joint shoulder_lift_joint's torque bound 30 Nm is below its gravity torque" in err
    assert "lower its gains" not in err
    assert code == 3 and "proposed (generated) is not passive" in err
    results = (tmp_path / "s" / "results.md").read_text()
    assert "is not passive" in results and "| saturated samples |" in results


def test_a_bound_below_gravity_on_another_arm_along_the_scenario(bridge):
    """xArm7: joint4 holds 12.5 Nm of gravity at q0; a 10 Nm bound is named at q0 and at the
    scenario's segment ends (checked where the run on the exact model went)."""
    import yaml

    raw = yaml.safe_load(Path(XARM7).read_text())
    spec = parse_spec({**raw, "limits": {"torque": {"joint4": 10.0}}})
    rep = check(spec, backend="numeric", progress=False)
    assert not rep.passed and rep.gravity[0].joint == "joint4" and rep.gravity[0].where == "q0"
    assert abs(rep.gravity[0].gravity_Nm - 12.54) < 0.01 and rep.gravity[0].bound_Nm == 10.0
    assert "joint joint4's torque bound 10 Nm is below its gravity torque" in rep.warning()
    fine = parse_spec({**raw, "limits": {"torque": {"joint4": 20.0}}})
    assert check(fine, backend="numeric", along_scenario=False, progress=False).gravity == []


def test_the_diag_accounts_for_the_collapse_under_a_bound_below_gravity(bridge):
    """The UR5 whose shoulder bound is below gravity collapses: S rises by tens of J (the
    storage verdict of simulate catches it). The diag's `unaccounted` says how much of that
    the limits created: the fit brakes the joints without a bound by a damper within the
    sampled-damper reach (an unbounded mu, up to 215 Nm of braking, created energy the diag
    booked as dissipation), so what it cannot brake is reported, not hidden."""
    import yaml

    from tankctl.tools.sim.metrics import summarize

    raw = yaml.safe_load((SPECS / "ur5_mixed.yaml").read_text())
    raw["limits"] = {"torque": {"shoulder_lift_joint": 30}}
    spec = parse_spec(raw)
    s = summarize(run(spec, "generated", duration=1.2, progress=False))
    assert s.energy_generated_J > 1.0
    assert s.limits["unaccounted_J"] >= 0.9 * s.energy_generated_J, (s.limits["unaccounted_J"], s.energy_generated_J)
