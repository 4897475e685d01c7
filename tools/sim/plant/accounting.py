"""Energy accounting of a run on a plant: where the energy went, and what S did net of it.

Flows into the robot (cumulated to sample k, J; negative = taken out), from the PlantLog:
- `clip`: (tau_applied - tau_cmd) . dq work: what the torque and rate limits changed;
- `external`: an environment's torque (run_on_plant's `external`);
- `coulomb`, `damping`: the plant's friction and damping (<= 0);
- `limit`: the joint-limit constraints;
- `other`: the plant's springs and any other constraint of an external MJCF.
The controller's S (diag `storage`, the controller's view: model M, measured q, dq)
obeys S(t) - S(0) <= sum of these flows when the model is exact (passivity with the
plant's own dissipation and the clipping booked as external work), so
`net_storage` = S - S(0) - flows (set-point jumps removed) never rises, up to the
discretisation. Where the plant is not the model (armature, perturbed inertias, an
external MJCF, noise, delay) the rest of its rise is that mismatch's.

`balance_residual`: E_plant(t) - E_plant(0) - (applied + external + coulomb + damping + limit + other)
-- the plant's own energy balance, zero up to the RK4 error: the check that the logged
flows are the plant's energy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tankctl.tools.sim.metrics import storage_without_jumps
from tankctl.tools.sim.port import max_window_rise
from tankctl.tools.sim.record import Run

FLOWS = ("clip", "external", "coulomb", "damping", "limit", "other")


def _cum(w: np.ndarray) -> np.ndarray:
    """(N,) cumulated work up to each sample (sample 0: 0), from per-step works."""
    return np.concatenate([[0.0], np.cumsum(w[:-1])])


def flows(r: Run) -> dict[str, np.ndarray]:
    """name -> (N,) cumulated work into the robot up to sample k [J] (see the docstring)."""
    log = r.plant
    out = {"clip": _cum(log.work_clip)}
    for name in FLOWS[1:]:
        out[name] = _cum(log.work[name])
    return out


def totals(r: Run) -> dict[str, float]:
    """name -> total work over the run [J] (all steps)."""
    log = r.plant
    out = {"clip": float(log.work_clip.sum())}
    out.update({name: float(log.work[name].sum()) for name in FLOWS[1:]})
    return out


def net_storage(r: Run) -> np.ndarray:
    """(N,) S(t) - S(0) - sum of the flows [J], net of the user's input (tools/sim/port.py)."""
    S = storage_without_jumps(r)
    net = S - S[0]
    if r.plant is not None:
        net = net - sum(flows(r).values())
    return net


def net_max_rise(r: Run) -> float:
    """Largest rise of net_storage over any interval [J] (NaN-free prefix only)."""
    net = net_storage(r)
    ok = np.isfinite(net)
    net = net[: int(np.argmin(ok)) if not ok.all() else len(net)]
    return max_window_rise(net) if len(net) else 0.0


def balance_residual(r: Run) -> np.ndarray:
    """(N+1,) plant energy change minus the work of every force on it [J]."""
    log = r.plant
    total = sum(log.work[name] for name in log.work)
    return log.energy - log.energy[0] - np.concatenate([[0.0], np.cumsum(total)])


@dataclass(frozen=True)
class PlantSummary:
    method: str
    source: str
    torque_clipped: int  # samples with some joint at its torque limit
    rate_clipped: int  # samples with some joint at its rate limit
    limit_samples: int  # samples with a joint-limit constraint active
    work: dict  # FLOWS -> total [J]
    net_max_rise_J: float
    balance_residual_J: float  # max |balance_residual|


def summarize_plant(r: Run) -> PlantSummary:
    log = r.plant
    return PlantSummary(r.method, log.source, int(log.torque_clipped.sum()), int(log.rate_clipped.sum()),
                        int(log.limit_active.sum()), totals(r), net_max_rise(r),
                        float(np.abs(balance_residual(r)).max()))


def plant_markdown(summaries: list[PlantSummary]) -> str:
    """The energy accounting table for results.md."""
    if not summaries:
        return ""
    head = ["method", "torque-clipped samples", "rate-clipped samples", "limit samples", "clipping work [J]",
            "external [J]", "Coulomb friction [J]", "damping [J]", "limits [J]", "other [J]", "largest rise of S net of flows [J]",
            "plant energy balance residual [J]"]
    lines = ["", f"### Energy accounting on the plant ({summaries[0].source})", "",
             "Works into the robot over the run (negative: dissipated). S net of flows = S - S(0) minus all of "
             "them; its rise is what the flows do not explain (model mismatch, sensing, discretisation). "
             "The residual is the plant's energy change minus the work of every force (RK4 error).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summaries:
        w = s.work
        lines.append("| " + " | ".join([s.method, str(s.torque_clipped), str(s.rate_clipped), str(s.limit_samples)]
                                       + [f"{w[k]:.4g}" for k in FLOWS]
                                       + [f"{s.net_max_rise_J:.3g}", f"{s.balance_residual_J:.2g}"]) + " |")
    return "\n".join(lines) + "\n"


__all__ = ["FLOWS", "PlantSummary", "balance_residual", "flows", "net_max_rise", "net_storage",
           "plant_markdown", "summarize_plant", "totals"]


def log_columns(r: Run) -> tuple[list[tuple[str, str]], np.ndarray]:
    """The plant's extra log columns (name, unit) and their (N, .) table."""
    from tankctl.spec.load import robot_for

    joints = robot_for(r.spec.robot).joint_names
    log = r.plant
    cols = [(f"plant_q_{j}", "rad") for j in joints] + [(f"plant_dq_{j}", "rad/s") for j in joints]
    cols += [(f"tau_applied_{j}", "Nm") for j in joints]
    cols += [(f"W_{name}", "J") for name in FLOWS] + [("E_plant", "J"), ("S_net_of_flows", "J")]
    cols += [("torque_clipped", "1"), ("rate_clipped", "1"), ("limit_active", "1")]
    fl = flows(r)
    table = np.column_stack([log.q_plant, log.dq_plant, log.tau_applied, *[fl[k] for k in FLOWS],
                             log.energy[:-1], net_storage(r), log.torque_clipped, log.rate_clipped,
                             log.limit_active])
    return cols, table
