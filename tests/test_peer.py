"""The benchmark's C++ peer (tools/peer) against the generated controller, step by step.

The peer is the same law written by hand on Pinocchio's numeric algorithms; the benchmark
compares the two, so they must compute the same step. 200 seeded random samples per spec
and method (tests/test_equivalence.py's sampling: valve band, E_min, saturated springs,
long steps for the guard), with the spec's values (the peer's step gets NULL) and with
random runtime parameter vectors (tests/test_params.py's sampling: SPD gains, bounds,
betas, tank bounds, shaping; springs in use that differ from the requested ones, tanks at
and near E_min, so that stiffness changes are partial). Tolerance 1e-9 relative to the
largest entry of each vector: the two evaluate the same formulas in a different order, so
they differ by rounding only (measured ~1e-13); a wrong branch or term is O(1).
Also checked: the peer never allocates on the heap inside the step (it counts and
reports), and it refuses a bad parameter vector like the generated C (status, fallback
torque, state untouched). The peer is compiled once per environment (~3-6 min, ~4 GB
peak; cached like the bridge).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec
from tankctl.tools.peer import build_peer, run_peer_bench, run_peer_check

from .conftest import uncaptured
from tankctl.spec.model import default_params, diag_layout, params_layout, state_layout, xd_layout
from tankctl.tools.reference import NumericController
from tests.test_equivalence import SPECS, random_inputs
from tests.test_params import BAD, random_params

N_SAMPLES = 200
RTOL = 1e-9
# Inside the singularity valve's blend (eps < rho < 2 eps) J M^-1 J^T is ill-conditioned
# and rounding is amplified: generated, numeric reference and peer all differ there by up
# to ~2e-8 (measured; tests/test_singular.py allows 1e-8 between generated and numeric).
RTOL_BLEND = 1e-7
METHODS = ["classical", "previous", "proposed"]


@pytest.fixture(scope="session")
def peer(request):
    with uncaptured(request):
        return build_peer(stream=sys.stderr)


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("spec_key", list(SPECS))
def test_peer_equals_generated(spec_key, method, bridge, peer):
    spec = load_spec(SPECS[spec_key]).with_method(method)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([7, list(SPECS).index(spec_key), METHODS.index(method)])
    samples = [random_inputs(spec, gen, num, rng) for _ in range(N_SAMPLES)]
    worst = _worst_vs_generated(spec, gen, samples)
    assert max(worst.values()) < RTOL, f"{spec_key}/{method}: worst relative errors {worst}"


def _rho(num, q):
    from tankctl.tools.reference import singular

    snap = num.kin.evaluate(q, np.zeros_like(q))
    return singular.conditioning(snap.M, snap.J)


def _near_singular(spec, num, q, target):
    """q with its elbow (Panda q4, pendulum q2) moved so that rho = target (bisection)."""
    j = 1 if spec.n == 2 else 3
    lo, hi = 0.0, 0.5
    q = q.copy()
    q[j] = hi
    if _rho(num, q) < target:
        return None
    for _ in range(60):
        q[j] = 0.5 * (lo + hi)
        lo, hi = (q[j], hi) if _rho(num, q) < target else (lo, q[j])
    return q


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("spec_key", ["panda_paper", "double_pendulum_paper"])
def test_peer_near_singular_cedes_like_generated(spec_key, method, bridge, peer):
    """Singular (sigma = 0) and in the valve's blend (0 < sigma < 1): same step as generated."""
    spec = load_spec(SPECS[spec_key]).with_method(method)
    gen, num = compiled_controller(spec), NumericController(spec)
    eps = spec.singular_threshold
    rng = np.random.default_rng([11, METHODS.index(method)])
    samples = []
    while len(samples) < 60:
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        target = [0.0, 0.5 * eps, 1.3 * eps, 1.7 * eps][len(samples) % 4]
        q = _near_singular(spec, num, q, target) if target else q.copy()
        if q is None:
            continue
        if not target:
            q[1 if spec.n == 2 else 3] = 0.0  # exactly straight
        samples.append((q, dq, xd, dt, state))
    out = run_peer_check(spec, samples, with_diag=True)
    sigmas = []
    for s, (tau_p, st_p, d_p) in zip(samples, out):
        tau_g, st_g, d_g = gen.step(*s)
        sigmas.append(d_g[8])
        err = max(_rel(tau_p, tau_g), _rel(st_p, st_g), _rel(d_p, d_g))
        assert err < (RTOL_BLEND if 0 < d_g[8] < 1 else RTOL), (err, d_p[7:9], d_g[7:9])
    assert sum(0 < x < 1 for x in sigmas) >= 20 and sum(x == 0 for x in sigmas) >= 20, sigmas


def test_peer_dynamic_size_fallback(bridge, peer, monkeypatch):
    """The dynamic-size Eigen path (robots with n not in {2, 6, 7}) computes the same step."""
    monkeypatch.setenv("TANKCTL_PEER_DYNAMIC", "1")
    spec = load_spec(SPECS["ur5_mixed"])
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng(5)
    samples = [random_inputs(spec, gen, num, rng) for _ in range(50)]
    for s, (tau_p, st_p, d_p) in zip(samples, run_peer_check(spec, samples, with_diag=True)):
        tau_g, st_g, d_g = gen.step(*s)
        assert max(_rel(tau_p, tau_g), _rel(st_p, st_g), _rel(d_p, d_g)) < RTOL


def test_peer_bench_reports_times(peer):
    spec = load_spec("double_pendulum_paper")
    rng = np.random.default_rng(3)
    num = NumericController(spec)
    samples = [random_inputs(spec, num, num, rng) for _ in range(20)]
    res = run_peer_bench(spec, samples, calls=2000)
    assert 0 < res["median_us"] <= res["p99_us"]


@pytest.mark.parametrize("method", ["previous", "proposed"])
@pytest.mark.parametrize("spec_key", list(SPECS))
def test_peer_equals_generated_settled(spec_key, method, bridge, peer):
    """tank.settle on: states that hold a real previous call (a generated step at a nearby
    q), tanks above, at and just over E_min, so the settlement is paid, refunded and cut;
    every other sample with random parameter vectors (another one at the previous call, so
    the settled springs, the change and the shaping all differ from the spec's)."""
    from tankctl.spec.load import parse_spec

    raw = load_spec(SPECS[spec_key]).with_method(method).raw
    spec = parse_spec({**raw, "tank": {**raw["tank"], "settle": True}}, source=f"{spec_key} settled")
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([11, list(SPECS).index(spec_key), METHODS.index(method)])
    samples = []
    for k in range(60):
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        before, now = (random_params(spec, rng), random_params(spec, rng)) if k % 2 else (None, None)
        E_min, E_min_before = (spec.tank.E_min if v is None else v[_slot(params_layout(spec), "E_min")][0]
                               for v in (now, before))
        state[0] = max(state[0], E_min_before)
        _, state, _ = gen.step(q - dt * dq + rng.normal(0.0, 1e-3, spec.n), dq, xd, dt, state, params=before)
        state[0] = rng.choice([max(state[0], E_min), E_min, E_min + 1e-6])
        samples.append((q, dq, xd, dt, state) if now is None else (q, dq, xd, dt, state, now))
    worst = 0.0
    for s, outs in zip(samples, run_peer_check(spec, samples, with_diag=True)):
        worst = max(worst, *(_rel(a, b) for a, b in zip(outs, gen.step(*s))))
    assert worst < RTOL, f"{spec_key}/{method}: worst relative error {worst:.3g}"


@pytest.mark.parametrize("method,settle", [("classical", False), ("previous", True), ("proposed", False),
                                           ("proposed", True)])
def test_peer_equals_generated_with_limits_acting(method, settle, bridge, peer):
    """limits (barrier, torque and rate clips) all acting, as in tests/test_limits.py; the
    previous command and a settled previous call are random or real, tanks at and above E_min."""
    from tests.test_limits import ACTING, paper, with_limits

    spec = with_limits(paper(), ACTING, method, settle if method != "classical" else None)
    gen = compiled_controller(spec)
    num = NumericController(spec)
    rng = np.random.default_rng([15, METHODS.index(method), int(settle)])
    samples = []
    for k in range(N_SAMPLES):
        p = random_params(spec, rng) if k % 2 else None  # limits are spec constants, the rest is not
        q = spec.q0 + rng.uniform(-0.4, 0.4, spec.n)
        dq = rng.normal(0.0, 1.0, spec.n)
        xd = num.desired_at_q(spec.q0 + rng.uniform(-0.3, 0.3, spec.n))
        state = gen.init(spec.q0)
        if settle:  # a real previous call at a nearby q
            _, state, _ = gen.step(q - 1e-3 * dq, dq, xd, 1e-3, state, params=p)
        state[-spec.n:] += rng.normal(0.0, 3.0, spec.n)  # tau_command: a previous command
        if method != "classical":
            E_min = spec.tank.E_min if p is None else p[_slot(params_layout(spec), "E_min")][0]
            state[0] = rng.choice([E_min, E_min + 0.01, 5.0, spec.tank.E_max])
        samples.append((q, dq, xd, 1e-3, state) if p is None else (q, dq, xd, 1e-3, state, p))
    worst = _worst_vs_generated(spec, gen, samples)
    assert max(worst.values()) < RTOL, f"limits/{method}: worst relative errors {worst}"


def _worst_vs_generated(spec, gen, samples) -> dict:
    """Largest relative difference of tau, state and diag, peer against generated, over the samples."""
    worst = {"tau": 0.0, "state": 0.0, "diag": 0.0}
    for s, outs in zip(samples, run_peer_check(spec, samples, with_diag=True)):
        for key, p, g in zip(worst, outs, gen.step(*s)):
            worst[key] = max(worst[key], _rel(p, g))
    return worst


# ----------------------------------------------------------------- runtime parameters

PARAM_SPECS = ["panda_paper", "double_pendulum_paper", "ur5_mixed"]


def _slot(slots, name) -> slice:
    s = {sl.name: sl for sl in slots}[name]
    return slice(s.offset, s.offset + s.size)


def random_tuned_sample(spec, gen, num, rng):
    """(q, dq, xd, dt, state, params): random params; tank laws: springs in use drawn
    apart from the requested ones and tanks at, near or above the params' E_min; a shaped
    set-point held away from xd."""
    q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
    p = random_params(spec, rng)
    st, pr = state_layout(spec), params_layout(spec)
    if spec.method != "classical":
        start = random_params(spec, rng)
        for t in spec.tasks:
            state[_slot(st, f"K_used_{t.name}")] = start[_slot(pr, f"K_{t.name}")]
            if t.saturation is not None:
                state[_slot(st, f"saturation_used_{t.name}")] = start[_slot(pr, f"saturation_{t.name}")]
        E_min = p[_slot(pr, "E_min")][0]
        state[0] = rng.choice([max(state[0], E_min), E_min, E_min + 1e-3, E_min + 0.05])
    held = num.desired_at_q(spec.q0 + rng.uniform(-0.2, 0.2, spec.n))
    for t, s in zip(spec.tasks, xd_layout(spec)):
        state[_slot(st, f"setpoint_{t.name}")] = held[s.offset:s.offset + s.size]
    return q, dq, xd, dt, state, p


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("spec_key", PARAM_SPECS)
def test_peer_equals_generated_with_random_params(spec_key, method, bridge, peer):
    spec = load_spec(SPECS[spec_key]).with_method(method)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([17, PARAM_SPECS.index(spec_key), METHODS.index(method)])
    samples = [random_tuned_sample(spec, gen, num, rng) for _ in range(N_SAMPLES)]
    worst = _worst_vs_generated(spec, gen, samples)
    print(f"{spec_key}/{method}: worst relative differences {worst}")
    assert max(worst.values()) < RTOL, f"{spec_key}/{method}: worst relative errors {worst}"
    blend = _slot(diag_layout(spec), "stiffness_blend").start
    blends = [gen.step(*s[:5], params=s[5])[2][blend] for s in samples]
    if method != "classical":  # partial blends and full changes both happen
        assert sum(b < 1.0 for b in blends) >= 10 and max(blends) == 1.0, blends


@pytest.mark.parametrize("case", list(BAD))
def test_peer_refuses_bad_params_like_generated(case, bridge, peer):
    """A vector that fails the check: status 7, g(q), state untouched, diag zero (as the
    generated C); likewise a tank below the params' E_min (4) and dt = 0 (3)."""
    spec = load_spec("panda_paper")
    gen = compiled_controller(spec)
    name, value = BAD[case]
    p = default_params(spec)
    sl = _slot(params_layout(spec), name)
    p[sl] = np.asarray(value(p[sl]), dtype=float).reshape(-1)
    q, dq, xd = spec.q0 + 0.1, np.full(spec.n, 0.2), gen.task_values(spec.q0)
    good = default_params(spec)
    low = gen.init(spec.q0)
    low[0] = 0.5 * good[_slot(params_layout(spec), "E_min")][0]
    cases = [(q, dq, xd, 1e-3, gen.init(spec.q0), p), (q, dq, xd, 1e-3, low, good),
             (q, dq, xd, 0.0, gen.init(spec.q0), good)]
    for (q_, dq_, xd_, dt, state, par), (tau_p, st_p, d_p, status) in zip(
            cases, run_peer_check(spec, cases, with_diag=True, with_status=True)):
        st_g, tau_g, d_g = state.copy(), np.zeros(spec.n), np.full(gen.ndiag, 7.0)
        code = gen.step_raw(q_, dq_, xd_, dt, st_g, tau_g, d_g, par)
        assert status == code and code in (3, 4, 7), (status, code)
        np.testing.assert_array_equal(st_p, state)
        np.testing.assert_array_equal(st_g, state)
        assert _rel(tau_p, tau_g) < 1e-12 and not d_p.any() and not d_g.any()


@pytest.mark.parametrize("method", METHODS)
def test_peer_null_params_are_the_spec(method, bridge, peer):
    """The peer's step with NULL (its defaults, built from the config) and with the spec's
    vector (NAME_default_params, as the bench passes it) computes bit-identical steps; the
    spec shapes two set-points, so every kind of default is in the vector."""
    from tankctl.spec.load import parse_spec

    raw = load_spec(SPECS["ur5_mixed"]).with_method(method).raw
    tasks = [{**raw["tasks"][0], "shaping": {"rate_limit": 0.2, "time_constant": 0.05}},
             {**raw["tasks"][1], "shaping": {"rate_limit": 0.5}}, *raw["tasks"][2:]]
    spec = parse_spec({**raw, "tasks": tasks}, source="ur5_mixed shaped")
    gen, num = compiled_controller(spec), NumericController(spec)
    np.testing.assert_array_equal(gen.default_params(), default_params(spec))
    rng = np.random.default_rng([19, METHODS.index(method)])
    samples = [random_inputs(spec, gen, num, rng) for _ in range(30)]
    null = run_peer_check(spec, samples, with_diag=True, with_status=True)
    given = run_peer_check(spec, [s + (default_params(spec),) for s in samples], with_diag=True, with_status=True)
    for a, b in zip(null, given):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    worst = _worst_vs_generated(spec, gen, samples)  # and both are the generated step
    assert max(worst.values()) < RTOL, worst


@pytest.mark.parametrize("method", ["previous", "proposed"])
def test_peer_fast_path_is_the_general_step_bit_for_bit(method, bridge, peer, monkeypatch):
    """With the requested springs in use the peer skips the stiffness change (as the
    generated C's fast path); forced through it (TANKCTL_PEER_NO_FAST_PATH) every output is
    the same bit for bit: spec values, and random vectors whose springs are already in use."""
    spec = load_spec(SPECS["ur5_mixed"]).with_method(method)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([23, METHODS.index(method)])
    st, pr = state_layout(spec), params_layout(spec)
    samples = []
    for k in range(40):
        s = random_tuned_sample(spec, gen, num, rng)
        state, p = s[4], s[5]
        for t in spec.tasks:  # the requested springs are in use already
            state[_slot(st, f"K_used_{t.name}")] = p[_slot(pr, f"K_{t.name}")]
            if t.saturation is not None:
                state[_slot(st, f"saturation_used_{t.name}")] = p[_slot(pr, f"saturation_{t.name}")]
        samples.append(s if k % 2 else random_inputs(spec, gen, num, rng))
    fast = run_peer_check(spec, samples, with_diag=True, with_status=True)
    monkeypatch.setenv("TANKCTL_PEER_NO_FAST_PATH", "1")
    general = run_peer_check(spec, samples, with_diag=True, with_status=True)
    for a, b in zip(fast, general):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    worst = _worst_vs_generated(spec, gen, samples)
    assert max(worst.values()) < RTOL, worst
