"""The simulated plant when it is not the controller's model.

- the spec's `plant:` section (friction, armature, damping, joint and torque limits, noise,
  quantisation, delay, inertia perturbation, an external MJCF) -> `Plant` is parsed and
  checked with the rest of the spec, in tankctl.spec.plant;
- `perturb`: seeded, physically consistent inertia perturbations of a Pinocchio model;
- `model`: the plant's compiled MuJoCo model (`records.PlantModel`); `external`: an
  independent MJCF as the plant;
- `loop`: the closed loop on the plant with the work of every force logged;
- `accounting`: where the energy went, and S net of the accounted flows;
- `identity`: is an external MJCF the controller's robot;
Its figures (tank energy, valve and torques against their limits) are in
tankctl.tools.see.plant_figures.
"""

from tankctl.spec.plant import Plant, plant_of

__all__ = ["Plant", "plant_of"]
