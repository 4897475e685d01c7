"""Contact scenes (spec key scenario.scene, gen/spec/scene.py; tools/sim/scene): a MuJoCo table
placed from the robot's own kinematics, its force read from MuJoCo's contact solver.

Bounds (measured on the Panda's x2 pressing 10 N down, K_z = 100 N/m, the table 1 cm below
the probe, tools/studies/forces.py's MuJoCo rows):
- press: the table's force is F_d - K_z (gap + penetration) = 9.00 N (stiff, timeconst
  5 ms) and 8.96 N (soft, 50 ms) for both laws: tested within 0.1 N of 9 N;
- contact loss at 2 s: the proposed law's probe falls 4.9 cm at most 0.29 m/s, the classical
  law's 10.5 cm at 0.34 m/s: tested fall < 6 cm vs > 9 cm, the proposed slower, its tank
  never below E_min; the force is zero from the removal on;
- the C loop and the Python loop give the same run bit for bit across the removal;
- energy: the outside audit (tankctl.tools.audit.energy, storage rebuilt from MuJoCo's
  plant, the contact's work booked by RK4 quadrature) of press-and-lose in MuJoCo's contact:
  the proposed law's S - S(0) - W_ext never rises (measured <= 3.4e-13 J on the Panda, 4.2e-14
  J on the UR5; tested <= 1e-6 J), and the contact took energy out (W_contact < 0).
"""

from __future__ import annotations

import copy
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from tankctl.errors import SpecError, TankctlError, UnknownNameError
from tankctl.spec.load import load_spec, parse_spec, robot_for
from tankctl.tools.audit import energy as en
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.scene import table
from tankctl.tools.sim.scene.report import summarize_contact
from tankctl.tools.studies import forces as fs
from tests.test_equivalence import SPECS

STIFF, SOFT = fs.MJ_TABLES["stiff"], fs.MJ_TABLES["soft"]
EXAMPLE = Path(__file__).parents[1] / "tools" / "examples" / "panda_press.yaml"
PRESS_N = fs.FORCE_N - 100.0 * fs.TABLE_GAP_M  # F_d - K_z gap on the Panda's x2


@lru_cache(maxsize=None)
def scene_run(method: str, timeconst: float, kind: str, native: bool | None = None):
    spec = fs.mujoco_spec(load_spec("panda_paper"), method, False, timeconst, kind)
    return run(spec, progress=False, native=native)


@pytest.mark.parametrize("key", ["panda_paper", "ur5_mixed"])
def test_the_table_is_placed_from_the_robot(key):
    base = load_spec(SPECS[key])
    spec = fs.mujoco_spec(base, "proposed", False, STIFF, "press")
    sc = spec.scenario.scene
    forced = spec.tasks[fs._axis_task(spec, vertical=True)[0]]
    assert sc.frame == forced.frame and sc.gap_m == fs.TABLE_GAP_M and sc.friction == 0.0
    robot = robot_for(spec.robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, spec.q0)
    z = data.oMf[robot.frame_id(sc.frame)].translation[2]
    assert table.table_top_z(spec) == pytest.approx(z - sc.probe_radius_m - sc.gap_m, abs=1e-12)
    # the scene is the simulator's: the controller (its hash, its compiled C) is the one without it
    assert spec.controller_sha256 == fs.force_spec(base, "proposed").controller_sha256


@pytest.mark.parametrize("method", ["classical", "proposed"])
@pytest.mark.parametrize("timeconst", [STIFF, SOFT])
def test_press_force_from_mujocos_contact(method, timeconst, bridge):
    r = scene_run(method, timeconst, "press")
    s = summarize_contact(r)
    assert s.commanded_N == pytest.approx(fs.FORCE_N)
    assert abs(s.press_N - PRESS_N) < 0.1, s
    assert s.press_range_N[1] - s.press_range_N[0] < 0.05, s  # held, not chattering
    assert np.abs(r.contact[:, :2]).max() < 1e-9  # frictionless: normal force only
    assert np.all(r.contact[:50, 2] == 0.0)  # the probe starts 1 cm above the table


def test_contact_loss_in_mujoco_is_bounded_by_the_tank(bridge):
    prop, clas = (summarize_contact(scene_run(m, STIFF, "lose")) for m in ("proposed", "classical"))
    assert prop.fall_m < 0.06 and clas.fall_m > 0.09, (prop, clas)
    assert prop.top_speed_m_s < clas.top_speed_m_s, (prop, clas)
    r = scene_run("proposed", STIFF, "lose")
    k = table.removal_sample(r.spec)
    assert k == int(round(fs.LOSS_S / r.spec.sample_time_s))
    assert r.contact[k - 1, 2] > 5.0 and np.all(r.contact[k:] == 0.0)
    assert r.state[:, 0].min() >= r.spec.tank.E_min - 1e-12


def test_the_c_and_python_loops_agree_across_the_removal(bridge):
    a = scene_run("proposed", STIFF, "lose", True)
    b = scene_run("proposed", STIFF, "lose", False)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau) and np.array_equal(a.contact, b.contact)


@pytest.mark.parametrize("key,soft", [("panda_paper", False), ("ur5_mixed", True)])
def test_press_and_lose_in_mujoco_contact_passes_the_energy_audit(key, soft, bridge):
    spec = fs.mujoco_spec(load_spec(SPECS[key]), "proposed", soft, STIFF, "lose")
    tr = en.simulate(spec, en.Scene("mujoco_table", spec.scenario.duration_s, contact=True,
                                    frame=spec.scenario.scene.frame))
    assert tr.diverged is None and tr.failures == 0
    R = en.residual(tr)
    assert en.max_rise(R) <= 1e-6 and R.max() <= 1e-6, (en.max_rise(R), R.max())
    assert tr.W_stop_J.sum() < -0.01  # the contact's work: it dissipated
    k = table.removal_sample(spec)
    assert np.all(tr.W_stop_J[k:] == 0.0)  # nothing touches a removed table


def _raw_with(scene: dict) -> dict:
    raw = copy.deepcopy(load_spec("panda_paper").raw)
    raw["scenario"]["scene"] = scene
    return raw


@pytest.mark.parametrize("scene,field", [
    ({"type": "wall"}, "scenario.scene.type"),
    ({"type": "table", "frame": "no_such_frame"}, "scenario.scene.frame"),
    ({"type": "table", "timeconst": 0.001}, "scenario.scene.timeconst"),
    ({"type": "table", "removed_at": 99.0}, "scenario.scene.removed_at"),
    ({"type": "table", "gap": -0.01}, "scenario.scene.gap"),
    ({"type": "table", "probe_radius": 0.0}, "scenario.scene.probe_radius"),
    ({"type": "table", "probe_radius": 5.0}, "scenario.scene.probe_radius"),
    ({"type": "table", "frame": "universe"}, "scenario.scene.frame"),  # fixed to the base: never touches
    ({"type": "table", "friction": -1.0}, "scenario.scene.friction"),
    ({"type": "table", "size": "big"}, "scenario.scene.size"),
    ({"type": "table", "wobble": 1}, "scenario.scene"),
])
def test_bad_scene_is_a_clear_error(scene, field):
    with pytest.raises((SpecError, UnknownNameError)) as exc:
        parse_spec(_raw_with(scene))
    msg = str(exc.value)
    assert msg.startswith(field) and "\n" not in msg, msg


def test_a_scene_on_another_plant_is_refused():
    from tankctl.spec.plant import plant_of

    raw = _raw_with({"type": "table"})
    raw["plant"] = {"friction": {"coulomb": 0.1}}
    with pytest.raises(SpecError, match=r"^scenario.scene: .*plant.friction"):
        parse_spec(raw)
    spec = parse_spec(_raw_with({"type": "table"}))  # a plant made on the command line (--coulomb)
    with pytest.raises(TankctlError, match="scenario.scene"):
        run(spec, progress=False, plant=plant_of(spec, {"friction": {"coulomb": 0.1}}))


def test_a_table_never_touched_is_said_and_not_measured(bridge):
    from tankctl.tools.sim.scene.report import contact_markdown

    base = fs.mujoco_spec(load_spec("panda_paper"), "proposed", False, STIFF, "lose")
    raw = copy.deepcopy(base.raw)
    raw["scenario"]["scene"]["gap"] = 0.5  # far below: the 10 N press never reaches it
    spec = parse_spec(raw)
    r = run(spec, progress=False)
    s = summarize_contact(r)
    assert not s.touched and s.fall_m is None and np.all(r.contact == 0.0)
    assert "never touched the table" in contact_markdown(spec, [s])


def test_simulate_writes_the_contact_table_figure_and_columns(tmp_path, bridge):
    from tankctl.tools.studies.simulate import simulate_all

    code, runs = simulate_all(str(EXAMPLE), "proposed", "generated", 1.0, tmp_path, False)
    assert code == 0
    text = (tmp_path / "results.md").read_text()
    assert "contact (table 1 cm below the probe" in text
    assert (tmp_path / "panda_press_contact.png").stat().st_size > 10_000
    header = next(line for line in (tmp_path / "panda_press_proposed_generated.csv").read_text().splitlines()
                  if not line.startswith("#"))
    assert header.endswith("contact_fx,contact_fy,contact_fz")
    assert np.load(tmp_path / "panda_press_proposed_generated.npz")["contact"].shape == (1000, 3)
