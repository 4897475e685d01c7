"""The generated controller over the real libfranka protocol: pylibfranka against franky-sim.

Every test starts its own franky-sim server on a free loopback address and checks, by its
process id, that the server is gone afterwards. The per-law runs use the server's lockstep
mode (the simulator waits for each command), so that a loaded 2-core machine still sees
every state; one run is free-running at real time, as a real arm, for the timing bounds.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from tankctl.spec.load import load_spec, resolve_spec_path, with_method
from tankctl.tools.franka.loop import FR3_TAU_MAX_NM, UNMATCHED, run_torque_loop
from tankctl.tools.franka.plant import simulate_on_franky_plant, write_franky_plant
from tankctl.tools.franka.server import ROBOT_PORT, _port_free, sim_server
from tankctl.tools.sim.metrics import final_errors

LAWS = ("classical", "previous", "proposed")
DURATION_S = 4.0  # the whole fr3_paper scenario: 1 s hold, step, 3 s to settle


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _protocol_run(spec, tmp_path, duration=DURATION_S, lockstep=True, pace=1.0, max_torque_rate=None):
    """(Run, ProtocolTrace) through a server of its own; asserts the server is stopped after."""
    log = tmp_path / f"server_{spec.name}_{spec.method}.log"
    with sim_server(log_path=log, pace=pace, lockstep=lockstep) as server:
        pid, host = server.pid, server.host
        assert host.startswith("127.") and host != "127.0.0.1"
        result = run_torque_loop(spec, host, duration, progress=False, max_torque_rate=max_torque_rate)
    server.process.wait(timeout=10)  # reap it; stop_server has signalled the group
    assert _gone(pid), f"franky-sim server {pid} still running"
    assert _port_free(host, ROBOT_PORT)
    return result


@pytest.fixture(scope="module")
def protocol_runs(bridge, tmp_path_factory):
    base = load_spec("fr3_paper")
    tmp = tmp_path_factory.mktemp("franka")
    return {m: _protocol_run(with_method(base, m), tmp) for m in LAWS}


def test_server_is_stopped_by_pid_even_when_the_block_raises(tmp_path):
    with pytest.raises(RuntimeError, match="inside"):
        with sim_server(log_path=tmp_path / "server.log") as server:
            pid, host = server.pid, server.host
            assert not _gone(pid) and not _port_free(host, ROBOT_PORT)  # running and listening
            raise RuntimeError("inside the block")
    server.process.wait(timeout=10)
    assert _gone(pid) and _port_free(host, ROBOT_PORT)


@pytest.mark.parametrize("law", LAWS)
def test_protocol_run_sees_every_state_with_one_cycle_latency(protocol_runs, law):
    run, trace = protocol_runs[law]
    assert run.ok and not run.status.any()  # no controller step failed or warned
    assert trace.skipped_states == 0 and np.all(trace.period_samples == 1)
    # State k echoes the command of cycle k - 1 (lockstep: the simulator waits for it).
    assert trace.unmatched == 0 and np.all(trace.latency_samples[1:] == 1)
    assert trace.latency_percentile(99) <= 2
    assert np.all(trace.success_rate == 1.0)
    assert not trace.clipped.any() and np.all(np.abs(trace.tau_cmd) <= FR3_TAU_MAX_NM)


@pytest.mark.parametrize("law", LAWS)
def test_command_is_tau_minus_g_and_the_robot_adds_its_gravity(protocol_runs, law):
    run, trace = protocol_runs[law]
    # What was sent is the controller's torque minus its model's gravity...
    np.testing.assert_allclose(trace.tau_cmd, run.tau - trace.gravity, rtol=0, atol=1e-12)
    # ...the robot echoes it (float32 on the wire: 1e-6 relative) one cycle later...
    np.testing.assert_allclose(trace.tau_J_d[1:], trace.tau_cmd[:-1], rtol=1e-6, atol=1e-6)
    # ...and applies it plus its own gravity model (franky-sim: the FR3 URDF with a 0.73 kg hand
    # at the flange; the controller's: the URDF's hand and fingers). Had tau (with g, up to
    # 40 Nm here) been sent, the difference would be g itself.
    robot_minus_ours = trace.tau_J[1:] - trace.tau_J_d[1:] - trace.gravity[1:]
    assert np.abs(robot_minus_ours).max() < 0.3, np.abs(robot_minus_ours).max(axis=0)
    assert np.abs(trace.gravity).max() > 20.0


# Set-points reached: franky-sim's joints have MuJoCo Menagerie's frictionloss (0.25-1.14 Nm),
# so the arm stops where the springs' joint torques fall below it: x2 (K = 100 N/m) keeps
# ~1.8 cm, x1 ~2.4 mm, x3 ~0.3 deg. Bounds: 1.4-4x those, far below the 10 cm / 5 cm the
# step asks for.
FINAL_ERROR_BOUNDS = {"x1": 0.01, "x2": 0.025, "x3": math.radians(1.0), "x4": 1e-3}


@pytest.mark.parametrize("law", LAWS)
def test_set_points_reached_and_tank_never_below_E_min(protocol_runs, law):
    run, _ = protocol_runs[law]
    errors = dict(zip([t.name for t in run.spec.tasks], final_errors(run)))
    for name, bound in FINAL_ERROR_BOUNDS.items():
        assert errors[name] <= bound, (name, errors[name], bound)
    k_step = int(np.searchsorted(run.t, run.setpoint_times[-1] - 1e-9))
    assert run.task_error(0)[k_step] > 0.09  # the step did happen (10 cm on x1)
    if run.spec.tank is not None:
        assert np.nanmin(run.col("tank_energy")) >= run.spec.tank.E_min - 1e-12


def test_drained_tank_stays_at_E_min_through_the_protocol(bridge, tmp_path):
    """E0 = 1.1 J: the step's null-space work (~0.14 J from E0 = 1.2 J) drains the tank into
    the valve's band above E_min; the valve keeps it above E_min."""
    raw = yaml.safe_load(resolve_spec_path("fr3_paper").read_text())
    raw["name"], raw["tank"]["E0"] = "fr3_small_tank", 1.1  # the step costs ~0.14 J from 1.2 J
    path = tmp_path / "fr3_small_tank.yaml"
    path.write_text(yaml.safe_dump(raw))
    run, trace = _protocol_run(load_spec(path), tmp_path, duration=2.5)
    E = run.col("tank_energy")
    assert run.ok and trace.skipped_states == 0
    assert E.min() >= 1.0 - 1e-12  # never below E_min
    # and it was drained into the valve's band: the projections faded (alpha < 1)
    assert E.min() < 1.0 + run.spec.tank.delta_alpha and run.col("alpha").min() < 1.0


def test_protocol_run_agrees_with_simulate_on_the_simulators_mjcf(protocol_runs, tmp_path):
    """`tankctl simulate --plant-mjcf` on franky-sim's MJCF: the controller's torque applied
    directly (RK4), no protocol.

    What differs: one cycle of latency, the robot's gravity model instead of the controller's
    (< 0.3 Nm, see above), the move to q0 (q differs by < 1e-3 rad at the start), the
    fingers' servo, the integrator (RK4 / franky-sim's implicitfast: 3e-4 rad apart); a
    one-sample delay in simulate changes nothing visible. Menagerie's stiction makes the end
    point path-dependent: measured 0.005 rad on the joint paths, 1 mm / 0.1 deg on the final
    errors; bounds 3x and 5x that.
    """
    mjcf = write_franky_plant(tmp_path / "fr3_plant.xml")
    for law in LAWS:
        run, _ = protocol_runs[law]
        plant = simulate_on_franky_plant(run.spec, mjcf, DURATION_S)
        assert plant.ok
        assert np.abs(run.q - plant.q).max() < 0.015, law
        for k, (a, b) in enumerate(zip(final_errors(run), final_errors(plant))):
            bound = math.radians(0.5) if run.spec.tasks[k].type == "orientation" else 0.005
            assert abs(a - b) < bound, (law, run.spec.tasks[k].name, a, b)


def test_torque_rate_limit_keeps_the_command_within_libfrankas_rate(bridge, tmp_path):
    """The set-point step asks for 9.8 Nm in one cycle; with max_torque_rate = 1000 Nm/s
    (a real FR3's limit) every change is <= 1 Nm per cycle, the step is spread over ~10
    cycles, and the run still settles and keeps its tank."""
    spec = with_method(load_spec("fr3_paper"), "proposed")
    run, trace = _protocol_run(spec, tmp_path, duration=2.0, max_torque_rate=1000.0)
    assert run.ok and trace.skipped_states == 0
    steps = np.abs(np.diff(trace.tau_cmd, axis=0)).max(axis=1)
    assert steps.max() <= 1.0 + 1e-9  # 1000 Nm/s x 1 ms
    assert 5 <= trace.rate_limited.sum() <= 50  # the step and the cycles right after it
    assert np.nanmin(run.col("tank_energy")) >= spec.tank.E_min - 1e-12
    assert final_errors(run)[0] <= FINAL_ERROR_BOUNDS["x1"]


def test_free_running_latency(bridge, tmp_path):
    """As a real arm, the simulator does not wait for the client. At real time on a 2-core
    machine at load 3.6, 0.05-0.6 % of states were skipped (the client descheduled for more
    than a cycle) and latency p99 was 1-2 samples; here at half real time (2 ms of wall time
    per cycle) so that a loaded CI machine keeps latency p99 <= 2 samples and <= 2 % skipped."""
    spec = load_spec("fr3_paper")
    run, trace = _protocol_run(spec, tmp_path, duration=2.0, lockstep=False, pace=2.0)
    assert run.ok
    assert trace.latency_percentile(99) <= 2
    assert trace.skipped_states <= 0.02 * len(run.t)
    assert trace.unmatched <= 0.02 * len(run.t)
    assert np.all(trace.latency_samples[1:][trace.latency_samples[1:] != UNMATCHED] >= 1)


def test_franka_cli_writes_logs_table_and_protocol_figures(bridge, tmp_path):
    # 1.2 s: past the scenario's set-point step at 1 s (shorter runs are refused, as in simulate)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "tankctl.cli", "franka", "fr3_paper", "--sim", "--sim-lockstep",
                           "--method", "proposed", "--duration", "1.2", "--compare", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "libfranka's model against the spec's at the arm's q: mass matrix within" in proc.stderr
    names = {p.name for p in out.iterdir()}
    for f in ("results.md", "fr3_paper_proposed_libfranka.csv", "fr3_paper_proposed_libfranka_protocol.npz",
              "fr3_paper_protocol_timing.png", "fr3_paper_proposed_protocol_torques.png", "fr3_paper_errors.png",
              "franky_fr3_plant.xml"):
        assert f in names, (f, sorted(names))
    text = (out / "results.md").read_text()
    assert "libfranka protocol" in text and "| proposed | 1200 | 0 |" in text
    assert "protocol run vs `tankctl simulate`" in text


def test_wrong_robot_is_refused_before_any_torque(bridge, tmp_path, capsys):
    """An xArm7 spec on the FR3: its q0 outside the FR3's joint 4 range is refused before
    connecting; moved into range, libfranka's own mass matrix (franky-sim) differs from the
    spec's by ~300 % and the run is refused before the move; the server is stopped either way.
    fr3_paper is accepted with the measured agreement printed (test above: exit 0)."""
    from tankctl.cli import main

    xarm = load_spec(str(Path(__file__).parent / "specs" / "xarm7_light_wrist.yaml"))
    path = tmp_path / "xarm7.yaml"
    path.write_text(yaml.safe_dump(xarm.raw))
    args = ["franka", str(path), "--sim", "--method", "proposed", "--duration", "1.0", "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert "is outside the FR3's joint 4 range [-3.0421, -0.1518] rad" in capsys.readouterr().err
    raw = {**xarm.raw, "q0": [0.0, 0.0, 0.0, -0.17, 0.0, 1.0, 0.0], "scenario": {**xarm.raw["scenario"], "steps": []}}
    path.write_text(yaml.safe_dump(raw))
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "is not the robot this talks to: the mass matrix differs by" in err and "nothing was sent" in err
    assert not any("franka.serve" in open(f"/proc/{pid}/cmdline").read() for pid in os.listdir("/proc")
                   if pid.isdigit() and os.path.exists(f"/proc/{pid}/cmdline"))


@pytest.mark.parametrize("args, fragment", [
    (["franka", "fr3_paper"], "needs its address"),
    (["franka", "fr3_paper", "--sim", "--host", "10.0.0.2"], "loopback"),
])
def test_franka_cli_bad_use_exits_2(args, fragment):
    proc = subprocess.run([sys.executable, "-m", "tankctl.cli", *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and fragment in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_package_robot_names_a_missing_package_clearly():
    from tankctl.errors import TankctlError
    from tankctl.robots import load_robot

    with pytest.raises(TankctlError, match="'no_such_pkg'.*not installed"):
        load_robot("package:no_such_pkg/robot.urdf")
    with pytest.raises(TankctlError, match="has no file"):
        load_robot("package:franky_sim/assets/missing.urdf")
    assert load_robot("package:franky_sim/assets/fr3.urdf").nv == 9  # arm + two fingers


def test_fr3_paper_is_stable_at_1khz_because_of_the_armature(bridge):
    """With the paper's law (no cap on the sampled damping), the FR3 URDF alone has a 38x
    lighter wrist than the arm: its orientation damper is unstable at 1 ms. With Menagerie's
    armature in the model (as fr3_paper has it), the hold at q0 is stable."""
    from tankctl.pipeline import compiled_controller
    from tankctl.spec.load import parse_spec
    from tankctl.tools.check.stability import RADIUS_TOL, radius, without_damping_limit

    spec = without_damping_limit(load_spec("fr3_paper"))
    q0 = np.array(spec.q0)
    assert radius(spec, compiled_controller(spec), q0, spec.tank.E0) <= 1 + RADIUS_TOL
    robot = {k: v for k, v in spec.raw["robot"].items() if k != "armature"}
    bare = parse_spec({**spec.raw, "name": "fr3_no_armature", "robot": robot})
    assert radius(bare, compiled_controller(bare), q0, bare.tank.E0) > 1.5  # period-2 chatter


def test_press_and_lose_on_franky_sim_with_a_table(bridge, tmp_path):
    """A spec's scenario.scene on franky-sim: the table placed from the spec's kinematics in the
    server's scene, the FR3's own hand presses on it, its force logged by the server per torque
    tick, the table removed at 2 s. Measured (4 s): 5.93 N against 10 N commanded for both laws
    (franky-sim's FR3 is not the spec's model: its mass matrix differs by up to 8.5 %), after the
    loss the hand falls 11.2 cm (classical) vs 1.7 cm (proposed)."""
    from tankctl.tools.franka.study import run_protocol_study
    from tankctl.tools.sim.scene.report import summarize_contact
    from tankctl.tools.studies import forces as fs

    spec = fs.mujoco_spec(load_spec("fr3_paper"), "proposed", False, fs.MJ_TABLES["stiff"], "lose")
    path = tmp_path / "fr3_press.yaml"
    path.write_text(yaml.safe_dump({**spec.raw, "name": "fr3_press"}, sort_keys=False))
    runs = run_protocol_study(str(path), ("classical", "proposed"), duration=3.0, sim=True, lockstep=True,
                              log_dir=tmp_path, progress=False)
    s = {m: summarize_contact(r) for m, (r, _) in runs.items()}
    for m, (r, trace) in runs.items():
        assert _port_free(trace.host, ROBOT_PORT)  # its server is gone
        assert (tmp_path / f"franky_sim_fr3_press_{m}_contact.csv").exists()
        k = int(round(2.0 / r.spec.sample_time_s))
        assert np.all(r.contact[k + 1:] == 0.0), m  # nothing to touch after the removal
        assert 3.0 < s[m].press_N < 10.0, s[m]
    assert s["proposed"].fall_m < 0.03 and s["classical"].fall_m > 0.06, s
