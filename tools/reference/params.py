"""Runtime parameters, numerically (tools/docs/control-step.md, "Runtime parameters").

The parameter vector (layout tankctl.spec.model.params_layout) read into the spec's own
types, its check, stiffness changes paid through the tank and set-point shaping. Nothing
here is shared with tankctl.symbolic. Units: K [N/m, Nm/rad], energies [J], dt [s].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from tankctl.spec.model import PARAM_RULES, Spec, Tank, Task, params_layout

from . import so3
from . import tasks as tk

@dataclass(frozen=True)
class Tuning:
    """The parameter vector as the reference's inputs: tasks with their runtime gains
    (K = the requested stiffness), the tank and the step's options."""

    tasks: tuple[Task, ...]
    tank: Tank | None
    singular_threshold: float
    damping_limit: float | None  # None: off
    # the payload (mass [kg], com [3] in its frame [m], inertia about the com [6] kg m^2); None: the spec has none
    payload: np.ndarray | None = None


def _values(spec: Spec, p: np.ndarray) -> dict[str, np.ndarray]:
    return {s.name: np.asarray(p[s.offset:s.offset + s.size], dtype=float) for s in params_layout(spec)}


def stiffness_matrix(task: Task, entries: np.ndarray) -> np.ndarray:
    """K (m x m) from its parameter-layout entries."""
    if task.type == "orientation":
        return float(entries[0]) * np.eye(3)
    if task.saturation is not None:
        return np.diag(entries)
    return np.asarray(entries, dtype=float).reshape(task.dim, task.dim)


def read(spec: Spec, p: np.ndarray) -> Tuning:
    v = _values(spec, p)
    tasks = []
    for k, t in enumerate(spec.tasks):
        tasks.append(dataclasses.replace(
            t, K=stiffness_matrix(t, v[f"K_{t.name}"]), D=v[f"D_{t.name}"].reshape(t.dim, t.dim),
            saturation=float(v[f"saturation_{t.name}"][0]) if t.saturation is not None else None,
            K_P=float(v[f"K_P_{t.name}"][0]) if f"K_P_{t.name}" in v else t.K_P,
            beta=float(v[f"beta_{t.name}"][0]) if f"beta_{t.name}" in v else t.beta,
            rate_limit=float(v[f"rate_limit_{t.name}"][0]), time_constant=float(v[f"time_constant_{t.name}"][0]),
            force=v[f"force_{t.name}"].copy() if f"force_{t.name}" in v else None))
    tank = None
    if spec.tank is not None and "E_min" in v:
        tank = dataclasses.replace(spec.tank, E_min=float(v["E_min"][0]), E_max=float(v["E_max"][0]),
                                   delta_alpha=float(v["delta_alpha"][0]))
    limit = float(v["damping_limit"][0])
    payload = (np.concatenate([v["payload_mass"], v["payload_com"], v["payload_inertia"]])
               if "payload_mass" in v else None)
    return Tuning(tuple(tasks), tank, float(v["singular_threshold"][0]), limit if limit > 0 else None, payload)


def _physical_inertia(x: np.ndarray) -> bool:
    """(xx, xy, xz, yy, yz, zz) about the centre of mass: every principal minor of the second
    moment tr(I)/2 - I >= 0, to a rounding of 1e-12 of the largest entry's power."""
    xx, xy, xz, yy, yz, zz = x
    h, e = 0.5 * (xx + yy + zz), float(np.abs(x).max())
    S = np.array([[h - xx, -xy, -xz], [-xy, h - yy, -yz], [-xz, -yz, h - zz]])
    minors = [S[i, i] for i in range(3)] + [S[i, i] * S[j, j] - S[i, j] ** 2 for i, j in ((0, 1), (0, 2), (1, 2))]
    return (all(m >= -1e-12 * e for m in minors[:3]) and all(m >= -1e-12 * e * e for m in minors[3:])
            and float(np.linalg.det(S)) >= -1e-12 * e ** 3)


def _rule_ok(rule: str, x: np.ndarray, E_min: float | None) -> bool:
    if rule == "inertia":
        return _physical_inertia(x)
    if rule == "spd":
        m = int(round(math.sqrt(x.size)))
        A = x.reshape(m, m)
        if np.any(np.abs(A - A.T) > 1e-12 * (np.abs(A) + np.abs(A.T))):
            return False
        return bool(np.all(np.linalg.eigvalsh(0.5 * (A + A.T)) > 0.0))
    checks = {
        "finite": lambda a: True,  # finiteness is checked for every entry by check()
        "positive": lambda a: a > 0.0,
        "nonneg": lambda a: a >= 0.0,
        "unit": lambda a: 0.0 <= a <= 1.0,
        "half_open": lambda a: 0.0 < a < 0.5,
        "limit_or_off": lambda a: a == 0.0 or 0.0 < a < 2.0,
        "above_E_min": lambda a: a > E_min,
    }
    return all(checks[rule](float(a)) for a in x)


def check(spec: Spec, p) -> tuple[int, str]:
    """(0, "ok") or (1 + index of the first bad entry, "NAME: rule"), as NAME_check_params."""
    p = np.asarray(p, dtype=float)
    slots = params_layout(spec)
    v = _values(spec, p)
    E_min = float(v["E_min"][0]) if "E_min" in v else None
    for k, s in enumerate(slots):  # the first entry that is not finite or breaks its rule
        if not np.all(np.isfinite(v[s.name])) or not _rule_ok(s.rule, v[s.name], E_min):
            return k + 1, f"{s.name}: {PARAM_RULES[s.rule]}"
    return 0, "ok"


# ------------------------------------------------------------ stiffness in use

def used_from_state(spec: Spec, tasks: tuple[Task, ...], part) -> tuple[Task, ...]:
    """The tasks with the stiffness (and bound) in use from the state slots K_used_*."""
    out = []
    for t in tasks:
        sat = float(part(f"saturation_used_{t.name}")[0]) if t.saturation is not None else None
        out.append(dataclasses.replace(t, K=stiffness_matrix(t, part(f"K_used_{t.name}")), saturation=sat))
    return tuple(out)


def to_state(t: Task) -> list[np.ndarray]:
    """K_used (parameter layout) and saturation_used of a task, as state entries."""
    if t.type == "orientation":
        K = np.array([t.K[0, 0]])
    elif t.saturation is not None:
        K = np.diag(t.K).copy()
    else:
        K = t.K.reshape(-1).copy()
    return [K] if t.saturation is None else [K, np.array([t.saturation])]


def _mix(a: Task, b: Task, lam: float) -> Task:
    sat = None if a.saturation is None else a.saturation + lam * (b.saturation - a.saturation)
    return dataclasses.replace(b, K=a.K + lam * (b.K - a.K), saturation=sat)


def _same_spring(a: Task, b: Task) -> bool:
    """Bit for bit the same stiffness and bound (a -0.0 against 0.0 takes the full path)."""
    return a.saturation == b.saturation and a.K.tobytes() == b.K.tobytes()


@dataclass(frozen=True)
class Change:
    tasks: tuple[Task, ...]  # with the stiffness in use this step
    blend: float
    E: float


def stiffness_change(used: tuple[Task, ...], requested: tuple[Task, ...], points, xd, E: float,
                     tank: Tank) -> Change:
    """Each task's spring toward the requested one, paid by the tank above E_min: changes
    that release energy at this error go through whatever the tank holds and add their
    release to the budget; raises then take, task 1 first, all of their change if the rest of
    the budget pays it, else the tangent step budget / cost'(0) (cost is concave in l)."""
    def V(t, y, d):
        return tk.elastic(t, y, d)[1]

    if all(_same_spring(u, r) for u, r in zip(used, requested)):  # nothing changes: no cost, E as it is
        return Change(tuple(requested), 1.0, E)
    V0 = [V(u, y, d) for u, y, d in zip(used, points, xd)]
    Vr = [V(r, y, d) for r, y, d in zip(requested, points, xd)]
    full = [a - b for a, b in zip(Vr, V0)]
    # a cost at rounding level (|cost| <= 1e-12 of the potentials) counts as a release
    release = [c <= 1e-12 * (abs(a) + abs(b)) for c, a, b in zip(full, Vr, V0)]
    avail = max(E - tank.E_min, 0.0) - sum(c for c, rel in zip(full, release) if rel)
    springs, lams, paid = [], [], 0.0
    for u, r, y, d, v, c, rel in zip(used, requested, points, xd, V0, full, release):
        lam = 1.0
        if not rel and c > avail:
            slope = tk.potential_slope(u, y, d, r.K - u.K, (r.saturation or 0.0) - (u.saturation or 0.0))
            if slope > avail:
                lam = max(avail, 0.0) / slope
        s = _mix(u, r, lam)
        cost = V(s, y, d) - v
        if not rel:  # a partial raise spends the budget: the raises below it wait
            avail = 0.0 if lam < 1.0 else avail - cost
        springs.append(s)
        lams.append(lam)
        paid += cost
    E_new = E - paid
    if paid < 0:  # released energy is stored up to E_max, the rest discarded
        E_new = min(E_new, max(E, tank.E_max))
    if E >= tank.E_min:
        E_new = max(E_new, tank.E_min)
    return Change(tuple(springs), min(lams), E_new)


def mean_stiffness(t: Task) -> float:
    return float(np.trace(t.K)) / t.K.shape[0] if t.type != "orientation" else float(t.K[0, 0])


# ------------------------------------------------------------ set-point shaping

def _log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of R (world frame)."""
    u, c = so3.sin_axis_and_cos(R)
    s = float(np.linalg.norm(u))
    return u * (math.atan2(s, c) / s) if s > 0 else u


def shape(t: Task, xs, xd, dt: float):
    """The shaped set-point after this sample (orientation: a 3x3 rotation)."""
    if t.rate_limit <= 0 and t.time_constant <= 0:
        return xd
    a = dt / (t.time_constant + dt) if t.time_constant > 0 else 1.0
    step = a * (_log(xd @ xs.T) if t.type == "orientation" else np.asarray(xd) - np.asarray(xs))
    size = float(np.linalg.norm(step))
    if t.rate_limit > 0 and size > t.rate_limit * dt:
        step = step * (t.rate_limit * dt / size)
    return so3.exp(step) @ xs if t.type == "orientation" else np.asarray(xs) + step


# ------------------------------------------------------------ energy-budget mode

ADVANCE_HALVINGS = 20  # control-step.md, "Moving set-points": the paid fraction to 1e-6


def difference(t: Task, a, b) -> np.ndarray:
    """b - a in task coordinates (orientation: log(R_b R_a^T), a world rotation vector)."""
    return _log(b @ a.T) if t.type == "orientation" else np.asarray(b) - np.asarray(a)


def _moved(t: Task, anchor, target, lam: float):
    """The set-point lam of the way from anchor to target (orientation: along the geodesic);
    the target itself at lam = 1."""
    if lam >= 1.0:
        return target
    if t.type == "orientation":
        return so3.exp(lam * _log(target @ anchor.T)) @ anchor
    return np.asarray(anchor) + lam * (np.asarray(target) - np.asarray(anchor))


@dataclass(frozen=True)
class Advance:
    setpoints: tuple  # per task, in use this step
    fraction: float  # of the requested move
    E: float  # the tank after paying the potentials' jump [J]


def paid_advance(tasks, points, anchors, targets, xdot, v, dt: float, E: float, tank) -> Advance:
    """The fraction l of the set-points' move (anchors -> targets) and of their velocity v
    the tank pays: the jump J(l) of sum_i V_i(y_i) and J(l) + dt l sum_i v_i^T D_i (l v_i - xdot_i)
    both <= E - E_min; l = 1 if affordable, else the largest affordable one found by halving."""
    V0 = [tk.elastic(t, y, a)[1] for t, y, a in zip(tasks, points, anchors)]

    def jump(lam):
        return sum(tk.elastic(t, y, _moved(t, a, c, lam))[1] - v0
                   for t, y, a, c, v0 in zip(tasks, points, anchors, targets, V0))

    def cost(lam):  # the jump (paid at the call) and jump plus the damping work must both fit
        j = jump(lam)
        return max(j, j + dt * lam * sum(float(vi @ t.D @ (lam * vi - r)) for t, vi, r in zip(tasks, v, xdot)))

    budget = max(E - tank.E_min, 0.0)
    lam = 1.0
    if cost(1.0) > budget:
        lo, hi = 0.0, 1.0
        for _ in range(ADVANCE_HALVINGS):
            mid = 0.5 * (lo + hi)
            if cost(mid) <= budget:
                lo = mid
            else:
                hi = mid
        lam = lo
    E_new = E - jump(lam)  # a release is stored whole
    if E >= tank.E_min:
        E_new = max(E_new, tank.E_min)
    return Advance(tuple(_moved(t, a, c, lam) for t, a, c in zip(tasks, anchors, targets)), lam, E_new)
