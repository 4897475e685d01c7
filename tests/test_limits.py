"""Limits inside the step (spec `limits`, tools/docs/control-step.md, "Limits"): the
joint-limit barrier, torque saturation and the torque-rate limit, with the tank paying the
clipping's work.

- generated C = numeric reference with every limit acting (random inputs, 1e-9 relative,
  as tests/test_equivalence.py; measured ~1e-13);
- the rate limit holds |tau_k - tau_k-1| <= rate dt up to one rounding of the clip (the
  difference of two doubles of ~50 Nm: 1e-12 Nm);
- in MuJoCo on the Panda, a push that saturates the wrist keeps
  S - W_ext - (reported unaccounted energy) from rising: exactly (rounding) with settled
  samples, up to the O(dt^2) error of the explicit estimate without (shrinks 4x per halving);
- a hold near a joint limit and a push into it: the joint stays inside its limit (the run
  without the barrier passes it) and S stays passive;
- with `limits` absent, layouts and steps are those of the paper (the committed C of the
  paper specs is diffed by tests/test_codegen.py).

Cost: ~14 closed-loop runs of 2-8 s simulated time, ~40 s in all.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pinocchio as pin
import pytest

from tankctl.errors import SpecError
from tankctl.pipeline import compiled_controller
from tankctl.spec.load import load_spec, parse_spec, robot_for
from tankctl.spec.model import diag_layout, settles, state_layout
from tankctl.tools.reference import NumericController
from tankctl.tools.sim import interaction as it
from tankctl.tools.sim.loop import run

RTOL = 1e-9
# Limits that all act on random inputs near q0: low wrist bounds, a slow rate and a wide
# barrier layer on a narrowed joint 1 range (q0_1 = 0 sits 0.1 rad inside the layer).
ACTING = {"preset": "franka", "torque": [87, 87, 87, 87, 2, 2, 2], "torque_rate": 300,
          "barrier": {"margin": 0.3, "lower": [-0.2, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]}}
# A wrist bound that the 20 N pulses of the interaction scene cross (joint 6 needs up to
# 7.2 Nm during them, <= 3.0 Nm otherwise) and Franka's rate limit.
WRIST = {"torque": [87, 87, 87, 87, 12, 4, 12], "torque_rate": 1000}


def with_limits(base, limits, method=None, settle=None, **raw):
    new = {**base.raw, **raw, "limits": limits}
    if method:
        new["method"] = method
    if settle is not None:
        new["tank"] = {**base.raw["tank"], "settle": settle}
    return parse_spec(new, source=f"{base.name} (limits)")


@lru_cache(maxsize=None)
def paper():
    return load_spec("panda_paper")


@pytest.mark.parametrize("method,settle", [("classical", False), ("previous", False), ("previous", True),
                                           ("proposed", False), ("proposed", True)])
def test_generated_equals_numeric_with_limits_acting(method, settle, bridge):
    spec = with_limits(paper(), ACTING, method, settle if method != "classical" else None)
    gen, num = compiled_controller(spec), NumericController(spec)
    rng = np.random.default_rng(15)
    d = {s.name: s.offset for s in diag_layout(spec)}
    acted = {"saturated": 0, "rate_limited": 0, "barrier_joints": 0}
    worst = 0.0
    for _ in range(100):
        q = spec.q0 + rng.uniform(-0.4, 0.4, spec.n)
        dq = rng.normal(0.0, 1.0, spec.n)
        xd = num.desired_at_q(spec.q0 + rng.uniform(-0.3, 0.3, spec.n))
        state = gen.init(spec.q0)
        # settled: 0.7 E_min too, in the settlements' reserve, where the command refills it
        low = [0.7 * spec.tank.E_min] if settle else []
        state[0] = rng.choice(low + [spec.tank.E_min, spec.tank.E_min + 0.01, 5.0, spec.tank.E_max]) \
            if method != "classical" else 0.0
        state[state_layout(spec)[-1].offset:] += rng.normal(0.0, 3.0, spec.n)  # a previous command
        a = gen.step(q, dq, xd, 1e-3, state)
        b = num.step(q, dq, xd, 1e-3, state)
        for x, y in zip(a, b):
            worst = max(worst, np.abs(x - y).max() / max(np.abs(y).max(), 1e-12))
        for k in acted:
            acted[k] += int(b[2][d[k]] > 0)
    assert worst <= RTOL, f"generated vs numeric: {worst:.3g} relative"
    assert all(v > 10 for v in acted.values()), f"the limits must act in the test: {acted}"


@lru_cache(maxsize=None)
def franka_run(settle: bool):
    spec = with_limits(paper(), {"preset": "franka"}, settle=settle)
    return run(spec, "generated", progress=False, controller=compiled_controller(spec))


@pytest.mark.parametrize("settle", [False, True])
def test_rate_limit_holds_exactly(settle):
    r = franka_run(settle)
    bound = 1000.0 * r.spec.sample_time_s
    step = np.abs(np.diff(r.tau, axis=0))
    assert step.max() <= bound + 1e-12, f"|dtau| reached {step.max()!r} Nm > {bound} Nm"
    assert (r.col("rate_limited") > 0).sum() > 5  # it acts at the IV-B set-point step
    assert np.all(np.abs(r.tau) <= np.array([87, 87, 87, 87, 12, 12, 12]))


def test_options_off_leave_the_paper_layouts_and_steps():
    base = paper()
    assert base.limits is None
    assert not any(s.name == "tau_command" for s in state_layout(base))  # (tuning slots: issue 13)
    assert not any(s.name in ("V_barrier", "unaccounted") for s in diag_layout(base))
    with pytest.raises(SpecError, match="limits.preset"):
        with_limits(base, {"preset": "kuka"})
    with pytest.raises(SpecError, match="limits.torque"):
        with_limits(base, {"torque": [1, 2]})
    with pytest.raises(SpecError, match="limits.barrier.margin"):
        with_limits(base, {"barrier": {"margin": 2.0}})


@pytest.mark.parametrize("spec_path", ["tests/specs/xarm7_light_wrist.yaml", "tests/specs/kinova_continuous.yaml"])
def test_franka_preset_is_refused_on_another_arm(spec_path):
    """libfranka's 87/12 Nm on an xArm7 (drives of about 50 Nm) would be a silent lie: the
    preset names the robot it is for and what to write instead; on the FR3 it is accepted."""
    base = load_spec(spec_path)
    with pytest.raises(SpecError, match=r"limits.preset: 'franka'.*Panda/FR3.*limits.torque and limits.torque_rate"):
        parse_spec({**base.raw, "limits": {"preset": "franka"}})
    fr3 = load_spec("fr3_paper")
    assert parse_spec({**fr3.raw, "limits": {"preset": "franka"}}).limits.torque[0] == 87.0


def unaccounted_margin(ir) -> np.ndarray:
    """S(t) - S(0) - W_ext(t) - (what the step reported it did not account for), set-point jumps removed."""
    r = ir.run
    # unaccounted of call k: over sample k (in S at k+1); unsettled of call k+1: over sample k too.
    reported = np.concatenate([[0.0], np.cumsum(r.col("unaccounted"))[:-1]])
    if settles(r.spec):
        reported = reported + np.cumsum(r.col("unsettled"))
    return it.margin(ir) - reported


@lru_cache(maxsize=None)
def pulse(method: str, settle: bool, dt: float | None = None):
    spec = with_limits(paper(), WRIST, method, settle)
    return it.simulate(spec, it.scenes(spec)["pulse"], controller=compiled_controller(spec), dt=dt)


@pytest.mark.parametrize("method", ["previous", "proposed"])
def test_saturating_push_is_accounted_exactly_with_settled_samples(method):
    ir = pulse(method, True)
    r = ir.run
    assert (r.col("saturated") > 0).sum() > 20 or (r.col("rate_limited") > 0).sum() > 20
    mg = unaccounted_margin(ir)
    # Rounding of S over 8000 samples of O(10 J) sums (measured: 3e-14 J).
    assert it.max_rise(mg) <= 1e-10, f"S - W_ext - unaccounted rose by {it.max_rise(mg):.3g} J"


def test_saturating_push_estimate_shrinks_with_dt():
    """Without settling the clipping's work is booked as dt dq^T (tau - tau_law) and paid from
    the sample's dissipation, the tank and the springs: the margin's rise is the estimate's
    discretisation error (proposed law, wrist saturated by the pulses; measured 3.7e-4,
    1.4e-4, 6.0e-5 J at dt, dt/2, dt/4: x2.7 then x2.3 per halving)."""
    coarse, fine = pulse("proposed", False), pulse("proposed", False, 5e-4)
    assert (coarse.run.col("saturated") > 0).sum() > 20
    rise = [it.max_rise(unaccounted_margin(ir)) for ir in (coarse, fine)]
    assert rise[0] < 1e-3  # measured 3.7e-4 J
    assert rise[0] / rise[1] > 2.0, f"rise {rise} does not shrink with dt"


def barrier_scene(spec):
    """A 60 N push at the TCP for 0.5 s from t = 0.5 s, along the direction joint 1 turns it."""
    robot = robot_for(spec.robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, spec.q0)
    p = np.asarray(data.oMf[robot.frame_id(it.SITE)].translation)
    tangent = np.cross([0.0, 0.0, 1.0], p)
    return it.Scene("push", "push along joint 1", (it.Pulse(60.0 * tangent / np.linalg.norm(tangent),
                                                             np.zeros(3), 0.5, 0.5),))


@lru_cache(maxsize=None)
def near_limit(barrier: bool, settle: bool):
    """Joint 1 held at 2.85 rad (upper limit 2.8973 rad, inside the 0.1 rad layer), pushed at
    t = 0.5 s, then its set-point stepped past the limit (3.3 rad) at t = 1.5 s."""
    q0 = list(paper().q0)
    q0[0] = 2.85
    scenario = {"duration": 3.0, "steps": [{"t": 1.5, "task": "x4", "value": [3.3]}]}
    limits = {"preset": "franka"} if barrier else WRIST
    spec = with_limits(paper(), limits, settle=settle, q0=q0, scenario=scenario)
    return it.simulate(spec, barrier_scene(spec), controller=compiled_controller(spec))


@pytest.mark.parametrize("settle", [False, True])
def test_barrier_keeps_the_joint_inside_its_limit(settle):
    upper = 2.8973
    ir = near_limit(True, settle)
    r = ir.run
    assert (r.col("barrier_joints") > 0).all()  # the hold is inside the layer
    q1 = r.q[:, 0].max()
    # At rest against the saturated joint spring (10 Nm) the barrier (500 Nm/rad) takes
    # 0.02 rad of its 0.1 rad layer; the push adds its kinetic energy.
    assert q1 < upper, f"joint 1 reached {q1:.4f} rad, its limit is {upper}"
    assert upper - r.q[-1, 0] > 0.1 - 10.0 / 500.0 - 2e-3  # rest: p = tau_load / k (2e-3: settling)
    mg = unaccounted_margin(ir)
    # Settled: the plant's own RK4 error, which the sample's dissipation no longer hides once
    # the clipping has used all of it (measured 2.8e-10 J over the push at t = 1 s, where the
    # clipping draws 0.03 J per sample; tests/test_settle.py measures that error directly).
    # Explicit: the O(dt^2) error of the held barrier spring and of the clipping estimate
    # while the rate limit ramps the first commands up against the barrier (measured 1.15e-3
    # J at t = 33 ms; 3.2e-4 J at dt/2, 8.3e-5 J at dt/4): 3e-3 J.
    tol = 1e-9 if settle else 3e-3
    assert it.max_rise(mg) <= tol, f"S - W_ext - unaccounted rose by {it.max_rise(mg):.3g} J"
    # Without the barrier the same run passes the limit (by 0.09 rad settled: the joint spring,
    # stepped 0.4 rad past it, softens once it has paid the clipping): the test can fail.
    assert near_limit(False, settle).run.q[:, 0].max() > upper + 0.05


def test_barrier_force_is_the_potential_gradient():
    """tau_b(q, dq = 0) = -dV_b/dq (reference backend; the generated one equals it, above).
    Central differences, h = 1e-6 rad: V_b is piecewise quadratic, so the difference is exact
    up to rounding (~1e-10 Nm) except within h of a layer's edge, where V_b is only C^1 (a
    seeded draw lands there with probability ~1e-5 per joint); tolerance 1e-6 Nm."""
    from tankctl.tools.reference import limits as ref

    spec = with_limits(paper(), ACTING)
    lim, n, rng = spec.limits, spec.n, np.random.default_rng(3)
    M = np.eye(n)
    inside = 0
    for _ in range(50):
        q = rng.uniform(lim.barrier.lower, np.minimum(lim.barrier.upper, lim.barrier.lower + 1.0))
        b = ref.barrier(lim, q, np.zeros(n), M, 1e-3, None)
        grad = np.array([(ref.barrier_potential(lim, q + h) - ref.barrier_potential(lim, q - h)) / 2e-6
                         for h in np.eye(n) * 1e-6])
        assert np.allclose(b.tau, -grad, atol=1e-6), (b.tau, -grad)
        inside += b.active
    assert inside > 20  # the layers are hit


def test_check_linearises_with_the_barrier_inside_its_layer(bridge):
    """tankctl check at a hold inside a barrier layer (joint 1 at 2.85 rad, 0.047 rad into the
    0.1 rad layer of its 2.8973 rad limit, Franka's 1 Nm-per-sample rate limit): the
    command is first brought to the hold's own torque (g + k p = 23.6 Nm on joint 1), so
    the loop's Jacobian carries the barrier's spring: d(dq_1+)/dq_1 changes with the
    barrier's stiffness as -dt k (M^-1)_11 does, instead of being clipped to the rate bound."""
    from tankctl.tools.check import stability as sb
    from tankctl.tools.reference.kinematics import Kinematics

    q0 = list(paper().q0)
    q0[0] = 2.85
    blocks = {}
    for k in (500.0, 1000.0):
        barrier = {"margin": 0.1, "stiffness": [k, 500, 500, 500, 100, 100, 100]}
        spec = with_limits(paper(), {"preset": "franka", "barrier": barrier}, q0=q0)
        ctrl = compiled_controller(spec)
        q = np.array(q0)
        xd, state = sb._hold_inputs(spec, ctrl, q, None)
        blocks[k] = sb._Loop(spec, ctrl, spec.sample_time_s).jacobian(q, xd, state)[spec.n, 0]
    robot = robot_for(paper().robot)
    Minv11 = np.linalg.inv(Kinematics(robot, paper().tasks).evaluate(np.array(q0), np.zeros(7)).M)[0, 0]
    expected = -1e-3 * 500.0 * Minv11  # the extra 500 Nm/rad, held over one 1 ms sample
    assert blocks[1000.0] - blocks[500.0] == pytest.approx(expected, rel=0.05)


UNPAID_FLOOR_J = 1e-7


def spent_sample(spec, gen, num, rng):
    """(q, dq, xd, state) with the tank at E_min, the springs in use at 1e-6 of the spec's and
    a random previous command: where the command must be fitted to what is left."""
    slots = state_layout(spec)
    q = spec.q0 + rng.uniform(-0.4, 0.4, spec.n)
    dq = rng.normal(0.0, 1.5, spec.n)
    xd = num.desired_at_q(spec.q0 + rng.uniform(-0.3, 0.3, spec.n))
    state = gen.init(spec.q0)
    state[0] = spec.tank.E_min
    for s in slots:
        if s.name.startswith(("K_used_", "saturation_used_")):
            state[s.offset:s.offset + s.size] *= 1e-6
    state[slots[-1].offset:] += rng.normal(0.0, 3.0, spec.n)
    return q, dq, xd, state


@pytest.mark.parametrize("method,policy", [("previous", "yield"), ("proposed", "yield"), ("proposed", "absolute")])
def test_command_fits_what_the_stores_hold(method, policy, bridge):
    """Tank at E_min and springs nearly spent (K_used at 1e-6 of the spec's): where the clipped
    torque's work exceeds what the tank and the springs hold, the command is the box's torque
    nearest tau_law along -dq that fits; where not even the box's braking corner fits, rate
    policy `yield` brakes past the rate bound (within the torque bound) until it fits, and
    `absolute` keeps the corner (its work beyond the stores is `unaccounted`). Generated =
    numeric there too."""
    spec = with_limits(paper(), {**ACTING, "rate_policy": policy}, method)
    gen, num = compiled_controller(spec), NumericController(spec)
    slots = state_layout(spec)
    at = {s.name: s.offset for s in diag_layout(spec)}
    bound = np.asarray(ACTING["torque"], float)
    rng = np.random.default_rng(22)
    projected = yielded = worst = 0
    for _ in range(60):
        q, dq, xd, state = spent_sample(spec, gen, num, rng)
        a, b = gen.step(q, dq, xd, 1e-3, state), num.step(q, dq, xd, 1e-3, state)
        for x, y in zip(a, b):
            worst = max(worst, np.abs(x - y).max() / max(np.abs(y).max(), 1e-12))
        d = num.details(q, dq, xd, 1e-3, state)
        from tankctl.tools.reference import limits as rl
        plain = rl.command(spec.limits, d.tau_law, state[slots[-1].offset:], 1e-3).tau
        if np.array_equal(plain, d.tau):
            continue
        projected += 1
        budget = max(d.law.E_next - spec.tank.E_min, 0.0) + sum(max(v, 0.0) for v in d.law.V)
        w = 1e-3 * float(dq @ (d.tau - d.tau_law))
        lo, hi = rl.command_box(spec.limits, state[slots[-1].offset:], 1e-3, spec.n)
        in_box = np.all(d.tau >= lo - 1e-12) and np.all(d.tau <= hi + 1e-12)
        assert np.all(np.abs(d.tau) <= bound + 1e-12)
        if policy == "absolute":
            corner = np.where(dq > 0, lo, np.where(dq < 0, hi, np.clip(d.tau_law, lo, hi)))
            assert in_box and (w <= budget + 1e-9 or np.allclose(d.tau, corner)), (w, budget)
            assert b[2][at["rate_yielded"]] == 0
            continue
        # yield: nothing is left unpaid (the sample's dissipation pays first), or the torque
        # bound's braking corner is reached (gravity beyond the bound: the one exception).
        # Up to UNPAID_FLOOR_J: the budget counts the springs' whole V, but a spring softens
        # no further than SOFTEST of its requested stiffness, which here (K_used at 1e-6 of
        # the spec's) keeps 1e-3 of its V (measured: 1.2e-8 J at most)
        braking = np.where(dq > 0, -bound, np.where(dq < 0, bound, d.tau))
        assert b[2][at["unaccounted"]] <= UNPAID_FLOOR_J or np.allclose(d.tau, braking), (w, budget)
        assert (b[2][at["rate_yielded"]] > 0) == (not in_box)
        yielded += not in_box
    assert worst <= RTOL, f"generated vs numeric: {worst:.3g} relative"
    assert projected >= 10, projected
    if policy == "yield":
        assert yielded >= 5, yielded


@pytest.mark.parametrize("limits", [{"torque_rate": 300}, {"torque": {"panda_joint5": 2, "panda_joint6": 2}, "torque_rate": 300}],
                         ids=["rate only", "torque on two joints"])
def test_rate_yields_without_a_torque_bound(limits, bridge):
    """rate_policy yield where some joints have no torque bound: past the rate box the work
    keeps falling along those joints, and the command is the least braking that fits (the
    closed-form root beyond the last breakpoint), finite and equal in both backends."""
    spec = with_limits(paper(), limits, "proposed")
    gen, num = compiled_controller(spec), NumericController(spec)
    at = {s.name: s.offset for s in diag_layout(spec)}
    rng = np.random.default_rng(41)
    yielded = worst = 0
    for _ in range(60):
        q, dq, xd, state = spent_sample(spec, gen, num, rng)
        a, b = gen.step(q, dq, xd, 1e-3, state), num.step(q, dq, xd, 1e-3, state)
        for x, y in zip(a, b):
            worst = max(worst, np.abs(x - y).max() / max(np.abs(y).max(), 1e-12))
        assert np.all(np.abs(a[0]) < 1e4), a[0]  # no 1e300 "no bound" leaks into the command
        yielded += b[2][at["rate_yielded"]] > 0
        assert b[2][at["unaccounted"]] <= UNPAID_FLOOR_J or np.any(np.isfinite(spec.limits.torque)), b[2][at["unaccounted"]]
    assert worst <= RTOL, f"generated vs numeric: {worst:.3g} relative"
    assert yielded >= 5, yielded
