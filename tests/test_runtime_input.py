"""Bad runtime input to NAME_step: a non-zero status, the documented fallback torque
(g(q) when q is finite, else zeros), the state left unchanged, diag zeroed, never NaN."""

from __future__ import annotations

import ctypes

import numpy as np
import pinocchio as pin
import pytest

from tankctl.errors import ControllerStatusError, TankctlError
from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, robot_for, with_method

ERR_NULL, ERR_NONFINITE_INPUT, ERR_BAD_DT, ERR_BAD_STATE = 1, 2, 3, 4


@pytest.fixture(scope="module", params=["proposed", "previous", "classical"])
def setup(request, bridge):
    spec = with_method(load_spec("panda_paper"), request.param)
    ctrl = compiled_controller(spec)
    q = spec.q0 + 0.1
    dq = np.full(spec.n, 0.2)
    xd = ctrl.task_values(spec.q0)
    state = ctrl.init(spec.q0)
    robot = robot_for(spec.robot)
    g_q = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), q)
    return spec, ctrl, q, dq, xd, state, g_q


def _call(ctrl, q, dq, xd, dt, state, diag=True):
    st = state.copy()
    tau = np.full(ctrl.nq, 123.0)
    dg = np.full(ctrl.ndiag, 7.0) if diag else None
    status = ctrl.step_raw(q, dq, xd, dt, st, tau, dg)
    return status, tau, st, dg


BAD = {
    "NaN in q": lambda q, dq, xd, s: (np.where(np.arange(q.size) == 2, np.nan, q), dq, xd, s),
    "Inf in q": lambda q, dq, xd, s: (np.where(np.arange(q.size) == 0, np.inf, q), dq, xd, s),
    "NaN in dq": lambda q, dq, xd, s: (q, np.where(np.arange(dq.size) == 1, np.nan, dq), xd, s),
    "-Inf in dq": lambda q, dq, xd, s: (q, np.where(np.arange(dq.size) == 6, -np.inf, dq), xd, s),
    "NaN in xd": lambda q, dq, xd, s: (q, dq, np.where(np.arange(xd.size) == 3, np.nan, xd), s),
    "Inf in xd": lambda q, dq, xd, s: (q, dq, np.where(np.arange(xd.size) == 0, np.inf, xd), s),
    "NaN in state": lambda q, dq, xd, s: (q, dq, xd, np.full_like(s, np.nan)),
}


@pytest.mark.parametrize("case", list(BAD))
def test_nonfinite_inputs(case, setup):
    spec, ctrl, q, dq, xd, state, g_q = setup
    q2, dq2, xd2, s2 = BAD[case](q, dq, xd, state)
    status, tau, st, dg = _call(ctrl, q2, dq2, xd2, 1e-3, s2)
    assert status == ERR_NONFINITE_INPUT
    assert np.all(np.isfinite(tau)) and np.all(dg == 0.0)
    np.testing.assert_array_equal(st, s2)  # untouched (NaN compares equal here)
    expected = np.zeros(spec.n) if not np.all(np.isfinite(q2)) else g_q
    np.testing.assert_allclose(tau, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dt", [0.0, -1e-3, np.nan, np.inf])
def test_bad_dt(dt, setup):
    spec, ctrl, q, dq, xd, state, g_q = setup
    status, tau, st, dg = _call(ctrl, q, dq, xd, dt, state)
    assert status == ERR_BAD_DT
    np.testing.assert_allclose(tau, g_q, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(st, state)


@pytest.mark.parametrize("E", [0.999, 0.0, -5.0])
def test_tank_below_E_min(E, setup):
    spec, ctrl, q, dq, xd, state, g_q = setup
    if spec.method == "classical":
        pytest.skip("the classical law has no tank")
    bad = state.copy()
    bad[0] = E
    status, tau, st, dg = _call(ctrl, q, dq, xd, 1e-3, bad)
    assert status == ERR_BAD_STATE
    np.testing.assert_allclose(tau, g_q, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(st, bad)


def test_null_pointers(setup):
    spec, ctrl, q, dq, xd, state, g_q = setup
    dptr = ctypes.POINTER(ctypes.c_double)
    p = lambda a: a.ctypes.data_as(dptr)  # noqa: E731
    tau = np.full(spec.n, 9.0)
    st = state.copy()
    step = ctrl._step
    assert step(None, p(dq), p(xd), 1e-3, None, p(st), p(tau), None) == ERR_NULL  # params NULL is valid
    assert np.all(tau == 0.0)  # q unknown: zeros
    for args in [(p(q), None, p(xd)), (p(q), p(dq), None)]:
        tau[:] = 9.0
        assert step(*args, 1e-3, None, p(st), p(tau), None) == ERR_NULL
        np.testing.assert_allclose(tau, g_q, rtol=1e-12, atol=1e-12)
    assert step(p(q), p(dq), p(xd), 1e-3, None, None, p(tau), None) == ERR_NULL
    assert step(p(q), p(dq), p(xd), 1e-3, None, p(st), None, None) == ERR_NULL  # nowhere to write
    np.testing.assert_array_equal(st, state)
    assert ctrl._init(None, p(st)) == ERR_NULL and ctrl._init(p(q), None) == ERR_NULL


def test_diag_may_be_null(setup):
    spec, ctrl, q, dq, xd, state, g_q = setup
    status, tau, st, _ = _call(ctrl, q, dq, xd, 1e-3, state, diag=False)
    assert status == 0 and np.all(np.isfinite(tau))


def test_python_runtime_raises_with_the_fallback(setup):
    spec, ctrl, q, dq, xd, state, g_q = setup
    with pytest.raises(ControllerStatusError, match="status 3: dt is not a finite number > 0") as info:
        ctrl.step(q, dq, xd, 0.0, state)
    np.testing.assert_allclose(info.value.fallback_tau, g_q, rtol=1e-12, atol=1e-12)
    with pytest.raises(TankctlError, match=r"q must have shape \(7,\), got \(6,\)"):
        ctrl.step(q[:6], dq, xd, 1e-3, state)
    assert ctrl.status_string(99) == "unknown status"
