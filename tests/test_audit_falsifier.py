"""tankctl audit, the falsifier (tools/falsify): it finds the energy the classical law creates,
its worst case replays to the same number, and bad input is one line.

Runs are capped by count (`max_evals`), not by time, so the result does not depend on the
machine's speed: 8 random programs of 1 s on the paper's Panda (the classical law: no tank,
its null-space projections create energy under pushes).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tankctl.cli import main
from tankctl.spec.load import load_spec, parse_spec
from tankctl.tools.falsify import main as fm
from tankctl.tools.falsify import program as pg


@pytest.fixture(scope="module")
def classical_audit(tmp_path_factory, bridge):
    out = tmp_path_factory.mktemp("audit")
    base = load_spec("panda_paper")
    spec = parse_spec({**base.raw, "method": "classical"}, source="panda_paper (classical)")
    code = fm.main_audit(spec, 600.0, "random", 3, out, 1e-6, duration_s=1.0, workers=2, max_evals=8, progress=False)
    return spec, out, code


def test_classical_law_is_caught(classical_audit):
    spec, out, code = classical_audit
    assert code == 3
    text = (out / "audit.md").read_text()
    assert "**FAIL**" in text and "does not shrink with dt" in text
    assert (out / "worst.png").stat().st_size > 10_000


def test_worst_case_replays_to_the_same_rise(classical_audit, capsys):
    spec, out, _ = classical_audit
    worst = json.loads((out / "worst.json").read_text())
    p = pg.Program.from_json({k: v for k, v in worst.items() if k != "spec"})
    from tankctl.tools.falsify import search

    first = search.outcome(fm.trace_of(spec, p), p, 0.0)
    again = search.outcome(fm.trace_of(spec, p), p, 0.0)
    assert first.rise_J > 1e-3  # the classical law creates energy here
    assert again.rise_J == first.rise_J  # deterministic: the same program, the same run


def test_decode_stays_in_the_space():
    spec = load_spec("panda_paper")
    sp = pg.space(spec, 2.0)
    assert "panda_hand_tcp" in sp.frames and pg.flange(spec) in sp.frames
    import numpy as np

    rng, moved = np.random.default_rng(0), 0
    for _ in range(50):
        p = pg.decode(sp, spec, rng.uniform(-0.5, 1.5, sp.dim))  # outside the cube: clipped
        assert all(sp.lower[j] <= p.q0[j] <= sp.upper[j] for j in range(spec.n))
        assert spec.tank.E_min <= p.tank_E_J <= spec.tank.E0
        assert np.linalg.norm(p.pulse_F_N) <= sp.force_N[p.frame] + 1e-9
        assert pg.FREQ_HZ[0] <= p.osc_hz <= pg.FREQ_HZ[1] + 1e-9
        for i, v in p.setpoint_velocity.items():  # motions are searched in the default mode too
            kind = spec.tasks[int(i)].type
            top = pg.SETPOINT_SPEED_M_S * (2.0 if kind == "joint" else 1.0)  # m/s, or rad/s for a joint
            assert kind in ("position", "joint") and np.linalg.norm(v) <= top + 1e-9
            moved += 1
        assert pg.Program.from_json(json.loads(json.dumps(p.to_json()))) == p
    assert moved >= 10  # ... and drawn often


@pytest.mark.parametrize("argv,needle", [
    (["audit", "panda_paper", "--method", "bogus", "--max-runs", "1"], "--method: 'bogus'"),
    (["audit", "panda_paper", "--budget", "0"], "--budget: 0.0"),
    (["audit", "panda_paper", "--tol", "-1"], "--tol: -1.0"),
    (["audit", "panda_paper", "--duration", "0"], "--duration: 0.0"),
    (["audit", "panda_paper", "--workers", "0"], "--workers: 0"),
    (["audit", "panda_paper", "--seed", "-1"], "--seed: -1"),
    (["audit", "panda_paper", "--max-runs", "0"], "--max-runs: 0"),
])
def test_bad_input_is_one_line(argv, needle, capsys, tmp_path):
    assert main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_replay_of_a_bad_file_is_one_line(capsys, tmp_path):
    bad = tmp_path / "worst.json"
    bad.write_text("{not json")
    assert main(["audit", "panda_paper", "--replay", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a worst.json" in err[0], err


XARM7_DATASHEET = {"torque": [50, 50, 30, 30, 30, 20, 20], "torque_rate": 1000,
                   "barrier": {"margin": 0.1, "stiffness": 100, "damping": 2}}


# Settled variants a new user would write, one per arm: (test spec or shipped spec, limits).
SETTLED_ARMS = {
    "xarm7 datasheet limits, settled": ("specs/xarm7_light_wrist.yaml", XARM7_DATASHEET),
    "panda franka preset, settled": ("panda_paper", {"preset": "franka"}),
    "ur10 URDF effort limits, settled": ("specs/ur10_light_wrist.yaml",
                                         {"torque": [330, 330, 150, 54, 54, 54], "torque_rate": 1000}),
    "kinova rate bound only, settled": ("specs/kinova_continuous.yaml", {"torque_rate": 300}),
}


@pytest.mark.parametrize("which", ["panda_paper", *SETTLED_ARMS])
def test_shipped_and_settled_specs_pass(which, tmp_path, bridge):
    """The paper's Panda as shipped (not settled: a rise passes only as the explicit estimate,
    i.e. if the same disturbance with settled samples creates nothing) and, settled (nothing
    above 1e-6 J), four arms with the limits a new user would write: an xArm7 with limits
    guessed from a datasheet, the Panda with the Franka preset, a UR10 with its URDF effort
    limits, a Kinova with a rate bound only. 8 CMA-ES programs of 1 s each (set-point motions,
    tank levels, beta 0..0.5 and dt or dt/4 among them)."""
    if which == "panda_paper":
        spec = load_spec("panda_paper")
    else:
        from pathlib import Path

        import yaml

        where, limits = SETTLED_ARMS[which]
        raw = (yaml.safe_load((Path(__file__).parent / where).read_text()) if where.endswith(".yaml")
               else dict(load_spec(where).raw))
        raw["tank"] = {**raw["tank"], "settle": True}
        raw["limits"] = limits
        spec = parse_spec(raw, source=which)
    code = fm.main_audit(spec, 600.0, "cma", 1, tmp_path, 1e-6, duration_s=1.0, workers=2, max_evals=8, progress=False)
    text = (tmp_path / "audit.md").read_text()
    assert code == 0, text
    assert "**PASS**" in text


# The worst disturbance `tankctl audit --budget 150` found on a UR5 with a rate bound only
# (tools/examples/ur5_payload.yaml without its payload, limits {torque_rate: 500}, settled):
# a 148 N pulse at the wrist with a slow oscillation, dt 0.25 ms, cut to its first second.
UR5_RATE_ONLY_WORST = {
    "frame": "wrist_3_joint", "duration_s": 1.0, "dt_s": 0.00025, "beta": 0.32459412658121406,
    "q0": [0.3, -1.2, 1.5, 3.966185432444677, -1.4, 0.2], "tank_E_J": 1.9989126359462612,
    "pulse_F_N": [29.46587542471878, 58.10021287811204, 133.13846686205696],
    "pulse_M_Nm": [-1.6332178654801002, -1.3913743608379165, 2.8464954769163495],
    "pulse_t0_s": 0.0008698806064817783, "pulse_len_s": 0.4955154724438492,
    "osc_F_N": [0.9100033419865804, 0.0015731655689700348, 1.3124572713381117],
    "osc_M_Nm": [-0.666140887959594, 0.6388241998612526, 0.6171690145231623],
    "osc_hz": 0.7657370149859162, "osc_t0_s": 0.09746478831591236, "osc_len_s": 1.6288450422778007,
    "setpoint_velocity": {}, "move_until_s": 0.0}


# A later search on the same spec (after the floor was fixed): beta ~ 0, the tank at 1.005 J,
# a 139 N oscillation at the TCP: the settlements spent the whole reserve (0.5 J) and S - W_ext
# rose 0.61 J over 1.04-1.30 s, all of it `unsettled`; cut to 1.35 s.
UR5_RATE_ONLY_RESERVE = {
    "frame": "tcp", "duration_s": 1.35, "dt_s": 0.00025, "beta": 8.52721755649597e-05,
    "q0": [0.3, -1.2, 1.4990290730740994, -1.0, -1.4, 0.2], "tank_E_J": 1.0051710079135927,
    "pulse_F_N": [56.911333389641115, -52.92875896281006, 80.94848658078004],
    "pulse_M_Nm": [0.09608589400509959, 0.18868754408046606, -0.24845042821437566],
    "pulse_t0_s": 0.03431605962734163, "pulse_len_s": 0.45475263302965635,
    "osc_F_N": [62.72328765905681, -122.0818791543899, 19.8907747866796],
    "osc_M_Nm": [10.284871536142242, 8.6217444149149, 4.288160676977633],
    "osc_hz": 1.5647994857334115, "osc_t0_s": 0.44921578173043164, "osc_len_s": 1.5474158044589839,
    "setpoint_velocity": {}, "move_until_s": 0.0}


@pytest.mark.parametrize("program", ["floor", "reserve"])
@pytest.mark.parametrize("backend", ["generated", "numeric"])
def test_the_fit_does_not_count_on_what_the_softening_floor_keeps(backend, program, bridge):
    """The springs soften no further than 1e-9 of the requested spring, so a spring keeps
    floor_i V_i; the fit's budget counted all of V_i, and on this push every fitted sample left
    floor_i V_i (~8e-9 J) unpaid: S - W_ext rose 7.0e-6 J in 1 s (8.4e-6 J `unaccounted`),
    1.4e-5 J over the whole 2 s program. Counting (1 - floor_i) V_i: 3.6e-13 J. "reserve": the
    braking past the rate box now refills the reserve the settlements draw on (0.61 J ->
    3.7e-13 J), with the unbounded joints' braking gain held at the spec's sample time's; since
    tau_mu fades out in the reserve the push no longer needs the yield (3.3e-13 J)."""
    from pathlib import Path

    import yaml

    from tankctl.pipeline import compiled_controller
    from tankctl.tools.falsify import search
    from tankctl.tools.reference.controller import NumericController

    raw = yaml.safe_load((Path(__file__).parents[1] / "tools" / "examples" / "ur5_payload.yaml").read_text())
    raw["name"], raw["limits"] = "ur5_rate_only", {"torque_rate": 500}
    raw["robot"].pop("payload")
    spec = parse_spec(raw, source="ur5 (rate bound only)")
    ctrl = compiled_controller(spec) if backend == "generated" else NumericController(spec)
    p = pg.Program.from_json(dict(UR5_RATE_ONLY_WORST if program == "floor" else UR5_RATE_ONLY_RESERVE))
    tr = search.trace(spec, p, ctrl)
    o = search.outcome(tr, p, 0.0)
    assert o.diverged is None and o.failures == 0, o
    if program == "floor":
        assert o.yielded_samples > 50, o  # the fit and the yield act on this push
    else:  # the settlements draw on the reserve (since tau_mu fades there, the yield is not needed:
        # the tank's lowest point is 0.974 J, it was 0.5 J, the floor, with tau_mu in full)
        assert tr.state_probe[:, 0].min() < spec.tank.E_min, tr.state_probe[:, 0].min()
    assert o.rise_J <= 1e-9 and o.unaccounted_J <= 1e-9, o


# The worst disturbance `tankctl audit fr3_paper --budget 200 --seed 3` found (settled: 2.66 J,
# not settled 16.4 J): a 159 N oscillation at the wrist drives the FR3 through rho ~ 2 eps at
# 7.7 rad/s; cut to 1.45 s (the rise is at 1.386 s, before the program's pulse).
FR3_SINGULAR_CROSSING = {
    "frame": "fr3_joint7", "duration_s": 1.45, "dt_s": 0.00025, "beta": 0.018338638149213337,
    "q0": [1.408429169077009, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 0.7853981633974483],
    "tank_E_J": 1.1722877078064755,
    "pulse_F_N": [-58.18904521415552, -6.609304154949885, -66.17741827075035],
    "pulse_M_Nm": [-7.440896525842625, -6.952972392220373, 5.156571251251643],
    "pulse_t0_s": 1.5242204157828831, "pulse_len_s": 0.2301647240143303,
    "osc_F_N": [26.641693773582556, -155.80004358319607, -15.936507500484327],
    "osc_M_Nm": [-2.295361210768259, 2.1330474607595566, -4.039631532263273],
    "osc_hz": 0.9605349897178614, "osc_t0_s": 0.29159863913796424, "osc_len_s": 1.677903894927507,
    "setpoint_velocity": {}, "move_until_s": 0.0}


# The next search (`--budget 150 --seed 5`, after the sampled limit of tau_mu): another crossing
# at 10 rad/s with the joint task's set-point moving (0.17 rad/s); the settlements spent the
# reserve and, with tau_mu still acting there, S - W_ext rose 2.73e-5 J (all of it `unsettled`);
# cut to 1.2 s (the rise is at 1.139 s).
FR3_CROSSING_IN_THE_RESERVE = {
    "frame": "fr3_joint7", "duration_s": 1.2, "dt_s": 0.00025, "beta": 0.4909375785431516,
    "q0": [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 1.5768674022899798],
    "tank_E_J": 1.55769638391331,
    "pulse_F_N": [89.60857415198284, 117.00518866908997, 19.62150775322684],
    "pulse_M_Nm": [-9.725071555511274, 5.525108914985552, 9.071216442016652],
    "pulse_t0_s": 0.5900690301174929, "pulse_len_s": 0.07229549090575266,
    "osc_F_N": [-83.23193298390315, -91.05946581352877, 4.92606933928246],
    "osc_M_Nm": [-6.116831528343244, 0.775553067857442, -7.573377009543324],
    "osc_hz": 0.8607691376040096, "osc_t0_s": 0.012190914559716553, "osc_len_s": 1.9696576210115817,
    "setpoint_velocity": {"3": [-0.17123015520704804]}, "move_until_s": 1.1991805946630283}


@pytest.mark.parametrize("program", ["crossing", "in the reserve"])
@pytest.mark.parametrize("backend", ["generated", "numeric"])
def test_a_fast_singular_crossing_creates_nothing_settled(backend, program, bridge):
    """fr3_paper settled. "crossing" (FR3_SINGULAR_CROSSING): with tau_mu held in full over
    each sample the command rose from 80 to 6150 Nm in 9 samples at rho ~ 2 eps and S - W_ext
    rose 2.66 J (tank and reserve spent; the numeric reference gave the same); with the
    sampled limit of tau_mu (control-step.md, "Near singularities") 3.0e-13 J generated,
    5.5e-13 J numeric. "in the reserve" (FR3_CROSSING_IN_THE_RESERVE): 2.73e-5 J with the
    limit alone; with tau_mu ceded in the reserve too, 5.1e-13 J."""
    from tankctl.pipeline import compiled_controller
    from tankctl.tools.falsify import search
    from tankctl.tools.reference.controller import NumericController

    raw = load_spec("fr3_paper").raw
    spec = parse_spec({**raw, "tank": {**raw["tank"], "settle": True}}, source="fr3_paper settled")
    ctrl = compiled_controller(spec) if backend == "generated" else NumericController(spec)
    p = pg.Program.from_json(dict(FR3_SINGULAR_CROSSING if program == "crossing" else FR3_CROSSING_IN_THE_RESERVE))
    tr = search.trace(spec, p, ctrl)
    o = search.outcome(tr, p, 0.0)
    assert o.diverged is None and o.failures == 0, o
    assert o.rise_J <= 1e-9, o
    assert np.abs(tr.tau).max() > 900.0  # the crossing is as hard as it was (0.98-2.5 kNm)
