"""Generated C against the independent numeric reference, step by step.

For each spec and method: 200 seeded random (q, dq, xd, state, dt), including tanks in
the valve's smoothing band and at E_min, large errors that saturate the springs, and
steps long enough for the discrete-time guard to act, every other sample with random
set-point velocities (NAME_track). Tolerance: 1e-9 relative to the
largest entry of each output vector (measured: ~1e-13).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, with_method
from tankctl.spec.model import state_layout
from tankctl.tools.reference import NumericController

SPECS = {
    "panda_paper": "panda_paper",
    "double_pendulum_paper": "double_pendulum_paper",
    "ur5_mixed": str(Path(__file__).parent / "specs" / "ur5_mixed.yaml"),
    "kinova_continuous": str(Path(__file__).parent / "specs" / "kinova_continuous.yaml"),
}
N_SAMPLES = 200
RTOL = 1e-9


def random_inputs(spec, gen, num, rng):
    """(q, dq, xd, dt, state) near the spec's q0 with deliberately wide spreads."""
    n = spec.n
    q = spec.q0 + rng.uniform(-0.6, 0.6, n)
    dq = rng.normal(0.0, 1.0, n)
    xd = num.desired_at_q(spec.q0 + rng.uniform(-0.4, 0.4, n))
    dt = float(rng.choice([1e-3, 1e-3, 5e-3, 2e-2]))
    state = gen.init(spec.q0 + rng.uniform(-0.3, 0.3, n))
    if spec.tank is not None and spec.method != "classical":
        t = spec.tank
        state[0] = rng.choice([
            rng.uniform(t.E_min, t.E_max * 1.2),
            t.E_min + rng.uniform(0, max(t.delta_alpha, 1e-3)),
            t.E_min,
            t.E_min + 1e-3,
        ])
    return q, dq, xd, dt, state


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


@pytest.mark.parametrize("method", ["classical", "previous", "proposed"])
@pytest.mark.parametrize("spec_key", list(SPECS))
def test_generated_equals_numeric(spec_key, method, bridge):
    spec = with_method(load_spec(SPECS[spec_key]), method)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng([list(SPECS).index(spec_key), ["classical", "previous", "proposed"].index(method)])
    worst = {"tau": 0.0, "state": 0.0, "diag": 0.0}
    for k in range(N_SAMPLES):
        q, dq, xd, dt, state = random_inputs(spec, gen, num, rng)
        # every other sample with moving set-points (xd_dot: NAME_track), up to ~1 m/s
        xd_dot = rng.normal(0.0, 0.3, gen.nxd_dot) if k % 2 else None
        tau_g, st_g, d_g = gen.step(q, dq, xd, dt, state, xd_dot=xd_dot)
        tau_n, st_n, d_n = num.step(q, dq, xd, dt, state, xd_dot=xd_dot)
        worst["tau"] = max(worst["tau"], _rel(tau_g, tau_n))
        worst["state"] = max(worst["state"], _rel(st_g, st_n))
        worst["diag"] = max(worst["diag"], _rel(d_g, d_n))
    assert max(worst.values()) < RTOL, f"{spec_key}/{method}: worst relative errors {worst}"


def test_state_layout_of_previous_holds_rotations(bridge):
    """The previous method's orientation x_hat is a rotation after init (row-major R)."""
    spec = with_method(load_spec("panda_paper"), "previous")
    gen = compiled_controller(spec)
    state = gen.init(spec.q0)
    slot = [s for s in state_layout(spec) if s.name == "x3_hat"][0]
    R = state[slot.offset : slot.offset + 9].reshape(3, 3)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
