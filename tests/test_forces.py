"""Commanded forces (tools/docs/control-step.md, "Commanded forces"): a task's `force`, paid
by the tank on the proposed law, and what happens when the contact is lost.

- generated = numeric (1e-9 relative, measured ~1e-13) with forces, with and without moving
  set-points, on the Panda (classical, proposed, energy-budget mode) and the UR5 spec;
- force_NAME = 0, or a tank at E_min, is the law without the force, bit for bit;
- press 10 N on a table 1 cm below the Panda's TCP, remove the table at 2 s
  (tools/studies/forces.py), settled samples, storage rebuilt from the plant: the proposed
  law's S - S(0) - W_ext never rises above 1e-6 J (measured ~1e-13 J); on the table the
  force is 10 N within 0.5 N (measured 9.77 N: the spring's 0.2 N pulls back); after the
  loss it falls at most 6 cm (measured 3.9 cm) where the classical law with the same force
  falls more than 20 cm (measured 41.9 cm), with the force axis soft (20 N/m).
"""

from __future__ import annotations

import copy
from functools import lru_cache

import numpy as np
import pytest

from tankctl.errors import SpecError
from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, parse_spec
from tankctl.spec.model import diag_layout, params_layout
from tankctl.tools.audit import energy as en
from tankctl.tools.reference import NumericController
from tankctl.tools.studies import forces as fs
from tests.test_equivalence import SPECS, _rel, random_inputs

RTOL = 1e-9
PASSIVE_J = 1e-6


@lru_cache(maxsize=None)
def forced(key: str, method: str, soft: bool = False):
    return fs.force_spec(load_spec(SPECS[key]), method, soft)


@pytest.mark.parametrize("key,method,budget", [("panda_paper", "classical", False), ("panda_paper", "proposed", False),
                                               ("panda_paper", "proposed", True), ("ur5_mixed", "proposed", False)])
def test_generated_equals_numeric_with_forces(key, method, budget, bridge):
    spec = forced(key, method, soft=True)
    if budget:
        raw = copy.deepcopy(spec.raw)
        raw["tank"]["pays_setpoints"] = True
        raw["name"] += "_budget"
        spec = parse_spec(raw)
    gen, num = compiled_controller(spec), NumericController(spec)
    at = {s.name: s.offset for s in diag_layout(spec)}["force_valve"]
    rng = np.random.default_rng([41, len(key), len(method), budget])
    worst, faded = {"tau": 0.0, "state": 0.0, "diag": 0.0}, 0
    for k in range(100):
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        v = rng.normal(0.0, 0.3, gen.nxd_dot) if k % 2 else None
        a, b = gen.step(q, dq, xd, dt, state, xd_dot=v), num.step(q, dq, xd, dt, state, xd_dot=v)
        for name, x, y in zip(worst, a, b):
            worst[name] = max(worst[name], _rel(x, y))
        faded += a[2][at] < 1.0
    assert max(worst.values()) < RTOL, f"{spec.name}/{method}: {worst}"
    if method == "proposed":
        assert faded > 10  # the cases include a fading force (tanks near E_min)


def test_no_force_or_an_empty_tank_is_the_law_without_it(bridge):
    spec, base = forced("panda_paper", "proposed"), fs.force_spec(load_spec("panda_paper"), "proposed")
    raw = copy.deepcopy(spec.raw)
    for t in raw["tasks"]:
        t.pop("force", None)
    plain = parse_spec({**raw, "name": "panda_paper_unforced"})
    gen, ref = compiled_controller(spec), compiled_controller(plain)
    slots = {s.name: s for s in params_layout(spec)}
    name = next(n for n in slots if n.startswith("force_"))
    rng = np.random.default_rng(3)
    num = NumericController(spec)
    for k in range(20):
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        p = gen.default_params()
        if k % 2:  # no force commanded
            p[slots[name].offset:slots[name].offset + slots[name].size] = 0.0
        else:  # the tank at E_min: the force has faded
            state[0] = spec.tank.E_min
        p_plain = np.delete(p, np.arange(slots[name].offset, slots[name].offset + slots[name].size))
        a, b = gen.step(q, dq, xd, dt, state, params=p), ref.step(q, dq, xd, dt, state, params=p_plain)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert base.name == spec.name


def test_contact_loss_is_bounded_by_the_tank(bridge):
    runs = {}
    for method in ("classical", "proposed"):
        spec = forced("panda_paper", method, soft=True)
        runs[method] = en.simulate(spec, fs.table_scene(spec, fs.TABLES["stiff"], lose=True, wipe=False))
    prop, clas = runs["proposed"], runs["classical"]
    assert prop.diverged is None and prop.failures == 0
    R = en.residual(prop)
    assert R.max() <= PASSIVE_J and en.max_rise(R) <= PASSIVE_J, (R.max(), en.max_rise(R))
    k = int(round((fs.LOSS_S - 0.1) / prop.dt_s))
    assert abs(fs.table_force(prop)[k] - fs.FORCE_N) < 0.5  # pressing before the loss
    fall_p, top_p = fs.drop(prop)
    fall_c, top_c = fs.drop(clas)
    assert fall_p < 0.06 and fall_c > 0.2 and top_p < top_c, (fall_p, fall_c, top_p, top_c)
    assert prop.state_out[-1, 0] >= prop.spec.tank.E_min - 1e-12


@pytest.mark.parametrize("edit,match", [
    (lambda t: t.update(force=[1.0, 2.0]), "force"),
    (lambda t: t.update(force=[float("nan")]), "force"),
])
def test_bad_force_is_a_clear_error(edit, match):
    raw = copy.deepcopy(load_spec("panda_paper").raw)
    edit(raw["tasks"][1])
    with pytest.raises(SpecError, match=match):
        parse_spec(raw)


def test_previous_law_refuses_a_force():
    raw = copy.deepcopy(load_spec("panda_paper").raw)
    raw["tasks"][1]["force"] = [-10.0]
    raw["method"] = "previous"
    with pytest.raises(SpecError, match="previous"):
        parse_spec(raw)


@pytest.mark.parametrize("path,task,measured_mm", [("tools/examples/panda_press.yaml", "x1", 3.11),
                                                    ("tests/specs/xarm7_press.yaml", "xy", 12.6)])
def test_the_press_moves_the_higher_task_by_the_predicted_static_coupling(path, task, measured_mm, bridge):
    """The table's reaction is not projected: at rest the press moves the higher-priority xy
    task by e = -K^-1 F with F from the torque balance (tankctl.tools.sim.scene.coupling),
    whatever the pressing task's gains. Predicted = measured within 1 % at the end of the
    hold on the Panda (3.11 mm) and the xArm7 (9 N on a frictionless table: 12.6 mm); the
    contact report tabulates both."""
    from tankctl.spec.load import with_method
    from tankctl.tools.sim.loop import run
    from tankctl.tools.sim.scene.report import contact_markdown, summarize_contact

    spec = with_method(load_spec(path), "proposed")
    s = summarize_contact(run(spec, "generated", progress=False))
    pred, meas = s.coupling[task]
    assert meas == pytest.approx(measured_mm * 1e-3, rel=0.01)
    assert pred == pytest.approx(meas, rel=0.01)
    text = contact_markdown(spec, [s])
    assert "Static coupling" in text and f"| proposed | generated | {task} |" in text
