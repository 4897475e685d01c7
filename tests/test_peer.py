"""The benchmark's C++ peer (tools/bench/peer) against the generated controller, step by step.

The peer is the same law written by hand on Pinocchio's numeric algorithms; the benchmark
compares the two, so they must compute the same step. 200 seeded random samples per spec
and method (tests/test_equivalence.py's sampling: valve band, E_min, saturated springs,
long steps for the guard), with the spec's values (the peer's step gets NULL) and with
random runtime parameter vectors (tests/test_params.py's sampling: SPD gains, bounds,
betas, tank bounds, shaping; springs in use that differ from the requested ones, tanks at
and near E_min, so that stiffness changes are partial). Tolerance 1e-9 relative to the
largest entry of each vector: the two evaluate the same formulas in a different order, so
they differ by rounding only (measured ~1e-13); a wrong branch or term is O(1).
Cases built so that the new accounting acts (control-step.md, "Limits" and "Stiffness in
use"): a clipping the springs pay by softening (and, where they are spent, the command fitted
to what is left and the rest unaccounted), a settlement shortfall the springs pay before the
law, and per-task stiffness changes where a release pays raises at an empty tank.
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
from tankctl.spec.load import load_spec, with_method
from tankctl.spec.model import default_params, diag_layout, params_layout, state_layout, xd_layout
from tankctl.tools.bench.peer import build_peer, run_peer_bench, run_peer_check
from tankctl.tools.reference import NumericController
from tests.test_equivalence import SPECS, random_inputs
from tests.test_params import BAD, random_params

from .conftest import uncaptured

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
    spec = with_method(load_spec(SPECS[spec_key]), method)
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
    spec = with_method(load_spec(SPECS[spec_key]), method)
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


@pytest.mark.parametrize("method", METHODS)
def test_the_sampled_limit_of_tau_mu_acts_alike_in_all_three(method, bridge, peer):
    """Near a singular hierarchy with the valve open (rho 2.2-4 eps, sigma = 1) and at speed,
    tau_mu is limited for the sampled loop (control-step.md, "Near singularities": dt ||tau_mu||_M^-1
    <= c_mu ||dq||_M): generated, numeric reference and peer compute the same step while the
    limit acts (s_mu 0.3-0.8 by construction: dq scaled from the unscaled tau_mu, which is
    quadratic in dq), and the limited tau_mu still does no work."""
    from tankctl.tools.reference import singular

    spec = with_method(load_spec(SPECS["panda_paper"]), method)
    gen, num = compiled_controller(spec), NumericController(spec)
    eps = spec.singular_threshold
    rng = np.random.default_rng([13, METHODS.index(method)])
    samples, scales = [], []
    while len(samples) < 40:
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        q = _near_singular(spec, num, q, rng.uniform(2.2, 4.0) * eps)
        if q is None:
            continue
        snap, hier = num.parts(q, dq)
        omega = np.sqrt(hier.tau_mu @ np.linalg.solve(snap.M, hier.tau_mu) / (dq @ snap.M @ dq))  # at |dq| as drawn
        target = rng.uniform(0.3, 0.8)  # s_mu = c_mu / (dt omega lam): omega grows as lam
        lam = singular.C_MU / (dt * omega * target)
        dq = lam * dq
        snap, hier = num.parts(q, dq)
        s_mu = singular.coupling_scale(hier.tau_mu, snap.M, dq, dt)
        assert abs(s_mu - target) < 1e-6 * target and abs(dq @ hier.tau_mu) <= 1e-9 * np.abs(hier.tau_mu).max() * np.abs(dq).max()
        samples.append((q, dq, xd, dt, state))
        scales.append(s_mu)
    out = run_peer_check(spec, samples, with_diag=True)
    worst = {"peer": 0.0, "numeric": 0.0}
    for s, (tau_p, st_p, d_p) in zip(samples, out):
        tau_g, st_g, d_g = gen.step(*s)
        tau_n, st_n, d_n = num.step(*s)
        worst["peer"] = max(worst["peer"], _rel(tau_p, tau_g), _rel(st_p, st_g), _rel(d_p, d_g))
        worst["numeric"] = max(worst["numeric"], _rel(tau_n, tau_g), _rel(st_n, st_g))
    assert max(worst.values()) < RTOL_BLEND, worst
    assert min(scales) < 0.35 and max(scales) > 0.75, scales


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

    raw = with_method(load_spec(SPECS[spec_key]), method).raw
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


@pytest.mark.parametrize("spec_key", ["ur5_mixed", "panda_paper"])
def test_the_previous_law_never_draws_the_reserve(spec_key, bridge, peer):
    """Settled previous law with the tank in the reserve below E_min (always inactive there):
    its P can be negative (the dampers' negative power is booked), but the law never takes E
    below where it is (only the settlements draw on the reserve), so the next call never
    meets a tank below the floor; generated, numeric and peer agree. Without the rule, E sank
    by dt |P| per sample (the review's finding: ERR_BAD_STATE after a long contact)."""
    from tankctl.spec.load import parse_spec

    raw = with_method(load_spec(SPECS[spec_key]), "previous").raw
    spec = parse_spec({**raw, "tank": {**raw["tank"], "settle": True}}, source=f"{spec_key} settled")
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([17, list(SPECS).index(spec_key)])
    E_min, floor = spec.tank.E_min, (1.0 - spec.tank.reserve) * spec.tank.E_min
    samples, drops = [], 0
    for _ in range(60):
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        _, state, _ = gen.step(q - dt * dq + rng.normal(0.0, 1e-3, spec.n), dq, xd, dt, state)
        state[0] = rng.uniform(floor, E_min)  # in the reserve
        samples.append((q, dq, xd, dt * rng.choice([1.0, 10.0]), state))  # long steps: more reversals
    for s, (tau_p, st_p, d_p) in zip(samples, run_peer_check(spec, samples, with_diag=True)):
        tau_g, st_g, d_g = gen.step(*s)
        E_settled = d_g[3]  # diag tank_energy: the tank after the settlement, which the law starts from
        # a settlement may refund above E_min; then the law may draw down to E_min, no further
        assert st_g[0] >= min(E_settled, E_min) - 1e-12 and st_g[0] >= floor - 1e-12, (st_g[0], E_settled)
        drops += E_settled < E_min and d_g[6] < 0.0  # in the reserve with P < 0: not booked from it
        assert max(_rel(tau_p, tau_g), _rel(st_p, st_g), _rel(d_p, d_g)) < RTOL
        tau_n, st_n, _ = num.step(*s)
        assert max(_rel(tau_n, tau_g), _rel(st_n, st_g)) < 1e-9
    assert drops >= 3, drops  # the case occurs in these samples


@pytest.mark.parametrize("method", ["previous", "proposed"])
def test_peer_equals_generated_when_the_springs_pay_a_settlement(method, bridge, peer):
    """control-step.md, "When the tank cannot pay": the previous call ran at a q 0.02 rad
    away from the one its torque reached (a sample the model did not predict), the tank is at
    E_min, so the settlement's shortfall exceeds the sample's dissipation (settle_dissipation)
    and the springs the law is about to use soften to pay the excess, lowest priority first,
    before the law. Same step as generated; the law's springs (diag stiffness_*) are softer
    than the state's in many samples, and the state keeps them."""
    from tankctl.spec.load import parse_spec

    raw = with_method(load_spec(SPECS["panda_paper"]), method).raw
    spec = parse_spec({**raw, "tank": {**raw["tank"], "settle": True}}, source="panda_paper settled")
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([37, METHODS.index(method)])
    st, dl = state_layout(spec), diag_layout(spec)
    samples = []
    for k in range(60):
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        _, state, _ = gen.step(q - dt * dq + rng.normal(0.0, 0.02, spec.n), dq, xd, dt, state)
        state[0] = (1.0 - spec.tank.reserve) * spec.tank.E_min  # the reserve spent too
        samples.append((q, dq, xd, dt, state))
    worst = _worst_vs_generated(spec, gen, samples)
    assert max(worst.values()) < RTOL, f"{method}: worst relative errors {worst}"
    softened = 0
    for s, (tau, st_p, d_p) in zip(samples, run_peer_check(spec, samples, with_diag=True)):
        law = [d_p[_slot(dl, f"stiffness_{t.name}")][0] for t in spec.tasks]
        before = [s[4][_slot(st, f"K_used_{t.name}")].mean() for t in spec.tasks]
        kept = [st_p[_slot(st, f"K_used_{t.name}")].mean() for t in spec.tasks]
        assert all(a <= b * (1 + 1e-12) for a, b in zip(law, before)), (law, before)  # empty tank: no raise
        assert all(a <= b * (1 + 1e-12) for a, b in zip(kept, law)), (kept, law)
        softened += any(a < b * (1 - 1e-9) for a, b in zip(law, before))
        assert d_p[_slot(dl, "unsettled")][0] >= 0.0
    print(f"{method}: worst {worst}, law's springs softened in {softened} of {len(samples)}")
    assert softened >= 10, softened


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


YIELD_RTOL = 1e-7


@pytest.mark.parametrize("method,settle,policy", [("previous", False, "absolute"), ("previous", True, "absolute"),
                                                  ("proposed", False, "absolute"), ("proposed", True, "absolute"),
                                                  ("previous", False, "yield"), ("proposed", True, "yield")])
def test_peer_equals_generated_when_the_springs_pay_the_clip(method, settle, policy, bridge, peer):
    """control-step.md, "Who pays the clipping": an empty tank and a previous command 40 Nm
    ahead of the law's torque in the direction of motion, so that the rate limit holds the
    torque near it and the clipping puts in far more than the sample's dissipation; the tank
    cannot pay (E_min), so the springs soften, lowest priority first, K and the saturation
    bound by one factor per task. Set-points at the joint task's q (V = 0: the task above
    pays) and near every task's x (V ~ 1e-8 J: every spring drops to the floor, the command
    is fitted to what is left, "When nothing is left", and what even the box's corner cannot
    avoid is unaccounted) too. Same step as generated, and all these cases happen. Under rate
    policy yield the rate bound yields instead of leaving the corner's work unaccounted: the
    same step as generated there, and nothing unaccounted beyond the softening floor's residue."""
    from tests.test_limits import ACTING, UNPAID_FLOOR_J, paper, with_limits

    spec = with_limits(paper(), {**ACTING, "rate_policy": policy}, method, settle)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([29, METHODS.index(method), int(settle)])
    st, dl, pr = state_layout(spec), diag_layout(spec), params_layout(spec)
    bound = np.asarray(spec.limits.torque)
    samples, kinds, plain = [], [], []
    for k in range(80):
        q = spec.q0 + rng.uniform(-0.3, 0.3, spec.n)
        dq = rng.normal(0.0, 1.0, spec.n)
        kind = ("far", "joint_at_q", "spent", "spent_mixed")[k % 4]
        # spent: every spring within ~1e-4 of its set-point holds ~1e-8 J, far below what the clip puts in
        # (not exactly at it: V = 0 there, and a rounding-level V > 0 would pay by dropping to the floor)
        near = q + rng.normal(0.0, 1e-4, spec.n)
        spent = kind.startswith("spent")
        xd = num.desired_at_q(near if spent else spec.q0 + rng.uniform(-0.3, 0.3, spec.n))
        if kind == "joint_at_q":
            xd[-1] = q[0]  # x4: joint 1
        state = gen.init(spec.q0)
        if settle:  # a real previous call at a nearby q
            _, state, _ = gen.step(q - 1e-3 * dq, dq, xd, 1e-3, state)
        if kind == "joint_at_q" and method == "previous":  # x4 springs from x_hat
            state[_slot(st, "x4_hat")] = xd[-1]
        if spent and method == "previous":  # the x_hat springs near their set-points too
            x = num.desired_at_q(q)
            for t, xs in zip(spec.tasks[1:], xd_layout(spec)[1:]):
                state[_slot(st, f"{t.name}_hat")] = x[xs.offset:xs.offset + xs.size]
        state[0] = (1.0 - spec.tank.reserve) * spec.tank.E_min if settle else spec.tank.E_min  # nothing left
        tau_law = num.details(q, dq, xd, 1e-3, state).tau_law
        push = np.sign(dq) * (rng.choice([-1.0, 1.0], spec.n) if kind == "spent_mixed" else 1.0)
        last = np.clip(tau_law + 40.0 * push, -bound, bound)
        state[_slot(st, "tau_command")] = last
        samples.append((q, dq, xd, 1e-3, state))
        kinds.append(kind)
        step = 1e-3 * np.asarray(spec.limits.torque_rate)  # the plain clip of the command
        plain.append(np.clip(np.clip(np.clip(tau_law, -bound, bound), last - step, last + step), -bound, bound))
    worst = _worst_vs_generated(spec, gen, samples)
    # yield: the second projection's root (breakpoints (tau_j - b) / dq_j) carries rounding to
    # the springs' payment: K_used differs by up to 2.3e-8 relative (measured 7.7e-9 of the state)
    tol = RTOL if policy == "absolute" else YIELD_RTOL
    assert max(worst.values()) < tol, f"{method}/settle={settle}: worst relative errors {worst}"
    requested = default_params(spec)
    softened, unaccounted = {kind: 0 for kind in set(kinds)}, {kind: 0 for kind in set(kinds)}
    fitted, fitted_inside = {kind: 0 for kind in set(kinds)}, 0
    for s, kind, clip, (tau, st_p, d_p) in zip(samples, kinds, plain,
                                                run_peer_check(spec, samples, with_diag=True)):
        # "When nothing is left": the command is fitted to what the tank and the springs hold
        fit = np.abs(tau - clip).max() > 1e-9
        fitted[kind] += fit
        if kind == "spent_mixed" and fit and d_p[_slot(dl, "unaccounted")][0] <= 1e-9:  # a torque that fits
            fitted_inside += 1
        lam = []
        for t in spec.tasks:  # one factor per task on K and the bound (the empty tank changes no spring)
            f = st_p[_slot(st, f"K_used_{t.name}")] / s[4][_slot(st, f"K_used_{t.name}")]
            f_sat = st_p[_slot(st, f"saturation_used_{t.name}")] / s[4][_slot(st, f"saturation_used_{t.name}")]
            assert np.allclose(f, f_sat[0], rtol=1e-12, atol=0) and f_sat[0] <= 1.0, (t.name, f, f_sat)
            lam.append(f_sat[0])
        softened[kind] += min(lam) < 1.0
        if kind == "joint_at_q":  # x4 holds nothing to pay with
            assert lam[-1] == 1.0, lam
        unpaid = d_p[_slot(dl, "unaccounted")][0] > 1e-9  # (else a rounding residue of the springs' payment)
        unaccounted[kind] += unpaid
        if spent and unpaid:  # every spring gave all it had: at the floor, 1e-9 of the requested
            for t in spec.tasks:  # spring (mean stiffness), unless it held < 1 nJ (it then pays nothing)
                k = st_p[_slot(st, f"K_used_{t.name}")].mean() / requested[_slot(pr, f"K_{t.name}")].mean()
                held = d_p[_slot(dl, f"V_{t.name}")][0]
                assert k == pytest.approx(1e-9, rel=1e-9) or (k == 1.0 and held <= 1e-9), (t.name, k, held)
    print(f"{method}/settle={settle}: worst {worst}, softened {softened}, unaccounted {unaccounted}, "
          f"command fitted {fitted} ({fitted_inside} inside the box's corner)")
    if policy == "yield":  # unpaid only at the torque bound's braking corner (gravity beyond a bound)
        for s, (tau, _, d) in zip(samples, run_peer_check(spec, samples, with_diag=True)):
            dq = s[1]
            corner = np.allclose(tau[dq != 0], -bound[dq != 0] * np.sign(dq[dq != 0]))
            assert d[_slot(dl, "unaccounted")][0] <= UNPAID_FLOOR_J or corner, d[_slot(dl, "unaccounted")][0]
        return
    assert softened["far"] >= 5 and softened["joint_at_q"] >= 5, softened
    assert unaccounted["spent"] >= 5 and unaccounted["far"] == 0, unaccounted
    assert fitted["spent"] >= 5 and fitted["far"] == 0 and fitted["joint_at_q"] == 0, fitted
    assert fitted_inside >= 3, fitted_inside


def test_peer_equals_generated_rate_only_below_the_sample_time(bridge, peer):
    """A rate bound only (no torque bound: the fit brakes with the capped damper, its gain held
    at the spec's sample time for a shorter dt) and settled samples with the tank in its
    reserve (the yield's braking refills it): the peer's step is the generated one at dt = a
    quarter of the sample time, and the yield acts on these samples."""
    from tests.test_limits import paper, spent_sample, with_limits

    spec = with_limits(paper(), {"torque_rate": 300}, "proposed", True)
    gen, num = compiled_controller(spec), NumericController(spec)
    at = {sl.name: sl.offset for sl in diag_layout(spec)}
    rng = np.random.default_rng(43)
    dt = 0.25 * spec.sample_time_s
    samples = []
    for _ in range(40):
        q, dq, xd, state = spent_sample(spec, gen, num, rng)
        state[0] = spec.tank.E_min - 0.3 * spec.tank.reserve * spec.tank.E_min  # in the reserve
        samples.append((q, dq, xd, dt, state))
    worst = _worst_vs_generated(spec, gen, samples)
    assert max(worst.values()) < YIELD_RTOL, worst
    assert sum(gen.step(*s)[2][at["rate_yielded"]] > 0 for s in samples) >= 5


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
    spec = with_method(load_spec(SPECS[spec_key]), method)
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


@pytest.mark.parametrize("method", ["previous", "proposed"])
def test_peer_per_task_blends_a_release_pays_raises_at_an_empty_tank(method, bridge, peer):
    """control-step.md, "Stiffness in use": at a tank at E_min one task's spring is asked to
    halve (a release: it changes fully whatever the tank holds) while the others double (raises,
    served in priority order from the release only). The decrease completes, the first raise
    moves as far as the release pays (partly), and the same raises without the release do
    not move at all (blend 0). UR5: saturated position, saturated orientation, joint task."""
    spec = with_method(load_spec(SPECS["ur5_mixed"]), method)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([31, METHODS.index(method)])
    st, pr, dl = state_layout(spec), params_layout(spec), diag_layout(spec)
    r = len(spec.tasks)
    samples, cases = [], []
    for k in range(60):
        q, dq, xd, dt, _ = random_inputs(spec, gen, num, rng)
        state = gen.init(spec.q0 + rng.uniform(-0.3, 0.3, spec.n))  # previous: x_hat apart from x
        p = default_params(spec)
        down = k % r  # the task asked to soften; every other one raises
        for with_release in (True, False):
            st_k = state.copy()
            for i, t in enumerate(spec.tasks):
                f = (2.0 if with_release else 1.0) if i == down else 0.5  # K_used = f K_requested
                st_k[_slot(st, f"K_used_{t.name}")] = f * p[_slot(pr, f"K_{t.name}")]
                if t.saturation is not None:
                    st_k[_slot(st, f"saturation_used_{t.name}")] = f * p[_slot(pr, f"saturation_{t.name}")]
            st_k[0] = p[_slot(pr, "E_min")][0]
            samples.append((q, dq, xd, dt, st_k, p))
            cases.append((down, with_release))
    worst = _worst_vs_generated(spec, gen, samples)
    assert max(worst.values()) < RTOL, f"{method}: worst relative errors {worst}"
    partial = 0
    for s, (down, with_release), (tau, st_p, d_p) in zip(samples, cases, run_peer_check(spec, samples,
                                                                                          with_diag=True)):
        lam = []
        for t in spec.tasks:  # the blend each task made, from its first K entry
            u, want = s[4][_slot(st, f"K_used_{t.name}")][0], s[5][_slot(pr, f"K_{t.name}")][0]
            lam.append(1.0 if want == u else (st_p[_slot(st, f"K_used_{t.name}")][0] - u) / (want - u))
        blend = d_p[_slot(dl, "stiffness_blend")][0]
        first_up = 1 if down == 0 else 0
        assert d_p[_slot(dl, "tank_energy")][0] >= s[5][_slot(pr, "E_min")][0], d_p[_slot(dl, "tank_energy")]
        if with_release:
            assert abs(lam[down] - 1.0) < 1e-12 and lam[first_up] > 0.0, lam
            assert blend == pytest.approx(min(lam), rel=1e-9, abs=1e-15), (blend, lam)
            partial += lam[first_up] < 1.0
        else:  # nothing to pay with: no raise moves, bit for bit
            others = [i for i in range(r) if i != down]
            assert all(lam[i] == 0.0 for i in others) and blend == 0.0, (lam, blend)
    print(f"{method}: worst {worst}, partial first raises {partial} of {len(samples) // 2}")
    assert partial >= 10, partial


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

    raw = with_method(load_spec(SPECS["ur5_mixed"]), method).raw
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
    spec = with_method(load_spec(SPECS["ur5_mixed"]), method)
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
