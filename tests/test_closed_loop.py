"""The paper's claims, in closed loop (MuJoCo, RK4, 1 ms, zero-order hold), both studies.

Studies: double_pendulum_paper (IV-A, scenario chosen in its YAML so the tasks conflict
and the tank empties in the transient) and panda_paper (IV-B). Every tolerance below was
measured (numbers in the comments: generated backend, this machine; the numeric backend
gave the same digits) and is stated with its margin; none was tuned to make a test pass.

Storage numbers exclude the jump of S at a set-point change (tankctl.tools.sim.metrics): that
energy comes from the user moving the set-point, not from the controller.

Cost: 12 closed-loop runs (generated ~0.2-0.5 s each, numeric ~1.5 s pendulum / ~5 s Panda),
3 extra pendulum runs at dt = 0.5 ms, and an independent Pinocchio reconstruction of the
per-task torques at every sample (~10 s). Runs are cached for the module.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from tankctl.spec.load import load_spec, parse_spec, robot_for, with_method
from tankctl.tools.sim import metrics as mt
from tankctl.tools.sim.controller import make_controller
from tankctl.tools.sim.loop import run

STUDIES = ("double_pendulum_paper", "panda_paper")
PASSIVE = ("previous", "proposed")

# Discretisation tolerance on rises of S for the passive laws [J], per study. Measured:
# pendulum, largest one-step rise 0.0148 J (proposed, the very first step: the tank is
# charged with the power at the sample, 0 at rest, while the coupling already generates
# energy within the step) and 8.7e-4 J (previous); largest rise over any interval
# 0.0148 J / 3.3e-3 J; max S(t) - S(t_step) the same. Panda: 3.1e-6 J (previous, first step
# after the set-point step) and 7e-14 J (proposed). That these are discretisation is tested
# below (they shrink ~4x when dt halves). Tolerance = about 2x the largest measured value.
S_RISE_TOL_J = {"double_pendulum_paper": 0.03, "panda_paper": 1e-5}
# The classical law's S must rise by far more. Measured largest rise: pendulum 6.63 J,
# Panda 0.537 J (dt-independent to 1%). Thresholds ~1/5 of that, >= 30x the tolerance above.
CLASSICAL_RISE_MIN_J = {"double_pendulum_paper": 1.0, "panda_paper": 0.1}
# "Zero" final error [m or rad]. Measured at the end of the runs (5 s / 8 s): pendulum
# proposed 4.5e-7 m (x1, slowest: its transient is the longest), classical <= 1e-8 m;
# Panda <= 1.4e-8 m, 9e-9 rad. 1e-5 is 20x the worst and 4 orders below the previous law's
# errors (0.41 m, 0.20 rad).
ZERO_ERROR_TOL = 1e-5
# The previous law's steady-state error in a lower task: pendulum x2 measured 0.41 m
# (required > 0.1 m); Panda x3 measured 11.6 deg (the paper reports "more than 4.5 deg"
# on the real robot: required > 4.5 deg).
PREVIOUS_MIN_ERROR = {"double_pendulum_paper": (1, 0.1), "panda_paper": (2, math.radians(4.5))}
# Rounding-level identities (relative): measured <= 3.1e-15 (strict priority), <= 1.8e-14
# (the reconstructed torque's residual does no work), <= 2.2e-16 (proposed = classical);
# 1e-11 leaves ~3 orders for other BLAS/compilers while a real violation is O(1) (the
# proposed law at alpha < 1 puts >= 66 % of x2's torque into the x1 level, pendulum).
IDENTITY_TOL = 1e-11
# Closed-loop agreement of the backends [rad]. Per step they agree to ~1e-13 relative;
# measured in closed loop: max |q_gen - q_num| <= 4e-15 rad for every method and study,
# with identical valve/guard/active switching sequences. 1e-8 rad (the target) allows
# ~7 orders of amplification by the switching before it fails.
AGREEMENT_TOL_RAD = 1e-8


@pytest.fixture(scope="module")
def runs():
    """get(study, method, backend="generated", dt=None) -> Run, cached for the module."""
    cache = {}

    def get(study, method, backend="generated", dt=None):
        key = (study, method, backend, dt)
        if key not in cache:
            spec = with_method(load_spec(study), method)
            if dt is not None:
                spec = parse_spec({**spec.raw, "sample_time": dt}, source=f"{study} dt={dt}")
            r = run(spec, backend, progress=False)
            assert r.ok, f"{key}: controller steps failed: statuses {set(r.status[r.failed])}"
            cache[key] = r
        return cache[key]

    return get


# ----------------------------------------------------------------- the scenarios


@pytest.mark.parametrize("study", STUDIES)
@pytest.mark.parametrize("method", ("classical", "previous", "proposed"))
def test_scenario_stays_clear_of_the_singularity_valve(runs, study, method):
    """The runs test the paper's laws, not the near-singular fallback (sigma = 1 throughout).
    Measured min conditioning rho: pendulum 0.022 (previous; the arm folds to q2 = 164 deg),
    Panda 0.078, against the valve's 2 eps = 2e-3."""
    r = runs(study, method)
    assert r.col("hierarchy_valve").min() == 1.0
    assert r.col("conditioning").min() > 5 * 2 * r.spec.singular_threshold


# ----------------------------------------------------------------- storage function


@pytest.mark.parametrize("study", STUDIES)
def test_classical_storage_rises(runs, study):
    r = runs(study, "classical")
    assert mt.max_rise(r) > CLASSICAL_RISE_MIN_J[study], f"largest rise of S = {mt.max_rise(r):.4g} J"


@pytest.mark.parametrize("study", STUDIES)
@pytest.mark.parametrize("method", PASSIVE)
def test_passive_storage_never_rises(runs, study, method):
    r = runs(study, method)
    tol = S_RISE_TOL_J[study]
    assert mt.max_step_rise(r) <= tol, f"one-step rise {mt.max_step_rise(r):.3g} J"
    assert mt.max_rise(r) <= tol, f"rise over an interval {mt.max_rise(r):.3g} J"
    assert mt.rise_above_step(r) <= tol, f"max S(t) - S(t_step) = {mt.rise_above_step(r):.3g} J"


def test_storage_rises_are_discretisation(runs):
    """Halving dt: the passive laws' S rises shrink (measured x4.0 proposed, x4.4 previous,
    as for an O(dt^2) per-step error); the classical rise is physical (measured +0.4 %)."""
    study = "double_pendulum_paper"
    for method in PASSIVE:
        coarse, fine = runs(study, method), runs(study, method, dt=5e-4)
        ratio = mt.max_step_rise(coarse) / max(mt.max_step_rise(fine), 1e-300)
        assert ratio > 3.0, f"{method}: one-step rise shrank only {ratio:.2f}x with dt/2"
    c, cf = runs(study, "classical"), runs(study, "classical", dt=5e-4)
    assert abs(mt.max_rise(cf) / mt.max_rise(c) - 1.0) < 0.05


# ----------------------------------------------------------------- task errors


@pytest.mark.parametrize("study", STUDIES)
@pytest.mark.parametrize("method", ("previous", "proposed"))
def test_tank_empties_in_the_transient(runs, study, method):
    r = runs(study, method)
    t_empty = mt.tank_empty_time(r)  # measured: pendulum 0.023 s; Panda 2.100 s / 2.097 s
    t_step = r.setpoint_times[-1]
    assert t_empty is not None and t_step <= t_empty < t_step + 1.0


@pytest.mark.parametrize("study", STUDIES)
def test_previous_keeps_a_steady_state_error(runs, study):
    r = runs(study, "previous")
    k, bound = PREVIOUS_MIN_ERROR[study]
    last_second = r.t >= r.t[-1] - 1.0
    err = r.task_error(k)[last_second]
    assert err.min() > bound, f"{r.spec.tasks[k].name}: error {err.min():.3g} in the last second"
    assert np.ptp(err) < 0.01 * err.mean(), "the error is not steady"
    assert mt.final_errors(r)[0] < ZERO_ERROR_TOL  # the top task is still achieved


@pytest.mark.parametrize("study", STUDIES)
@pytest.mark.parametrize("method", ("classical", "proposed"))
def test_zero_final_error(runs, study, method):
    errors = mt.final_errors(runs(study, method))
    assert max(errors) < ZERO_ERROR_TOL, errors


def test_proposed_top_task_has_the_longer_transient(runs):
    """Paper IV-A: x1 of the proposed law suffers after the tank empties (Fig. 4).
    Settling time (last time |e1| > 1 cm), measured: classical 0.099 s, proposed 1.248 s.
    (Panda: 2.635 s vs 2.655 s for 1 mm, "slightly longer" as in the paper; not tested.)"""
    def settle(r):
        return float(r.t[np.nonzero(r.task_error(0) > 0.01)[0][-1]])

    assert settle(runs("double_pendulum_paper", "proposed")) > 2.0 * settle(runs("double_pendulum_paper", "classical"))


# ----------------------------------------------------------------- proposed = classical


@pytest.mark.parametrize("study", STUDIES)
def test_proposed_equals_classical_while_alpha_is_one(runs, study):
    r = runs(study, "proposed")
    classical = make_controller(with_method(r.spec, "classical"), "generated")
    state = classical.init(r.spec.q0)  # unused by the classical law
    ks = np.nonzero(r.col("alpha") == 1.0)[0]
    assert len(ks) > 20  # measured 23 samples (pendulum), 7751 (Panda: the tank refills via w^T F > 0)
    worst = 0.0
    for k in ks:
        tau, _, _ = classical.step(r.q[k], r.dq[k], r.xd[k], r.spec.sample_time_s, state)
        worst = max(worst, float(np.abs(tau - r.tau[k]).max() / max(1.0, np.abs(r.tau[k]).max())))
    assert worst < IDENTITY_TOL


# ----------------------------------------------------------------- strict priority


class _Independent:
    """M, g, J_i, x_i, N_i, Z_i and F_i at a logged sample, with Pinocchio (no tankctl law code).

    N_1 = I, N_i = I - J_a^T Lambda_a J_a M^-1; Z_1 = Lambda_1 J_1 M^-1, Z_i = J_i N_i^T M^-1.
    The rows of J_bar^-T tau for level j are Z_j tau (J_bar^-1 = [Z_1^T ... Z_r^T]).
    """

    def __init__(self, spec):
        self.spec, self.robot = spec, robot_for(spec.robot)
        self.model, self.data = self.robot.model, self.robot.model.createData()

    def sample(self, q):
        model, data, n = self.model, self.data, self.model.nv
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        g = pin.computeGeneralizedGravity(model, data, q)
        Js, xs = [], []
        for t in self.spec.tasks:
            if t.type == "joint":
                j = self.robot.joint_index_v(t.joint)
                Js.append(np.eye(n)[j:j + 1])
                xs.append(np.array([q[j]]))
                continue
            fid = self.robot.frame_id(t.frame)
            J6 = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            pose = data.oMf[fid]
            Js.append(t.axes @ J6[:3] if t.type == "position" else J6[3:].copy())
            xs.append(t.axes @ pose.translation if t.type == "position" else pose.rotation.copy())
        Minv = np.linalg.inv(M)
        Ns, Zs = [], []
        for i, J in enumerate(Js):
            if i == 0:
                N, Z = np.eye(n), np.linalg.solve(J @ Minv @ J.T, J @ Minv)
            else:
                Ja = np.vstack(Js[:i])
                N = np.eye(n) - Ja.T @ np.linalg.solve(Ja @ Minv @ Ja.T, Ja @ Minv)
                Z = J @ N.T @ Minv
            Ns.append(N)
            Zs.append(Z)
        return g, Js, xs, Ns, Zs

    def forces(self, xs, Js, dq, xd):
        """F_i = F_K(x_i) - D_i J_i dq with the spec's (saturated) springs."""
        F, k0 = [], 0
        for t, x, J in zip(self.spec.tasks, xs, Js):
            d = xd[k0:k0 + t.xd_size]
            k0 += t.xd_size
            if t.type == "orientation":
                Re = x @ d.reshape(3, 3).T
                u = 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
                k, nu = t.K[0, 0], np.linalg.norm(u)
                scale = 1.0 if (t.saturation is None or nu == 0.0) else min(1.0, t.saturation / (k * nu))
                fk = -k * u * scale
            else:
                e = x - d
                fk = -t.K @ e if t.saturation is None else -np.clip(np.diag(t.K) * e, -t.saturation, t.saturation)
            F.append(fk - t.D @ (J @ dq))
        return F


def _priority_along_run(r):
    """(worst higher-level share at alpha = 1, smallest share at alpha < 1, worst work residual)."""
    ind, spec = _Independent(r.spec), r.spec
    offsets = np.cumsum([0] + [t.dim for t in spec.tasks])
    alpha = r.col("alpha")
    worst_one, least_lt1, worst_work = 0.0, np.inf, 0.0
    for k in range(len(r.t)):
        g, Js, xs, Ns, Zs = ind.sample(r.q[k])
        F = ind.forces(xs, Js, r.dq[k], r.xd[k])
        Z, a = np.vstack(Zs), alpha[k]
        # classical: N_i J_i^T F_i; proposed: J_i^T F_i + alpha (N_i - I) J_i^T F_i
        taus = [Js[i].T @ F[i] + a * (Ns[i] - np.eye(spec.n)) @ Js[i].T @ F[i] for i in range(len(F))]
        # Tie the reconstruction to the logged torque: the rest is tau_mu, which does no work.
        rest = r.tau[k] - g - sum(taus)
        scale = np.linalg.norm(r.dq[k]) * max(1.0, np.linalg.norm(r.tau[k]))
        if scale > 1e-12:
            worst_work = max(worst_work, abs(float(r.dq[k] @ rest)) / scale)
        for i in range(1, len(F)):
            levels = Z @ taus[i]
            norm = np.linalg.norm(levels)
            if norm < 1e-9:
                continue
            share = np.linalg.norm(levels[:offsets[i]]) / norm
            if a == 1.0:
                worst_one = max(worst_one, share)
            else:
                least_lt1 = min(least_lt1, share)
    return worst_one, least_lt1, worst_work


@pytest.mark.parametrize("study", STUDIES)
@pytest.mark.parametrize("method", ("classical", "proposed"))
def test_strict_priority_along_the_run(runs, study, method):
    worst_one, _, worst_work = _priority_along_run(runs(study, method))
    assert worst_work < IDENTITY_TOL, "the logged torque is not the reconstructed law + a workless tau_mu"
    assert worst_one < IDENTITY_TOL, f"a lower task's torque has a {worst_one:.3g} share in higher levels"


def test_priority_check_sees_the_valve(runs):
    """The check above is not vacuous: with alpha < 1 the proposed law cedes the hierarchy
    (measured: >= 66 % of x2's torque in the x1 level at every alpha < 1 sample)."""
    _, least_lt1, _ = _priority_along_run(runs("double_pendulum_paper", "proposed"))
    assert least_lt1 > 0.1


@pytest.mark.parametrize("study", STUDIES)
@pytest.mark.parametrize("method", ("classical", "proposed", "previous"))
def test_generated_lower_task_torque_is_projected(runs, study, method):
    """The generated controller's own task-i torque (its response to moving x_d,i) has no
    component in the levels above i, along the run (proposed: at alpha = 1 only)."""
    r = runs(study, method)
    ctrl = make_controller(r.spec, "generated")
    ind, spec, dt = _Independent(r.spec), r.spec, r.spec.sample_time_s
    offsets = np.cumsum([0] + [t.dim for t in spec.tasks])
    xd_offsets = np.cumsum([0] + [t.xd_size for t in spec.tasks])
    eligible = np.nonzero(r.col("alpha") == 1.0)[0] if method == "proposed" else np.arange(len(r.t))
    alpha = next(s.offset for s in r.diag_slots if s.name == "alpha")
    worst, checked = 0.0, 0
    for k in eligible[::max(1, len(eligible) // 500)]:  # <= ~500 samples along the run
        state = r.state[k]  # tank energy (and the previous law's x_hat) at this sample
        _, _, _, _, Zs = ind.sample(r.q[k])
        Z = np.vstack(Zs)
        tau0, _, diag0 = ctrl.step(r.q[k], r.dq[k], r.xd[k], dt, state)
        for i in range(1, len(spec.tasks)):
            xd = r.xd[k].copy()
            a, b = xd_offsets[i], xd_offsets[i + 1]
            if spec.tasks[i].type == "orientation":
                xd[a:b] = (pin.exp3(np.array([1e-3, -2e-3, 1.5e-3])) @ xd[a:b].reshape(3, 3)).ravel()
            else:
                xd[a:b] += 1e-3
            tau1, _, diag1 = ctrl.step(r.q[k], r.dq[k], xd, dt, state)
            if diag1[alpha] != diag0[alpha]:  # the valve/activity changed: not the same law
                continue
            levels = Z @ (tau1 - tau0)
            if np.linalg.norm(levels) < 1e-9:  # saturated spring: no response
                continue
            worst = max(worst, float(np.linalg.norm(levels[:offsets[i]]) / np.linalg.norm(levels)))
            checked += 1
    assert checked > 15  # pendulum proposed: alpha = 1 for 23 samples only
    # The response is a difference of two torques (up to ~500 Nm on the pendulum) for a
    # 1 mm / ~2 mrad set-point move, so it loses ~1e-12 relative. Measured worst share:
    # pendulum 1.6e-12, Panda 5.3e-13 (all three laws); 1e-9 keeps ~3 orders.
    assert worst < 1e-9, f"share {worst:.3g} of the task torque in higher levels"


# ----------------------------------------------------------------- backends


@pytest.mark.parametrize("study", STUDIES)
@pytest.mark.parametrize("method", ("classical", "previous", "proposed"))
def test_backends_agree_in_closed_loop(runs, study, method):
    pytest.importorskip("tankctl.tools.reference")
    gen, num = runs(study, method), runs(study, method, "numeric")
    assert mt.max_q_difference(gen, num) < AGREEMENT_TOL_RAD
