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

from tankctl.codegen.emit import write_c
from tankctl.pipeline import generate_sources
from tankctl.runtime.compile import compile_shared
from tankctl.runtime.controller import CompiledController
from tankctl.spec.load import load_spec
from tankctl.spec.model import params_layout, pays_stiffness, state_layout
from tankctl.tools.reference import NumericController
from tests.test_equivalence import SPECS, random_inputs
from tests.test_params import random_params

N_SAMPLES = 40


def _both(spec, tmp_path):
    gen, _, _ = generate_sources(spec)
    files = write_c(gen, tmp_path)
    fast = compile_shared(files[0], tmp_path / f"lib{spec.name}_fast.so").path
    general = compile_shared(files[0], tmp_path / f"lib{spec.name}_general.so",
                             extra_flags=(f"-D{spec.name.upper()}_NO_FAST_PATH",)).path
    return CompiledController.from_spec(fast, spec), CompiledController.from_spec(general, spec)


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
    spec = load_spec(SPECS[spec_key]).with_method(method)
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
