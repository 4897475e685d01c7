"""Set-point shaping in the step (tools/docs/control-step.md, "Set-point shaping").

The Panda study (IV-B) with the shaping of tankctl.tools.studies.shaping (x1, x2: rate limit
0.1 m/s, first-order filter 50 ms): the largest torque change per 1 ms sample falls below
libfranka's 1 Nm (measured 0.042 Nm for every law, against 10.4 / 24.6 / 10.4 Nm for the
paper's step), and every law converges (final errors below 1e-4 m / rad; measured < 1e-6;
the previous law, which stalls after the paper's step with its tank empty, converges too).
Also: the shaped set-point follows the contract (rate and filter) step by step.
"""

from __future__ import annotations

import numpy as np
import pytest

from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, with_method
from tankctl.spec.model import METHODS, diag_layout, xd_layout
from tankctl.tools.sim.loop import run
from tankctl.tools.studies import shaping as ss

CONVERGED = 1e-4  # [m, rad] final error of every task (the unshaped proposed law: < 1e-9)


@pytest.mark.parametrize("method", METHODS)
def test_shaped_panda_study_keeps_the_torque_rate_below_1_nm_per_sample(method, bridge):
    spec = ss.shaped(with_method(load_spec("panda_paper"), method))
    r = run(spec, "generated", progress=False)
    assert r.ok
    assert ss.torque_steps(r).max() < ss.TORQUE_RATE_LIMIT_NM, ss.torque_steps(r).max()
    errors = [abs(float(r.task_error(j)[-1])) for j in range(len(spec.tasks))]
    assert max(errors) < CONVERGED, errors


def test_unshaped_paper_step_exceeds_it(bridge):
    """The check above can fail: the paper's step jumps by 10.4 Nm in one sample."""
    r = run(load_spec("panda_paper"), "generated", progress=False)
    assert ss.torque_steps(r).max() > 10 * ss.TORQUE_RATE_LIMIT_NM


def test_shaped_setpoint_moves_at_the_rate_limit_and_reports_it(bridge):
    """A 10 cm set-point step on x1 with rate limit 0.1 m/s only: the shaped set-point moves
    0.1 mm per 1 ms sample toward xd (1e-12 m: rounding); with a 50 ms filter only, it moves
    dt / (T + dt) of the remaining distance per sample."""
    spec = load_spec("panda_paper")
    gen = compiled_controller(spec)
    o = {s.name: s.offset for s in xd_layout(spec)}["x1"]
    dg = {s.name: s.offset for s in diag_layout(spec)}["setpoint_x1"]
    q, dq = spec.q0, np.zeros(spec.n)
    x0 = gen.task_values(q)
    xd = x0.copy()
    xd[o] -= 0.1
    state = gen.init(q)
    p = gen.params(rate_limit_x1=0.1)
    for k in range(1, 4):
        _, state, diag = gen.step(q, dq, xd, 1e-3, state, params=p)
        assert abs(diag[dg] - (x0[o] - k * 1e-4)) < 1e-12 and abs(diag[dg + 1] - x0[o + 1]) < 1e-12
    state = gen.init(q)
    p = gen.params(time_constant_x1=0.05)
    _, state, diag = gen.step(q, dq, xd, 1e-3, state, params=p)
    assert abs(diag[dg] - (x0[o] - 0.1 * 1e-3 / 0.051)) < 1e-12
