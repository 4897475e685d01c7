"""The limits study: the paper's Panda (panda_paper) near a joint limit under pushes, audited
by tankctl.tools.audit.energy (S rebuilt from the plant and the controller's state).

Spec variants (`variant`): the Franka preset (`limits: {preset: franka}`: torque 87/12 Nm,
1000 Nm/s, barrier margin 0.1 rad, 500/100 Nm/rad) or its torque and rate bounds alone (no
barrier); `tank.settle` off or on; q0 = the paper's with joint 7 at 0.12 rad below its upper
limit (2.7773 rad: 0.02 rad outside the barrier's layer). Set-points hold x(q0) throughout.

Scenes (`scenes`; TCP = panda_hand_tcp, z its own z axis, which turns joint 7 up for a
positive moment at q0):
- `hard_push` (3 s): a 15 Nm sin^2 moment about z for 0.5 s from t = 0.2 s (above the
  wrist's 12 Nm bound: the drive cannot hold joint 7), then sin^2 pushes of 100 N along -z
  (world) for 0.3 s from t = 1.0 s and 60 N along +y from t = 1.8 s.
- `wall` (2.5 s): the TCP pressed into a table (penalty wall 1 cm below it, 1e4 N/m,
  20 Ns/m) by 40 N for 2 s, and a 15 Nm moment about z for the same 2 s (0.2 s sin^2 ramps)
  that presses two tips, 0.1 m either side of the TCP along its x axis, into two side walls
  (same gains) after 0.1 rad of turn: a fixture that holds what the wrist's 12 Nm cannot, so
  joint 7's torque bound stays active (measured: tau_7 = -12 Nm in 1664 of 2500 samples,
  joint 7 held 0.058 rad inside its limit). The 40 N into the table alone never reaches a
  bound (measured max |tau_5..7| = 1.1, 3.9, 0 Nm): hence the twist.
- `schedule` (1.5 s): the same contact, loads held from 0.1 s to the end, the tank started
  at E_min, random stiffness (K, D, saturation) every 50 ms (energy.gain_schedule, seed 7).
beta (every task's `beta_NAME`) 0 or 0.5; plants without and with hard stops.

    python -m tankctl.tools.audit.limits [--previous]     (the table of every case, ~1 min)
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from tankctl.spec.load import load_spec, parse_spec
from tankctl.spec.model import Spec

from . import energy as en

# The preset's torque and rate bounds without its barrier (gen/spec/limits.py, PRESETS["franka"]).
FRANKA_TORQUE_NM = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
FRANKA_RATE_NM_S = 1000.0
LIMITS = {
    "franka": {"preset": "franka"},
    "torque_rate": {"torque": FRANKA_TORQUE_NM, "torque_rate": FRANKA_RATE_NM_S},
    "none": None,
}
JOINT = 6  # joint 7, 0-based
GAP_RAD = 0.12  # q0's distance below joint 7's upper limit
TIP_M = 0.1  # lever of the side wall's tip along the TCP x axis
TIP_TURN_RAD = 0.1  # turn of the TCP about z before the tip touches the side wall
SCHEDULE_PERIOD_S, SCHEDULE_SEED = 0.05, 7


def near_limit_q0(base: Spec, joint: int = JOINT, gap_rad: float = GAP_RAD) -> np.ndarray:
    """The spec's q0 with `joint` `gap_rad` below its upper (URDF) limit."""
    q0 = base.q0.copy()
    q0[joint] = en.model_limits(base)[1][joint] - gap_rad
    return q0


@lru_cache(maxsize=None)
def variant(limits: str, settle: bool, method: str = "proposed", near_limit: bool = True,
            base: str = "panda_paper") -> Spec:
    """`base` with `limits` (a key of LIMITS), tank.settle, method, q0 (near_limit_q0 or the
    base's). The spec's hash is in the generated C: each variant is one compile, cached by
    tankctl.pipeline on the C source."""
    b = load_spec(base)
    raw = copy.deepcopy(b.raw)
    raw["method"] = method
    raw["tank"] = {**raw["tank"], "settle": bool(settle)}
    if near_limit:
        raw["q0"] = [float(v) for v in near_limit_q0(b)]
    if LIMITS[limits] is None:
        raw.pop("limits", None)
    else:
        raw["limits"] = copy.deepcopy(LIMITS[limits])
    return parse_spec(raw, source=f"{base} (audit: limits {limits}, settle {settle}, {method})")


def _tcp(spec: Spec, q0: np.ndarray):
    """TCP position, frame (world) and the sign of the moment about its z that turns joint 7 up."""
    import mujoco

    m = en._plant(spec, (en.SITE,), False, spec.sample_time_s)
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_fwdPosition(m, d)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, en.SITE)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, sid)
    R = d.site_xmat[sid].reshape(3, 3).copy()
    return d.site_xpos[sid].copy(), R, 1.0 if float(jacr[:, JOINT] @ R[:, 2]) > 0.0 else -1.0


def scenes(spec: Spec) -> dict[str, en.Scene]:
    """The scenes of the module docstring, at spec.q0."""
    p0, R0, s = _tcp(spec, spec.q0)
    ez = np.array([0.0, 0.0, 1.0])
    table = en.Wall(tuple(p0 - 0.01 * ez), tuple(ez))
    ahead = s * R0[:, 1]  # where the +x tip moves when the moment turns the TCP about z
    # Two tips either side of the TCP against two walls: a couple that stops the turn (one
    # frictionless contact would let the hand turn about it while the TCP slides).
    side = tuple(en.TipWall((sgn * TIP_M, 0.0, 0.0), tuple(p0 + sgn * TIP_M * (R0[:, 0] + TIP_TURN_RAD * ahead)),
                            tuple(-sgn * ahead)) for sgn in (1.0, -1.0))
    out = {
        "hard_push": en.Scene("hard_push", 3.0, (en.Twist(15.0, 0.2, 0.5, s), en.Push(100.0, (0.0, 0.0, -1.0), 1.0, 0.3),
                                                  en.Push(60.0, (0.0, 1.0, 0.0), 1.8, 0.3))),
        "wall": en.Scene("wall", 2.5, (table, *side, en.Push(40.0, tuple(-ez), 0.2, 2.0, 0.2),
                                        en.Twist(15.0, 0.2, 2.0, s, 0.2))),
        "schedule": en.Scene("schedule", 1.5, (table, *side, en.Push(40.0, tuple(-ez), 0.1, 1.5, 0.1),
                                                en.Twist(15.0, 0.1, 1.5, s, 0.1)),
                             schedule_period_s=SCHEDULE_PERIOD_S, schedule_seed=SCHEDULE_SEED, tank_at_E_min=True),
    }
    return out


@dataclass(frozen=True)
class Case:
    scene: str
    limits: str  # key of LIMITS
    settle: bool
    beta: float
    hard_stops: bool
    method: str = "proposed"
    dt_s: float = 1e-3

    @property
    def label(self) -> str:
        return (f"{self.scene} {self.method} {self.limits} settle={'on' if self.settle else 'off'} beta={self.beta:g} "
                f"{'stops' if self.hard_stops else 'free'}" + (f" dt={self.dt_s * 1e3:g}ms" if self.dt_s != 1e-3 else ""))


def run_case(c: Case, controllers: dict | None = None) -> tuple[en.Trace, en.EnergyAudit]:
    """Simulate and audit one case (controllers: a cache spec-key -> compiled controller)."""
    from tankctl.pipeline import compiled_controller

    spec = variant(c.limits, c.settle, c.method)
    key = (c.limits, c.settle, c.method)
    cache = controllers if controllers is not None else {}
    if key not in cache:
        cache[key] = compiled_controller(spec)
    tr = en.simulate(spec, scenes(spec)[c.scene], cache[key], hard_stops=c.hard_stops, beta=c.beta, dt=c.dt_s)
    return tr, en.audit(tr, c.label)


SCENES = ("hard_push", "wall", "schedule")


def matrix() -> list[Case]:
    """The proposed law: every scene x limits variant x settle x beta x plant."""
    return [Case(sc, lim, st, b, hs) for sc in SCENES for lim in ("franka", "torque_rate") for st in (False, True)
            for b in (0.0, 0.5) for hs in (False, True)]


def previous_cases() -> list[Case]:
    """The previous law, where cheap: Franka preset, plant without stops, two scenes."""
    return [Case(sc, "franka", st, b, False, "previous") for sc in ("hard_push", "wall") for st in (False, True)
            for b in (0.0, 0.5)]


def half_dt(c: Case) -> Case:
    return Case(c.scene, c.limits, c.settle, c.beta, c.hard_stops, c.method, c.dt_s / 2)


def table(audits: list[en.EnergyAudit]) -> str:
    cols = ("case", "max rise R [J] (window [s])", "rise net of plant [J]",
            "... and of unaccounted / + unsettled [J]", "rise of S on returned states [J]", "R(T) [J]", "W_ext [J] (stops)",
            "min E-E_min [J]", "E-E_max max [J] (violation)", "max T [J]", "max |dq| [rad/s]", "past limit [rad] (joint)",
            "sat / rate / barrier samples", "unaccounted (diag) [J]", "|S - diag S| [J]", "diverged")
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for a in audits:
        w = a.window_s
        lines.append(
            f"| {a.label} | {a.max_window_rise_J:.3g} ({w[0]:.3f}-{w[1]:.3f}) | {a.max_window_rise_net_J:.3g} "
            f"| {a.max_window_rise_unreported_J:.3g} / {a.max_window_rise_unreported_all_J:.3g} "
            f"| {a.booked_window_rise_J:.3g} "
            f"| {a.R_end_J:.4g} | {a.W_ext_J:.4g} ({a.W_stop_J:.3g}) | {a.min_E_minus_E_min_J:.3g} "
            f"| {a.E_max_overshoot_J:.3g} ({a.E_max_violation_J:.2g}) | {a.max_kinetic_J:.3g} | {a.max_dq_rad_s:.3g} "
            f"| {a.max_past_limit_rad:.3g} ({a.joint_past_limit + 1 if a.joint_past_limit >= 0 else '-'}) "
            f"| {a.saturated_samples} / {a.rate_samples} / {a.barrier_samples} | {a.unaccounted_J:.3g} "
            f"| {a.vs_diag_J:.2g} | {a.diverged or 'no'} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    """python -m tankctl.tools.audit.limits [--previous]: the table of every case on stdout."""
    import sys
    import time

    argv = sys.argv[1:] if argv is None else argv
    cases = matrix() + (previous_cases() if "--previous" in argv else [])
    t0, ctrls, audits = time.perf_counter(), {}, []
    for c in cases:
        audits.append(run_case(c, ctrls)[1])
        sys.stderr.write(f"{c.label}: rise {audits[-1].max_window_rise_J:.3g} J\n")
    sys.stdout.write(table(audits))
    sys.stdout.write(f"\n{len(audits)} runs in {time.perf_counter() - t0:.1f} s\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
