"""Tests of the numeric reference (tankctl.tools.reference) on its own.

Seeded random states around each spec's q0 (q = q0 + 0.3 N(0, 1), dq = N(0, 1)).
Error measure `_rel(a, b)` = max |a - b| / max |b| (or / a stated scale). Tolerances:
- finite differences (central, step h = 1e-5 along q(t) = q + t dq): 1e-7 relative
  (measured on 20 states per robot: <= 2.4e-9 for dLambda/dt = mu + mu^T, <= 1e-9 for
  dJ_bar/dt, <= 7e-9 for dV/dt along robot motion, <= 1.3e-9 on SO(3) directly);
- algebraic identities (skew blocks, no work of tau_mu, basis invariance, strict
  priority): 1e-10 relative (measured <= 1.2e-13);
- law identities that hold to rounding (alpha = 1 vs classical, empty tank): 1e-12;
- previous-method storage bookkeeping over a 1e-8 s step: 1e-4 relative (O(dt) terms,
  measured <= 2.6e-6).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tankctl.errors import TankctlError
from tankctl.spec.load import load_spec, parse_spec
from tankctl.spec.model import DIAG_HEAD
from tankctl.tools.reference import NumericController, so3
from tankctl.tools.reference import tasks as tk
from tankctl.tools.reference.hierarchy import augmented_projector, blkdiag, hierarchy, jbar_rate
from tankctl.tools.reference.laws import valve

SPECS = ["panda_paper", "double_pendulum_paper"]
N_STATES = 5
H = 1e-5
FD_TOL = 1e-7
ALG_TOL = 1e-10


def _rel(a, b, scale=None) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    s = np.abs(b).max() if scale is None else scale
    return float(np.abs(a - b).max() / max(s, 1e-300))


def _load(name: str, **changes):
    """A shipped spec, optionally with raw top-level keys replaced; skip if its robot is missing."""
    try:
        spec = load_spec(name)
    except (TankctlError, FileNotFoundError, OSError) as exc:  # e.g. URDF not written yet
        pytest.skip(f"spec {name} not loadable: {exc}")
    if changes:
        spec = parse_spec({**spec.raw, **changes}, source=f"{name} (modified)")
    return spec


def _states(c: NumericController, seed: int = 0, n: int = N_STATES, scale: float = 1.0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield c.spec.q0 + 0.3 * rng.standard_normal(c.nq), scale * rng.standard_normal(c.nq)


def _offset_xd(c: NumericController, q, rng, size=0.2) -> np.ndarray:
    """Desired values away from x(q): position/joint offsets, R_d = exp(phi) R."""
    xd = c.desired_at_q(q)
    for t, s in zip(c.tasks, c.xd_slots):
        if t.type == "orientation":
            R = xd[s.offset:s.offset + 9].reshape(3, 3)
            xd[s.offset:s.offset + 9] = (so3.exp(size * 3 * rng.standard_normal(3)) @ R).reshape(-1)
        else:
            xd[s.offset:s.offset + s.size] += size * rng.standard_normal(s.size)
    return xd


@pytest.fixture(params=SPECS)
def ctrl(request) -> NumericController:
    return NumericController(_load(request.param))


# ------------------------------------------------------------ robot quantities


def test_pinocchio_rates_match_finite_differences(ctrl):
    """dM/dt = C + C^T and Pinocchio's LOCAL_WORLD_ALIGNED dJ_i/dt, against central FD."""
    for q, dq in _states(ctrl):
        snap = ctrl.kin.evaluate(q, dq)
        sp, sm = ctrl.kin.evaluate(q + H * dq, dq), ctrl.kin.evaluate(q - H * dq, dq)
        assert _rel(snap.dM, (sp.M - sm.M) / (2 * H)) < FD_TOL
        for J, dJ, Jp, Jm in zip(snap.J, snap.dJ, sp.J, sm.J):
            assert _rel(dJ, (Jp - Jm) / (2 * H), scale=max(1.0, np.abs(dJ).max())) < FD_TOL


def test_basis_structure(ctrl):
    """J_bar J_bar^-1 = I, Lambda block diagonal, J_bar_1 = J_1, Z_i M Z_j^T = 0."""
    for q, dq in _states(ctrl):
        snap, h = ctrl.parts(q, dq)
        n = ctrl.nq
        assert _rel(h.Jbar @ h.Jbar_inv, np.eye(n)) < ALG_TOL
        assert np.abs(h.Lambda - h.blkdiag(h.Lambda)).max() < ALG_TOL * np.abs(h.Lambda).max()
        assert _rel(h.Jbar[h.blocks[0]], snap.J[0]) < ALG_TOL


def test_projectors_equal_the_augmented_definition(ctrl):
    """The level-by-level N_i equals I - Ja^T (Ja M^-1 Ja^T)^-1 Ja M^-1 of the stacked
    Jacobians of the levels above, and Z_i = J_i N_i^T M^-1 for i >= 2."""
    for q, dq in _states(ctrl):
        snap, h = ctrl.parts(q, dq)
        for i in range(1, len(snap.J)):
            N = augmented_projector(snap.M, np.vstack(snap.J[:i]))
            assert _rel(h.N[i], N) < ALG_TOL
            assert _rel(h.Z[h.blocks[i]], snap.J[i] @ N.T @ np.linalg.inv(snap.M)) < ALG_TOL


# ------------------------------------------------------------ (a)-(c) mu


def test_a_dLambda_equals_mu_plus_muT(ctrl):
    worst = 0.0
    for q, dq in _states(ctrl):
        snap, h = ctrl.parts(q, dq)
        fd = (ctrl.parts(q + H * dq, dq)[1].Lambda - ctrl.parts(q - H * dq, dq)[1].Lambda) / (2 * H)
        worst = max(worst, _rel(h.mu + h.mu.T, fd))
        # and the propagated dJ_bar/dt itself
        fdJ = (ctrl.parts(q + H * dq, dq)[1].Jbar - ctrl.parts(q - H * dq, dq)[1].Jbar) / (2 * H)
        assert _rel(jbar_rate(h, snap.M, snap.C), fdJ) < FD_TOL
    assert worst < FD_TOL, worst


def test_mu_alternative_form(ctrl):
    """The paper's mu = Lambda (J_bar M^-1 C - dJ_bar) J_bar^-1, with dJ_bar/dt propagated
    through J_bar's own formula, equals the Z C Z^T + Z M dZ^T the reference evaluates
    (J_bar^-1 = Z^T)."""
    for q, dq in _states(ctrl):
        snap, h = ctrl.parts(q, dq)
        paper = h.Lambda @ (h.Jbar @ np.linalg.solve(snap.M, snap.C) - jbar_rate(h, snap.M, snap.C)) @ h.Jbar_inv
        assert _rel(paper, h.mu) < ALG_TOL


def test_b_offdiagonal_blocks_of_mu_are_skew(ctrl):
    for q, dq in _states(ctrl):
        _, h = ctrl.parts(q, dq)
        off = h.mu - h.blkdiag(h.mu)
        assert np.abs(off + off.T).max() < ALG_TOL * np.abs(h.mu).max()


def test_c_tau_mu_does_no_work(ctrl):
    for q, dq in _states(ctrl):
        _, h = ctrl.parts(q, dq)
        off = h.mu - h.blkdiag(h.mu)
        scale = np.abs(h.mu).max() * float(h.v @ h.v)
        assert abs(float(h.v @ off @ h.v)) < ALG_TOL * scale
        assert abs(float(dq @ h.tau_mu)) < ALG_TOL * scale


# ------------------------------------------------------------ (d) potentials


def _fd_potential_rate(task, y_of_t, xd):
    return (tk.elastic(task, y_of_t(H), xd)[1] - tk.elastic(task, y_of_t(-H), xd)[1]) / (2 * H)


SAT_FACTORS = (None, 0.3, 0.05)


def _task_variants(ctrl):
    """Every task of the spec: unsaturated, and saturated at 0.3 k and 0.05 k (k the
    smallest stiffness; with the offsets of _offset_xd the latter nearly always binds)."""
    for t in ctrl.tasks:
        for f in SAT_FACTORS:
            yield dataclasses.replace(t, saturation=None if f is None else f * float(np.diag(t.K).min()))


def test_d_potential_rate_along_robot_motion(ctrl):
    """dV(x(q(t)))/dt = -F_K^T J dq for each task of the spec, with and without saturation."""
    rng = np.random.default_rng(3)
    bound = 0
    for q, dq in _states(ctrl):
        xd = _offset_xd(ctrl, q, rng)
        xds = ctrl.unpack_xd(xd)
        snap = ctrl.kin.evaluate(q, dq)
        variants = list(_task_variants(ctrl))
        for k, t in enumerate(variants):
            i = k // len(SAT_FACTORS)
            F, _ = tk.elastic(t, snap.x[i], xds[i])
            if t.saturation is not None:
                size = np.linalg.norm(F) if t.type == "orientation" else np.abs(F).max()
                bound += size >= t.saturation * (1 - 1e-12)
            rate = (tk.elastic(t, ctrl.kin.values(q + H * dq)[i], xds[i])[1]
                    - tk.elastic(t, ctrl.kin.values(q - H * dq)[i], xds[i])[1]) / (2 * H)
            expect = -float(F @ snap.J[i] @ dq)
            assert abs(rate - expect) < FD_TOL * max(1.0, abs(expect)), (t.name, t.saturation)
    assert bound >= N_STATES * len(ctrl.tasks)  # saturation was exercised


@pytest.mark.parametrize("k, Fbar", [(100.0, None), (100.0, 10.0), (5.0, 10.0)])
@pytest.mark.parametrize("theta", [0.05, 0.3, 1.5, 2.9, 3.1])
def test_d_orientation_potential_regimes(k, Fbar, theta):
    """Orientation spring on SO(3): dV/dt = -F_K^T omega in every regime; for k = 100,
    Fbar = 10 (theta* = asin(0.1) = 0.100) theta = 0.05 is below theta*, 0.3-2.9 in the
    saturated band and 3.1 above pi - theta*."""
    rng = np.random.default_rng(int(theta * 100))
    task = _load("panda_paper").tasks[2]
    assert task.type == "orientation"
    task = dataclasses.replace(task, K=k * np.eye(3), saturation=Fbar)
    R_d = so3.exp(rng.standard_normal(3))
    axis = rng.standard_normal(3)
    R0 = so3.exp(theta * axis / np.linalg.norm(axis)) @ R_d
    assert abs(so3.angle(R0 @ R_d.T) - theta) < 1e-12
    for _ in range(3):
        w = rng.standard_normal(3)
        F, _ = tk.elastic(task, R0, R_d)
        rate = _fd_potential_rate(task, lambda t: so3.exp(w * t) @ R0, R_d)
        assert abs(rate + float(F @ w)) < FD_TOL * max(1.0, abs(float(F @ w)))
        if Fbar is not None:
            assert np.linalg.norm(F) <= Fbar * (1 + 1e-12)
            band = k > Fbar and math.asin(Fbar / k) < theta < math.pi - math.asin(Fbar / k)
            assert (abs(np.linalg.norm(F) - Fbar) < 1e-12 * Fbar) == band


def test_d_orientation_potential_is_the_integral():
    """V(theta) = int_0^theta min(k sin t, Fbar) dt (midpoint rule, 2e5 points), continuous."""
    task = dataclasses.replace(_load("panda_paper").tasks[2], K=100 * np.eye(3), saturation=10.0)
    axis = np.array([0.0, 0.6, 0.8])
    for theta in [0.05, 0.1003, 1.0, 3.0, 3.1, math.pi - 1e-9]:
        t = (np.arange(200000) + 0.5) * theta / 200000
        expect = float(np.sum(np.minimum(100 * np.sin(t), 10.0)) * theta / 200000)
        V = tk.elastic(task, so3.exp(theta * axis), np.eye(3))[1]
        assert abs(V - expect) < 1e-7 * expect


@pytest.mark.parametrize("Fbar", [None, 4.0])
def test_d_linear_potential_rate(Fbar):
    """Position spring (diagonal K) with some elements saturated and some not."""
    task = dataclasses.replace(_load("panda_paper").tasks[0], K=np.diag([300.0, 50.0]), saturation=Fbar)
    xd = np.array([0.2, -0.1])
    for y0 in ([0.25, -0.08], [0.1, -0.3], [0.3, 0.05]):  # |k e| = (15, 1), (30, 10), (30, 7.5) vs Fbar = 4
        for ydot in ([1.0, -2.0], [-0.5, 0.3]):
            y0, ydot = np.array(y0), np.array(ydot)
            F, _ = tk.elastic(task, y0, xd)
            rate = _fd_potential_rate(task, lambda t: y0 + t * ydot, xd)
            assert abs(rate + float(F @ ydot)) < FD_TOL * max(1.0, abs(float(F @ ydot)))


# ------------------------------------------------------------ (e), (f) hierarchy


def _random_basis(dims, rng):
    """Invertible T_i = I + 0.3 N(0, 1) and rates dT_i/dt = N(0, 1)."""
    return [(np.eye(m) + 0.3 * rng.standard_normal((m, m)), rng.standard_normal((m, m))) for m in dims]


def test_e_basis_invariance(ctrl):
    """Z_i -> T_i Z_i (T_i invertible, dT_i/dt != 0) changes J_bar, Lambda, mu but not tau_mu,
    not J_bar_i^T Z_i J_i^T F (= N_i J_i^T F, (7)), not kappa_i = J_i Z_i^T v_i; and
    dLambda/dt = mu + mu^T still holds in the new basis (FD with T_i(t) = T_i + t dT_i/dt)."""
    rng = np.random.default_rng(7)
    for q, dq in _states(ctrl):
        snap, h = ctrl.parts(q, dq)
        basis = _random_basis(h.dims, rng)
        _, g = ctrl.parts(q, dq, basis)
        assert _rel(g.Jbar, h.Jbar) > 1e-3  # the basis really changed
        assert _rel(g.tau_mu, h.tau_mu) < ALG_TOL
        for i, (J, b_h, b_g) in enumerate(zip(snap.J, h.blocks, g.blocks)):
            F = rng.standard_normal(J.shape[0])
            NJF = h.projected(i, J, F)
            for hh, b in ((h, b_h), (g, b_g)):
                assert _rel(hh.Jbar[b].T @ (hh.Z[b] @ (J.T @ F)), NJF) < ALG_TOL
                assert _rel(J @ (hh.Z[b].T @ hh.v[b]), h.kappa[i], scale=np.abs(J @ dq).max()) < ALG_TOL
        plus = [(T + H * dT, dT) for T, dT in basis]
        minus = [(T - H * dT, dT) for T, dT in basis]
        fd = (ctrl.parts(q + H * dq, dq, plus)[1].Lambda - ctrl.parts(q - H * dq, dq, minus)[1].Lambda) / (2 * H)
        assert _rel(g.mu + g.mu.T, fd) < FD_TOL


def test_e_hierarchy_function_directly(ctrl):
    """hierarchy() with an identity basis reproduces the default one: mu exactly, tau_mu to
    rounding (the basis path solves for J_bar, the default uses its closed form)."""
    q, dq = next(_states(ctrl))
    snap, h = ctrl.parts(q, dq)
    ident = [(np.eye(m), np.zeros((m, m))) for m in h.dims]
    g = hierarchy(snap.M, snap.C, snap.J, snap.dJ, dq, ident, snap.Minv)
    assert _rel(g.mu, h.mu) < 1e-15 and _rel(g.tau_mu, h.tau_mu) < 1e-13
    assert _rel(g.Jbar, h.Jbar) < 1e-13
    assert np.array_equal(blkdiag(h.mu, h.dims), h.blkdiag(h.mu))


def test_f_strict_priority(ctrl):
    """Rows of J_bar^-T N_i J_i^T F_i (J_bar^-T = Z) for levels j < i are zero."""
    rng = np.random.default_rng(11)
    for q, dq in _states(ctrl):
        snap, h = ctrl.parts(q, dq)
        for i, J in enumerate(snap.J):
            tau_i = h.projected(i, J, rng.standard_normal(J.shape[0]))
            task_space = h.Z @ tau_i
            scale = np.abs(h.Z).max() * np.abs(tau_i).max()
            for j in range(i):
                assert np.abs(task_space[h.blocks[j]]).max() < ALG_TOL * scale
            if i > 0:  # kappa, w split: w_1 = 0 and dq^T N_i J_i^T F = kappa_i^T F
                F = rng.standard_normal(J.shape[0])
                assert abs(float(dq @ h.projected(i, J, F)) - float(h.kappa[i] @ F)) < ALG_TOL * max(
                    1.0, np.abs(J @ dq).max() * np.abs(F).max())
        assert np.abs(h.w[0]).max() == 0.0


# ------------------------------------------------------------ (g)-(i) proposed


def _tank_state(c: NumericController, E: float) -> np.ndarray:
    """The state of init with tank energy E (stiffness in use = the spec's, shaping off)."""
    state = c.init(c.spec.q0)
    state[0] = E
    return state


def _proposed(name="panda_paper", **changes):
    return NumericController(_load(name, method="proposed", **changes))


@pytest.mark.parametrize("name", SPECS)
def test_g_full_tank_equals_classical(name):
    c = _proposed(name)
    rng = np.random.default_rng(5)
    E = 0.5 * (c.spec.tank.E_min + c.spec.tank.E_max)
    for q, dq in _states(c):
        xd = _offset_xd(c, q, rng)
        p = c.details(q, dq, xd, 1e-3, _tank_state(c, E))
        k = c.details(q, dq, xd, 1e-3, _tank_state(c, E), method="classical")
        assert p.law.alpha == 1.0
        assert _rel(p.tau, k.tau) < 1e-12
        # same storage apart from the tank term
        assert abs(p.diag[0] - E - k.diag[0]) < 1e-12 * max(1.0, k.diag[0])


@pytest.mark.parametrize("name", SPECS)
def test_h_empty_tank_is_unprojected(name):
    """E = E_min: alpha = 0 and tau = g + tau_mu + sum J_i^T F_i; tank only refilled by beta."""
    c = _proposed(name)
    tank = c.spec.tank
    rng = np.random.default_rng(6)
    for q, dq in _states(c):
        xd = _offset_xd(c, q, rng)
        d = c.details(q, dq, xd, 1e-3, _tank_state(c, tank.E_min))
        snap, h = d.snap, d.hier
        xds = c.unpack_xd(xd)
        expect = snap.g + h.tau_mu
        for t, x, x_d, J in zip(c.tasks, snap.x, xds, snap.J):
            expect = expect + J.T @ (tk.elastic(t, x, x_d)[0] - t.D @ (J @ dq))
        assert d.law.alpha == 0.0
        assert _rel(d.tau, expect) < 1e-12
        assert d.next_state[0] >= tank.E_min


@pytest.mark.parametrize("delta_alpha", [0.0, 0.05])
def test_i_discrete_guard_keeps_E_above_E_min(delta_alpha):
    """E just above the valve's full-open level and a draining P_w: E+ >= E_min, and when
    the guard limits alpha the step drains exactly to E_min."""
    base = _load("panda_paper").raw["tank"]
    c = _proposed(tank={**base, "delta_alpha": delta_alpha})
    tank, dt = c.spec.tank, 1e-2
    rng = np.random.default_rng(9)
    limited = 0
    for q, dq in _states(c, seed=9, n=40, scale=3.0):
        xd = _offset_xd(c, q, rng, size=0.3)
        for E in (tank.E_min + delta_alpha + 1e-6, tank.E_min + 0.5 * delta_alpha, tank.E_min + 1e-9):
            d = c.details(q, dq, xd, dt, _tank_state(c, E))
            P_w = sum(float(w @ f) for w, f in zip(d.hier.w, d.law.F))
            assert d.next_state[0] >= tank.E_min
            assert 0.0 <= d.law.alpha <= valve(E, tank)
            if d.law.alpha < valve(E, tank):
                limited += 1
                assert P_w < 0
                assert d.next_state[0] - tank.E_min < 1e-12 * max(1.0, dt * abs(P_w))
    assert limited >= 5, limited


def test_i_valve_shape():
    tank = _load("panda_paper").tank
    assert valve(tank.E_min, tank) == 0.0
    assert valve(tank.E_min + tank.delta_alpha, tank) == 1.0
    assert abs(valve(tank.E_min + 0.5 * tank.delta_alpha, tank) - 0.5) < 1e-12  # E - E_min cancels


# ------------------------------------------------------------ (j) previous


def _previous(name="panda_paper", beta=0.3):
    raw = _load(name).raw
    return NumericController(_load(name, method="previous",
                                   tasks=[{**t, "beta": beta} for t in raw["tasks"]]))


def _hat_state(c: NumericController, E: float, q_hat) -> np.ndarray:
    """A previous-method state with x_hat_i = x_i(q_hat) (so the drift is non-zero)."""
    state = _tank_state(c, E)
    hats = c.desired_at_q(q_hat)[c.xd_slots[1].offset:]
    state[1:1 + hats.size] = hats  # the x_hat slots follow the tank energy
    return state


@pytest.mark.parametrize("name", SPECS)
def test_j_previous_tank_and_storage_bookkeeping(name):
    """E+ - E = dt gamma P exactly, and over a short step (dt = 1e-8)
    [sum_{i>=2} (V_i(x_hat+) - V_i(x_hat)) + (E+ - E)] / dt
    = sum_{i>=2} [-(1 - beta_i) r_i^T D_i r_i - dq^T N_i J_i^T F_i] + O(dt),
    r_i the x_hat rate (active: J_i dq + K_P drift; inactive: kappa_i). Tolerance 1e-4
    relative to the sum of the terms' magnitudes (measured 2.6e-6: the law moves x_hat and
    books the tank at the mid-sample velocity, O(dt) from the start-of-sample rates used here;
    at dt = 1e-6 that is 2.6e-4, as the states' accelerations reach ~4e3 |dq| per second)."""
    c = _previous(name)
    tank, dt = c.spec.tank, 1e-8
    rng = np.random.default_rng(13)
    seen = set()
    for q, dq in _states(c, seed=13, n=20):
        xd = _offset_xd(c, q, rng)
        q_hat = q + 0.05 * rng.standard_normal(c.nq)
        for E in (tank.E_min, 0.5 * (tank.E_min + tank.E_max)):
            state = _hat_state(c, E, q_hat)
            d = c.details(q, dq, xd, dt, state)
            active = d.law.alpha == 1.0
            seen.add(active)
            assert d.law.gamma == 1.0
            assert abs((d.next_state[0] - E) - dt * d.law.tank_power) <= 4 * np.finfo(float).eps * E
            assert d.next_state[0] >= tank.E_min
            xhat, xhat_next = c.unpack_xhat(state), c.unpack_xhat(d.next_state)
            xds = c.unpack_xd(xd)
            lhs, rhs, scale = d.next_state[0] - E, 0.0, abs(d.next_state[0] - E)
            for i in range(1, len(c.tasks)):
                t, J, F = c.tasks[i], d.snap.J[i], d.law.F[i]
                dV = tk.elastic(t, xhat_next[i - 1], xds[i])[1] - tk.elastic(t, xhat[i - 1], xds[i])[1]
                r = (J @ dq + t.K_P * tk.drift(t, d.snap.x[i], xhat[i - 1])) if active else d.hier.kappa[i]
                terms = (-(1 - t.beta) * float(r @ t.D @ r), -float(dq @ d.hier.projected(i, J, F)))
                lhs += dV
                rhs += dt * sum(terms)
                scale += abs(dV) + dt * sum(map(abs, terms))
            assert abs(lhs - rhs) < 1e-4 * scale, (lhs, rhs, scale)
    assert seen == {True, False}


def test_j_previous_guard_and_so3_state():
    """A step that would overdraw the tank is taken inactive; R_hat stays a rotation."""
    c = _previous("panda_paper", beta=0.0)
    tank = c.spec.tank
    rng = np.random.default_rng(17)
    inactive = 0
    for q, dq in _states(c, seed=17, n=20, scale=3.0):
        xd = _offset_xd(c, q, rng)
        state = _hat_state(c, tank.E_min + 1e-3, q + 0.1 * rng.standard_normal(c.nq))
        for _ in range(3):
            d = c.details(q, dq, xd, 1e-2, state)
            assert d.next_state[0] >= tank.E_min
            inactive += d.law.alpha == 0.0
            state = d.next_state
        o = next(sl for sl in c.state_slots if sl.name == "x3_hat")  # the orientation task
        R = state[o.offset:o.offset + 9].reshape(3, 3)
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-13 and abs(np.linalg.det(R) - 1) < 1e-13
    assert inactive > 0


# ------------------------------------------------------------ API, init, diag


@pytest.mark.parametrize("name", SPECS)
@pytest.mark.parametrize("method", ["classical", "previous", "proposed"])
def test_at_rest_on_target(name, method):
    """dq = 0 and xd = x(q): tau = g, zero errors and potentials, state unchanged."""
    c = NumericController(_load(name, method=method))
    q = c.spec.q0 + 0.1
    state = c.init(q)
    assert state.shape == (c.nstate,)
    tau, nxt, diag = c.step(q, np.zeros(c.nq), c.desired_at_q(q), 1e-3, state)
    g = c.kin.evaluate(q, np.zeros(c.nq)).g
    assert tau.shape == (c.nq,) and diag.shape == (c.ndiag,) and c.desired_at_q(q).shape == (c.nxd,)
    assert _rel(tau, g) < 1e-12
    assert np.abs(nxt - state).max() < 1e-15
    nV = len(c.tasks)
    nhead = len(DIAG_HEAD)
    assert np.abs(diag[nhead:nhead + nV]).max() < 1e-7  # V_i (acos-free angle: ~1e-8 noise at most)
    assert np.all(diag[nhead + nV:nhead + 2 * nV] == 1.0)  # damping scales: the limit does not act
    nerr = sum(t.err_size for t in c.tasks)
    assert np.abs(diag[nhead + 2 * nV:nhead + 2 * nV + nerr]).max() < 1e-7  # errors
    E = 0.0 if method == "classical" else c.spec.tank.E0
    assert diag[3] == E and abs(diag[0] - (diag[1] + diag[2] + diag[3])) < 1e-15
    assert abs(diag[2] - diag[nhead:nhead + nV].sum()) < 1e-15


@pytest.mark.parametrize("method", ["classical", "previous", "proposed"])
def test_diag_parts(method):
    c = NumericController(_load("panda_paper", method=method))
    rng = np.random.default_rng(21)
    for q, dq in _states(c):
        xd = _offset_xd(c, q, rng)
        state = c.init(q)
        _, _, diag = c.step(q, dq, xd, 1e-3, state)
        M = c.kin.evaluate(q, dq).M
        assert abs(diag[1] - 0.5 * dq @ M @ dq) < 1e-12 * diag[1]
        assert abs(diag[0] - diag[1] - diag[2] - diag[3]) < 1e-12 * diag[0]
        by_name = {sl.name: sl for sl in c.diag_slots}
        o = by_name["err_x4"].offset  # err of the joint task, x4 = panda_joint1
        assert diag[o] == q[0] - xd[-1]
        s = by_name["err_x3"]  # orientation error angle
        R, R_d = c.kin.values(q)[2], xd[c.xd_slots[2].offset:][:9].reshape(3, 3)
        cos = np.clip((np.trace(R @ R_d.T) - 1) / 2, -1, 1)
        assert abs(diag[s.offset] - math.acos(cos)) < 1e-6
        if method == "classical":
            assert list(diag[3:7]) == [0.0, 1.0, 0.0, 0.0]


def test_bad_inputs():
    c = NumericController(_load("panda_paper"))
    q = c.spec.q0
    with pytest.raises(ValueError, match="dt"):
        c.step(q, np.zeros(7), c.desired_at_q(q), 0.0, c.init(q))
    with pytest.raises(ValueError, match="xd"):
        c.step(q, np.zeros(7), np.zeros(3), 1e-3, c.init(q))


def test_singular_inertia_raises_as_a_solve_would(tmp_path):
    """A chain whose last link has no mass: M is singular; Pinocchio's M^-1 comes back NaN,
    and the reference raises (as numpy's solve did) instead of stepping with NaN mobilities."""
    inertial = '<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
    urdf = tmp_path / "massless.urdf"
    urdf.write_text(
        f'<robot name="ml"><link name="base"/><link name="l1">{inertial}</link><link name="l2"/>'
        '<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>'
        '<limit lower="-3" upper="3" effort="1" velocity="1"/></joint>'
        '<joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.5"/>'
        '<axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint></robot>')
    spec = parse_spec({"name": "ml", "robot": {"name": str(urdf)}, "method": "proposed", "sample_time": 0.001,
                       "q0": [0.3, 0.4], "tank": {"E0": 3.0, "E_min": 1.0, "E_max": 10.0, "delta_alpha": 0.05},
                       "tasks": [{"name": "a", "type": "joint", "joint": "j1", "K": 10, "D": 1},
                                 {"name": "b", "type": "joint", "joint": "j2", "K": 10, "D": 1}]})
    c = NumericController(spec)
    q = np.array(spec.q0)
    with pytest.raises(np.linalg.LinAlgError):
        c.step(q, np.array([0.1, 0.2]), c.desired_at_q(q), 1e-3, c.init(q))


def test_a_reused_state_buffer_does_not_leak_into_the_next_step():
    """The stiffness in use is read from the state once and kept while the state's bytes stay
    the same; a caller that then overwrites its old buffer must not change what a later call
    with another buffer (holding the original bytes) computes."""
    spec = _load("double_pendulum_paper")
    used, fresh = NumericController(spec), NumericController(spec)
    q, dq = np.asarray(spec.q0, dtype=float), np.array([0.1, -0.2])
    xd = used.desired_at_q(q) + 0.05
    first = used.init(q)
    second = first.copy()
    used.step(q, dq, xd, 1e-3, first)
    slot = used._slot[f"K_used_{spec.tasks[0].name}"]
    first[slot.offset:slot.offset + slot.size] = 1e4  # the caller reuses its buffer
    a, b = used.step(q, dq, xd, 1e-3, second), fresh.step(q, dq, xd, 1e-3, second)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_saturated_spring_with_a_zero_stiffness_axis_has_a_finite_potential():
    """A diagonal entry k = 0 (possible only in a stiffness in use, never in the spec): that
    axis stores nothing and the others keep their potential."""
    import dataclasses

    from tankctl.tools.reference.tasks import elastic

    spec = _load("panda_paper")
    t = next(t for t in spec.tasks if t.type == "position" and t.dim == 2)
    t = dataclasses.replace(t, K=np.diag([0.0, 300.0]), saturation=5.0)
    F, V = elastic(t, np.array([0.1, 0.01]), np.zeros(2))
    assert np.array_equal(F, [0.0, -3.0]) and V == pytest.approx(0.5 * 300.0 * 0.01**2, rel=1e-12)
