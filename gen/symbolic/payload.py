"""A payload change paid through the tank (tools/docs/control-step.md, "A payload").

The payload's kinetic energy at (q, dq), from its frame's twist (not from M):
T_p = 1/2 m |v_c|^2 + 1/2 w^T R I_c R^T w, v_c = v + w x (R c), which is linear in the
linear parameters pi = (m, m c, I_o) (I_o = I_c + m (|c|^2 1 - c c^T), about the frame's
origin): T_p = 1/2 m |v|^2 + v^T (w x R h) + 1/2 w^T R I_o R^T w, h = m c. So the move from the
payload in use to the requested one, blended by l in pi, costs exactly l (T_p(requested) -
T_p(in use)): the tank pays it when it can, a fraction l = (E - E_min) / cost otherwise. A
release (cost <= 0: a drop in motion) is stored up to E_max. Parameters in the parameter
layout: mass [kg], com [3] in the frame [m], inertia about the com [6] (xx, xy, xz, yy, yz, zz).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..bridge.primitives import Primitives

RELEASE_TOL = 1e-12  # a cost at rounding level of the energies is a release (the change completes)


def _sym3(a: ca.SX) -> ca.SX:
    return ca.vertcat(ca.horzcat(a[0], a[1], a[2]), ca.horzcat(a[1], a[3], a[4]), ca.horzcat(a[2], a[4], a[5]))


def _entries(I: ca.SX) -> ca.SX:
    return ca.vertcat(I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2])


def kinetic_energy(prim: Primitives, q: ca.SX, dq: ca.SX, load: ca.SX) -> ca.SX:
    """T_p [J] of the payload `load` (parameter layout) fixed in prim.payload_frame."""
    _, R, J, _ = prim.frames[prim.payload_frame].function(q, dq)
    v, w = J[:3, :] @ dq, J[3:, :] @ dq  # LOCAL_WORLD_ALIGNED: the frame origin's velocity, world axes
    m, c, I_c = load[0], load[1:4], _sym3(load[4:10])
    v_c = v + ca.cross(w, R @ c)
    return 0.5 * m * ca.dot(v_c, v_c) + 0.5 * ca.dot(w, R @ I_c @ R.T @ w)


def _linear(load: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """(m, h = m c, I_o about the frame's origin), in which T_p is linear."""
    m, c = load[0], load[1:4]
    return m, m * c, _sym3(load[4:10]) + m * (ca.dot(c, c) * ca.SX.eye(3) - c @ c.T)


def _from_linear(m: ca.SX, h: ca.SX, I_o: ca.SX) -> ca.SX:
    c = ca.if_else(m > 0, h / ca.if_else(m > 0, m, 1.0), ca.SX.zeros(3))
    return ca.vertcat(m, c, _entries(I_o - m * (ca.dot(c, c) * ca.SX.eye(3) - c @ c.T)))


@dataclass
class PayloadChange:
    used: ca.SX  # the payload in use after this call (parameter layout)
    blend: ca.SX  # l in [0, 1]: how far it moved toward the requested one
    E: ca.SX  # the tank after paying it [J]


def payload_change(prim: Primitives, q: ca.SX, dq: ca.SX, used: ca.SX, requested: ca.SX,
                   E: ca.SX, E_min: ca.SX, E_max: ca.SX) -> PayloadChange:
    """Move the payload in use toward the requested one as far as the tank pays (module doc)."""
    T_u, T_r = kinetic_energy(prim, q, dq, used), kinetic_energy(prim, q, dq, requested)
    cost = T_r - T_u
    release = cost <= RELEASE_TOL * (ca.fabs(T_r) + ca.fabs(T_u))
    avail = ca.fmax(E - E_min, 0.0)
    lam = ca.if_else(ca.logic_or(release, cost <= avail), 1.0, avail / ca.if_else(release, 1.0, cost))
    a, b = _linear(used), _linear(requested)
    blended = _from_linear(*(x + lam * (y - x) for x, y in zip(a, b)))
    moved = ca.if_else(lam >= 1.0, requested, blended)  # a full move lands on the request bit for bit
    paid = ca.if_else(lam >= 1.0, cost, lam * cost)
    E_new = E - paid
    E_new = ca.if_else(paid < 0, ca.fmin(E_new, ca.fmax(E, E_max)), E_new)  # a release is stored up to E_max
    E_new = ca.if_else(ca.logic_and(paid > 0, E >= E_min), ca.fmax(E_new, E_min), E_new)  # rounding only
    return PayloadChange(moved, lam, E_new)
