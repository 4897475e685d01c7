"""Settled samples (tools/docs/control-step.md): the tank pays what the held torque really did.

At call k+1 the sample [t_k, t_k+1] is over: the held torque did tau_k^T (q_k+1 - q_k) on
the robot and gravity -(U(q_k+1) - U(q_k)). Against what call k booked (its potentials,
tank change and intended dissipation, folded into `settle_base`), the difference is taken
from the tank, never below E_min; what it cannot pay is reported as unsettled.

U(q) = -sum_j m_j g0^T (p_j + R_j c_j) over the joints' bodies, from the bridge's frame
kinematics of each joint's own frame (Pinocchio's JOINT frames) and the model's inertias:
no potential-energy primitive is needed in the bridge.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from ..bridge.primitives import Primitives, robot_primitives
from ..errors import TankctlError
from ..robots import Robot
from ..spec.model import Spec, layout_size, state_layout, xd_layout
from .tasks import desired_slice, elastic


def gravity_frames(robot: Robot) -> list[str]:
    """Names of the JOINT frames of joints 1..njoints-1 (placement = the joint's frame)."""
    model, names = robot.model, []
    for j in range(1, model.njoints):
        fid = model.getFrameId(model.names[j], pin.FrameType.JOINT)
        if fid >= model.nframes or model.frames[fid].parentJoint != j:
            raise TankctlError(f"robot {robot.name!r}: joint {model.names[j]!r} has no JOINT frame of its own")
        if model.getFrameId(model.names[j]) != fid:  # the bridge is given names
            raise TankctlError(f"robot {robot.name!r}: frame name {model.names[j]!r} is not unique")
        names.append(model.names[j])
    return names


def potential_energy(robot: Robot, prim: Primitives, q: ca.SX, load: tuple = ()) -> ca.SX:
    """U(q) [J]: gravitational potential energy of the robot's bodies (fixed base) and, with
    `load` (the payload's 10 parameters, fixed in prim.payload_frame), of the payload."""
    model = robot.model
    frames = gravity_frames(robot)
    frames_needed = frames + ([prim.payload_frame] if load else [])
    if any(f not in prim.frames for f in frames_needed):
        prim = robot_primitives(robot, sorted(set(frames_needed)), payload_frame=prim.payload_frame)
    g0 = ca.DM(np.asarray(model.gravity.linear))
    U = ca.SX(0.0)
    for j, f in enumerate(frames, start=1):
        inertia = model.inertias[j]
        if inertia.mass == 0.0:
            continue
        p, R, _, _ = prim.frames[f].function(q, ca.SX.zeros(robot.nv))
        U -= inertia.mass * ca.dot(g0, p + R @ ca.DM(np.asarray(inertia.lever)))
    if load:  # the payload: mass load[0] at com load[1:4] in its frame
        p, R, _, _ = prim.frames[prim.payload_frame].function(q, ca.SX.zeros(robot.nv))
        U -= load[0][0] * ca.dot(g0, p + R @ load[0][1:4])
    return U


@dataclass
class Settlement:
    E: ca.SX  # tank energy the law starts from [J]
    settled: ca.SX  # taken from the tank for the previous sample (< 0: refunded) [J]
    unsettled: ca.SX  # the part the tank could not pay above E_min [J]


class Settler:
    """The settle_* state slots: read at the start of the step, written at its end."""

    def __init__(self, spec: Spec, robot: Robot, prim: Primitives, q: ca.SX, x: list, state: ca.SX,
                 barrier_V: ca.SX | None = None, load: tuple = ()):
        self.spec, self.q, self.x = spec, q, x
        self.barrier_V = barrier_V if barrier_V is not None else ca.SX(0.0)  # V_barrier(q) [J]
        self.slot = {s.name: s for s in state_layout(spec)}
        self.state = state
        # U with this call's payload in use (the record for the next call) and with the previous
        # call's (state payload_used), the one gravity acted on over the sample being settled
        self.U = potential_energy(robot, prim, q, load)
        self.U_then = potential_energy(robot, prim, q, (self._part("payload_used"),)) if load else self.U
        self.law_size = self.slot["settle_ready"].offset  # the law's own slots come first
        self.offs = [s.offset for s in xd_layout(spec)]
        self.nxd = layout_size(xd_layout(spec))
        self.true_x_tasks = 1 if spec.method == "previous" else len(spec.tasks)

    def _part(self, name: str) -> ca.SX:
        s = self.slot[name]
        return self.state[s.offset : s.offset + s.size]

    def springs(self, xd: ca.SX, springs: list) -> ca.SX:
        """Sum of V_i(x_i(q); xd_i) over the tasks whose spring is at the true x_i, and the
        joint-limit barrier's V(q) [J]."""
        tasks = self.spec.tasks[: self.true_x_tasks]
        return sum((elastic(t, self.x[i], desired_slice(t, xd, self.offs[i]), springs[i])[1]
                    for i, t in enumerate(tasks)), self.barrier_V)

    def settle(self, springs_prev: list, E_min: ca.SX, E_max: ca.SX) -> Settlement:
        """r = tau_k^T q - U(q) + V(x; xd_k) - settle_base: what exceeds the sample's intended
        dissipation is paid by the tank down to E_min (unsettled: r less the tank's part); a
        refund (r < 0) lifts E at most to max(E, E_max), the rest is discarded (springs_prev:
        the springs the state holds)."""
        E = self.state[0]
        r = ca.dot(self._part("tau_prev"), self.q) - self.U_then + self.springs(self._part("xd_prev"), springs_prev) \
            - self._part("settle_base")
        r = ca.if_else(self._part("settle_ready") == 1.0, r, 0.0)
        refund = ca.fmax(ca.fmin(-r, ca.fmax(E, E_max) - E), 0.0)
        # the sample's own intended dissipation covers r first: the tank pays only beyond it
        covered = ca.fmin(ca.fmax(r, 0.0), self.dissipation())
        floor = (1.0 - self.spec.tank.reserve) * E_min  # the reserve below E_min is the settlements' alone
        paid = ca.if_else(r <= 0.0, -refund, ca.fmin(r - covered, ca.fmax(E - floor, 0.0)))
        # E - (E - floor) can round below the floor, which the next call's state check refuses
        E_new = ca.if_else(paid > 0.0, ca.fmax(E - paid, ca.fmin(E, floor)), E - paid)
        return Settlement(E_new, paid, ca.fmax(r - paid, 0.0))

    def dissipation(self) -> ca.SX:
        """Delta_k, the dissipation the previous call meant for the sample just settled [J]."""
        return ca.if_else(self._part("settle_ready") == 1.0, self._part("settle_dissipation"), 0.0)

    def law_state(self, E: ca.SX) -> ca.SX:
        """The law's state slots with the settled tank energy."""
        return ca.vertcat(E, self.state[1 : self.law_size])

    def record(self, tau: ca.SX, xd: ca.SX, springs: list, booked: ca.SX, dissipation: ca.SX,
               hat_change: ca.SX, ready: ca.SX, unaccounted=0.0, command_work=0.0) -> ca.SX:
        """settle_ready, settle_base, settle_dissipation, tau_prev, xd_prev for the next call; tau is the commanded
        torque (after the limits), xd the shaped set-point and springs the springs this call
        used, `unaccounted` what this call already reported [J], `command_work` what the moving
        set-points put in over the sample through the dampers [J] (booked: the user's input)."""
        base = ca.dot(tau, self.q) - self.U + self.springs(xd, springs) - hat_change - booked - dissipation \
            + unaccounted + command_work
        return ca.vertcat(ready, base, dissipation, tau, xd)


def hat_change(spec: Spec, xhat: list, xhat_next: list, yd: list, springs: list, springs_next: list) -> ca.SX:
    """Previous law: sum_{i>=2} V_i(x_hat_i+; xd_i; springs_next) - V_i(x_hat_i; xd_i; springs) [J],
    exact at this call (springs_next: what the state keeps, softened where the springs paid)."""
    return sum((elastic(t, xn, d, sn)[1] - elastic(t, xh, d, s)[1]
                for t, xh, xn, d, s, sn in zip(spec.tasks[1:], xhat, xhat_next, yd[1:], springs[1:],
                                                springs_next[1:])), ca.SX(0.0))
