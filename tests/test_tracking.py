"""Moving set-points (tools/docs/control-step.md, "Moving set-points"): NAME_track with the
set-points' velocities, and the energy-budget mode (`tank.pays_setpoints`).

- the dampers act on the rate relative to the set-point (the numeric law against springs
  evaluated here, the generated step against it);
- the energy-budget mode's generated step equals the numeric reference (1e-9 relative, as
  tests/test_equivalence.py; measured ~1e-14) on the paper's Panda and on the UR5 spec, with
  set-points that lag (the tank empty), velocities and random gains, and its tank update is
  E + dt P with no clamp at E_min; its fast path is the general kernel bit for bit where it
  applies (v = 0, the set-point in use = xd);
- a set-point faster than the robot in free space with gain changes: no rise (1e-6 J);
- a set-point that keeps running into a wall: with the budget mode and settled samples the
  storage rebuilt from the plant (tankctl.tools.audit.energy) never rises above the
  environment's work, S_k - S_0 - W_ext <= 1e-6 J at every sample and over every window,
  while the same run in the default mode gains the command's energy (> 0.1 J).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from tankctl.errors import SpecError
from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, parse_spec, with_method
from tankctl.spec.model import diag_layout, params_layout, state_layout, xd_layout
from tankctl.tools.audit import energy as en
from tankctl.tools.reference import NumericController
from tankctl.tools.studies.tracking import wall_scene
from tests.test_equivalence import SPECS, _rel, random_inputs
from tests.test_params import random_params

PASSIVE_J = 1e-6  # the bound on S - S_0 - W_ext with the set-point still pushing
RTOL = 1e-9


@lru_cache(maxsize=None)
def budget_spec(key: str, settle: bool = True):
    """The spec `key` (proposed law) in the energy-budget mode."""
    base = with_method(load_spec(SPECS[key]), "proposed")
    raw = dict(base.raw)
    raw["tank"] = {**raw["tank"], "pays_setpoints": True, "settle": settle}
    raw["name"] = f"{base.name}_budget{'_settled' if settle else ''}"
    return parse_spec(raw)


def _index(layout, name: str) -> int:
    return {s.name: s.offset for s in layout}[name]


def test_dampers_act_on_the_rate_relative_to_the_set_point():
    """With the set-points moving at the robot's own task rates the dampers see no rate: every
    task force is the spring's alone, F_i = F_K,i(x_i) (numeric law, checked against the
    springs evaluated here), and the generated step agrees with it."""
    from tankctl.tools.reference import tasks as tk

    spec = with_method(load_spec("panda_paper"), "classical")
    gen, num = compiled_controller(spec), NumericController(spec)
    q, dq = spec.q0 + 0.05, np.linspace(-0.3, 0.3, spec.n)
    xd = num.desired_at_q(spec.q0)
    snap = num.kin.evaluate(q, dq)
    v = np.concatenate([J @ dq for J in snap.J])
    d = num.details(q, dq, xd, 1e-3, num.init(q), xd_dot=v)
    for t, F, x, x_d in zip(d.sample.tasks, d.law.F, snap.x, d.sample.xd):
        np.testing.assert_allclose(F, tk.elastic(t, x, x_d)[0], rtol=0, atol=1e-9)
    assert _rel(gen.step(q, dq, xd, 1e-3, gen.init(q), xd_dot=v)[0], d.tau) < RTOL
    # and the damping braked the motion without v: the forces differ by D_i xdot_i
    d0 = num.details(q, dq, xd, 1e-3, num.init(q))
    assert max(np.abs(a - b).max() for a, b in zip(d.law.F, d0.law.F)) > 1.0


@pytest.mark.parametrize("key", ["panda_paper", "ur5_mixed"])
def test_budget_mode_generated_equals_numeric(key, bridge):
    spec = budget_spec(key, settle=key == "panda_paper")
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([23, len(key)])
    layout = diag_layout(spec)
    at, E_at, P_at = (_index(layout, n) for n in ("setpoint_advance", "tank_energy", "tank_power"))
    worst, lagged = {"tau": 0.0, "state": 0.0, "diag": 0.0}, 0
    for k in range(120):
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)  # the set-points in use: x(another q)
        xd_dot = rng.normal(0.0, 0.3, gen.nxd_dot) if k % 3 else None
        p = random_params(spec, rng) if k % 2 else None  # stiffness changes after the advance too
        a = gen.step(q, dq, xd, dt, state, params=p, xd_dot=xd_dot)
        b = num.step(q, dq, xd, dt, state, params=p, xd_dot=xd_dot)
        for name, x, y in zip(worst, a, b):
            worst[name] = max(worst[name], _rel(x, y))
        lagged += a[2][at] < 1.0
        # the tank's update is E + dt P: nothing held it up at E_min (that clamp would create energy)
        E, P = a[2][E_at], a[2][P_at]
        assert abs(a[1][0] - (E + dt * P)) <= 1e-12 * max(1.0, abs(E)), (k, a[1][0], E + dt * P)
    assert max(worst.values()) < RTOL, f"{key}: worst relative errors {worst}"
    assert 10 < lagged < 110, f"{lagged} of 120 samples lagged: the cases must include both"


def test_budget_mode_fast_path_is_the_general_step(bridge):
    spec = budget_spec("panda_paper")
    fast = compiled_controller(spec)
    general = compiled_controller(spec, flags=(f"-D{spec.name.upper()}_NO_FAST_PATH",))
    num = NumericController(spec)
    rng = np.random.default_rng(31)
    sp = [s for s in state_layout(spec) if s.name.startswith("setpoint_")]
    span = slice(sp[0].offset, sp[-1].offset + sp[-1].size)
    for k in range(20):
        q, dq, xd, dt, state = random_inputs(spec, fast, num, rng)
        if k % 2 == 0:  # the set-point in use is xd, and it does not move: the steady kernel
            state[span] = xd
        v = None if k % 2 == 0 else rng.normal(0.0, 0.2, fast.nxd_dot)
        for x, y in zip(fast.step(q, dq, xd, dt, state, xd_dot=v), general.step(q, dq, xd, dt, state, xd_dot=v)):
            assert np.array_equal(x, y)
    assert len(xd_layout(spec)) == len(sp)


def test_budget_mode_bounds_the_energy_a_set_point_pushes_into_a_wall(bridge):
    spec = budget_spec("panda_paper")
    scene = wall_scene(spec, speed=0.1, duration=3.0)  # 30 cm of set-point travel, 27 cm beyond the wall
    budget = en.simulate(spec, scene)
    assert budget.diverged is None and budget.failures == 0
    R = en.residual(budget)
    assert R.max() <= PASSIVE_J and en.max_rise(R) <= PASSIVE_J, (R.max(), en.max_rise(R))
    lag = budget.diag[:, _index(diag_layout(spec), "setpoint_advance")]
    assert lag.min() < 1.0  # the tank ran out: the set-point waited
    E = budget.state_out[:, 0]
    assert E.min() >= spec.tank.E_min - 1e-12
    # the same push in the default mode: the command's energy enters S unpaid
    default = load_spec("panda_paper")
    raw = dict(default.raw)
    raw["tank"] = {**raw["tank"], "settle": True}
    raw["name"] = "panda_paper_settled"
    free = en.simulate(parse_spec(raw), scene)
    assert (en.residual(free) + en.command_work(free)).max() > 0.1  # S - S(0) - W_ext
    # ... and it came through the command's port: net of W_cmd, settled, nothing is created
    assert en.max_rise(en.residual(free, net_of_plant=True)) <= PASSIVE_J
    # the energy delivered to the wall: bounded by the budget in one mode, not in the other
    assert -en.external_work(budget)[-1] < -en.external_work(free)[-1]


def test_budget_mode_never_creates_energy_with_a_fast_set_point_and_gain_changes(bridge):
    """Free space, x1's set-point at 0.4 m/s (the robot at times faster than it, so the
    dampers credit the tank), beta = 0.5, random stiffness changes every 0.25 s, settled
    samples: the storage rebuilt from the plant never rises (before the jump had to fit on its
    own and the stiffness change kept the damping work's reserve: 4.95e-4 J)."""
    import dataclasses

    spec = budget_spec("panda_paper")
    scene = dataclasses.replace(wall_scene(spec, speed=0.4, duration=2.0), elements=(), schedule_period_s=0.25,
                                schedule_seed=1)
    tr = en.simulate(spec, scene, beta=0.5)
    assert tr.diverged is None and tr.failures == 0
    R = en.residual(tr)
    assert R.max() <= PASSIVE_J and en.max_rise(R) <= PASSIVE_J, (R.max(), en.max_rise(R))


@pytest.mark.parametrize("method", ["previous", "classical"])
def test_pays_setpoints_is_refused_outside_the_proposed_law(method):
    raw = dict(load_spec("panda_paper").raw)
    raw["tank"] = {**raw["tank"], "pays_setpoints": True}
    raw["method"] = method
    with pytest.raises(SpecError, match=f"pays_setpoints.*{method}"):
        parse_spec(raw)


def test_params_layout_is_unchanged_by_the_budget_mode():
    a, b = load_spec("panda_paper"), budget_spec("panda_paper")
    assert [s.name for s in params_layout(a)] == [s.name for s in params_layout(b)]


def test_circle_is_tracked_with_the_set_point_velocity(bridge):
    """A 10 cm circle at 0.1 m/s (tools/studies/tracking.py), proposed law: the largest error
    while moving, with xd_dot / without it (the same moving xd): paper's Panda measured
    1.85 / 11.75 mm, the UR5 spec (circle in the x-z plane, against gravity) 5.66 / 14.35 mm.
    Bounds: 2.5 mm and 7 mm with it; without, at least twice as much."""
    from tankctl.tools.sim.loop import run
    from tankctl.tools.studies.tracking import circle_spec, tracking_error

    for key, bound in (("panda_paper", 2.5e-3), ("ur5_mixed", 7e-3)):
        spec = circle_spec(load_spec(SPECS[key]), 0.1, "proposed")
        with_v = tracking_error(run(spec, progress=False))
        without = tracking_error(run(spec, progress=False, feedforward=False))
        assert with_v < bound and without > 2.0 * with_v, (key, with_v, without)


@pytest.mark.parametrize("key", ["ur5_mixed", "panda_paper"])
def test_settled_default_mode_books_the_dampers_command_work(key, bridge):
    """Settled samples with a moving set-point in the default mode (the proposed law): the
    settlement books the dampers' share of the command's work as the user's input, so the
    tank neither pays nor refunds it. Audited from outside (S rebuilt from the plant): the
    largest rise of S - W_ext - W_cmd over any window <= 1e-6 J, W_cmd the command's work
    (diag command_power, held over each sample). Measured 0 J on both; before the booking
    5.3 mJ on the UR5 spec (the tank refunded the dampers' work and rose)."""
    base = load_spec(SPECS[key])
    spec = parse_spec({**base.raw, "tank": {**base.raw["tank"], "settle": True}}, source=f"{key} settled")
    i = next(k for k, t in enumerate(spec.tasks) if t.type == "position")
    v = [0.1] + [0.0] * (spec.tasks[i].dim - 1)
    scene = en.Scene("line", 1.5, (), xd_velocity={i: v}, move_until_s=1.0, frame=spec.tasks[i].frame)
    tr = en.simulate(spec, scene, compiled_controller(spec), beta=0.0, dt=spec.sample_time_s)
    power = tr.diag[:, {s.name: s.offset for s in diag_layout(spec)}["command_power"]]
    W_cmd = np.concatenate([[0.0], np.cumsum(power * spec.sample_time_s)[:-1]])
    # the port: the springs' share measured as S's jumps, the dampers' share held; the held
    # command_power misses the springs' share by dt^2 v^T K (v/2 - xdot) per sample (measured:
    # 5.1 % of W_cmd on the UR5, 6.3 % on the Panda; it is what made a settled default-mode
    # run look like it created energy)
    assert abs(en.command_work(tr)[-1] - W_cmd[-1]) <= 0.1 * abs(W_cmd[-1]) and W_cmd[-1] > 1e-3
    R = en.residual(tr, net_of_plant=True)  # S - S(0) - W_ext - W_cmd, net of the plant's error
    assert tr.diverged is None and tr.failures == 0
    assert en.max_rise(R) <= PASSIVE_J, en.max_rise(R)
    assert tr.state_probe[:, 0].max() <= spec.tank.E0 + 1e-12  # the tank does not pump up
