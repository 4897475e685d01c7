"""Passivity of the limits (tools/docs/control-step.md, "Limits"), audited from outside the
controller: tankctl.tools.audit.energy rebuilds S = T + sum V_i + V_b + E from MuJoCo's
kinematics and mass matrix and the controller's state (springs in use, shaped set-points,
tank; not diag), and books the environment's and the hard stops' work by quadrature.

Scenes (tankctl.tools.audit.limits): the paper's Panda with joint 7 0.12 rad below its upper
limit; `hard_push` (a 15 Nm twist the 12 Nm wrist cannot hold, then 100 N and 60 N pushes),
`wall` (40 N into a table and a 15 Nm twist held by a fixture: joint 7's bound stays active),
`schedule` (that contact, tank started at E_min, random stiffness every 50 ms). Each with the
Franka preset and with its torque/rate bounds alone, settle off/on, beta 0/0.5, plants
without/with hard stops; the proposed law, and the previous one on two scenes.

Asserted per case (R = S - S_0 - W_ext; "net": minus the plant's own balance error, the
RK4/quadrature error where a stop engages inside a sample, which no controller can see):
- the audit is the contract's storage: S = diag `storage` to 1e-9 J, on runs without limits
  and on every case (diag is read for nothing else but counts and the reported shortfalls);
- no divergence, no error status; E >= E_min - 1e-12 J at every sample (settled: down to the
  reserve, (1 - tank.reserve) E_min; probe and returned
  state); E above E_max only by the one booking that crosses it (energy.ceiling_violation);
- settle on: the largest rise of R over any window <= SETTLED_TOL_J net of the plant, and raw
  within the plant's own error;
- settle off: <= UNSETTLED_TOL_J (the O(dt^2) per-sample error of the explicit estimates, over
  events of fixed length: halves with dt, test_unsettled_rise_shrinks_with_dt);
- OVERPOWERED (`hard_push` on the plant without stops, where the 15 Nm twist beats the 12 Nm
  wrist and carries joint 7 some 6 rad past its limit): with the barrier (Franka preset) as
  passive as every other case; RUNAWAY, the same without a barrier (torque and rate bounds
  only, nothing stops the joint): under rate_policy yield (the default) the rate bound
  yields to braking, so the step leaves nothing unaccounted (RUNAWAY_UNACCOUNTED_J; it was
  17-600 J under the absolute rate bound, whirling joints); the settlement's shortfall once
  the tank and the springs are spent is paid from the tank's reserve below E_min
  (tank.reserve), so settled, nothing rises beyond what the step reports;
- a joint passes its limit by at most PAST_LIMIT_RAD outside OVERPOWERED.

Before the change of ce2e415 (at e5fde13: quadratic barrier, clipping paid by the tank only)
71 of these tests failed: S rose by up to 8.8e3 J in the runaway, by 0.06-0.75 J in the wall
and schedule scenes with settle on, and the tank reached E_max + 1.6e3 J.

Cost: 56 closed-loop runs of 1.5-3 s at 1 ms, two at 0.5 ms, two without limits: ~45 s of
CPU warm; the first run compiles 6 spec variants (~6 s each, cached on the C source).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tankctl.spec.load import load_spec
from tankctl.tools.audit import energy as en
from tankctl.tools.audit import limits as L

SETTLED_TOL_J = 1e-6  # the target; measured <= 6.2e-13 J net of the plant (raw: 2.0e-10 J without stops,
# 3.4e-4 J with them: the plant's own error where a stop engages)
# Without settling, per scene: about 2x the largest rise measured at dt = 1 ms (net of the
# plant): hard_push (stops) 0.113 J, wall 0.0223 J, schedule 0.0165 J; each halves with dt
# (test_unsettled_rise_shrinks_with_dt).
UNSETTLED_TOL_J = {"hard_push": 0.25, "wall": 0.05, "schedule": 0.04}
UNSETTLED_RUNAWAY_TOL_J = 20.0  # the runaway's rise beyond `unaccounted` without settling: 0.01-8.2 J measured
# Overpowered with the barrier, without settling: the explicit estimates' error while joint 7
# turns at ~45 rad/s (measured 0.070 / 0.43 J at beta = 0 / 0.5)
UNSETTLED_OVERPOWERED_TOL_J = 1.0
# The previous law in the wall scene with beta = 0.5: the rate bound yields on 44 samples
# (braking jumps of up to 88 Nm), whose explicit estimate misses 0.119 J at 1 ms; at 0.5 ms
# the same case neither yields nor rises (2e-14 J). Settled, it is exact (SETTLED_TOL_J).
UNSETTLED_PREVIOUS_WALL_TOL_J = 0.25
PAST_LIMIT_RAD = 0.1  # measured <= 0.074 rad (MuJoCo's soft stop: 0.053 rad; no barrier: 0.074)
S_VS_DIAG_J = 1e-9  # measured <= 1.9e-11 J (runs with S up to 500 J)
TANK_FLOOR_J = 1e-12
TANK_CEILING_J = 1e-9

CASES = L.matrix() + L.previous_cases()


@pytest.fixture(scope="module")
def audits(bridge):
    """case -> EnergyAudit, every case run once (compiled controllers shared)."""
    ctrls = {}
    return {c: L.run_case(c, ctrls)[1] for c in CASES}


def _ids(cases):
    return [c.label.replace(" ", "-") for c in cases]


# ------------------------------------------------------------- the audit itself


def test_potentials_are_the_integrals_of_their_forces():
    """The audit's closed forms against a numerical integral of the bounded force: orientation
    V(theta) = int min(k sin t, F) dt, barrier v(p) = int min(k s, k m) ds, saturated linear
    V(e) = int min(k s, F) ds (trapezoid rule, 20001 points; asserted to 1e-6 relative)."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        k, F = rng.uniform(1, 200), rng.uniform(0.5, 30)
        theta = rng.uniform(0, math.pi)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + math.sin(theta) * Kx + (1 - math.cos(theta)) * Kx @ Kx
        t = np.linspace(0, theta, 20001)
        ref = np.trapezoid(np.minimum(k * np.sin(t), F), t)  # smooth enough at 20001 points
        got = en.orientation_V(np.array([k]), np.array([F]), R[None], np.eye(3)[None])[0]
        assert abs(got - ref) < 1e-6 * max(1.0, ref), (k, F, theta, got, ref)
        e = rng.uniform(-1, 1, (1, 3))
        s = np.linspace(0, 1, 20001)
        ref = sum(np.trapezoid(np.minimum(k * s * abs(ej), F) * abs(ej), s) for ej in e[0])
        got = en.saturated_linear_V(np.full((1, 3), k), np.array([F]), e)[0]
        assert abs(got - ref) < 1e-6 * max(1.0, ref)


def test_barrier_potential_is_the_bounded_force_integral():
    spec = L.variant("franka", False)
    b = spec.limits.barrier
    j = 6
    for past in (0.0, 0.05, 0.1, 0.3, 2.0):  # depth into the layer below the upper limit, then beyond
        q = spec.q0.copy()
        q[j] = b.upper[j] - b.margin[j] + past
        s = np.linspace(0, past, 20001)
        ref = np.trapezoid(np.minimum(b.stiffness[j] * s, b.stiffness[j] * b.margin[j]), s)
        assert abs(en.barrier_V(spec, q[None])[0] - ref) < 1e-7  # the kink between grid points: O(h^2)


def test_own_rk4_is_mujocos():
    """The stop plant's RK4 (written out, to see every stage's constraint force) advances
    q, dq exactly as mj_step's RK4 on the plant without stops (measured: bit for bit)."""
    import mujoco

    spec = L.variant("franka", False)
    m = en._plant(spec, (en.SITE,), False, 1e-3)
    a, b = mujoco.MjData(m), mujoco.MjData(m)
    for d in (a, b):
        d.qpos[:], d.qvel[:] = spec.q0, 0.3
    ra, rb = en._RK4(mujoco, m, a), en._RK4(mujoco, m, b)
    rb.limited = True  # force the written-out stages
    rng = np.random.default_rng(1)
    for _ in range(200):
        f = rng.normal(0.0, 5.0, spec.n)
        ra.step(f, 1e-3), rb.step(f, 1e-3)
    assert np.array_equal(a.qpos, b.qpos) and np.array_equal(a.qvel, b.qvel)


@pytest.fixture(scope="module")
def unlimited(bridge):
    """The paper's spec without limits (settle off, and on), moderate loads at its q0."""
    scene = en.Scene("moderate", 2.0, (en.Twist(5.0, 0.2, 0.5), en.Push(20.0, (0, 0, -1), 1.0, 0.3),
                                       en.Push(15.0, (0, 1, 0), 1.5, 0.3)))
    out = {}
    for settle, spec in ((False, load_spec("panda_paper")), (True, L.variant("none", True, near_limit=False))):
        tr = en.simulate(spec, scene, hard_stops=False, beta=0.5)
        out[settle] = (tr, en.audit(tr, f"no limits, settle {settle}"))
    return out


@pytest.mark.parametrize("settle", [False, True])
def test_audit_storage_equals_diag_without_limits(unlimited, settle):
    """Validates the audit: T (mj_fullM), V_i (MuJoCo kinematics, state springs) and the
    probe's E reproduce the controller's diag storage: measured 1.0e-14 J (settle off and
    on). S on the states the calls return rises by 1.9e-3 / 2.3e-3 J where the sample's S
    rises by 1.1e-14 / 2.8e-14 J: those states hold each call's booking for the sample ahead."""
    tr, a = unlimited[settle]
    assert a.vs_diag_J <= S_VS_DIAG_J, a.vs_diag_parts_J
    assert a.plant_error_J < 1e-9  # the plant without stops balances to rounding
    # The returned state is not the store at the sample: S on it moves by each call's booking.
    assert a.booked_window_rise_J > 1e3 * max(a.max_window_rise_J, 1e-12)


@pytest.mark.parametrize("case", CASES, ids=_ids(CASES))
def test_audit_storage_equals_diag(audits, case):
    a = audits[case]
    assert a.vs_diag_J <= S_VS_DIAG_J, (a.vs_diag_parts_J, a)


# ------------------------------------------------------------- the runs


@pytest.mark.parametrize("case", CASES, ids=_ids(CASES))
def test_no_divergence_and_tank_bounds(audits, case):
    a = audits[case]
    assert a.diverged is None and a.failures == 0, a
    # settled samples may draw the tank into its reserve below E_min (tank.reserve), never further
    floor = -L.variant("franka", True).tank.reserve * L.variant("franka", True).tank.E_min if case.settle else 0.0
    assert a.min_E_minus_E_min_J >= floor - TANK_FLOOR_J, a
    # Above E_max only by the one booking that crosses it (overflow valve, capped refunds).
    assert a.E_max_violation_J <= TANK_CEILING_J, a


SETTLED = [c for c in CASES if c.settle]
UNSETTLED = [c for c in CASES if not c.settle]
# The 15 Nm twist on the plant without stops: the wrist cannot hold it (12 Nm), joint 7 turns
# The 15 Nm twist beats the 12 Nm wrist on a plant without stops: joint 7 is carried ~6 rad
# past its limit whatever the drive does.
OVERPOWERED = [c for c in CASES if c.scene == "hard_push" and not c.hard_stops]
# The same without the barrier: nothing stops joint 7, the wrist whirls (|dq| up to ~70 rad/s)
# with the tank at E_min and the springs spent, and commands that the 1000 Nm/s rate bound
# cannot take back in time push other joints along their motion: the step reports what it
# cannot pay (diag `unaccounted` and `unsettled`), and S rises by exactly that.
# The previous law (the paper's ref. [11]) overpowered with the barrier too: its x-hat springs
# follow at 40 rad/s and the clipping it cannot pay is reported (S rises 5.5 J settled, all of it
# in diag `unaccounted`).
RUNAWAY = [c for c in OVERPOWERED if c.limits == "torque_rate" or c.method == "previous"]


@pytest.mark.parametrize("case", [c for c in SETTLED if c not in RUNAWAY],
                         ids=_ids([c for c in SETTLED if c not in RUNAWAY]))
def test_settled_limits_create_no_energy(audits, case):
    a = audits[case]
    assert a.max_window_rise_net_J <= SETTLED_TOL_J, a
    assert a.max_window_rise_J <= SETTLED_TOL_J + a.plant_error_J, a


@pytest.mark.parametrize("case", [c for c in SETTLED if c in RUNAWAY], ids=_ids([c for c in SETTLED if c in RUNAWAY]))
def test_settled_runaway_rises_by_what_the_step_reports(audits, case):
    """S - W_ext rises by 20-470 J, all of it reported: diag `unaccounted` plus the
    settlement's `unsettled` (the contract's names for the clipping's and the settlement's
    unpaid parts; measured to <= 1.2e-11 J)."""
    a = audits[case]
    assert a.max_window_rise_unreported_all_J <= SETTLED_TOL_J, a


RUNAWAY_UNACCOUNTED_J = 1e-5  # measured <= 1.8e-6 J summed (gravity at the braking corner); 20-470 J absolute


RUNAWAY_PROPOSED = [c for c in RUNAWAY if c.method == "proposed"]


@pytest.mark.parametrize("case", RUNAWAY_PROPOSED, ids=_ids(RUNAWAY_PROPOSED))
def test_runaway_leaves_nothing_unaccounted_when_the_rate_bound_yields(audits, case):
    assert audits[case].unaccounted_J <= RUNAWAY_UNACCOUNTED_J, audits[case]


SETTLED_RUNAWAY = [c for c in SETTLED if c in RUNAWAY]


@pytest.mark.parametrize("case", SETTLED_RUNAWAY, ids=_ids(SETTLED_RUNAWAY))
def test_settled_runaway_creates_nothing_beyond_what_the_step_reports(audits, case):
    """Every settled runaway: with the rate bound yielding and the settlements' reserve, the
    runaway creates nothing beyond `unaccounted`. The whirling wrist at beta = 0 used to spend
    the whole 0.5 J reserve (S - W_ext rose 0.057 J, a strict xfail): the braking past the
    rate box now refills the reserve where it yields (measured 5.0e-13 J, the reserve's lowest
    point 0.478 J below E_min). beta = 0.5: 6.2e-12 J (1.25e-6 J, all of it unaccounted, before
    the fit's budget counted only what softening can release)."""
    assert audits[case].max_window_rise_unreported_J <= SETTLED_TOL_J, audits[case]
    if case.method == "proposed":  # and nothing unaccounted either: S - W_ext itself does not rise
        assert audits[case].max_window_rise_net_J <= SETTLED_TOL_J, audits[case]


@pytest.mark.parametrize("case", [c for c in UNSETTLED if c not in RUNAWAY],
                         ids=_ids([c for c in UNSETTLED if c not in RUNAWAY]))
def test_unsettled_limits_create_no_more_than_discretisation(audits, case):
    a = audits[case]
    tol = UNSETTLED_OVERPOWERED_TOL_J if case in OVERPOWERED else UNSETTLED_TOL_J[case.scene]
    if case.method == "previous" and case.scene == "wall" and case.beta > 0:
        tol = UNSETTLED_PREVIOUS_WALL_TOL_J
    assert a.max_window_rise_net_J <= tol, a


@pytest.mark.parametrize("case", [c for c in UNSETTLED if c in RUNAWAY], ids=_ids([c for c in UNSETTLED if c in RUNAWAY]))
def test_unsettled_runaway_beyond_what_the_step_reports(audits, case):
    assert audits[case].max_window_rise_unreported_J <= UNSETTLED_RUNAWAY_TOL_J, audits[case]


HELD = [c for c in CASES if c not in OVERPOWERED]


@pytest.mark.parametrize("case", HELD, ids=_ids(HELD))
def test_joint_past_its_limit_is_bounded(audits, case):
    assert audits[case].max_past_limit_rad <= PAST_LIMIT_RAD, audits[case]


@pytest.mark.parametrize("case", [L.Case("wall", "franka", False, 0.5, False), L.Case("hard_push", "franka", False, 0.5, True)],
                         ids=["wall-free", "hard_push-stops"])
def test_unsettled_rise_shrinks_with_dt(audits, case):
    """The unsettled rise is discretisation: halving dt halves it (O(dt^2) per sample over an
    event of fixed length, ~17 ms here). Measured 0.0223 / 0.0103 / 0.00496 J (wall) and
    0.113 / 0.0567 / 0.0283 J (hard_push, stops) at 1 / 0.5 / 0.25 ms."""
    coarse, fine = audits[case].max_window_rise_net_J, L.run_case(L.half_dt(case))[1].max_window_rise_net_J
    assert fine < coarse / 1.8, (coarse, fine)
