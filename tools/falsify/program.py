"""Disturbance programs: a point x of the unit cube [0, 1]^D decoded into one closed-loop
case of the outside energy audit (tankctl.tools.audit.energy): where the environment pushes,
how (a wrench pulse and an oscillating wrench), the start pose (toward a joint limit), the
tank level, beta, the sample time and a set-point motion.

The search (search.py) moves x; `decode` turns it into a `Program`, a plain record that
`to_scene` makes an audit Scene of and that is written to JSON as the replayable worst case.
Magnitudes scale with the arm: a moment up to MOMENT_FACTOR x the smallest torque bound (the
wrist, what the drive can resist), a force up to FORCE_FACTOR x the largest bound over the
lever from the base to the pushed frame; without torque bounds, the arm's weight and that
force on a 0.1 m lever (a hard shove by hand). Units: SI (N, Nm, s, rad, m/s, J).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec
from tankctl.tools.audit import energy as en

FORCE_FACTOR = 3.0  # force up to this x what the largest torque bound resists at the frame's lever
MOMENT_FACTOR = 3.0  # moment up to this x the smallest torque bound
FREQ_HZ = (0.5, 10.0)  # oscillation frequencies searched (a hand wiggling the arm: 2-6 Hz)
LIMIT_GAP_RAD = 0.02  # a start pose stops this far inside a joint limit (the barrier needs q0 within it)
SETPOINT_SPEED_M_S = 0.2  # largest set-point speed searched along a position task
DT_FACTORS = (1.0, 0.25)  # the sample time: the spec's, and four times faster
BETA_MAX = 0.5
# The operating range audited: |dq_j| up to this x the URDF's velocity limit (SPEED_DEFAULT_RAD_S
# where it has none). Beyond it a run ends there: a sampled loop at 1 kHz says nothing useful
# about a joint turning a radian per sample, and no drive follows it.
SPEED_FACTOR = 5.0
SPEED_DEFAULT_RAD_S = 10.0


@dataclass(frozen=True)
class Program:
    """One disturbance program (every field a plain number or list: JSON as it is)."""

    frame: str  # the frame pushed (a task frame or the flange)
    duration_s: float
    dt_s: float
    beta: float
    q0: list  # start pose [rad]
    tank_E_J: float | None  # tank level at start (None: the law has no tank)
    pulse_F_N: list  # peak force of a sin^2 pulse, world frame
    pulse_M_Nm: list  # peak moment of the same pulse, world frame
    pulse_t0_s: float
    pulse_len_s: float
    osc_F_N: list  # amplitude of an oscillating force, world frame
    osc_M_Nm: list  # amplitude of an oscillating moment, world frame
    osc_hz: float
    osc_t0_s: float
    osc_len_s: float
    setpoint_velocity: dict = field(default_factory=dict)  # task index (str) -> velocity (task coordinates)
    move_until_s: float = 0.0

    def to_json(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_json(d: dict) -> "Program":
        return Program(**d)


@dataclass(frozen=True)
class Oscillation:
    """F sin(2 pi f (t - t0)), M likewise, on [t0, t0 + len) under sin^2 ramps of a quarter
    period at both ends (no step in the wrench)."""

    F_N: tuple
    M_Nm: tuple
    hz: float
    t0_s: float
    len_s: float

    def wrench(self, t, p, R, v, w):
        ramp = min(0.25 / self.hz, 0.5 * self.len_s)
        level = en.pulse(t, self.t0_s, self.len_s, ramp)
        if level == 0.0:
            return np.zeros(3), np.zeros(3)
        s = level * math.sin(2.0 * math.pi * self.hz * (t - self.t0_s))
        return s * np.asarray(self.F_N, float), s * np.asarray(self.M_Nm, float)


@dataclass(frozen=True)
class Pulse:
    """A sin^2 pulse of a fixed world wrench (F, M) on [t0, t0 + len)."""

    F_N: tuple
    M_Nm: tuple
    t0_s: float
    len_s: float

    def wrench(self, t, p, R, v, w):
        level = en.pulse(t, self.t0_s, self.len_s)
        return level * np.asarray(self.F_N, float), level * np.asarray(self.M_Nm, float)


@dataclass(frozen=True)
class Space:
    """What the search may choose for one spec: frames, joints with limits, scales."""

    frames: tuple
    force_N: dict  # frame -> largest force searched
    moment_Nm: float
    limited_joints: tuple  # joints with finite limits on both sides
    lower: np.ndarray
    upper: np.ndarray
    position_tasks: tuple  # indices of position and joint tasks (set-point motions)
    tank: tuple | None  # (E_min, E0)
    dt_s: float
    duration_s: float
    dq_range: np.ndarray  # (n,) the audited operating range of |dq_j| [rad/s]

    @property
    def dim(self) -> int:
        return len(_LAYOUT) + 3 * 4  # the named scalars and four 3-vectors of directions


# the scalars of x, in order (the four directions follow them)
_LAYOUT = ("frame", "pulse_F", "pulse_M", "pulse_t0", "pulse_len", "osc_F", "osc_M", "osc_hz", "osc_t0",
           "osc_len", "pose_joint", "pose_side", "pose_depth", "tank", "beta", "dt", "sp_task", "sp_speed",
           "sp_until", "sp_dir")


def flange(spec: Spec) -> str:
    """The last joint's frame: where a hand or a tool is fixed."""
    model = robot_for(spec.robot).model
    return model.names[model.njoints - 1]


def space(spec: Spec, duration_s: float) -> Space:
    """The search space of `spec` (module docstring)."""
    import mujoco

    frames = tuple(dict.fromkeys([t.frame for t in spec.tasks if t.frame is not None] + [flange(spec)]))
    m = en._plant(spec, frames, False, spec.sample_time_s)
    d = mujoco.MjData(m)
    d.qpos[:] = spec.q0
    mujoco.mj_fwdPosition(m, d)
    lim = spec.limits
    torque = None if lim is None or lim.torque is None else lim.torque[np.isfinite(lim.torque)]
    force, weight = {}, float(np.sum(m.body_mass)) * 9.81
    for f in frames:
        lever = max(float(np.linalg.norm(d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f)])), 0.1)
        force[f] = FORCE_FACTOR * float(torque.max()) / lever if torque is not None and len(torque) else weight
    moment = MOMENT_FACTOR * float(torque.min()) if torque is not None and len(torque) else 0.1 * max(force.values())
    lo, hi = en.model_limits(spec)
    if lim is not None and lim.barrier is not None:
        lo, hi = lim.barrier.lower, lim.barrier.upper
    limited = tuple(j for j in range(spec.n) if np.isfinite(lo[j]) and np.isfinite(hi[j]))
    # Set-point motions on every spec: the energy-budget mode's tank pays them; in the default
    # mode the audit nets the command's work out (tools/sim/port.py), so a motion is searched
    # for the energy the controller itself creates while the set-point moves.
    moving = tuple(i for i, t in enumerate(spec.tasks) if t.type in ("position", "joint"))
    tank = None if spec.method == "classical" or spec.tank is None else (spec.tank.E_min, spec.tank.E0)
    return Space(frames, force, moment, limited, np.asarray(lo, float), np.asarray(hi, float), moving, tank,
                 spec.sample_time_s, duration_s, operating_range(spec))


def operating_range(spec: Spec) -> np.ndarray:
    """(n,) the |dq_j| the audit covers [rad/s] (SPEED_FACTOR above)."""
    vmax = np.asarray(robot_for(spec.robot).model.velocityLimit, float)
    return np.where(np.isfinite(vmax) & (vmax > 0) & (vmax < 1e3), SPEED_FACTOR * vmax, SPEED_DEFAULT_RAD_S)


def _pick(u: float, n: int) -> int:
    return min(int(u * n), n - 1)


def _direction(u: np.ndarray) -> np.ndarray:
    v = 2.0 * np.asarray(u, float) - 1.0
    nv = float(np.linalg.norm(v))
    return v / nv if nv > 1e-9 else np.array([0.0, 0.0, 1.0])


def decode(sp: Space, spec: Spec, x) -> Program:
    """The program at x in [0, 1]^D (values outside are clipped)."""
    x = np.clip(np.asarray(x, float), 0.0, 1.0)
    a = dict(zip(_LAYOUT, x[:len(_LAYOUT)]))
    dirs = x[len(_LAYOUT):].reshape(4, 3)
    T = sp.duration_s
    frame = sp.frames[_pick(a["frame"], len(sp.frames))]
    q0 = spec.q0.copy()
    if sp.limited_joints:  # move one joint toward one of its limits, stopping LIMIT_GAP_RAD inside
        j = sp.limited_joints[_pick(a["pose_joint"], len(sp.limited_joints))]
        end = sp.upper[j] - LIMIT_GAP_RAD if a["pose_side"] >= 0.5 else sp.lower[j] + LIMIT_GAP_RAD
        q0[j] = q0[j] + a["pose_depth"] * (end - q0[j])
    tank = None if sp.tank is None else sp.tank[0] + a["tank"] * (sp.tank[1] - sp.tank[0])
    pulse_len = 0.05 + a["pulse_len"] * 0.45
    osc_len = 0.2 + a["osc_len"] * (T - 0.2)
    velocity, until = {}, 0.0
    if sp.position_tasks and a["sp_speed"] > 0.05:  # the lowest 5 % of the range: no motion
        i = sp.position_tasks[_pick(a["sp_task"], len(sp.position_tasks))]
        task = spec.tasks[i]
        speed = SETPOINT_SPEED_M_S * (a["sp_speed"] - 0.05) / 0.95
        if task.type == "joint":
            v = [speed * (1.0 if a["sp_dir"] >= 0.5 else -1.0) * 2.0]  # rad/s: 0.4 rad/s at most
        else:
            v = list(speed * _direction(np.array([a["sp_dir"], a["sp_until"], a["sp_task"]]))[:task.dim])
        velocity, until = {str(i): [float(c) for c in v]}, float(0.2 + a["sp_until"] * (T / 2))
    return Program(
        frame=frame, duration_s=T, dt_s=sp.dt_s * DT_FACTORS[_pick(a["dt"], len(DT_FACTORS))],
        beta=float(a["beta"] * BETA_MAX), q0=[float(v) for v in q0], tank_E_J=None if tank is None else float(tank),
        pulse_F_N=list(map(float, a["pulse_F"] * sp.force_N[frame] * _direction(dirs[0]))),
        pulse_M_Nm=list(map(float, a["pulse_M"] * sp.moment_Nm * _direction(dirs[1]))),
        pulse_t0_s=float(a["pulse_t0"] * (T - pulse_len)), pulse_len_s=float(pulse_len),
        osc_F_N=list(map(float, a["osc_F"] * sp.force_N[frame] * _direction(dirs[2]))),
        osc_M_Nm=list(map(float, a["osc_M"] * sp.moment_Nm * _direction(dirs[3]))),
        osc_hz=float(FREQ_HZ[0] * (FREQ_HZ[1] / FREQ_HZ[0]) ** a["osc_hz"]),
        osc_t0_s=float(a["osc_t0"] * (T - osc_len)), osc_len_s=float(osc_len),
        setpoint_velocity=velocity, move_until_s=until)


def check(p: Program) -> None:
    """ValueError naming the first field of a (read-back) program that is not as decode writes it."""
    def vec(name, n=3):
        v = getattr(p, name)
        if not (isinstance(v, list) and len(v) == n and all(isinstance(c, (int, float)) and math.isfinite(c) for c in v)):
            raise ValueError(f"{name} = {v!r}: expected {n} finite numbers")

    for name in ("pulse_F_N", "pulse_M_Nm", "osc_F_N", "osc_M_Nm"):
        vec(name)
    for name in ("duration_s", "dt_s", "pulse_len_s", "osc_hz", "osc_len_s"):
        v = getattr(p, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v!r}: expected a number > 0")
    for name in ("beta", "pulse_t0_s", "osc_t0_s", "move_until_s"):
        v = getattr(p, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} = {v!r}: expected a number >= 0")
    if not isinstance(p.frame, str) or not isinstance(p.q0, list) or \
            not all(isinstance(c, (int, float)) and math.isfinite(c) for c in p.q0):
        raise ValueError(f"frame = {p.frame!r}, q0 = {p.q0!r}: expected a frame name and a list of joint angles")
    if not isinstance(p.setpoint_velocity, dict) or any(not isinstance(v, list) for v in p.setpoint_velocity.values()):
        raise ValueError(f"setpoint_velocity = {p.setpoint_velocity!r}: expected {{task index: velocity list}}")
    if p.dt_s > 0.1 or p.duration_s > 60.0:
        raise ValueError(f"dt_s = {p.dt_s!r}, duration_s = {p.duration_s!r}: expected dt <= 0.1 s and at most 60 s")


def to_scene(p: Program) -> en.Scene:
    """The audit's Scene of a program (its q0, dt and beta go to energy.simulate)."""
    elements = (Pulse(tuple(p.pulse_F_N), tuple(p.pulse_M_Nm), p.pulse_t0_s, p.pulse_len_s),
                Oscillation(tuple(p.osc_F_N), tuple(p.osc_M_Nm), p.osc_hz, p.osc_t0_s, p.osc_len_s))
    return en.Scene("falsifier", p.duration_s, elements, frame=p.frame, tank_E_J=p.tank_E_J,
                    xd_velocity={int(k): v for k, v in p.setpoint_velocity.items()}, move_until_s=p.move_until_s)


def describe(p: Program) -> str:
    """One line a user can read."""
    F, M, Fo, Mo = (float(np.linalg.norm(v)) for v in (p.pulse_F_N, p.pulse_M_Nm, p.osc_F_N, p.osc_M_Nm))
    parts = [f"at {p.frame}: pulse {F:.3g} N / {M:.3g} Nm from {p.pulse_t0_s:.2f} s for {p.pulse_len_s:.2f} s",
             f"oscillation {Fo:.3g} N / {Mo:.3g} Nm at {p.osc_hz:.2f} Hz from {p.osc_t0_s:.2f} s for {p.osc_len_s:.2f} s",
             f"dt {p.dt_s * 1e3:.3g} ms, beta {p.beta:.2f}"]
    if p.tank_E_J is not None:
        parts.append(f"tank {p.tank_E_J:.3g} J")
    if p.setpoint_velocity:
        (i, v), = p.setpoint_velocity.items()
        parts.append(f"set-point of task {i} moving at {np.linalg.norm(v):.3g} until {p.move_until_s:.2f} s")
    return "; ".join(parts)
