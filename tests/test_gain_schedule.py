"""Random gain schedules on the Panda in contact (tools/sim/interaction.py's scenes and energy
audit): stiffness changes are paid through the tank, so S - W_ext does not rise; the
classical law, which applies them directly, injects energy under the same schedule.

Schedule (seeded): every 0.25 s each task's K x f (f uniform in [0.3, 3]), D x sqrt(f) x
[0.5, 1.5], saturation bounds x [0.5, 2]; the IV-B set-point step at t = 2 s as usual.
Measured (max rise of margin = S - S(0) - W_ext, set-point jumps removed, over any interval):
- proposed with settled samples (tank.settle): 5.7e-14 J (wall, spring, pulse): exact, held
  to it.PASSIVE_TOL_J['proposed'] = 2e-8 J, the interaction audit's tolerance.
- proposed without settling: 1.8e-14 (wall), 1.94e-5 (spring), 2.3e-7 J (pulse). The
  stiffness change itself is exact at its sample (S is continuous across it); what rises is
  the O(dt^2) error of the held torque in the few samples after a jump of K and D (moving
  robot, K up to 3x: it grows like K |dq dt|^2), which the interaction audit's 2e-8 J does
  not cover. Allowed: 6e-5 J (3x the largest); settled samples remove it (above).
- classical: max_margin 0.42 (wall), 0.81 (spring), 0.70 J (pulse); max rise 0.42, 1.2, 2.9 J.
Cost: 7 runs of 8 s at 1 ms, ~1 s each.
"""

from __future__ import annotations

import copy

import pytest

from tankctl.spec.load import load_spec, parse_spec
from tankctl.spec.model import default_params
from tankctl.tools.audit import energy as en
from tankctl.tools.sim import interaction as it

PERIOD_S = 0.25
UNSETTLED_TOL_J = 6e-5
CLASSICAL_MIN_J = 0.2  # the classical law's max_margin must exceed this in every scene (measured >= 0.42 J)


def gain_schedule(spec, seed: int, period: float = PERIOD_S):
    """t [s] -> parameter vector: piecewise-constant random gains (module docstring)."""
    vecs = en.random_gains(spec, default_params(spec), period, spec.scenario.duration_s, seed)
    return lambda t: vecs[int(t / period)]


def _spec(method: str, settle: bool = False):
    raw = copy.deepcopy(load_spec("panda_paper").raw)
    raw["method"] = method
    raw["tank"]["settle"] = settle
    return parse_spec(raw, source=f"panda_paper ({method}, settle {settle})")


@pytest.mark.parametrize("scene", ["wall", "spring", "pulse"])
def test_settled_proposed_law_pays_every_gain_change(scene, bridge):
    spec = _spec("proposed", settle=True)
    ir = it.simulate(spec, it.scenes(spec)[scene], params=gain_schedule(spec, 1))
    a = it.audit(ir)
    blend = ir.run.col("stiffness_blend")
    assert blend.min() < 1.0  # the tank could not always pay at once: partial moves were made
    assert a.max_rise <= it.PASSIVE_TOL_J["proposed"], a
    assert a.min_tank >= -1e-12


@pytest.mark.parametrize("scene", ["spring", "pulse"])
def test_proposed_law_without_settling_and_classical_under_the_same_schedule(scene, bridge):
    spec = _spec("proposed")
    a = it.audit(it.simulate(spec, it.scenes(spec)[scene], params=gain_schedule(spec, 1)))
    assert a.max_rise <= UNSETTLED_TOL_J, a
    c = _spec("classical")
    b = it.audit(it.simulate(c, it.scenes(c)[scene], params=gain_schedule(c, 1)))
    assert b.max_margin > CLASSICAL_MIN_J and b.max_margin > 1e3 * a.max_rise, b
