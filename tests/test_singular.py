"""Singularities: tau is always finite, the status says when the hierarchy is ceded, and
generated equals numeric wherever both are defined.

10^5 seeded states per robot through the generated controller, a third of them at or
near a singular configuration; 3000 of those (near-singular ones included) are also run
through the numeric reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, with_method
from tankctl.spec.model import diag_layout
from tankctl.tools.reference import NumericController

N_STATES = 100_000
N_COMPARED = 3000
OK, WARN_SINGULAR = 0, 6


def _slot(spec, name):
    return next(s.offset for s in diag_layout(spec) if s.name == name)


def _states(spec, rng, k):
    """Random q in [-pi, pi]; every third sample pushed onto a singular set."""
    q = rng.uniform(-np.pi, np.pi, spec.n)
    if k % 3 == 0:
        tiny = rng.choice([0.0, 1e-9, 1e-6, 1e-4, 1e-2]) * rng.choice([-1, 1])
        if spec.n == 2:
            q[1] = tiny  # straight pendulum: the tip Jacobian loses rank
        else:
            q[3] = tiny  # Panda elbow straight
            if k % 2 == 0:
                q[5] = tiny  # ... and the wrist aligned
    dq = rng.normal(0.0, 1.0, spec.n)
    return q, dq


@pytest.mark.parametrize("name", ["double_pendulum_paper", "panda_paper"])
@pytest.mark.parametrize("method", ["classical", "previous", "proposed"])
def test_sweep_finite_and_meaningful(name, method, bridge):
    spec = with_method(load_spec(name), method)
    gen = compiled_controller(spec)
    num = NumericController(spec)
    rng = np.random.default_rng(7)
    i_rho, i_sigma = _slot(spec, "conditioning"), _slot(spec, "hierarchy_valve")
    eps = spec.singular_threshold
    xd = gen.task_values(spec.q0)
    state0 = gen.init(spec.q0)
    tau = np.zeros(spec.n)
    diag = np.zeros(gen.ndiag)
    counts = {OK: 0, WARN_SINGULAR: 0}
    compared = worst = 0.0
    for k in range(N_STATES):
        q, dq = _states(spec, rng, k)
        state = state0.copy()
        status = gen.step_raw(q, dq, xd, 1e-3, state, tau, diag)
        assert status in counts, f"status {status} at q={q.tolist()}"
        counts[status] += 1
        assert np.all(np.isfinite(tau)) and np.all(np.isfinite(state)) and np.all(np.isfinite(diag))
        rho, sigma = diag[i_rho], diag[i_sigma]
        assert (status == WARN_SINGULAR) == (sigma < 1.0)
        assert (sigma < 1.0) == (rho < 2 * eps)
        if k < 3 * N_COMPARED and k % 3 != 1 and compared < N_COMPARED:
            # Skip the previous law's hard switch at rho = eps, where rounding may differ.
            if method == "previous" and abs(rho - eps) < 1e-9:
                continue
            tau_n, state_n, diag_n = num.step(q, dq, xd, 1e-3, state0)
            scale = max(np.abs(tau_n).max(), 1e-12)
            worst = max(worst, np.abs(tau - tau_n).max() / scale, np.abs(state - state_n).max() / max(np.abs(state_n).max(), 1e-12))
            compared += 1
    assert counts[WARN_SINGULAR] > 0.05 * N_STATES, counts  # the sweep did reach singularities
    assert worst < 1e-8, f"worst relative difference generated vs numeric: {worst:.3g}"


def test_exactly_singular_pendulum_gives_the_passive_torque(bridge):
    """Straight pendulum (q2 = 0): rho = 0, sigma = 0, tau = g + sum J_i^T F_i, status WARN."""
    spec = load_spec("double_pendulum_paper")
    gen, num = compiled_controller(spec), NumericController(spec)
    q, dq = np.array([0.3, 0.0]), np.array([0.2, -0.1])
    xd = gen.task_values(spec.q0)
    state = gen.init(spec.q0)
    tau, diag = np.zeros(2), np.zeros(gen.ndiag)
    s = state.copy()
    assert gen.step_raw(q, dq, xd, 1e-3, s, tau, diag) == WARN_SINGULAR
    assert diag[_slot(spec, "hierarchy_valve")] == 0.0 and diag[_slot(spec, "conditioning")] < 1e-12
    snap = num.kin.evaluate(q, dq)
    from tankctl.tools.reference import tasks as tk

    F = []
    for t, x, xdv, J in zip(spec.tasks, snap.x, num.unpack_xd(xd), snap.J):
        fk, _ = tk.elastic(t, x, xdv)
        F.append(fk - t.D @ (J @ dq))
    expected = snap.g + sum(J.T @ f for J, f in zip(snap.J, F))
    np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-12)
