"""Numbers that summarise a closed-loop Run: errors, energy rises, tank emptying, torques.

Every S-based number ignores the jumps of S at the samples where the set-point changes
(a set-point step changes the potentials V_i instantly: that is energy the user put in,
not energy the controller generated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import port
from .record import Run

TANK_EMPTY_TOL_J = 1e-6  # E_t within this of E_min counts as empty [J]


def setpoint_change_samples(r: Run) -> np.ndarray:
    """Samples k >= 1 whose xd differs from sample k - 1."""
    return np.nonzero(port.changed(r.xd))[0]


def _paid(r: Run) -> bool:
    """The energy-budget mode: the tank paid every set-point move (no user input to net out)."""
    return "setpoint_advance" in r.diag_columns


def storage_increments(r: Run) -> np.ndarray:
    """(N-1,) S(k+1) - S(k) [J] net of what the user put in (tools/sim/port.py): zero across
    set-point steps, net of the command's work (diag command_power held over the sample)
    while a trajectory moves the set-points; in the energy-budget mode S's own."""
    P = r.col("command_power") if r.xd_dot is not None else None
    return port.net_increments(r.col("storage"), r.t, r.xd, r.xd_dot, P, _paid(r))


def storage_without_jumps(r: Run) -> np.ndarray:
    """S(t) [J] with the user's input removed (S(0) + cumulated net increments)."""
    return port.cumulative(storage_increments(r), float(r.col("storage")[0]))


def energy_generated(r: Run) -> float:
    """Sum of the increases of S over the run [J] (jumps at set-point changes excluded)."""
    return float(np.maximum(storage_increments(r), 0.0).sum())


def max_step_rise(r: Run) -> float:
    """Largest single-step increase S(k+1) - S(k) [J] (0 if S never rises)."""
    inc = storage_increments(r)
    return float(max(inc.max(initial=0.0), 0.0))


def max_rise(r: Run) -> float:
    """Largest rise of S over any interval, max_{j>=i} S(j) - S(i) [J] (jumps excluded)."""
    return port.max_window_rise(storage_without_jumps(r))


def rise_above_step(r: Run) -> float:
    """max S(t) - S(t_s) over t >= t_s, t_s the sample of the last set-point change [J]."""
    S = r.col("storage")
    ks = setpoint_change_samples(r)
    k0 = int(ks[-1]) if len(ks) else 0
    return float(S[k0:].max() - S[k0])


def tank_empty_time(r: Run) -> float | None:
    """First t [s] where the tank closes the valve (alpha below the singularity valve sigma,
    which alone would scale it) or E_t is within 1e-6 J of E_min; None if never (or classical).
    A hierarchy ceded near a singularity (alpha = sigma < 1) is not an empty tank."""
    if r.spec.tank is None:
        return None
    valve_closed = r.col("alpha") < r.col("hierarchy_valve") * (1.0 - 1e-12)
    empty = valve_closed | (np.abs(r.col("tank_energy") - r.spec.tank.E_min) <= TANK_EMPTY_TOL_J)
    k = np.nonzero(empty)[0]
    return float(r.t[k[0]]) if len(k) else None


def final_errors(r: Run) -> list[float]:
    """Per task, |x - x_d| at the last sample [m or rad] (orientation: the angle)."""
    return [float(r.task_error(k)[-1]) for k in range(len(r.spec.tasks))]


def max_abs_tau(r: Run) -> np.ndarray:
    """(n,) max over the run of |tau_j| [Nm]."""
    return np.abs(r.tau).max(axis=0)


def max_q_difference(a: Run, b: Run) -> float:
    """max_k,j |q_a - q_b| [rad] over the common samples."""
    n = min(len(a.t), len(b.t))
    return float(np.abs(a.q[:n] - b.q[:n]).max())


@dataclass(frozen=True)
class Summary:
    method: str
    backend: str
    final_errors: list[float]  # per task [m or rad]
    energy_generated_J: float
    max_rise_J: float
    max_step_rise_J: float
    tank_empty_s: float | None
    max_abs_tau_Nm: np.ndarray
    wall_s: float
    failed_steps: int  # steps that raised (fallback torque applied)
    ceded_steps: int  # steps with the singularity valve sigma < 1 (hierarchy partly ceded)
    # task -> (the sampled-damping limit's factor on D at the first sample, its smallest over the run)
    damping_scales: dict[str, tuple[float, float]] = field(default_factory=dict)
    # task -> max |x - x_d| [m or rad] over the samples where a trajectory moves its set-point
    tracking_errors: dict[str, float] = field(default_factory=dict)
    setpoint_lags: dict[str, float] = field(default_factory=dict)  # energy-budget mode, see setpoint_lags()
    limits: dict[str, float] = field(default_factory=dict)  # limit_activity(): {} without limits
    command_work_J: float | None = None  # the moving set-points' work, sum of command_power dt (None: no trajectory)
    tank_min_J: float | None = None  # lowest E_t over the run (None: classical)


def ceded_steps(r: Run) -> int:
    """Samples where the singularity valve sigma < 1 (0 if the diag has no such slot)."""
    if "hierarchy_valve" not in r.diag_columns:
        return 0
    return int(np.count_nonzero(r.col("hierarchy_valve") < 1.0))


def damping_scales(r: Run) -> dict[str, tuple[float, float]]:
    """Per task: the damping limit's factor on D at the first sample and its smallest over
    the run (steps that failed have no diag and are left out)."""
    ok = ~np.asarray(r.failed, dtype=bool)
    out = {}
    for t in r.spec.tasks:
        col = r.col(f"damping_scale_{t.name}")
        out[t.name] = (float(col[0]) if ok[0] else 1.0, float(col[ok].min()) if ok.any() else 1.0)
    return out


def commanded_error(r: Run, j: int) -> np.ndarray:
    """(N,) |x - x_d| of position or joint task j against the commanded xd [m or rad]: diag
    err_NAME is against the set-point in use (shaped, or lagging in the energy-budget mode),
    so x = setpoint_NAME + err_NAME."""
    t = r.spec.tasks[j]
    off = sum(u.xd_size for u in r.spec.tasks[:j])
    x = r.col(f"setpoint_{t.name}").reshape(len(r.t), -1) + r.col(f"err_{t.name}").reshape(len(r.t), -1)
    return np.linalg.norm(x - r.xd[:, off:off + t.xd_size], axis=1)


def tracking_errors(r: Run) -> dict[str, float]:
    """Per task that a trajectory moves: max |x - x_d| [m or rad] against the commanded xd over
    the samples where its xd changes from the sample before (failed steps left out)."""
    moved = {tr.task for tr in r.spec.scenario.trajectories}
    ok = ~np.asarray(r.failed, dtype=bool)
    out, off = {}, 0
    for j, t in enumerate(r.spec.tasks):
        part = r.xd[:, off:off + t.xd_size]
        off += t.xd_size
        if j not in moved:
            continue
        moving = np.any(np.diff(part, axis=0, prepend=part[:1]) != 0.0, axis=1) & ok
        out[t.name] = float(commanded_error(r, j)[moving].max()) if moving.any() else 0.0
    return out


def setpoint_lags(r: Run) -> dict[str, float]:
    """Energy-budget mode: per task, the largest distance from xd to the set-point in use
    (diag setpoint_lag_NAME) [m or rad]; {} otherwise."""
    ok = ~np.asarray(r.failed, dtype=bool)
    return {t.name: float(r.col(f"setpoint_lag_{t.name}")[ok].max()) for t in r.spec.tasks
            if f"setpoint_lag_{t.name}" in r.diag_columns and ok.any()}


UNACCOUNTED_TOL_J = 1e-6  # summed `unaccounted` above this: the limits created energy the tank could not pay [J]
# A tank law's summed S increases on the exact model above these: the run created energy.
# Settled samples book each sample's exact work (measured <= 1e-6 J in the audits); unsettled
# ones leave the held torque's O(dt^2) per set-point step unbooked (the double pendulum's
# IV-A step: 0.015 J of its 15 J tank), so their bound is a tenth of the tank's E0.
STORAGE_RISE_SETTLED_J = 1e-4
STORAGE_RISE_SHARE_OF_E0 = 0.1


def storage_rise_tolerance(spec) -> float:
    """[J] above which a tank law's summed S increases on the exact model are not discretisation."""
    if spec.tank is None:
        return math.inf
    return STORAGE_RISE_SETTLED_J if spec.tank.settle else STORAGE_RISE_SHARE_OF_E0 * spec.tank.E0


def limit_activity(r: Run) -> dict[str, float]:
    """What the limits did over the run (failed steps left out): samples with a joint
    saturated, rate-limited, braked past the rate bound (yield) or inside its barrier
    layer, the clipping's booked work and the part of it the tank could not pay [J]."""
    if "unaccounted" not in r.diag_columns:
        return {}
    ok = ~np.asarray(r.failed, dtype=bool)
    out = {f"{name}_samples": float(np.count_nonzero(r.col(name)[ok] > 0))
           for name in ("saturated", "rate_limited", "rate_yielded", "barrier_joints")}
    out["clip_energy_J"] = float(r.col("clip_energy")[ok].sum())
    out["unaccounted_J"] = float(r.col("unaccounted")[ok].sum())
    return out


def command_work(r: Run) -> float | None:
    """The moving set-points' work on the arm, diag command_power held over each sample [J]
    (None without trajectories); in the energy-budget mode the tank paid it."""
    if r.xd_dot is None or "command_power" not in r.diag_columns:
        return None
    return float(port.command_work(r.t, r.col("command_power")).sum())


def summarize(r: Run) -> Summary:
    ok = ~np.asarray(r.failed, dtype=bool)
    tank_min = float(r.col("tank_energy")[ok].min()) if r.spec.tank is not None and ok.any() else None
    return Summary(r.method, r.backend, final_errors(r), energy_generated(r), max_rise(r), max_step_rise(r),
                   tank_empty_time(r), max_abs_tau(r), r.wall_s, int(np.count_nonzero(r.failed)),
                   ceded_steps(r), damping_scales(r), tracking_errors(r), setpoint_lags(r),
                   limit_activity(r), command_work(r), tank_min)


def _fmt_error(task, value: float) -> str:
    if task.type == "orientation":
        return f"{math.degrees(value):.3g}°"
    unit = "rad" if task.type == "joint" else "m"
    return f"{value:.3g} {unit}"


def _row(cells) -> str:
    """A markdown table row; a literal | in a cell is escaped, or GitHub splits the cell there."""
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


def results_markdown(spec, summaries: list[Summary], agreement: dict[str, float] | None = None,
                     verdicts: dict | None = None) -> str:
    """The results table (and the backend agreement, if given) as markdown; `verdicts`:
    {(method, backend): why its run is not passive (not_passive), or None}."""
    tasks = spec.tasks
    tracked = [t for t in tasks if any(t.name in s.tracking_errors for s in summaries)]
    lagged = [t for t in tasks if any(s.setpoint_lags.get(t.name, 0.0) > 0.0 for s in summaries)]
    head = ["method", "backend"] + [f"max tracking error {t.name}" for t in tracked] + [
        f"largest set-point lag {t.name}" for t in lagged] + [f"final error {t.name}" for t in tasks] + [
        "S increases summed [J]", "largest rise of S [J]", "largest one-step rise [J]",
        "tank empty at [s]", "max |tau| per joint [Nm]", "wall [s]"]
    lines = [f"## {spec.name}: closed-loop results", "",
             ("Max tracking error = largest |x - x_d| (the commanded x_d) while a trajectory moves the task's "
              "set-point. " if tracked else "") +
             ("Set-point lag = the energy-budget mode's largest distance from x_d to the set-point in use "
              "(the move the tank could not pay yet; final errors are against the set-point in use). "
              if lagged else "") +
             "Final error = |x - x_d| at the last sample (orientation: rotation angle). "
             "S increases exclude the jumps at set-point changes" +
             (" and, while a trajectory moves a set-point, are net of the command's work (diag command_power)"
              if spec.scenario.trajectories and not any(s.setpoint_lags for s in summaries) else "") +
             ". Tank empty = first sample with "
             f"alpha < 1 or E_t within {TANK_EMPTY_TOL_J:g} J of E_min.", "",
             _row(head), "|" + "---|" * len(head)]
    for s in summaries:
        row = [s.method, s.backend] + [_fmt_error(t, s.tracking_errors.get(t.name, math.nan)) for t in tracked]
        row += [_fmt_error(t, s.setpoint_lags.get(t.name, math.nan)) for t in lagged]
        row += [_fmt_error(t, e) for t, e in zip(tasks, s.final_errors)]
        row += [f"{s.energy_generated_J:.4g}", f"{s.max_rise_J:.4g}", f"{s.max_step_rise_J:.3g}",
                "—" if s.tank_empty_s is None else f"{s.tank_empty_s:.3f}",
                "[" + ", ".join(f"{x:.3g}" for x in s.max_abs_tau_Nm) + "]", f"{s.wall_s:.2f}"]
        if s.failed_steps:
            row[1] += f" ({s.failed_steps} failed steps)"
        if s.ceded_steps:
            row[1] += f" ({s.ceded_steps} steps near-singular, hierarchy ceded)"
        lines.append(_row(row))
    lines += _energy_lines(spec, summaries)
    lines += [f"\n**{s.method} ({s.backend}) is not passive: {why}** — `simulate` exits 3; `tankctl check` names "
              "a torque bound below gravity, `tankctl audit` searches for the push that does it"
              for s in summaries if (why := (verdicts or {}).get((s.method, s.backend)))]
    acted = [(s, name, a, b) for s in summaries for name, (a, b) in s.damping_scales.items() if min(a, b) < 1.0]
    if acted:
        lines += ["", f"The sampled-damping limit (damping_limit = {spec.damping_limit:g}) cut these tasks' D "
                  "(factor at t = 0, smallest over the run; `tankctl check` says why):", ""]
        lines += [f"- {name} ({s.method}, {s.backend}): D scaled by {a:.3g} at t = 0, smallest factor {b:.3g}"
                  for s, name, a, b in acted]
    if agreement:
        lines += ["", "Backend agreement in closed loop, max over the run of |q_generated - q_numeric|:", "",
                  "| method | max abs q difference [rad] |", "|---|---|"]
        lines += [f"| {m} | {d:.3g} |" for m, d in agreement.items()]
    return "\n".join(lines) + "\n"


def unpaid(s: Summary) -> bool:
    """A tank law's run whose limits created more than UNACCOUNTED_TOL_J (simulate exits 3)."""
    return s.method != "classical" and bool(s.limits) and s.limits["unaccounted_J"] > UNACCOUNTED_TOL_J


def not_passive(r: Run, s: Summary) -> str | None:
    """Why a tank law's run on the exact model is not passive (simulate exits 3), or None:
    unaccounted limit work, or S increases above storage_rise_tolerance. A plant that is not the
    model is left out (its mismatch moves S without the controller creating energy), as is a
    scenario whose payload the controller is told of late or never."""
    if s.method == "classical":
        return None
    if unpaid(s):
        return (f"the limits created {s.limits['unaccounted_J']:.3g} J the tank could not pay (unaccounted)")
    tol = storage_rise_tolerance(r.spec)
    from tankctl.tools.sim.plant.payload import untold

    if r.plant is None and not untold(r.spec) and s.energy_generated_J > tol:
        return (f"S rose by {s.energy_generated_J:.3g} J in total (largest rise {s.max_rise_J:.3g} J) on the exact "
                f"model, above the {tol:.3g} J its samples' discretisation allows")
    return None


def _energy_lines(spec, summaries: list[Summary]) -> list[str]:
    """The tank's lowest energy, the command's work and what the limits did, per run."""
    tank = any(s.tank_min_J is not None for s in summaries)
    work = any(s.command_work_J is not None for s in summaries)
    lim = any(s.limits for s in summaries)
    if not (tank or work or lim):
        return []
    head = ["method", "backend"] + (["lowest E_t [J]"] if tank else []) + (["command work [J]"] if work else [])
    if lim:
        head += ["saturated samples", "rate-limited samples", "rate-yielded samples", "barrier samples",
                 "clip work [J]", "unaccounted [J]"]
    e_min = (spec.raw.get("tank") or {}).get("E_min")
    what = []
    if tank:
        what.append("lowest E_t = the tank's lowest level" + (f" (E_min = {e_min:g} J)" if e_min is not None else ""))
    if work:
        what.append("command work = the moving set-points' work on the arm (sum of command_power dt)")
    if lim:
        what += ["a sample counts for a limit when any joint was clipped, rate-limited, braked past the rate bound "
                 "or inside its barrier layer", "clip work = the clipping's work as booked from the tank",
                 "unaccounted = the part the tank could not pay above E_min, energy the limits created (above "
                 f"{UNACCOUNTED_TOL_J:g} J with a tank law `simulate` exits 3; the classical law has no tank, so all "
                 "its clipping is unaccounted)"]
    lines = ["", "Energy" + (" and limits" if lim else "") + ": " + "; ".join(what) + ".", "",
             _row(head), "|" + "---|" * len(head)]
    for s in summaries:
        row = [s.method, s.backend]
        if tank:
            row.append("—" if s.tank_min_J is None else f"{s.tank_min_J:.4g}")
        if work:
            row.append("—" if s.command_work_J is None else f"{s.command_work_J:.4g}")
        if lim:
            a = s.limits
            row += [f"{a['saturated_samples']:.0f}", f"{a['rate_limited_samples']:.0f}",
                    f"{a['rate_yielded_samples']:.0f}", f"{a['barrier_joints_samples']:.0f}",
                    f"{a['clip_energy_J']:.3g}", f"{a['unaccounted_J']:.3g}"] if a else ["—"] * 6
        lines.append(_row(row))
    return lines
