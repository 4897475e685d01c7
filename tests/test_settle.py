"""Settled samples (tank.settle, tools/docs/control-step.md): the tank pays the exact work of
the held torque, so on the exact-model plant, at every sample k (set-point changes excluded),

    S_{k+1} - S_k - W_ext,k = -Delta_k + unsettled_{k+1} + eps_k,

with Delta_k >= 0 (diag `dissipation` of call k), unsettled_{k+1} the part the tank could not
pay above E_min (diag of call k+1) and eps_k the plant's own integration error, measured here
independently of the controller from the log with Pinocchio:
eps_k = T_{k+1} - T_k - [tau_k^T (q_{k+1} - q_k) - (U(q_{k+1}) - U(q_k)) + W_ext,k].
The identity is algebra on the controller's side; only eps_k is left, so the tolerance of
every passivity check is max_k |eps_k| of that run plus a rounding floor, and eps shrinks as
(plant step)^4 with RK4 substeps (test below).

Cost: ~30 runs of 1-8 s simulated time with the generated backend, ~15-20 s in all.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from tankctl.errors import SpecError
from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, parse_spec, robot_for, with_method
from tankctl.spec.model import state_layout
from tankctl.tools.reference import NumericController
from tankctl.tools.sim import interaction as it
from tankctl.tools.sim.loop import run
from tankctl.tools.sim.metrics import setpoint_change_samples, storage_increments

SPECS = Path(__file__).parent / "specs"
STUDIES = {"panda_paper": "panda_paper", "double_pendulum_paper": "double_pendulum_paper",
           "panda_large_step": str(Path(__file__).parents[1] / "tools" / "examples" / "panda_large_step.yaml")}
METHODS = ("previous", "proposed")
# Rounding of the balance: S and the terms of eps are sums of O(10-100 J) numbers
# (tau^T q, U), so a double loses ~1e-14 J per term; 1e-11 J is ~100x that (measured: <= 4e-13 J).
ROUND_J = 1e-11


def settled(spec, on: bool = True):
    raw = spec.raw
    return parse_spec({**raw, "tank": {**raw["tank"], "settle": on}}, source=f"{spec.name} (settle {on})")


@lru_cache(maxsize=None)
def controller(key: str, method: str, on: bool):
    return compiled_controller(settled(with_method(load_spec(STUDIES[key]), method), on))


@lru_cache(maxsize=None)
def study(key: str, method: str, on: bool = True, substeps: int = 1):
    spec = settled(with_method(load_spec(STUDIES[key]), method), on)
    return run(spec, "generated", progress=False, controller=controller(key, method, on), substeps=substeps)


@lru_cache(maxsize=None)
def scene(name: str, method: str):
    spec = settled(with_method(load_spec("panda_paper"), method))
    return it.simulate(spec, it.scenes(spec)[name], controller=compiled_controller(spec))


def increments(r, tau_ext=None):
    """(dS_k - W_ext,k, eps_k, Delta_k, unsettled_{k+1}) per sample, set-point changes removed."""
    model = robot_for(r.spec.robot).model
    data = model.createData()
    T = np.array([0.5 * v @ (np.triu(M) + np.triu(M, 1).T) @ v
                  for M, v in ((pin.crba(model, data, q).copy(), v) for q, v in zip(r.q, r.dq))])
    U = np.array([pin.computePotentialEnergy(model, data, q) for q in r.q])
    dq = np.diff(r.q, axis=0)
    W_ext = np.zeros(len(dq)) if tau_ext is None else np.einsum("ij,ij->i", tau_ext[:-1], dq)
    eps = np.diff(T) - (np.einsum("ij,ij->i", r.tau[:-1], dq) - np.diff(U) + W_ext)
    keep = np.ones(len(dq), dtype=bool)
    keep[setpoint_change_samples(r) - 1] = False
    dS = np.diff(r.col("storage")) - W_ext
    return dS[keep], eps[keep], r.col("dissipation")[:-1][keep], r.col("unsettled")[1:][keep]


def check_balance(r, tau_ext=None):
    dS, eps, Delta, u = increments(r, tau_ext)
    assert np.all(Delta >= 0.0) and np.all(u >= 0.0)
    residual = dS + Delta - u - eps
    assert np.abs(residual).max() < ROUND_J, f"balance off by {np.abs(residual).max():.3g} J"
    tol = np.abs(eps).max() + ROUND_J
    paid = u == 0.0  # the tank could pay: passive at this sample up to the plant's error
    assert dS[paid].max(initial=0.0) <= tol, f"S rose by {dS[paid].max():.3g} J > {tol:.3g} J"
    E = r.col("tank_energy")
    assert E.min() >= r.spec.tank.E_min
    return dS, tol


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("key", list(STUDIES))
def test_studies_settle_exactly(key, method, bridge):
    check_balance(study(key, method))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", ("wall", "spring", "pulse"))
def test_interaction_scenes_settle_exactly(name, method, bridge):
    ir = scene(name, method)
    check_balance(ir.run, ir.tau_ext)


@pytest.mark.parametrize("method", METHODS)
def test_large_step_rise_is_gone(method, bridge):
    """Without settling S rises right after the step, by 3.6e-4 J (proposed) and 3.3e-6 J
    (previous, whose x_hat follows the mid-sample velocity); settled it never rises
    beyond the plant's integration error (measured: 0 J, tolerance ~1e-10 J)."""
    before = storage_increments(study("panda_large_step", method, on=False)).max()
    after, tol = check_balance(study("panda_large_step", method))
    assert before > 1e4 * tol, f"before {before:.3g} J, tolerance {tol:.3g} J"
    assert after.max() <= tol


def test_integration_error_shrinks_with_the_plant_step(bridge):
    """RK4: eps per sample ~ h^5 per plant step, s substeps -> h^5 / s^4 (x16 per halving;
    measured 7.5e-11 -> 4.7e-12 -> 3.3e-13 J at 1, 2, 4 substeps)."""
    eps = [np.abs(increments(study("panda_large_step", "proposed", substeps=s))[1]).max() for s in (1, 2, 4)]
    assert eps[0] > 8 * eps[1] > 64 * eps[2], eps
    for s in (2, 4):
        check_balance(study("panda_large_step", "proposed", substeps=s))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("key", ("panda_paper", "double_pendulum_paper", "ur5_mixed"))
def test_generated_equals_numeric_settled(key, method, bridge):
    """Random states that hold a real previous call (a numeric step at a nearby q), tanks at and
    above E_min; 1e-9 relative to each output's largest entry as in test_equivalence.py."""
    path = STUDIES.get(key, str(SPECS / f"{key}.yaml"))
    spec = settled(with_method(load_spec(path), method))
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([len(key), METHODS.index(method)])
    worst = 0.0
    for _ in range(60):
        q, dq = spec.q0 + rng.uniform(-0.6, 0.6, spec.n), rng.normal(0.0, 1.0, spec.n)
        xd = num.desired_at_q(spec.q0 + rng.uniform(-0.4, 0.4, spec.n))
        dt = float(rng.choice([1e-3, 5e-3]))
        state = num.init(spec.q0)
        state[0] = rng.uniform(spec.tank.E_min, spec.tank.E_max)
        _, state, _ = num.step(q - dt * dq + rng.normal(0.0, 1e-3, spec.n), dq, xd, dt, state)
        state[0] = rng.choice([state[0], spec.tank.E_min, spec.tank.E_min + 1e-6])
        for a, b in zip(gen.step(q, dq, xd, dt, state), num.step(q, dq, xd, dt, state)):
            worst = max(worst, np.abs(a - b).max() / max(np.abs(b).max(), 1e-12))
    assert worst < 1e-9


def test_settle_must_be_a_boolean():
    raw = load_spec("panda_paper").raw
    with pytest.raises(SpecError, match="tank.settle"):
        parse_spec({**raw, "tank": {**raw["tank"], "settle": "yes"}})


@pytest.mark.parametrize("method", METHODS)
def test_first_call_settles_nothing_and_empty_tank_reports(method, bridge):
    """After init nothing is settled; with the tank at its reserve floor (1 - tank.reserve)
    E_min a positive settlement beyond the sample's own dissipation is paid by softening the
    springs (E stays at the floor, K_used drops, nothing unsettled while the springs hold
    energy) and a negative one is refunded; at E_min the reserve pays it (E below E_min)."""
    spec = settled(with_method(load_spec("panda_paper"), method))
    gen, num = controller("panda_paper", method, True), NumericController(spec)
    slots = {s.name: s.offset for s in state_layout(spec)}
    k_used = [slots[f"K_used_{t.name}"] for t in spec.tasks]
    q, dq = spec.q0.copy(), np.zeros(spec.n)
    xd = num.desired_at_q(spec.q0 + 0.05)
    _, state, diag = gen.step(q, dq, xd, 1e-3, gen.init(q))
    assert diag[-3] == 0.0 and diag[-2] == 0.0 and state[slots["settle_ready"]] == 1.0
    rng, seen = np.random.default_rng(3), set()
    floor = (1.0 - spec.tank.reserve) * spec.tank.E_min
    for k in range(40):
        st = state.copy()
        st[0] = floor
        q1 = q + rng.normal(0.0, 1e-3, spec.n)
        _, st1, d = gen.step(q1, dq, xd, 1e-3, st)
        settled_J, unsettled_J = d[-3], d[-2]
        E_used = d[3]  # diag tank_energy: the settled E of this call
        assert unsettled_J == pytest.approx(0.0, abs=1e-15)  # the springs hold ~0.1 J: they pay
        if settled_J < 0.0:
            assert E_used == pytest.approx(floor - settled_J, abs=1e-15)
            seen.add("refund")
        elif np.any(st1[k_used] < st[k_used]):
            assert settled_J == 0.0 and E_used == floor
            seen.add("springs")
        st[0] = spec.tank.E_min  # the same sample with the tank at E_min: the reserve pays
        _, st2, d2 = gen.step(q1, dq, xd, 1e-3, st)
        if d2[-3] > 0.0:
            assert d2[3] == pytest.approx(spec.tank.E_min - d2[-3], abs=1e-15) and d2[3] >= floor
            assert np.array_equal(st2[k_used], st[k_used])  # the springs keep their stiffness
            seen.add("reserve")
    assert seen == {"springs", "refund", "reserve"}
