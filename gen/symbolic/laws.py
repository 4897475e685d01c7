"""The three control laws as CasADi SX Functions: step(q, dq, xd, dt, params, state) -> (tau, state+, diag).

Exactly the step of tools/docs/control-step.md. Gains, tank parameters and options are
the runtime parameter vector (layout params_layout), an input like q, dq, xd, dt and the
state: the spec's values are only its defaults.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import casadi as ca

from ..bridge.primitives import Primitives, robot_primitives
from ..robots import Robot
from ..spec.model import (Spec, Task, default_params, diag_layout, has_forces, layout_size, params_layout, pays_setpoints,
                          pays_stiffness, settles, state_layout, xd_dot_layout, xd_layout)
from . import limits as lm
from . import payload as pl
from . import settle as st
from . import tuning as tn
from .damping import limited_damping
from .hierarchy import _unit_lower_solve, hierarchy, sampled_coupling_scale
from .linalg import chol_solve, cholesky, so3_exp, vex
from .tasks import desired_slice, elastic, task_kinematics


@dataclass
class LawFunctions:
    step: ca.Function  # (q, dq, xd, dt, params, state, xd_dot) -> (tau, state_next, diag)
    step_steady: ca.Function  # the same where shaping is off and the springs in use are requested (see _step)
    init: ca.Function  # (q0) -> state0
    gravity: ca.Function  # (q) -> g, the fallback torque
    task_values: ca.Function  # (q) -> x(q) in the xd layout (to hold the current pose)
    # With limits on a tank law: step and step_steady also return `refit`, and this kernel
    # (the step with the command fitted) is run instead where refit is 1; else None.
    step_fit: ca.Function | None = None


def _valve(E: ca.SX, E_min: ca.SX, delta: ca.SX) -> ca.SX:
    """alpha(E_t) of (15) (delta = 0: a step at E_min)."""
    smooth = 0.5 * (1.0 - ca.cos(math.pi * (E - E_min) / delta))
    return ca.if_else(E <= E_min, 0.0, ca.if_else(E < E_min + delta, smooth, 1.0))


def _reserve_fade(E: ca.SX, E_min: ca.SX, delta: ca.SX) -> ca.SX:
    """The factor on tau_mu of the tank laws: 1 for E >= E_min, 0 for E <= E_min - delta, a
    cosine blend between. Only settled samples take the tank below E_min (the reserve): there
    the law is the passive g + sum J_i^T F_i (control-step.md, "Near singularities")."""
    smooth = 0.5 * (1.0 - ca.cos(math.pi * (E - E_min + delta) / delta))
    return ca.if_else(E >= E_min, 1.0, ca.if_else(E <= E_min - delta, 0.0, smooth))


def _sigma(rho: ca.SX, eps: ca.SX) -> ca.SX:
    """Singularity valve: 0 for rho <= eps, 1 for rho >= 2 eps, a cosine blend between (NaN -> 0)."""
    smooth = 0.5 * (1.0 - ca.cos(math.pi * (rho - eps) / eps))
    return ca.if_else(rho >= 2 * eps, 1.0, ca.if_else(rho > eps, smooth, 0.0))


def _flat(task: Task, x: ca.SX) -> ca.SX:
    """A task value as the flat vector stored in xd/state (orientation: row-major R)."""
    return ca.reshape(x.T, 9, 1) if task.type == "orientation" else x


def _qf(D: ca.SX, a: ca.SX) -> ca.SX:
    """a^T D a."""
    return ca.dot(a, D @ a)


def _step(spec: Spec, robot: Robot, prim: Primitives, name: str, steady: bool, fit: bool = True) -> ca.Function:
    """The step (q, dq, xd, dt, params, state, xd_dot) -> (tau, state_next, diag).

    xd_dot: the set-points' velocities (xd_dot_layout); the dampers act on x_dot - xd_dot
    (control-step.md, "Moving set-points").

    fit=False (only where `fits_command(spec)`): the command is the clipped torque even where
    its work exceeds what the tank and springs hold, and a fourth output `refit` is 1 there:
    the C wrapper then runs the fit=True kernel instead, which is this step with the fitted
    command (lm.project). Where refit is 0 both give the same result bit for bit (the fit
    kernel selects the clipped torque there), so the common sample skips the projection.

    steady: the same step where shaping is off and the springs in use are the requested
    ones (the C wrapper checks both): the set-point is xd and the stiffness change is the
    identity, so the shaping and stiffness-change code is left out. Bit for bit the general
    step's result there: blend u + 1 (r - u) = r and paid V(r) - V(u) = 0 exactly when r = u.
    In the energy-budget mode the wrapper also requires xd_dot = 0 and the set-point in use
    equal to xd: the advance costs 0 and moves it by 1 (xd - xs) = 0.
    """
    n = robot.nv
    tasks = spec.tasks
    nxd, ns, nd = (layout_size(f(spec)) for f in (xd_layout, state_layout, diag_layout))
    q, dq = ca.SX.sym("q", n), ca.SX.sym("dq", n)
    xd, dt, state = ca.SX.sym("xd", nxd), ca.SX.sym("dt"), ca.SX.sym("state", ns)
    xd_dot = ca.SX.sym("xd_dot", layout_size(xd_dot_layout(spec)))
    v_req = [xd_dot[s.offset : s.offset + s.size] for s in xd_dot_layout(spec)]
    p_sym = ca.SX.sym("params", layout_size(params_layout(spec)))
    par = tn.Params(spec, p_sym)
    slot = {s.name: s for s in state_layout(spec)}
    law_n = min(s.offset for s in slot.values() if s.name.startswith(("K_used_", "setpoint_")))

    load_req = payload_parameters(spec, par)  # (): no payload; else its 10 parameters (M, C, g follow them)
    # tank laws: M, C, g of the payload in use, a symbol here, replaced at the end by the payload
    # the tank paid this call (pl.payload_change, which needs the settled tank and not M)
    pays_load = bool(load_req) and pays_stiffness(spec)
    in_use = ca.SX.sym("payload_in_use", 10) if pays_load else None
    load = (in_use,) if pays_load else load_req
    M, C, g = prim.M(q, *load), prim.C(q, dq, *load), prim.g(q, *load)
    kin = [task_kinematics(t, robot, prim, q, dq) for t in tasks]
    Js = [k.J for k in kin]
    H = hierarchy(M, C, Js, [k.dJ for k in kin], dq)
    # tau_mu as every law applies it: limited for the sampled loop (it does no work, so the
    # factor keeps passivity; control-step.md, "Near singularities")
    H = dataclasses.replace(H, tau_mu=sampled_coupling_scale(H, dt) * H.tau_mu)
    xdot = [J @ dq for J in Js]
    offs = [s.offset for s in xd_layout(spec)]
    # Set-point shaping: the law uses the shaped set-point xs+ (state setpoint_*).
    xs = xd if steady else ca.vertcat(*(
        tn.shaped_setpoint(t, tn.state_part(spec, state, f"setpoint_{t.name}"), xd[o : o + t.xd_size], dt,
                           par[f"rate_limit_{t.name}"], par[f"time_constant_{t.name}"]) for t, o in zip(tasks, offs)))
    yd = [desired_slice(t, xs, o) for t, o in zip(tasks, offs)]
    requested = [par.spring(t) for t in tasks]
    E_min = par.get("E_min")
    budget = pays_setpoints(spec)
    # The damping in use: D_i, limited where the sampled damper would not be stable at dt.
    Ds, dscales = limited_damping([par.damping(t) for t in tasks], H.mobility, dt, par["damping_limit"])

    paying = pays_stiffness(spec)
    used = tn.used_springs(spec, state) if paying else requested
    # (M^-1)_jj: the barrier's damper and the fit's braking damper are limited against it
    mobility = lm.joint_mobility(M) if spec.limits is not None else None
    bar = lm.barrier(spec, M, q, dq, dt, mobility) if spec.limits is not None and spec.limits.barrier is not None else None
    settler = st.Settler(spec, robot, prim, q, [k.x for k in kin], state,
                         bar.V if bar else None, load) if settles(spec) else None
    paid = settler.settle(used, E_min, par["E_max"]) if settler else None
    # the law's own slots (settled E first); tuning, settle and limit slots follow them
    state_in = settler.law_state(paid.E) if settler else state
    E = state_in[0]
    load_used, load_blend = None, ca.SX(1.0)
    if pays_load and steady:  # the payload in use is the requested one (the C wrapper checks it)
        load_used = load_req[0]
    elif pays_load:  # the payload in use moves toward the requested one as far as the tank pays
        change = pl.payload_change(prim, q, dq, tn.state_part(spec, state, "payload_used"), load_req[0],
                                   E, E_min, par["E_max"])
        load_used, load_blend, E = change.used, change.blend, change.E
        state_in = ca.vertcat(E, state_in[1:])
    advance, v_used, kept_for_law = ca.SX(1.0), v_req, ca.SX(0.0)
    if budget and not steady:  # the set-points move as far as the tank pays (the fast path: no move)
        anchors = [tn.state_part(spec, state, f"setpoint_{t.name}") for t in tasks]
        targets = [xs[o : o + t.xd_size] for t, o in zip(tasks, offs)]
        adv = tn.paid_advance(tasks, [k.x for k in kin], anchors, targets, used, Ds, xdot, v_req, dt, E, E_min)
        xs, advance, E = ca.vertcat(*adv.setpoints), adv.fraction, adv.E
        v_used = [advance * v for v in v_req]
        yd = [desired_slice(t, xs, o) for t, o in zip(tasks, offs)]
        state_in = ca.vertcat(E, state_in[1:])
        # what the law's tank power will draw for the velocity's damping work: a stiffness
        # change must leave it in the tank
        kept_for_law = ca.fmax(-dt * sum((ca.dot(v, D @ (r - v)) for v, D, r in zip(v_used, Ds, xdot)),
                                         ca.SX(0.0)), 0.0)
    blend = ca.SX(1.0)
    if paying and steady:  # the springs in use are the requested ones: nothing to pay
        springs = requested
    elif paying:  # move the springs toward the requested ones as far as the tank pays
        points = [k.x for k in kin]
        if spec.method == "previous":
            points = points[:1] + [_hat(t, state_in, slot[f"{t.name}_hat"]) for t in tasks[1:]]
        change = tn.stiffness_change(tasks, points, yd, used, requested, E, E_min + kept_for_law, par["E_max"])
        springs, blend, E = change.springs, change.blend, change.E
        state_in = ca.vertcat(E, state_in[1:])
    else:  # classical: changes apply directly (not passive)
        springs = requested
    springs_pre, soft_u, unsettled = springs, None, ca.SX(0.0)
    if settler:  # the settled sample's shortfall beyond its own dissipation: the springs pay it now
        points = [k.x for k in kin]
        if spec.method == "previous":
            points = points[:1] + [_hat(t, state_in, slot[f"{t.name}_hat"]) for t in tasks[1:]]
        V_pre = [elastic(t, y, d, s)[1] for t, y, d, s in zip(tasks, points, yd, springs)]
        short = ca.fmax(paid.unsettled - settler.dissipation(), 0.0)
        soft_u = _soften(tasks, springs, V_pre, short, requested)
        # diag unsettled: the tank's shortfall less what the springs paid, so that exactly
        # S_k+1 - S_k - W_ext,k = -Delta_k + unsettled (S rises only beyond Delta_k)
        springs, unsettled = soft_u.springs, paid.unsettled - (short - soft_u.rest)
    springs_law = springs  # the springs this call's torque uses (the settled potential)
    alpha, gamma, power = ca.SX(1.0), ca.SX(0.0), ca.SX(0.0)
    state_next = ca.SX(state[:law_n])
    # Springs at the true task values: the errors reported, and the forces of the
    # classical and proposed laws (the previous law re-evaluates them at x_hat).
    FKs, Vs, errs = (list(c) for c in zip(*(elastic(t, k.x, yd[i], springs_pre[i])
                                               for i, (t, k) in enumerate(zip(tasks, kin)))))
    if soft_u is not None:  # V(lambda spring) = lambda V, F likewise: scale rather than re-evaluate
        FKs = [f * lam for f, lam in zip(FKs, soft_u.factors)]
        Vs = [v * lam for v, lam in zip(Vs, soft_u.factors)]
    rel = [xdot[i] - v_used[i] for i in range(len(tasks))]  # the dampers' rates, relative to the set-points
    # the damping power the tank law harvests (energy-budget mode: less the velocity's damping work it pays)
    P_harvest = sum((par[f"beta_{t.name}"] * _qf(Ds[i], rel[i]) for i, t in enumerate(tasks)), ca.SX(0.0)) \
        if spec.method == "proposed" else ca.SX(0.0)
    if budget:  # the tank pays the set-point velocity's damping work: sum_i v_i^T (-D_i rel_i)
        P_harvest = P_harvest + sum((ca.dot(v, D @ r) for v, D, r in zip(v_used, Ds, rel)), ca.SX(0.0))
    forced = [par.get(f"force_{t.name}") for t in tasks]
    phi, P_force = _force_valve(spec, par, forced, xdot, E, E_min, dt, P_harvest)
    Fs = [FKs[i] - Ds[i] @ rel[i] + (phi * forced[i] if forced[i] is not None else 0.0) for i in range(len(tasks))]
    # the command's power: the moving set-points' springs and dampers (the forces' own work is paid apart)
    F_cmd = [FKs[i] - Ds[i] @ rel[i] for i in range(len(tasks))]
    direct_damper_port = -sum((ca.dot(v, D @ r) for v, D, r in zip(v_used, Ds, rel)), ca.SX(0.0))  # its dampers' share
    damper_port = direct_damper_port
    # Near a singular hierarchy (rho < 2 eps) the hierarchy is ceded smoothly: sigma -> 0
    # leaves the passive, bounded g + sum J_i^T F_i. Every branch that may be NaN at a
    # singularity sits behind an if_else (a C ternary), never behind a product.
    sigma = _sigma(H.conditioning, par["singular_threshold"])
    hier_ok = sigma > 0
    direct = sum((Js[i].T @ Fs[i] for i in range(len(tasks))), ca.SX.zeros(n))  # sum J_i^T F_i
    if spec.method != "classical":  # in the settled samples' reserve (E < E_min) tau_mu is ceded too
        H = dataclasses.replace(H, tau_mu=_reserve_fade(state_in[0], par["E_min"], par["delta_alpha"]) * H.tau_mu)

    if spec.method == "previous":
        tau_prev, Vs, state_prev, alpha, gamma, power, kept, hats, port, damper_port = _previous(
            spec, par, kin, xdot, H, yd, state_in, dt, Fs[0], Vs[0], Ds, springs, M, C, dq, v_used)
        tau = ca.if_else(hier_ok, g + H.tau_mu + tau_prev, g + direct)
        state_next = ca.if_else(hier_ok, state_prev, state_in[:law_n])
        ready = ca.if_else(hier_ok, 1.0, 0.0)
        # Fully ceded, the state is held and this sample is not settled (control-step.md):
        # nothing is booked for it.
        kept = ca.if_else(hier_ok, kept, 0.0)
        alpha, gamma, power = (ca.if_else(hier_ok, a, b) for a, b in ((alpha, 0.0), (gamma, 1.0), (power, 0.0)))
        port = ca.if_else(hier_ok, port, sum((ca.dot(v, f) for v, f in zip(v_used, F_cmd)), ca.SX(0.0)))
        damper_port = ca.if_else(hier_ok, damper_port, direct_damper_port)
    elif spec.method == "classical":
        kept = ca.SX(0.0)  # no tank: nothing is booked
        port = sum((ca.dot(v, f) for v, f in zip(v_used, F_cmd)), ca.SX(0.0))
        tau = ca.if_else(hier_ok, g + sigma * (H.tau_mu + H.projected(Fs)) + (1 - sigma) * direct, g + direct)
    else:
        betas = [par[f"beta_{t.name}"] for t in tasks]
        alpha0 = sigma * _valve(E, E_min, par["delta_alpha"])
        P_D = P_harvest - P_force  # the commanded forces' power is drawn first (_force_valve)
        P_w = sum((ca.dot(xdot[i] - H.kappa[i], Fs[i]) for i in range(1, len(tasks))), ca.SX(0.0))
        # Discrete-time guard: limit the valve so this step cannot overdraw the tank.
        overdraw = ca.logic_and(P_w < 0, E + dt * (P_D + alpha0 * P_w) < E_min)
        denom = ca.if_else(P_w < 0, -dt * P_w, 1.0)
        alpha_lim = ca.fmin(ca.fmax((E - E_min + dt * P_D) / denom, 0.0), alpha0)
        alpha = ca.if_else(hier_ok, ca.if_else(overdraw, alpha_lim, alpha0), 0.0)
        power_raw = ca.if_else(hier_ok, P_D + alpha * P_w, P_D)
        gamma = ca.if_else(ca.logic_and(E >= par["E_max"], power_raw > 0), 0.0, 1.0)
        power = gamma * power_raw
        kept = sum(((1 - betas[i]) * _qf(Ds[i], rel[i]) for i in range(len(tasks))), (1 - gamma) * power_raw)
        ready, hat_change = ca.SX(1.0), ca.SX(0.0)
        port = sum((ca.dot(v, f) for v, f in zip(v_used, F_cmd)), ca.SX(0.0))
        E_next = E + dt * power
        state_next = ca.vertcat(ca.if_else(E >= E_min, ca.fmax(E_next, E_min), E_next))
        # sum_i J_i^T F_i + alpha (N_i - I) J_i^T F_i
        tau = ca.if_else(hier_ok, g + sigma * H.tau_mu + direct + alpha * (H.projected(Fs) - direct), g + direct)

    potential = sum(Vs)
    tank_energy = ca.SX(0.0) if spec.method == "classical" else E
    S = H.kinetic + potential + tank_energy
    limited = (_limit(spec, par, bar, mobility, dq, dt, tau, state, state_next, dt * kept,
                     _releasable(tasks, springs, Vs, requested), fit)
               if spec.limits is not None else None)
    clip_short, refit = ca.SX(0.0), None
    if limited:  # the command the robot gets, and the account of the clipping
        tau, state_next, lim_diag, lim_kept, clip_short, tau_command, refit = limited
        S = S + lim_diag[0]
        if spec.method != "classical":
            kept = kept + lim_kept
    unaccounted = clip_short
    if paying and limited:  # what the dissipation and the tank could not pay, the springs pay
        soft = _soften(tasks, springs, Vs, clip_short, requested)
        springs, unaccounted = soft.springs, soft.rest
    rho = ca.fmax(H.conditioning, 0.0)  # NaN (exactly singular) -> 0
    stiff = [tn.mean_stiffness(t, s) for t, s in zip(tasks, springs_law)]
    diag = ca.vertcat(S, H.kinetic, potential, tank_energy, alpha, gamma, power, rho, sigma, *Vs, *dscales, *errs,
                      *stiff, blend, xs, port, damper_port)
    if budget:
        diag = ca.vertcat(diag, advance, *(_lag(t, xd[o : o + t.xd_size], xs[o : o + t.xd_size])
                                            for t, o in zip(tasks, offs)))
    if has_forces(spec):
        diag = ca.vertcat(diag, phi, P_force)
    if pays_load:
        diag = ca.vertcat(diag, load_blend)
    if paying:
        state_next = ca.vertcat(state_next, *(v for s in springs for v in ((s.K,) if s.bound is None else (s.K, s.bound))))
    if pays_load:
        state_next = ca.vertcat(state_next, load_used)
    state_next = ca.vertcat(state_next, xs)
    if settler:  # keep what the next call needs to settle this sample (the commanded torque)
        if spec.method == "previous":  # x_hat_i -> x_hat_i+, and the springs there softened (exact)
            hat_change = ca.if_else(hier_ok, st.hat_change(spec, *zip(*hats), yd, springs_law, springs), 0.0)
        # default mode, proposed: the dampers' share of the command's work, -dt v^T D (x_dot - v),
        # is the user's input through the set-points' velocity, not the sample's error
        command_work = -dt * sum((ca.dot(v, D @ r) for v, D, r in zip(v_used, Ds, rel)), ca.SX(0.0)) \
            if spec.method == "proposed" and not budget else 0.0
        state_next = ca.vertcat(state_next, settler.record(tau, xs, springs_law, state_next[0] - E, dt * kept,
                                                           hat_change, ready, unaccounted, command_work))
        diag = ca.vertcat(diag, paid.settled, unsettled, dt * kept)
    if limited:
        diag = ca.vertcat(diag, lim_diag[:-1], unaccounted)
        if tau_command is not None:
            state_next = ca.vertcat(state_next, tau_command)
    assert diag.shape[0] == nd and state_next.shape[0] == ns, (diag.shape, nd, state_next.shape, ns)

    outputs, names = [tau, state_next, diag], ["tau", "state_next", "diag"]
    if not fit:
        assert refit is not None, "fit=False only where the command may need fitting (fits_command)"
        outputs, names = outputs + [refit], names + ["refit"]
    if pays_load:  # the dynamics of the payload this call put in use
        outputs = ca.substitute(outputs, [in_use], [load_used])
    step = ca.Function(
        name, [q, dq, xd, dt, p_sym, state, xd_dot], outputs, ["q", "dq", "xd", "dt", "params", "state", "xd_dot"],
        names, {"cse": True},
    )
    return step


def yields_rate(spec: Spec) -> bool:
    """The rate bound yields to braking where nothing inside it fits (rate_policy yield)."""
    return spec.limits is not None and spec.limits.torque_rate is not None and spec.limits.rate_policy == "yield"


def fits_command(spec: Spec) -> bool:
    """The command may have to be fitted to the tank and springs (limits on a tank law)."""
    return spec.limits is not None and spec.method != "classical"


def payload_parameters(spec: Spec, par) -> tuple:
    """The payload's 10 parameters as the primitives' last input (mass, com, inertia), or ()
    without `robot.payload`."""
    if spec.payload is None:
        return ()
    return (ca.vertcat(par["payload_mass"], par["payload_com"], par["payload_inertia"]),)


def build_law(spec: Spec, robot: Robot, prim: Primitives | None = None, prefix: str = "") -> LawFunctions:
    """The law's CasADi Functions, named `{prefix}step`, `{prefix}init`, `{prefix}gravity`,
    `{prefix}task_values`."""
    n = robot.nv
    tasks = spec.tasks
    nxd = layout_size(xd_layout(spec))
    extra = st.gravity_frames(robot) if settles(spec) else []
    if spec.payload is not None:  # the payload's own frame: its kinetic energy and its potential
        extra = extra + [spec.payload.frame]
    pframe = spec.payload.frame if spec.payload is not None else None
    prim = prim or robot_primitives(robot, sorted({t.frame for t in tasks if t.frame} | set(extra)),
                                    payload_frame=pframe)
    # Where the command may need fitting, the two kernels the wrapper runs first leave the
    # projection out and say when it is needed; a third kernel has it (see _step).
    two_pass = fits_command(spec)
    step = _step(spec, robot, prim, f"{prefix}step", steady=False, fit=not two_pass)
    steady = _step(spec, robot, prim, f"{prefix}step_steady", steady=True, fit=not two_pass)
    step_fit = _step(spec, robot, prim, f"{prefix}step_fit", steady=False, fit=True) if two_pass else None
    # init: E0, and x_hat_i = x_i(q0) for the previous method.
    q0 = ca.SX.sym("q0", n)
    kin0 = [task_kinematics(t, robot, prim, q0, ca.SX.zeros(n)) for t in tasks]
    E0 = 0.0 if spec.tank is None or spec.method == "classical" else spec.tank.E0
    parts = [ca.SX(E0)]
    # init and the fallback torque have no params: they hold the spec's payload (its defaults)
    load0 = payload_parameters(spec, tn.Params(spec, ca.DM(default_params(spec))))
    if spec.method == "previous":
        parts += [_flat(t, k.x) for t, k in zip(tasks[1:], kin0[1:])]
    if pays_stiffness(spec):  # the spec's springs are in use at start
        parts += [ca.DM(s.default) for s in params_layout(spec)
                  if s.name.startswith(("K_", "saturation_")) and not s.name.startswith("K_P_")]
        parts += list(load0)  # and the spec's payload
    parts += [_flat(t, k.x) for t, k in zip(tasks, kin0)]  # shaped set-points start at x(q0)
    if settles(spec):  # nothing to settle before the first call
        parts.append(ca.SX.zeros(3 + n + nxd))
    if spec.limits is not None and spec.limits.torque_rate is not None:  # at rest at q0: holding gravity
        parts.append(lm.initial_command(spec, prim.g(q0, *load0)))
    init = ca.Function(f"{prefix}init", [q0], [ca.vertcat(*parts)], ["q0"], ["state0"], {"cse": True})
    gravity = ca.Function(f"{prefix}gravity", [q0], [prim.g(q0, *load0)], ["q"], ["g"], {"cse": True})
    task_values = ca.Function(
        f"{prefix}task_values", [q0], [ca.vertcat(*(_flat(t, k.x) for t, k in zip(tasks, kin0)))],
        ["q"], ["x"], {"cse": True},
    )
    return LawFunctions(step, steady, init, gravity, task_values, step_fit)


def _limit(spec: Spec, par, bar, mobility, dq, dt, tau_law, state, state_next, dissipation, springs_V,
           fit: bool = True):
    """Barrier on top of the law, then the torque and rate limits; the clipping paid by the
    sample's dissipation [J] and the tank (control-step.md, "Who pays the clipping"). Where
    even the springs' potentials (springs_V [J]) could not pay it, the command is the
    projection of tau_law that fits all of them (lm.project), braking by a damper within its
    stable reach against the joints' mobility (M^-1)_jj (lm.damper_reach).

    Returns the commanded torque, the law's next state with the tank paid, the limits' diag
    (its last entry a placeholder for `unaccounted`), the change of the intended dissipation
    [W] (barrier damping, discarded energy, less what the clipping used), the shortfall [J],
    the torque to keep for the rate limit (None without it) and `refit` (1 where the clipped
    command does not fit; None on the classical law). fit=False: the clipped command kept
    even where it does not fit (see _step).
    """
    n = dq.shape[0]
    V_b, P_b, active = ca.SX(0.0), ca.SX(0.0), ca.SX(0.0)
    if bar is not None:
        tau_law, V_b, P_b, active = tau_law + bar.tau, bar.V, bar.dissipation, bar.active
    slot = {s.name: s for s in state_layout(spec)}.get("tau_command")
    tau_last = state[slot.offset : slot.offset + n] if slot else None
    cmd = lm.command(spec, tau_law, tau_last, dt)
    tank = spec.method != "classical"
    yielded = ca.SX(0.0)
    if tank:
        # What the command may do beyond the law: only what the tank and the springs hold (the
        # dissipation still pays first, but a torque paid by damping the drive cannot deliver
        # would keep pushing other joints along their motion, which a rate bound cannot undo)
        # settled: a tank in its reserve (below E_min) makes the budget negative, so that the
        # command brakes to refill it; the rate bound yields for what creates energy only, and
        # where it yields, the braking past the box refills the reserve too
        above = state_next[0] - par["E_min"]
        budget = (above if settles(spec) else ca.fmax(above, 0.0)) + springs_V
        fits = dt * ca.dot(dq, cmd.tau - tau_law) <= budget
        refit = ca.if_else(fits, 0.0, 1.0)
        if fit:
            reach = lm.damper_reach(spec, mobility, dq, dt, par["damping_limit"])
            lo, hi = lm.reach_box(*lm.box(spec, tau_last, dt, n), tau_law, reach)
            tau_fit = lm.project(tau_law, lo, hi, dq, dt, budget)
            if yields_rate(spec):  # not even the dissipation pays the box's corner: the rate bound yields
                paid_by_damping = ca.fmax(dissipation + dt * P_b, 0.0)
                # where it yields, the braking past the box refills a reserve too (a bounded
                # torque: at most O(dt) per sample, like the settlements it pays for)
                yld = lm.yield_rate(spec, tau_fit, tau_law, dq, dt, ca.fmax(budget, 0.0) + paid_by_damping, reach,
                                    budget + paid_by_damping)
                tau_fit, yielded = yld.tau, ca.if_else(fits, 0.0, yld.yielded)
            cmd = lm.Command(ca.if_else(fits, cmd.tau, tau_fit), cmd.saturated, cmd.rate_limited)
        acc = lm.account(spec, state_next[0], dq, cmd.tau, tau_law, dt, dissipation + dt * P_b,
                         par["E_min"], par["E_max"])
        state_next = ca.vertcat(acc.E, *(state_next[k] for k in range(1, state_next.shape[0])))
    else:
        acc, refit = lm.account(spec, None, dq, cmd.tau, tau_law, dt, ca.SX(0.0)), None
    diag = ca.vertcat(V_b, active, cmd.saturated, cmd.rate_limited, yielded, acc.energy, acc.shortfall)
    return (cmd.tau, state_next, diag, P_b + (acc.discarded - acc.used) / dt, acc.shortfall,
            cmd.tau if slot else None, refit)


def _stiffnesses(tasks, springs, requested) -> tuple[list, list]:
    return ([tn.mean_stiffness(t, s) for t, s in zip(tasks, springs)],
            [tn.mean_stiffness(t, s) for t, s in zip(tasks, requested)])


def _soften(tasks, springs, V, shortfall, requested) -> lm.Softening:
    return lm.soften(springs, V, shortfall, *_stiffnesses(tasks, springs, requested))


def _releasable(tasks, springs, V, requested) -> ca.SX:
    """What softening the springs can pay [J] (lm.releasable)."""
    return lm.releasable(V, *_stiffnesses(tasks, springs, requested))


def _force_valve(spec: Spec, par, forced, rates, E, E_min, dt, P_base):
    """(phi, P_force): the fraction of the commanded forces applied and the power the tank pays
    for them, phi sum_i xdot_i^T F_d,i [W]: their work on the robot (control-step.md, "Commanded forces"). Classical:
    phi = 1, nothing paid. Proposed: phi = valve(E) (15), limited so that this step's draw
    fits above E_min with the damping harvest P_base; the commanded force fades at E_min."""
    if all(f is None for f in forced) or spec.method != "proposed":
        return ca.SX(1.0), ca.SX(0.0)
    p = sum((ca.dot(r, f) for r, f in zip(rates, forced) if f is not None), ca.SX(0.0))
    phi0 = _valve(E, E_min, par["delta_alpha"])
    over = ca.logic_and(p > 0, E + dt * (P_base - phi0 * p) < E_min)
    phi = ca.if_else(over, ca.fmin(ca.fmax((E - E_min + dt * P_base) / ca.if_else(over, dt * p, 1.0), 0.0), phi0),
                     phi0)
    return phi, phi * p


def _lag(t: Task, xd: ca.SX, xs: ca.SX) -> ca.SX:
    """|xd - xs| in task coordinates (orientation: the angle between R_d and R_s)."""
    diff = tn.setpoint_difference(t, xs, xd)
    return ca.sqrt(ca.dot(diff, diff))


def _hat(t: Task, state: ca.SX, sl) -> ca.SX:
    """x_hat_i from its state slot (orientation: R_hat from row-major entries)."""
    raw = state[sl.offset : sl.offset + sl.size]
    return ca.reshape(raw, 3, 3).T if t.type == "orientation" else raw


def _previous(spec: Spec, par, kin, xdot, H, yd, state, dt, F1, V1, Ds, springs, M, C, dq, vs):
    """The paper's ref. [11]: x_hat_i for i >= 2, one global tank paying exactly the activity.

    Task 1 uses x_1 itself (its force F1 and potential V1 come in); every lower task
    springs from x_hat_i, whose rate is the active or the inactive one for all at once.
    Returns the torque beyond g + tau_mu. The forces use the rates r_i at the start of the
    sample; x_hat's increment and the tank's power use the mid-sample rates r_m,i of
    dq_m = dq + dt/2 M^-1 (tau - g - C dq), tau the branch's own torque, and the damping
    power max(r_m,i^T D_i r_i, 0) (control-step.md, "Previous"); every rate relative to the
    set-point's velocity vs_i. Also returns the command port's power sum_i vs_i^T F_i.
    """
    tasks = spec.tasks
    r = len(tasks)
    E, E_min = state[0], par["E_min"]
    layout = state_layout(spec)
    LM = cholesky(M)  # the hierarchy's factor (the same expression: shared by the CSE)
    accel = H.tau_mu - C @ dq  # tau - g - C dq less the task torques

    def midpoint(Fs):
        """The branch's task torque sum_i N_i J_i^T F_i, and kappa_i and J_i dq (i >= 2) at dq_m."""
        proj = H.projected(Fs)
        dq_m = dq + 0.5 * dt * chol_solve(LM, accel + proj)
        kappa = _unit_lower_solve(H._L, H._J @ dq_m, H.blocks)
        return proj, [kappa[b] for b in H.blocks[1:]], [k.J @ dq_m for k in kin[1:]]

    Vs, y_hats, drifts, rates_s, F_a, F_i = [V1], [], [], [], [F1], [F1]
    for i in range(1, r):
        t, k = tasks[i], kin[i]
        y_hat = _hat(t, state, layout[i])
        if t.type == "orientation":
            drift = vex(0.5 * (k.x @ y_hat.T - y_hat @ k.x.T))
        else:
            drift = k.x - y_hat
        drift = par[f"K_P_{t.name}"] * drift
        FK, V, _ = elastic(t, y_hat, yd[i], springs[i])
        rates_s.append(xdot[i] + drift - vs[i])
        F_a.append(FK - Ds[i] @ rates_s[-1])
        F_i.append(FK - Ds[i] @ (H.kappa[i] - vs[i]))
        Vs.append(V)
        y_hats.append(y_hat)
        drifts.append(drift)
    proj_a, kappa_a, xdot_a = midpoint(F_a)
    proj_i, kappa_i, _ = midpoint(F_i)
    rates_a = [xdot_a[j] + 0.5 * dt * (kin[j + 1].dJ @ dq) + drifts[j] for j in range(r - 1)]
    # the held damper force's power along the mid-sample rate, active and inactive: its
    # positive part dissipates (beta of it refills the tank), its negative part is work the
    # damper does on x_hat (a rate that reverses within the sample, or a sustained external
    # force the prediction misses), which the tank pays in full
    damp_a = [ca.dot(rates_a[j] - vs[j + 1], Ds[j + 1] @ rates_s[j]) for j in range(r - 1)]
    damp_i = [ca.dot(kappa_i[j] - vs[j + 1], Ds[j + 1] @ (H.kappa[j + 1] - vs[j + 1])) for j in range(r - 1)]
    P_act, P_inact = ca.SX(0.0), ca.SX(0.0)
    for j, t in enumerate(tasks[1:]):
        beta = par[f"beta_{t.name}"]
        P_act += ca.dot(rates_a[j] - kappa_a[j], F_a[j + 1]) + beta * ca.fmax(damp_a[j], 0.0) + ca.fmin(damp_a[j], 0.0)
        P_inact += beta * ca.fmax(damp_i[j], 0.0) + ca.fmin(damp_i[j], 0.0)
    # The guard: a step that would overdraw the tank is taken inactive.
    active = ca.logic_and(E >= E_min, E + dt * P_act >= E_min)
    power_raw = ca.if_else(active, P_act, P_inact)
    gamma = ca.if_else(ca.logic_and(E >= par["E_max"], power_raw > 0), 0.0, 1.0)
    power = gamma * power_raw
    E_next = E + dt * power
    # Active: rounding only (the guard keeps E_next >= E_min). Inactive: the dampers' negative
    # part is paid as far as the tank holds above E_min, and never from the settled samples'
    # reserve below it (only settlements draw on that; control-step.md, "Previous").
    next_parts = [ca.fmax(E_next, ca.fmin(E, E_min))]
    kept = _qf(Ds[0], xdot[0] - vs[0]) + (1 - gamma) * power_raw  # the dissipation meant (settled samples)
    hats = []
    for j, t in enumerate(tasks[1:]):
        rate = ca.if_else(active, rates_a[j], kappa_i[j])
        kept += (1 - par[f"beta_{t.name}"]) * ca.fmax(ca.if_else(active, damp_a[j], damp_i[j]), 0.0)
        nxt = so3_exp(rate * dt) @ y_hats[j] if t.type == "orientation" else y_hats[j] + dt * rate
        next_parts.append(_flat(t, nxt))
        hats.append((y_hats[j], nxt))
    alpha = ca.if_else(active, 1.0, 0.0)
    port = ca.dot(vs[0], F1) + sum((ca.dot(v, ca.if_else(active, fa, fi)) for v, fa, fi in zip(vs[1:], F_a[1:], F_i[1:])),
                                   ca.SX(0.0))
    # the dampers' share of the port: -v_i^T D_i (rate - v_i) with the rate each damper acts on
    damper_port = -ca.dot(vs[0], Ds[0] @ (xdot[0] - vs[0])) - sum(
        (ca.dot(vs[j + 1], Ds[j + 1] @ ca.if_else(active, rates_s[j], H.kappa[j + 1] - vs[j + 1])) for j in range(r - 1)),
        ca.SX(0.0))
    return (ca.if_else(active, proj_a, proj_i), Vs, ca.vertcat(*next_parts), alpha, gamma, power, kept, hats,
            port, damper_port)
