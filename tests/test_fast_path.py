"""The step's fast path (tools/docs/control-step.md, "Fast path"): when shaping is off and
the springs in use are the requested ones, NAME_step runs a kernel without the shaping and
stiffness-change code. It must give the general kernel's result bit for bit there (exact
equality, no tolerance: the two kernels do the same arithmetic on the same values), and
the general kernel elsewhere. The general kernel is the library built with
-DNAME_NO_FAST_PATH.
"""

from __future__ import annotations


import numpy as np
import pytest

from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, with_method
from tankctl.spec.model import params_layout, pays_stiffness, state_layout
from tankctl.tools.reference import NumericController
from tests.test_equivalence import SPECS, random_inputs
from tests.test_params import random_params

N_SAMPLES = 40


def _both(spec, tmp_path):
    """(the library as shipped, the same C built with -DNAME_NO_FAST_PATH), both from the
    controller cache: each spec's two builds compile once per cache, not once per test."""
    return compiled_controller(spec), compiled_controller(spec, flags=(f"-D{spec.name.upper()}_NO_FAST_PATH",))


def _slot(layout, name):
    s = {sl.name: sl for sl in layout}[name]
    return slice(s.offset, s.offset + s.size)


def _steady(spec, p, state):
    """Shaping off in p, and the springs in use in state set to p's."""
    p = p.copy()
    for t in spec.tasks:
        p[_slot(params_layout(spec), f"rate_limit_{t.name}")] = 0.0
        p[_slot(params_layout(spec), f"time_constant_{t.name}")] = 0.0
        if pays_stiffness(spec):
            state[_slot(state_layout(spec), f"K_used_{t.name}")] = p[_slot(params_layout(spec), f"K_{t.name}")]
            if t.saturation is not None:
                state[_slot(state_layout(spec), f"saturation_used_{t.name}")] = \
                    p[_slot(params_layout(spec), f"saturation_{t.name}")]
    return p


@pytest.mark.parametrize("method", ["classical", "previous", "proposed"])
@pytest.mark.parametrize("spec_key", ["panda_paper", "ur5_mixed"])
def test_fast_path_is_the_general_step_bit_for_bit(spec_key, method, bridge, tmp_path):
    spec = with_method(load_spec(SPECS[spec_key]), method)
    fast, general = _both(spec, tmp_path)
    num = NumericController(spec)
    rng = np.random.default_rng([17, len(spec_key), len(method)])
    for k in range(N_SAMPLES):
        q, dq, xd, dt, state = random_inputs(spec, fast, num, rng)
        p = random_params(spec, rng)
        if k % 2 == 0:  # the fast path's condition holds
            p = _steady(spec, p, state)
        if spec.method != "classical":
            state[0] = max(state[0], p[_slot(params_layout(spec), "E_min")][0])
        a = fast.step(q, dq, xd, dt, state, params=p)
        b = general.step(q, dq, xd, dt, state, params=p)
        for x, y in zip(a, b):
            assert np.array_equal(x, y), (k, np.abs(np.asarray(x) - np.asarray(y)).max())


def test_fast_path_with_the_default_params_and_settled_samples(bridge, tmp_path):
    """Twenty closed calls at the spec's values (NULL params: the fast path every call) with
    settled samples on: the same trajectory of states as the general kernel."""
    import yaml

    from tankctl.spec.load import parse_spec, resolve_spec_path
    raw = yaml.safe_load(resolve_spec_path("panda_paper").read_text())
    raw["tank"]["settle"] = True
    raw["name"] = "panda_settled"
    spec = parse_spec(raw)
    fast, general = _both(spec, tmp_path)
    q, dq = spec.q0 + 0.05, np.full(spec.n, 0.1)
    xd = fast.task_values(spec.q0)
    s_f = s_g = fast.init(q)
    for _ in range(20):
        tau_f, s_f, d_f = fast.step(q, dq, xd, 1e-3, s_f)
        tau_g, s_g, d_g = general.step(q, dq, xd, 1e-3, s_g)
        assert np.array_equal(tau_f, tau_g) and np.array_equal(s_f, s_g) and np.array_equal(d_f, d_g)
        q = q + 1e-3 * dq


@pytest.mark.parametrize("method", ["previous", "proposed"])
def test_fitted_command_kernel_is_the_single_pass_step_bit_for_bit(method, bridge, tmp_path):
    """With limits on a tank law the wrapper runs the step without the command's projection
    and, where its `refit` flag says the clipped command does not fit, the step with it
    (control-step.md, "Fast path"). -DNAME_NO_FAST_PATH runs the fitted step every call: the
    two builds agree bit for bit on samples that need the fit (tank at E_min, springs nearly
    spent, fast joints against a tight rate box) and on samples that do not."""
    from tests.test_limits import ACTING, paper, with_limits

    spec = with_limits(paper(), ACTING, method, settle=True)
    fast, general = _both(spec, tmp_path)
    num = NumericController(spec)
    slots = state_layout(spec)
    tau_slot = _slot(slots, "tau_command")
    rng = np.random.default_rng(31)
    fitted = plain = 0
    from tankctl.tools.reference import limits as rl

    for k in range(N_SAMPLES):
        q = spec.q0 + rng.uniform(-0.4, 0.4, spec.n)
        dq = rng.normal(0.0, 1.5, spec.n)
        xd = num.desired_at_q(spec.q0 + rng.uniform(-0.3, 0.3, spec.n))
        state = fast.init(spec.q0)
        if k % 2 == 0:  # the stores spent: the clipped command often does not fit
            state[0] = spec.tank.E_min
            for s in slots:
                if s.name.startswith(("K_used_", "saturation_used_")):
                    state[s.offset:s.offset + s.size] *= 1e-6
        state[tau_slot] += rng.normal(0.0, 3.0, spec.n)
        a = fast.step(q, dq, xd, 1e-3, state)
        b = general.step(q, dq, xd, 1e-3, state)
        for x, y in zip(a, b):
            assert np.array_equal(x, y), (k, np.abs(np.asarray(x) - np.asarray(y)).max())
        d = num.details(q, dq, xd, 1e-3, state)
        clipped = rl.command(spec.limits, d.tau_law, state[tau_slot], 1e-3).tau
        fitted, plain = fitted + (not np.array_equal(clipped, d.tau)), plain + np.array_equal(clipped, d.tau)
    assert fitted >= 5 and plain >= 5, (fitted, plain)
