"""The payload (spec key robot.payload) in the reference's own Pinocchio model.

A rigid body fixed in a frame F: its inertia (mass m [kg], centre of mass c [m] in F, inertia
I_c about c in F's axes [kg m^2]) is added to the inertia of F's parent joint, placed by F's
placement, so CRBA, the Coriolis matrix, RNEA gravity and the potential energy all carry it.
The robot's own model is never changed: each payload value gets a copy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

RELEASE_TOL = 1e-12  # a cost at rounding level of the energies is a release (the change completes)


def inertia_matrix(entries: np.ndarray) -> np.ndarray:
    """I_c (3 x 3) from its entries xx, xy, xz, yy, yz, zz."""
    xx, xy, xz, yy, yz, zz = (float(v) for v in entries)
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def with_payload(model: pin.Model, frame_id: int, payload: np.ndarray) -> pin.Model:
    """A copy of `model` carrying the payload (payload: m, c [3], I_c [6]) in frame `frame_id`."""
    out = model.copy()
    frame = model.frames[frame_id]
    body = pin.Inertia(float(payload[0]), np.asarray(payload[1:4], dtype=float), inertia_matrix(payload[4:10]))
    out.inertias[frame.parentJoint] = out.inertias[frame.parentJoint] + frame.placement.act(body)
    return out


class PayloadModels:
    """The model for a payload value, the last few kept (a settled step asks for this call's
    payload and the previous call's, the same two while the payload does not change)."""

    KEEP = 4

    def __init__(self, model: pin.Model, frame_id: int | None):
        self.base, self.frame_id = model, frame_id
        self._models: dict[bytes, pin.Model] = {}

    def model_for(self, payload: np.ndarray | None) -> pin.Model:
        if payload is None or self.frame_id is None:
            return self.base
        key = np.asarray(payload, dtype=float).tobytes()
        if key not in self._models:
            if len(self._models) >= self.KEEP:
                self._models.pop(next(iter(self._models)))
            self._models[key] = with_payload(self.base, self.frame_id, np.asarray(payload, dtype=float))
        return self._models[key]


def _kinetic(model: pin.Model, q: np.ndarray, dq: np.ndarray) -> float:
    """1/2 dq^T M dq of `model` [J] (CRBA)."""
    M = pin.crba(model, model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    return 0.5 * float(dq @ M @ dq)


def _body(p: np.ndarray) -> pin.Inertia:
    return pin.Inertia(float(p[0]), np.asarray(p[1:4], dtype=float), inertia_matrix(p[4:10]))


def _entries(body: pin.Inertia) -> np.ndarray:
    """(m, c, I_c entries xx, xy, xz, yy, yz, zz) of a Pinocchio inertia."""
    I = body.inertia
    return np.array([body.mass, *body.lever, I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2]])


@dataclass(frozen=True)
class Change:
    used: np.ndarray  # the payload in use after this call (parameter layout)
    blend: float  # how far it moved toward the requested one, in [0, 1]
    E: float  # the tank after paying its kinetic energy [J]


def change(models: PayloadModels, q: np.ndarray, dq: np.ndarray, used: np.ndarray, requested: np.ndarray,
           E: float, tank) -> Change:
    """Move the payload in use toward the requested one as far as the tank pays: the cost is the
    change of the robot's kinetic energy 1/2 dq^T (M(q; requested) - M(q; used)) dq (two CRBAs);
    a fraction l of the move, blended in Pinocchio's dynamic parameters (m, m c, I about the
    frame's origin, in which M is linear), costs l times it. A release is stored up to E_max."""
    used, requested = np.asarray(used, dtype=float), np.asarray(requested, dtype=float)
    if np.array_equal(used, requested):  # nothing to move (the common call): cost 0
        return Change(requested.copy(), 1.0, E)
    T_u = _kinetic(models.model_for(used), q, dq)
    T_r = _kinetic(models.model_for(requested), q, dq)
    cost = T_r - T_u
    avail = max(E - tank.E_min, 0.0)
    if cost <= RELEASE_TOL * (abs(T_r) + abs(T_u)) or cost <= avail:
        E_new = E - cost
        if cost < 0:
            E_new = min(E_new, max(E, tank.E_max))
        elif E >= tank.E_min:
            E_new = max(E_new, tank.E_min)
        return Change(requested.copy(), 1.0, E_new)
    lam = avail / cost
    a, b = _body(used).toDynamicParameters(), _body(requested).toDynamicParameters()
    pi = a + lam * (b - a)
    if pi[0] > 0.0:
        blended = _entries(pin.Inertia.FromDynamicParameters(pi))
    else:  # massless: no centre of mass to divide out; the inertia about the origin is about c = 0
        blended = np.array([0.0, 0.0, 0.0, 0.0, pi[4], pi[5], pi[7], pi[6], pi[8], pi[9]])
    E_new = E - lam * cost
    if E >= tank.E_min:
        E_new = max(E_new, tank.E_min)
    return Change(blended, lam, E_new)
