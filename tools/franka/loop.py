"""The generated controller in libfranka's torque loop, through pylibfranka.

One cycle, as on a real arm: `readOnce()` gives the robot state and the robot time since
the previous state; the controller steps on (q, dq) with that period; the command sent is
tau - g(q): the robot adds its own gravity compensation, so the controller's gravity term
(its model's g, Pinocchio on the spec's robot carrying the spec's payload) is taken out and
the robot's remains. The robot's load is set to the spec's payload (zero without one) with
`set_load` and read back before anything moves (tankctl.tools.franka.load), so the two
gravity models carry the same load.
The command is clipped to the FR3's torque limits (the robot would refuse more) and, with
`max_torque_rate`, its change per cycle limited the way libfranka's `limitRate` does
(from the last commanded torque), so a set-point step does not trip a real arm's
torque-discontinuity reflex. A limited command is not the controller's torque: the tank
does not see the difference, so keep the limiter for safety, not as part of the law.

Before the torque loop, `move_to` brings the arm to the spec's q0 with libfranka's joint
position interface (a cosine profile), if it is farther than `q0_tolerance`.

Per cycle k the protocol trace records: the robot-time period in samples (1 = no state
skipped), the command sent, the robot's echo of it (`tau_J_d`) and its measured joint
torque (`tau_J`, gravity included), the gravity taken out, the command's latency in
samples (k - j for the cycle j whose command state k echoes), the wall time spent between
`readOnce` and `writeOnce`, and the robot's command success rate.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from tankctl.errors import ControllerStatusError, TankctlError
from tankctl.spec.model import Spec
from tankctl.tools.sim.controller import make_controller
from tankctl.tools.sim.plant.model import plant_pinocchio_model
from tankctl.tools.sim.record import Run
from tankctl.tools.sim.scenario import schedule

from .identity import check_model, check_q0
from .load import FrankaLoad, flange_load, set_and_verify

# FR3 joint torque limits [Nm] (Franka's datasheet; the same as the Panda's).
FR3_TAU_MAX_NM = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
# libfranka's kMaxTorqueRate [Nm/s]: a real arm stops with a torque discontinuity above it.
FR3_TAU_RATE_MAX_NM_S = 1000.0
LATENCY_SEARCH = 8  # how many past commands to search for the one a state echoes
UNMATCHED = -1  # latency of a state whose echoed command matches none sent


def _pylibfranka():
    try:
        import pylibfranka
    except ImportError:
        raise TankctlError("pylibfranka is not installed; install it with pip install 'tankctl[franka]'") from None
    return pylibfranka


@dataclass
class ProtocolTrace:
    """What the protocol showed, one row per control cycle k (see the module docstring)."""

    period_samples: np.ndarray  # (N,) int: robot time since the previous state / dt (k = 0: 1)
    tau_cmd: np.ndarray  # (N, n) [Nm] sent: tau - g, clipped
    tau_J_d: np.ndarray  # (N, n) [Nm] the robot's commanded torque in state k
    tau_J: np.ndarray  # (N, n) [Nm] measured joint torque in state k (gravity included)
    gravity: np.ndarray  # (N, n) [Nm] g(q_k) of the controller's model, taken out
    latency_samples: np.ndarray  # (N,) int: cycles from sending to echo; UNMATCHED if none
    compute_s: np.ndarray  # (N,) [s] wall time from readOnce's return to writeOnce
    success_rate: np.ndarray  # (N,) the robot's control_command_success_rate
    clipped: np.ndarray  # (N,) bool: the command hit a torque limit
    rate_limited: np.ndarray  # (N,) bool: the command's change was limited (max_torque_rate)
    host: str
    robot_load: FrankaLoad  # the load the robot reported before the move (set from robot.payload)
    move_s: float  # robot time of the move to q0 [s] (0: already there)
    wall_s: float  # wall time of the torque loop [s]

    @property
    def skipped_states(self) -> int:
        """States the client never saw (robot time advanced by more than one sample)."""
        return int(np.sum(np.maximum(self.period_samples - 1, 0)))

    def latency_percentile(self, p: float) -> float:
        lat = self.latency_samples[self.latency_samples != UNMATCHED]
        return float(np.percentile(lat, p)) if len(lat) else math.inf

    @property
    def unmatched(self) -> int:
        """Cycles after the first whose echoed command matches none of the recent ones."""
        return int(np.count_nonzero(self.latency_samples[1:] == UNMATCHED))

    def max_torque_rate(self, dt: float) -> float:
        """max over cycles and joints of |tau_cmd(k+1) - tau_cmd(k)| / dt [Nm/s]."""
        return float(np.abs(np.diff(self.tau_cmd, axis=0)).max() / dt) if len(self.tau_cmd) > 1 else 0.0


def _latency(tau_J_d: np.ndarray, sent: np.ndarray, k: int, rel_tol: float = 1e-6) -> int:
    """k - j for the cycle j < k (of the last LATENCY_SEARCH) whose command is closest to the
    echo tau_J_d, if within rel_tol of its size: the protocol carries the echo as float32
    (relative error ~6e-8), consecutive commands differ by far more except when the arm
    rests, where the most recent of equal commands is taken."""
    best, best_err = UNMATCHED, math.inf
    for j in range(k - 1, max(k - LATENCY_SEARCH, 0) - 1, -1):
        err = float(np.max(np.abs(sent[j] - tau_J_d)))
        if err < best_err:
            best, best_err = k - j, err
    if best == UNMATCHED or best_err > rel_tol * (1.0 + float(np.max(np.abs(tau_J_d)))):
        return UNMATCHED
    return best


class _Stepper:
    """One controller step per call: (tau, diag, status, failed). A compiled controller runs
    through its preallocated buffers (~5 µs instead of ~40 µs for the checked `step`); on
    an error status tau is the step's fallback g(q), the state is kept and diag is NaN."""

    def __init__(self, ctrl, state: np.ndarray):
        self.ctrl = ctrl
        self.buf = ctrl.buffers(state) if hasattr(ctrl, "buffers") else None
        self._state = np.array(state, dtype=float)

    @property
    def state(self) -> np.ndarray:
        return self.buf.state if self.buf is not None else self._state

    def __call__(self, q, dq, xd, dt: float, xd_dot=None):
        """xd_dot: the set-points' velocities (a trajectory), None at rest."""
        if self.buf is not None:
            b = self.buf
            b.q[:], b.dq[:], b.xd[:] = q, dq, xd
            if xd_dot is None:
                status = b.step(dt)
            else:
                b.xd_dot[:] = xd_dot
                status = b.track(dt)
            failed = status not in (0, self.ctrl.WARN_SINGULAR)
            return b.tau, (np.nan if failed else b.diag), status, failed
        try:
            moving = {} if xd_dot is None else {"xd_dot": xd_dot}
            tau, self._state, diag = self.ctrl.step(q, dq, xd, dt, self._state, **moving)
            return tau, diag, getattr(self.ctrl, "last_status", 0), False
        except ControllerStatusError as exc:
            return getattr(exc, "fallback_tau", np.zeros(len(q))), np.nan, exc.status, True


def move_to(ctl_robot, q_target: np.ndarray, max_speed_rad_s: float = 0.3, min_time_s: float = 0.5,
            tolerance_rad: float = 1e-4) -> float:
    """Joint-position move to q_target along a cosine profile; returns its robot time [s]."""
    plf = _pylibfranka()
    q_start = np.array(ctl_robot.read_once().q)
    delta = q_target - q_start
    if np.max(np.abs(delta)) <= tolerance_rad:
        return 0.0
    duration = max(min_time_s, 0.5 * math.pi * float(np.max(np.abs(delta))) / max_speed_rad_s)
    ctl = ctl_robot.start_joint_position_control(plf.ControllerMode.JointImpedance)
    t = 0.0
    while True:
        _, period = ctl.readOnce()
        t += period.to_sec()
        s = min(t / duration, 1.0)
        cmd = plf.JointPositions(list(q_start + delta * 0.5 * (1.0 - math.cos(math.pi * s))))
        cmd.motion_finished = s >= 1.0
        ctl.writeOnce(cmd)
        if s >= 1.0:
            return t


def connect(host: str, realtime: bool):
    """A pylibfranka Robot at host (realtime: libfranka's kEnforce, else kIgnore)."""
    plf = _pylibfranka()
    config = plf.RealtimeConfig.kEnforce if realtime else plf.RealtimeConfig.kIgnore
    try:
        return plf.Robot(host, config)
    except (plf.NetworkException, plf.RealtimeException, plf.FrankaException, RuntimeError) as exc:
        raise TankctlError(f"cannot connect to the robot at {host}: {exc}") from None


def run_torque_loop(spec: Spec, host: str, duration: float | None = None, realtime: bool = False,
                    q0_tolerance: float = 1e-4, progress: bool = True, controller=None,
                    max_torque_rate: float | None = None) -> tuple[Run, ProtocolTrace]:
    """Move to q0, then run spec's scenario for `duration` [s] of robot time in the torque loop.
    `max_torque_rate` [Nm/s]: limit the command's rate (see the module docstring); None: off."""
    import pinocchio as pin

    if max_torque_rate is not None and not (math.isfinite(max_torque_rate) and max_torque_rate > 0):
        raise TankctlError(f"max_torque_rate: {max_torque_rate!r} is not valid; expected a rate > 0 [Nm/s]")

    if spec.scenario.payload_changes:  # before anything is compiled or connected
        raise TankctlError("scenario.payload changes the payload during the run; libfranka sets a load only "
                           "outside a motion (set_load): run it with tankctl simulate, or set robot.payload")
    plf = _pylibfranka()
    ctrl = controller if controller is not None else make_controller(spec, "generated")
    model = plant_pinocchio_model(spec)  # the controller's model with its payload: the g taken out
    if model.nv != 7:
        raise TankctlError(f"spec {spec.name!r} has {model.nv} joints; a Franka arm has 7")
    pdata = model.createData()
    dt = spec.sample_time_s
    T = spec.scenario.duration_s if duration is None else float(duration)
    N = int(round(T / dt))
    n = 7
    xd_of = schedule(spec)
    t, q, dq = np.zeros(N), np.zeros((N, n)), np.zeros((N, n))
    xd, tau = np.zeros((N, ctrl.nxd)), np.zeros((N, n))
    diag, states = np.zeros((N, ctrl.ndiag)), np.zeros((N, ctrl.nstate))
    status, failed = np.zeros(N, dtype=int), np.zeros(N, dtype=bool)
    period = np.ones(N, dtype=int)
    tau_cmd, tau_J_d, tau_J, grav = (np.zeros((N, n)) for _ in range(4))
    latency, compute = np.full(N, UNMATCHED), np.zeros(N)
    success, clipped, rate_limited = np.ones(N), np.zeros(N, dtype=bool), np.zeros(N, dtype=bool)

    check_q0(spec)  # before connecting: nothing is sent for a start the arm cannot reach
    load = flange_load(spec)
    robot = connect(host, realtime)
    robot_load = set_and_verify(robot, load, (plf.CommandException, plf.NetworkException))
    sys.stderr.write(f"tankctl: the robot's load set and read back: {robot_load.summary()}\n")
    identity = check_model(spec, robot)  # before the move: the spec's model (and load) is this arm's
    sys.stderr.write(f"tankctl: {identity.summary()}\n")
    bar = None
    try:
        move_s = move_to(robot, np.asarray(spec.q0, dtype=float), tolerance_rad=q0_tolerance)
        step = _Stepper(ctrl, ctrl.init(spec.q0))
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=N, desc=f"{spec.name} {spec.method} (libfranka)", unit="cycle", leave=False,
                       mininterval=0.5)
        ctl = robot.start_torque_control()
        wall0 = time.perf_counter()
        t_robot = 0.0
        for k in range(N):
            rs, elapsed = ctl.readOnce()
            read_done = time.perf_counter()
            if k:
                period[k] = max(int(round(elapsed.to_sec() / dt)), 0)
                t_robot += period[k] * dt
            t[k], q[k], dq[k], states[k] = t_robot, rs.q, rs.dq, step.state
            xd[k] = xd_of(t_robot)
            tau_J_d[k], tau_J[k], success[k] = rs.tau_J_d, rs.tau_J, rs.control_command_success_rate
            v = xd_of.velocity(t_robot) if spec.scenario.trajectories else None
            tau[k], diag[k], status[k], failed[k] = step(q[k], dq[k], xd[k], dt * max(period[k], 1), v)
            grav[k] = pin.computeGeneralizedGravity(model, pdata, q[k])
            raw = tau[k] - grav[k]
            cmd = np.clip(raw, -FR3_TAU_MAX_NM, FR3_TAU_MAX_NM)
            clipped[k] = not np.array_equal(cmd, raw)
            if max_torque_rate is not None:  # from the last commanded torque, as libfranka's limitRate
                last = tau_cmd[k - 1] if k else tau_J_d[0]
                bound = max_torque_rate * dt * max(period[k], 1)
                limited = last + np.clip(cmd - last, -bound, bound)
                rate_limited[k] = not np.array_equal(limited, cmd)
                cmd = limited
            tau_cmd[k] = cmd
            command = plf.Torques(cmd.tolist())
            command.motion_finished = k == N - 1
            compute[k] = time.perf_counter() - read_done
            ctl.writeOnce(command)
            if bar is not None and k % 100 == 99:
                bar.update(100)
        wall = time.perf_counter() - wall0
        latency[1:] = [_latency(tau_J_d[k], tau_cmd, k) for k in range(1, N)]  # after the loop: no cost in it
    except (plf.ControlException, plf.NetworkException, plf.CommandException, plf.InvalidOperationException) as exc:
        raise TankctlError(f"the robot at {host} ended the torque loop: {exc}") from None
    finally:
        if bar is not None:
            bar.close()
        try:
            robot.stop()
        except Exception:  # already stopped or disconnected: nothing left to stop
            pass
    run = Run(spec, "libfranka", t, q, dq, xd, tau, diag, status, failed, states, wall, xd_of.change_times)
    trace = ProtocolTrace(period, tau_cmd, tau_J_d, tau_J, grav, latency, compute, success, clipped, rate_limited,
                          host, robot_load, move_s, wall)
    return run, trace
