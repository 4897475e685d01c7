"""Runtime parameters (tools/docs/control-step.md, "Runtime parameters"): generated C against
the numeric reference with random parameter vectors and random stiffness-in-use states;
the check; what a failed check does; stiffness changes paid through the tank.

Tolerance 1e-9 relative to the largest entry of each vector, as tests/test_equivalence.py
(measured here: ~1e-13). The stiffness blend is a closed-form tangent step: a comparison
that rounds the other way in one backend (full change or not) would change the blend; it
did not happen in these seeded samples.
"""

from __future__ import annotations

import numpy as np
import pytest

from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, with_method
from tankctl.spec.model import default_params, diag_layout, params_layout, state_layout, xd_layout
from tankctl.tools.reference import NumericController
from tests.test_equivalence import SPECS, random_inputs

N_SAMPLES = 60
RTOL = 1e-9
METHODS = ["classical", "previous", "proposed"]


def _spd(rng, A0: np.ndarray) -> np.ndarray:
    """A random SPD matrix of A0's size and scale."""
    m = A0.shape[0]
    B = rng.normal(size=(m, m))
    return (0.3 * B @ B.T + np.eye(m)) * float(np.trace(A0)) / m * rng.uniform(0.3, 2.0)


def random_params(spec, rng) -> np.ndarray:
    """Every entry of the parameter vector drawn around the spec's value, valid."""
    p = default_params(spec)
    for s in params_layout(spec):
        v = np.array(s.default)
        if s.rule == "spd":
            m = int(round(np.sqrt(s.size)))
            v = _spd(rng, v.reshape(m, m)).reshape(-1)
        elif s.name.startswith("K_P_"):
            v = v * rng.uniform(0.0, 3.0)
        elif s.rule == "positive" and s.name != "E_min":
            v = v * rng.uniform(0.3, 2.5, s.size)
        elif s.rule == "unit":
            v = rng.uniform(0, 1, 1)
        elif s.name.startswith("rate_limit_"):
            v = rng.choice([0.0, rng.uniform(0.02, 1.0)], 1)
        elif s.name.startswith("time_constant_"):
            v = rng.choice([0.0, rng.uniform(0.001, 0.2)], 1)
        elif s.name == "E_min":
            v = v * rng.uniform(0.5, 1.0)
        elif s.name == "delta_alpha":
            v = rng.uniform(0.0, 0.3, 1)
        elif s.name == "singular_threshold":
            v = rng.uniform(1e-4, 1e-2, 1)
        elif s.name == "damping_limit":
            v = rng.choice([0.0, rng.uniform(0.2, 1.9)], 1)
        p[s.offset:s.offset + s.size] = v
    return p


def _part(spec, vec, name):
    s = {sl.name: sl for sl in state_layout(spec)}[name]
    return vec[s.offset:s.offset + s.size]


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("spec_key", ["panda_paper", "double_pendulum_paper", "ur5_mixed"])
def test_generated_equals_numeric_with_random_params(spec_key, method, bridge):
    spec = with_method(load_spec(SPECS[spec_key]), method)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([13, ["panda_paper", "double_pendulum_paper", "ur5_mixed"].index(spec_key),
                                 METHODS.index(method)])
    worst = {"tau": 0.0, "state": 0.0, "diag": 0.0}
    blends = []
    for _ in range(N_SAMPLES):
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        p = random_params(spec, rng)
        if method != "classical":  # a stiffness in use that differs from the request
            start = random_params(spec, rng)
            for t in spec.tasks:
                _part(spec, state, f"K_used_{t.name}")[:] = start[params_layout_slot(spec, f"K_{t.name}")]
                if t.saturation is not None:
                    _part(spec, state, f"saturation_used_{t.name}")[:] = start[params_layout_slot(spec, f"saturation_{t.name}")]
            state[0] = max(state[0], p[params_layout_slot(spec, "E_min")][0])
        held = num.desired_at_q(spec.q0 + rng.uniform(-0.2, 0.2, spec.n))
        for t, s in zip(spec.tasks, xd_layout(spec)):  # a shaped set-point away from xd
            _part(spec, state, f"setpoint_{t.name}")[:] = held[s.offset:s.offset + s.size]
        tau_g, st_g, d_g = gen.step(q, dq, xd, dt, state, params=p)
        tau_n, st_n, d_n = num.step(q, dq, xd, dt, state, params=p)
        worst["tau"] = max(worst["tau"], _rel(tau_g, tau_n))
        worst["state"] = max(worst["state"], _rel(st_g, st_n))
        worst["diag"] = max(worst["diag"], _rel(d_g, d_n))
        blends.append(d_n[[s.offset for s in diag_layout(spec) if s.name == "stiffness_blend"][0]])
    assert max(worst.values()) < RTOL, f"{spec_key}/{method}: worst relative errors {worst}"
    if method != "classical":  # the samples exercise partial blends and full changes
        assert min(blends) < 1.0 and max(blends) == 1.0, blends


def params_layout_slot(spec, name) -> slice:
    s = {sl.name: sl for sl in params_layout(spec)}[name]
    return slice(s.offset, s.offset + s.size)


# ----------------------------------------------------------------- the check

BAD = {  # name -> (entry, value or function of the vector), the first bad entry the check names
    "D not symmetric": ("D_x1", lambda v: [[30, 1], [0, 30]]),
    "K diagonal entry zero": ("K_x1", lambda v: [300, 0]),
    "D not positive definite": ("D_x1", lambda v: [[30, 40], [40, 30]]),
    "saturation zero": ("saturation_x2", lambda v: 0.0),
    "beta above 1": ("beta_x3", lambda v: 1.5),
    "E_max below E_min": ("E_max", lambda v: 0.5),
    "E_min zero": ("E_min", lambda v: 0.0),
    "negative rate limit": ("rate_limit_x4", lambda v: -0.1),
    "threshold too large": ("singular_threshold", lambda v: 0.6),
    "damping limit 2": ("damping_limit", lambda v: 2.0),
    "NaN": ("D_x4", lambda v: np.nan),
    "orientation k negative": ("K_x3", lambda v: -100.0),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_params_give_a_status_the_fallback_and_an_untouched_state(case, bridge):
    spec = load_spec("panda_paper")
    gen, num = compiled_controller(spec), NumericController(spec)
    name, value = BAD[case]
    slot = params_layout_slot(spec, name)
    p = default_params(spec)
    p[slot] = np.asarray(value(p[slot]), dtype=float).reshape(-1)
    code, msg = gen.check_params(p)
    index = [s.name for s in params_layout(spec)].index(name)
    assert code == index + 1 and msg.startswith(f"{name}:"), (code, msg)
    assert num.check_params(p) == (code, msg)
    q = spec.q0 + 0.1
    state = gen.init(spec.q0)
    before = state.copy()
    tau, diag = np.zeros(spec.n), np.full(gen.ndiag, 7.0)
    status = gen.step_raw(q, np.zeros(spec.n), gen.task_values(spec.q0), 1e-3, state, tau, diag, p)
    assert status == 7 and "check_params" in gen.status_string(status)
    np.testing.assert_array_equal(state, before)
    np.testing.assert_allclose(tau, num.kin.evaluate(q, np.zeros(spec.n)).g, rtol=1e-12, atol=1e-12)
    assert not diag.any()
    with pytest.raises(Exception, match=name):
        gen.params(p)


def test_params_by_name_and_null_are_the_spec(bridge):
    spec = load_spec("panda_paper")
    gen = compiled_controller(spec)
    np.testing.assert_array_equal(gen.default_params(), default_params(spec))
    p = gen.params(K_x2=200.0, D_x2=28.0, rate_limit_x1=0.1)
    assert p[params_layout_slot(spec, "K_x2")][0] == 200.0 and p[params_layout_slot(spec, "rate_limit_x1")][0] == 0.1
    with pytest.raises(Exception, match="unknown parameter 'K_x9'"):
        gen.params(K_x9=1.0)
    with pytest.raises(Exception, match="D_x1 takes a scalar, 2 per-axis values or a 2 x 2 matrix"):
        gen.params(D_x1=[3.0, 1.0, 2.0])
    assert list(gen.params(D_x1=3.0)[params_layout_slot(spec, "D_x1")]) == [3.0, 0.0, 0.0, 3.0]  # the spec's forms
    state = gen.init(spec.q0)
    xd = gen.task_values(spec.q0) + 0.01
    a = gen.step(spec.q0, np.zeros(spec.n), xd, 1e-3, state)
    b = gen.step(spec.q0, np.zeros(spec.n), xd, 1e-3, state, params=default_params(spec))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


# ----------------------------------------------------------------- paying for stiffness


def _diag(spec, d, name):
    s = {sl.name: sl for sl in diag_layout(spec)}[name]
    return d[s.offset:s.offset + s.size]


def test_raising_stiffness_is_paid_by_the_tank_and_waits_when_it_is_empty(bridge):
    """Proposed law at rest with a 3 cm error on x2 (unsaturated there: 100 N/m * 3 cm = 3 N
    < 15 N): K 100 -> 400 N/m costs 1/2 * 300 * 0.03^2 = 0.135 J, paid at once from 0.8 J
    above E_min; S is unchanged by it (1e-9 J allowed: rounding of J-sized sums). Then x2 to
    4000 N/m with a 200 N bound costs 1.62 J > what is left (0.665 J): a partial blend. Along
    this blend the spring never clips (k e <= bound), so V is linear in the blend and the
    tangent step is exact: the tank ends at E_min (1e-9 J: rounding) and the rest waits for
    the tank. Lowering the stiffness again stores the released energy."""
    spec = load_spec("panda_paper")
    gen = compiled_controller(spec)
    q, dq = spec.q0, np.zeros(spec.n)
    xd = gen.task_values(q)
    o = {s.name: s.offset for s in xd_layout(spec)}["x2"]
    xd[o] += 0.03
    state = gen.init(q)
    _, s0, d0 = gen.step(q, dq, xd, 1e-3, state)
    _, s1, d1 = gen.step(q, dq, xd, 1e-3, s0, params=gen.params(K_x2=400.0))
    assert _diag(spec, d1, "stiffness_blend")[0] == 1.0 and _diag(spec, d1, "stiffness_x2")[0] == 400.0
    assert abs((d0[3] - d1[3]) - 0.5 * 300 * 0.03**2) < 1e-9  # tank paid ΔV
    assert abs(d1[0] - d0[0]) < 1e-9  # S unchanged (both at rest, same q)
    _, s2, d2 = gen.step(q, dq, xd, 1e-3, s1, params=gen.params(K_x2=4000.0, saturation_x2=200.0))
    lam = _diag(spec, d2, "stiffness_blend")[0]
    assert 0.0 < lam < 1.0 and abs(d2[0] - d1[0]) < 1e-9
    assert abs(s2[0] - spec.tank.E_min) < 1e-9
    _, s3, d3 = gen.step(q, dq, xd, 1e-3, s2, params=gen.params(K_x2=4000.0, saturation_x2=200.0))
    assert _diag(spec, d3, "stiffness_x2")[0] < 4000.0 and s3[0] >= spec.tank.E_min
    # lowering it again releases energy into the tank (up to E_max)
    _, s4, d4 = gen.step(q, dq, xd, 1e-3, s3, params=gen.params(K_x2=100.0))
    assert _diag(spec, d4, "stiffness_x2")[0] == 100.0 and s4[0] > s3[0] and abs(d4[0] - d3[0]) < 1e-9


# ------------------------------------------------- the tangent step of a stiffness change

def _fd_slope(task, y, x_d, dK, dFbar, h=1e-6):
    """Central difference of V along K + l dK, saturation + l dFbar, at l = 0."""
    import dataclasses

    from tankctl.tools.reference import tasks as tk

    def V(lam):
        sat = None if task.saturation is None else task.saturation + lam * dFbar
        return tk.elastic(dataclasses.replace(task, K=task.K + lam * dK, saturation=sat), y, x_d)[1]
    return (V(h) - V(-h)) / (2 * h)


def _rot(axis, angle):
    from tankctl.tools.reference import so3
    return so3.exp(np.asarray(axis, float) / np.linalg.norm(axis) * angle)


@pytest.mark.parametrize("regime", ["position free", "position clipped", "joint clipped", "orientation free",
                                    "orientation clipped", "orientation beyond pi - theta*", "unsaturated"])
def test_potential_slope_is_the_derivative_of_the_potential(regime):
    """The reference's cost'(0) of a stiffness change (control-step.md, "Stiffness in use")
    equals a central difference of its own potentials, in every regime of the saturated
    springs (relative 1e-6: the difference's truncation and rounding with h = 1e-6)."""
    import dataclasses

    from tankctl.tools.reference import tasks as tk
    spec = load_spec("panda_paper")
    t = {tk_.name: tk_ for tk_ in spec.tasks}
    if regime.startswith("position"):
        task, x_d = t["x1"], np.zeros(2)  # K 300, bound 15: clipped beyond 5 cm
        y = np.array([0.03, -0.01]) if regime == "position free" else np.array([0.12, -0.02])
        dK, dF = np.diag([900.0, -100.0]), 10.0
    elif regime == "joint clipped":
        task, x_d, y, dK, dF = t["x4"], np.zeros(1), np.array([0.4]), np.array([[300.0]]), 5.0
    elif regime == "unsaturated":
        task = dataclasses.replace(t["x1"], saturation=None, K=np.array([[300.0, 20.0], [20.0, 200.0]]))
        x_d, y, dK, dF = np.zeros(2), np.array([0.2, -0.1]), np.array([[100.0, -10.0], [-10.0, 50.0]]), 0.0
    else:  # k 100, bound 10: theta* = 0.1002 rad
        task, x_d = t["x3"], np.eye(3)
        angle = {"orientation free": 0.05, "orientation clipped": 1.2, "orientation beyond pi - theta*": 3.1}[regime]
        y, dK, dF = _rot([1.0, 2.0, -0.5], angle), 200.0 * np.eye(3), 4.0
    slope = tk.potential_slope(task, y, x_d, dK, dF)
    fd = _fd_slope(task, y, x_d, dK, dF)
    assert abs(slope - fd) <= 1e-6 * max(abs(fd), 1e-3), (slope, fd)


def test_partial_change_of_a_clipped_spring_is_affordable_and_carries_over(bridge):
    """Panda, proposed law, at rest with a 1.2 rad orientation error (x3 clipped: k sin(1.2)
    = 93 Nm > 10 Nm): raising k 100 -> 1000 Nm/rad and the bound 10 -> 40 Nm costs more than
    the tank has. V is concave (not linear) along this blend, so the tangent step leaves part
    of the energy unspent: the tank pays cost(l) <= E - E_min (1e-12 J: rounding), S is
    unchanged (1e-9 J), and the next call carries the change on with what is left; after six
    calls the tank is within 1e-3 J of E_min (the rest waits for a refill); the generated C
    and the reference agree (1e-9)."""
    spec = load_spec("panda_paper")
    gen, num = compiled_controller(spec), NumericController(spec)
    q, dq = spec.q0, np.zeros(spec.n)
    xd = gen.task_values(q)
    o = {s.name: s.offset for s in xd_layout(spec)}["x3"]
    xd[o:o + 9] = (_rot([0.3, 1.0, 0.2], 1.2) @ xd[o:o + 9].reshape(3, 3)).reshape(-1)
    p = gen.params(K_x3=1000.0, saturation_x3=40.0)
    state = gen.init(q)
    _, state, d = gen.step(q, dq, xd, 1e-3, state)  # at the spec's springs
    blends, E_prev, S_prev = [], state[0], d[0]
    for _ in range(6):
        _, st_n, d_n = num.step(q, dq, xd, 1e-3, state, params=p)
        _, nxt, d = gen.step(q, dq, xd, 1e-3, state, params=p)
        assert _rel(nxt, st_n) < RTOL and _rel(d, d_n) < RTOL
        paid = E_prev - nxt[0]
        assert paid <= E_prev - spec.tank.E_min + 1e-12 and nxt[0] >= spec.tank.E_min - 1e-12
        assert abs(d[0] - S_prev) < 1e-9
        blends.append(_diag(spec, d, "stiffness_blend")[0])
        state, E_prev, S_prev = nxt, nxt[0], d[0]
    assert 0.0 < blends[0] < 1.0 and blends[1] > 0.0  # (measured: 0.021, then 1.9e-4 of the rest)
    assert _diag(spec, d, "stiffness_x3")[0] < 1000.0  # the tank could not pay all of it
    assert state[0] - spec.tank.E_min < 1e-3


@pytest.mark.parametrize("spec_key", ["panda_paper", "ur5_mixed"])
def test_a_raise_at_zero_error_completes_with_the_tank_at_E_min(spec_key, bridge):
    """At the set-point (xd = x(q)) every potential is exactly 0, the orientation's too
    (1 - cos computed as sin^2 / (1 + cos), not with the rounding of cos): a stiffness raise
    costs nothing and completes at once even with the tank at E_min (proposed law)."""
    spec = with_method(load_spec(SPECS[spec_key]), "proposed")
    gen, num = compiled_controller(spec), NumericController(spec)
    q, dq = spec.q0, np.zeros(spec.n)
    state = gen.init(q)
    state[0] = spec.tank.E_min
    p = default_params(spec)
    for s in params_layout(spec):  # every stiffness x 5
        if s.name.startswith("K_") and not s.name.startswith("K_P_"):
            p[s.offset:s.offset + s.size] *= 5.0
    for ctrl, xd in ((gen, gen.task_values(q)), (num, num.desired_at_q(q))):  # each its own x(q)
        _, st, d = ctrl.step(q, dq, xd, 1e-3, state, params=p)
        assert _diag(spec, d, "stiffness_blend")[0] == 1.0
        assert all(_diag(spec, d, f"V_{t.name}")[0] == 0.0 for t in spec.tasks)
        assert st[0] == spec.tank.E_min


@pytest.mark.parametrize("values, fragments", [
    ({"E_max": 0.5}, ["E_max: > E_min", "(got 0.5)"]),
    ({"beta_x3": float("nan")}, ["beta_x3: in [0, 1]", "(got nan)"]),
    ({"K_x2": "abc"}, ["K_x2 = 'abc' is not a number"]),
    ({"D_x3": [1.0, 2.0]}, ["D_x3 takes a scalar, 3 per-axis values or a 3 x 3 matrix (row-major), got 2"]),
    ({"rate_limit_x1": [0.1, 0.2]}, ["rate_limit_x1 takes 1 value, got 2"]),
    ({"K_nope": 1.0}, ["unknown parameter 'K_nope'", "valid: K_x1"]),
])
def test_params_by_name_refuse_bad_values_in_one_line(values, fragments, bridge):
    from tankctl.errors import TankctlError
    gen = compiled_controller(load_spec("panda_paper"))
    with pytest.raises(TankctlError) as info:
        gen.params(**values)
    text = str(info.value)
    assert "\n" not in text and all(f in text for f in fragments), text


def test_saturation_of_an_unsaturated_task_says_it_is_fixed_at_generation(bridge):
    from tankctl.errors import TankctlError
    gen = compiled_controller(load_spec(SPECS["ur5_mixed"]))
    with pytest.raises(TankctlError, match="not saturated: whether a task saturates is fixed at generation"):
        gen.params(saturation_j=10.0)
