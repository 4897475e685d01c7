"""The plant's MuJoCo model: the controller's model (perturbed or not) or an external MJCF,
with the plant section's joint properties written into the compiled model.

The robot's joint j (order of q) is MuJoCo dof `dof[j]`, position `qadr[j]`. Joint
properties set on the compiled model (no MJCF edit): `dof_frictionloss` (Coulomb [Nm]),
`dof_damping` (viscous [Nms/rad]), `dof_armature` [kg m^2], `jnt_limited` / `jnt_range`.
On the model-derived plant they add to the model's values; on an external MJCF the
plant section's values replace the file's for the joints it sets (the file's stay
otherwise).
"""

from __future__ import annotations

import numpy as np

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec

from tankctl.spec.plant import Plant
from .records import PlantModel


def plant_pinocchio_model(spec: Spec):
    """The robot the exact plant simulates: the controller's model, carrying the spec's
    payload (its default values) when the spec has one."""
    model = robot_for(spec.robot).model
    return _carrying(model, spec) if spec.payload is not None else model


def _carrying(model, spec: Spec):
    """A copy of `model` with the spec's payload as a body of F's parent joint, through
    Pinocchio's own appendBodyToJoint (not the reference's or the bridge's code)."""
    from .payload import body_inertia, payload_vector

    pl = spec.payload
    out = model.copy()
    frame = out.frames[robot_for(spec.robot).frame_id(pl.frame)]
    body = body_inertia(payload_vector(pl.mass_kg, pl.com_m, pl.inertia_kgm2))
    out.appendBodyToJoint(frame.parentJoint, body, frame.placement)
    return out


def build_plant_model(spec: Spec, plant: Plant) -> PlantModel:
    """The compiled plant model of `spec` under `plant` (see the module docstring)."""
    from tankctl.tools.sim.mjmodel import mujoco_model

    from .external import load_plant_mjcf

    n = spec.n
    if plant.mjcf is not None:
        pm = load_plant_mjcf(spec, plant.mjcf)
        _check_identity(spec, plant, pm)
        add = False
    else:
        model = plant_pinocchio_model(spec)
        source = "model"
        if spec.payload is not None:
            source = f"model + a {spec.payload.mass_kg:g} kg payload in {spec.payload.frame}"
        if plant.perturbation_pct > 0:
            from .perturb import perturbed_model

            model = perturbed_model(model, plant.perturbation_pct, plant.seeds[0])
            source = f"model, inertias perturbed +-{plant.perturbation_pct:g} % (seed {plant.seed})"
        m = mujoco_model(model, name=spec.name)
        idx = np.arange(n)
        pm, add = PlantModel(m, idx, idx.copy(), idx.copy(), source), True
    m = pm.model
    for field, value in (("dof_frictionloss", plant.coulomb_Nm), ("dof_damping", plant.viscous_Nms),
                         ("dof_armature", plant.armature_kgm2)):
        if value is not None:
            arr = getattr(m, field)
            arr[pm.dof] = (arr[pm.dof] if add else 0.0) + value
    if plant.q_lower is not None:
        m.jnt_limited[pm.jnt] = 1
        m.jnt_range[pm.jnt, 0] = plant.q_lower
        m.jnt_range[pm.jnt, 1] = plant.q_upper
    m.opt.timestep = spec.sample_time_s
    if plant.features:
        pm.source += " + " + ", ".join(plant.features)
    return pm


def _check_identity(spec: Spec, plant: Plant, pm: PlantModel) -> None:
    """Refuse a plant MJCF that is measurably another robot (identity.py) unless
    plant.allow_mismatch; either way the measured difference goes into the plant's source."""
    from tankctl.errors import TankctlError

    from .identity import compare

    idn = compare(spec, pm, plant_pinocchio_model(spec))
    if not idn.same_robot and not plant.allow_mismatch:
        raise TankctlError(f"plant MJCF {pm.source} is not the spec's robot ({spec.robot.name}): {idn.worst()}; "
                           f"measured: {idn.summary()}; if the mismatch is deliberate, set plant.allow_mismatch: true "
                           "(or --allow-plant-mismatch)")
    what = "the model's robot" if idn.same_robot else "another robot (allow_mismatch)"
    pm.source = f"{pm.source} ({what}: {idn.summary()})"
