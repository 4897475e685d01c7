"""Seeded, physically consistent perturbations of a Pinocchio model's link inertias.

Per moving link (in joint order), seven independent factors uniform in [1 - p, 1 + p]:
- mass m' = f_m m;
- centre of mass c' = f_c * c, per component (joint frame) [m];
- second moments: the inertia about the CoM, I = R diag(I_k) R^T, has the principal
  second moments s = (tr I)/2 - I_k >= 0 (the mass distribution's variance along each
  principal axis times m); each s_k is scaled by its own factor and by f_m, and
  I_k' = (tr s') - s_k'. Non-negative s' is exactly the condition for a physically
  realisable rigid body (the triangle inequalities of the principal moments), so every
  perturbed link is consistent, whatever p < 100 %.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def perturbed_model(model: pin.Model, percent: float, seed: np.random.SeedSequence | int) -> pin.Model:
    """A copy of `model` with every moving link's inertia perturbed by +-percent %."""
    rng = np.random.default_rng(seed)
    out = model.copy()
    p = percent / 100.0
    for j in range(1, model.njoints):
        f_m, f_c, f_s = rng.uniform(1 - p, 1 + p), rng.uniform(1 - p, 1 + p, 3), rng.uniform(1 - p, 1 + p, 3)
        inertia = model.inertias[j]
        I_c = np.asarray(inertia.inertia)
        moments, R = np.linalg.eigh(I_c)
        s = np.clip(0.5 * moments.sum() - moments, 0.0, None)  # principal second moments [kg m^2]
        s_new = s * f_s * f_m
        moments_new = s_new.sum() - s_new
        I_new = R @ np.diag(moments_new) @ R.T
        out.inertias[j] = pin.Inertia(inertia.mass * f_m, np.asarray(inertia.lever) * f_c, 0.5 * (I_new + I_new.T))
    return out
