"""The previous law's x_hat update and tank power at the predicted mid-sample velocity
(tools/docs/control-step.md, "Previous", step 5; derivations.md section 8).

At rest after a set-point step of a lower task, the explicit update (x_hat rate at the start
of the sample) gave x_hat+ = x_hat while the held lower-task torque accelerated the robot: S
rose in that one sample by the held torque's work, 1/2 dt^2 a^T M^-1 a (a = tau - g, the
torque beyond gravity), x4 per halving of dt. With dq_m = dq + dt/2 M^-1 (tau - g - C dq)
the potential V(x_hat) drops by that work up to O(dt^4).

The UR10 of tests/specs/ur10_light_wrist.yaml (previous law), at rest at q0, steps its
orientation set-point by 0.2 rad at t = 20 ms (MuJoCo RK4, generated backend). Measured rise
of S - S0 - W_ext over the step's sample (diag storage, the set-point jump removed):

    dt        explicit update (before)    mid-sample (now)
    1 ms      9.32e-2 J                   2.17e-3 J
    0.5 ms    2.33e-2 J  (x4.0)           1.36e-4 J  (x16.0)
    0.25 ms   5.83e-3 J  (x4.0)           8.48e-6 J  (x16.0)

The explicit rise equals 1/2 dt^2 a^T M^-1 a of the step's sample to 0.2 % (measured here
from the log); the mid-sample rise is 2.3 % of it at 1 ms, 0.58 % at 0.5 ms. Cost: one
compile (~3 s) and 3 runs of 30-120 samples.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from tankctl.spec.load import load_spec, parse_spec, robot_for
from tankctl.tools.sim import interaction as it
from tankctl.tools.sim.controller import make_controller

SPECS = Path(__file__).parent / "specs"
T_STEP, DURATION = 0.02, 0.03  # [s]
# Bound on the mid-sample rise at 1 ms [J]: measured 2.17e-3 (about 2.3x below).
RISE_BOUND_J = 5e-3


@pytest.fixture(scope="module")
def runs(bridge):
    """{dt: (rise over the step's sample [J], 1/2 dt^2 a^T M^-1 a of that sample [J])}."""
    raw = load_spec(str(SPECS / "ur10_light_wrist.yaml")).raw
    spec = parse_spec({**raw, "method": "previous",
                       "scenario": {"duration": DURATION, "steps": [{"t": T_STEP, "task": "rot", "offset": [0, 0, 0.2]}]}},
                      source="ur10_light_wrist (previous, rot step)")
    ctrl = make_controller(spec, "generated")
    model = robot_for(spec.robot).model
    data = model.createData()
    out = {}
    for dt in (1e-3, 5e-4, 2.5e-4):
        ir = it.simulate(spec, it.scenes(spec, free=True)["free"], controller=ctrl, dt=dt)
        mg, k = it.margin(ir), int(round(T_STEP / dt))
        r = ir.run
        assert np.abs(r.dq[k]).max() < 1e-9  # at rest when the set-point steps
        a = r.tau[k] - pin.computeGeneralizedGravity(model, data, r.q[k])
        explicit = 0.5 * dt**2 * a @ np.linalg.solve(pin.crba(model, data, r.q[k]), a)
        out[dt] = (mg[k + 1] - mg[k], explicit, np.abs(np.diff(mg[:k])).max())
    return out


def test_explicit_rise_is_the_held_torques_work(runs):
    """The sample the explicit update got wrong: 1/2 dt^2 a^T M^-1 a = 9.3e-2 J at 1 ms, x4 per
    halving (the old rise, measured 9.32e-2 / 2.33e-2 / 5.83e-3 J)."""
    w = [runs[dt][1] for dt in (1e-3, 5e-4, 2.5e-4)]
    assert 0.09 < w[0] < 0.097
    assert 3.9 < w[0] / w[1] < 4.1 and 3.9 < w[1] / w[2] < 4.1


def test_midpoint_rise_is_small_and_fourth_order(runs):
    rise = [runs[dt][0] for dt in (1e-3, 5e-4, 2.5e-4)]
    assert all(runs[dt][2] < 1e-12 for dt in runs)  # nothing moves before the step
    assert 0.0 < rise[0] < RISE_BOUND_J
    assert rise[0] < 0.05 * runs[1e-3][1]  # measured 2.3 % of the explicit update's rise
    for coarse, fine in zip(rise, rise[1:]):  # measured x16.0, x16.0: O(dt^4) per sample
        assert 12.0 < coarse / fine < 20.0, rise
