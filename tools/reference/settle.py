"""Settled samples (tools/docs/control-step.md): the tank pays what the held torque really did.

At call k+1 the sample [t_k, t_k+1] is over and its exact energy balance is measurable:
the held torque did tau_k^T (q_k+1 - q_k) on the robot, gravity -(U(q_k+1) - U(q_k)). The
difference from what call k booked is taken from (or refunded to) the tank. Numeric side:
Pinocchio's computePotentialEnergy; nothing here is shared with tankctl.symbolic.
Units: energies [J], tau [Nm], q [rad].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tankctl.spec.model import Spec

from . import tasks as tk


@dataclass(frozen=True)
class Settlement:
    E: float  # tank energy the law starts this call from [J]
    settled: float  # taken from the tank for the previous sample (< 0: refunded) [J]
    unsettled: float  # what the tank could not pay above E_min [J]


class Settler:
    """Settlement at the start of a call and the record for the next one (state slots settle_*)."""

    def __init__(self, spec: Spec, model: pin.Model, barrier_potential=None):
        self.spec, self.tank = spec, spec.tank
        self.barrier_potential = barrier_potential or (lambda q: 0.0)  # V_barrier(q) [J]
        self.model, self.data = model, model.createData()
        self.true_x_tasks = 1 if spec.method == "previous" else len(spec.tasks)  # springs at x_i(q)

    def use_model(self, model: pin.Model) -> None:
        """Take U from `model` from now on (the robot's model with the payload in use)."""
        if model is not self.model:
            self.model, self.data = model, model.createData()

    def potential(self, q: np.ndarray) -> float:
        """U(q): the robot's gravitational potential energy [J]."""
        return float(pin.computePotentialEnergy(self.model, self.data, q))

    def spring_energy(self, tasks: tuple, x: tuple, xd: tuple) -> float:
        """Sum of V_i(x_i; xd_i) over the tasks whose spring is at the true x_i [J]
        (tasks: with the stiffness in use)."""
        return sum(tk.elastic(t, xi, di)[1] for t, xi, di in list(zip(tasks, x, xd))[: self.true_x_tasks])

    def settle(self, tasks: tuple, E_booked: float, ready: float, base: float, tau_prev: np.ndarray,
               xd_prev: tuple, q: np.ndarray, x: tuple, E_min: float, E_max: float,
               dissipation: float = 0.0) -> Settlement:
        """Settle the previous sample: r = tau_k^T q - U(q) + V(x; xd_k) - base_k (tasks: the
        springs call k used)."""
        if ready != 1.0:
            return Settlement(E_booked, 0.0, 0.0)
        r = float(tau_prev @ q) - self.potential(q) + self.spring_energy(tasks, x, xd_prev) \
            + self.barrier_potential(q) - base
        # the settlements alone may use the reserve below E_min (tank.reserve, a fraction of E_min)
        return pay(r, E_booked, (1.0 - self.tank.reserve) * E_min, E_max, dissipation)

    def base(self, tasks: tuple, tau: np.ndarray, q: np.ndarray, x: tuple, xd: tuple, booked: float,
             dissipation: float, hat_change: float, unaccounted: float = 0.0) -> float:
        """settle_base of this call: tau^T q - U(q) + V(x; xd) + V_barrier(q) - dV_hat - booked
        - dissipation + unaccounted (tau: the commanded torque; unaccounted: reported already;
        tasks: with the stiffness in use)."""
        return (float(tau @ q) - self.potential(q) + self.spring_energy(tasks, x, xd) + self.barrier_potential(q)
                - hat_change - booked - dissipation + unaccounted)


def pay(r: float, E: float, floor: float, E_max: float, dissipation: float = 0.0) -> Settlement:
    """The tank pays what r exceeds the sample's intended dissipation [J] by, never going
    below `floor` [J] (r less the tank's part is unsettled); a refund -r fills it at most to
    max(E, E_max), the rest is discarded."""
    if r <= 0.0:
        refund = max(min(-r, max(E, E_max) - E), 0.0)
        return Settlement(E + refund, -refund, 0.0)
    paid = min(r - min(r, max(dissipation, 0.0)), max(E - floor, 0.0))
    E_new = max(E - paid, min(E, floor)) if paid > 0.0 else E - paid  # never rounded below the floor
    return Settlement(E_new, paid, r - paid)


def hat_change(tasks: tuple, xhat: tuple, xhat_next: tuple, xd: tuple, tasks_next: tuple) -> float:
    """Previous law: sum_{i>=2} V_i(x_hat_i+; xd_i) - V_i(x_hat_i; xd_i), exact at this call [J]
    (the first with the springs the state keeps, tasks_next: softened where they paid)."""
    return sum(tk.elastic(tn, xn, d)[1] - tk.elastic(t, xh, d)[1]
               for t, tn, xh, xn, d in zip(tasks[1:], tasks_next[1:], xhat, xhat_next, xd[1:]))
