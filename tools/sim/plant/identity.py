"""Is the plant MJCF the controller's robot? Its dynamics and kinematics against the model's.

At q0 and at IDENTITY_SAMPLES seeded configurations inside the joint limits, MuJoCo on the
file (as `external.load_plant_mjcf` prepared it: actuation and contacts off) against
Pinocchio on the spec's robot:
- the mass matrix (mj_fullM against crba, armature included on both sides):
  max over samples of ||M_file - M_model||_F / ||M_model||_F;
- gravity (qfrc_bias at dq = 0 against computeGeneralizedGravity):
  max of ||g_file - g_model|| / max(||g_model||, 1 Nm);
- kinematics: every matched joint's axis position in the world (MuJoCo's xanchor against
  Pinocchio's joint placement), relative to the base joint's, max distance [m].
A different robot with the same joint names (a UR5 file for a UR10 spec) differs in its
kinematics by decimetres; the same robot written independently (Menagerie's FR3 for the
fr3 URDF) or with perturbed inertias differs in its dynamics by tens of percent at most.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Beyond these the file is not the controller's robot (unless the caller says it is meant).
KINEMATICS_TOL_M = 0.01
MASS_TOL = 0.5
GRAVITY_TOL = 0.5
IDENTITY_SAMPLES = 4
IDENTITY_SEED = 0


@dataclass(frozen=True)
class Identity:
    kinematics_m: float  # largest joint-position difference [m]
    kinematics_joint: str
    mass_rel: float  # largest relative difference of M
    gravity_rel: float  # largest relative difference of g
    samples: int

    @property
    def same_robot(self) -> bool:
        return self.kinematics_m <= KINEMATICS_TOL_M and self.mass_rel <= MASS_TOL and self.gravity_rel <= GRAVITY_TOL

    def summary(self) -> str:
        return (f"joint positions within {1e3 * self.kinematics_m:.3g} mm (largest at {self.kinematics_joint}), "
                f"mass matrix within {100 * self.mass_rel:.3g} %, gravity within {100 * self.gravity_rel:.3g} % "
                f"({self.samples} configurations)")

    def worst(self) -> str:
        """The largest difference against its tolerance, for a refusal."""
        ratios = {"kinematics": self.kinematics_m / KINEMATICS_TOL_M, "mass": self.mass_rel / MASS_TOL,
                  "gravity": self.gravity_rel / GRAVITY_TOL}
        key = max(ratios, key=ratios.get)
        return {"kinematics": f"joint {self.kinematics_joint} is {1e3 * self.kinematics_m:.3g} mm from the model's "
                              f"(tolerance {1e3 * KINEMATICS_TOL_M:g} mm)",
                "mass": f"the mass matrix differs by {100 * self.mass_rel:.3g} % (tolerance {100 * MASS_TOL:g} %)",
                "gravity": f"gravity differs by {100 * self.gravity_rel:.3g} % (tolerance {100 * GRAVITY_TOL:g} %)"}[key]


def model_dynamics(model, data, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M(q) with the model's armature, g(q)) of a Pinocchio model: the spec's side of every
    identity check (this file's MJCF, tools/franka/identity's libfranka model). CRBA adds
    model.armature to M's diagonal itself."""
    import pinocchio as pin

    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    return M, pin.computeGeneralizedGravity(model, data, q)


def relative_differences(M_other, g_other, M, g) -> tuple[float, float]:
    """(||M_other - M||_F / ||M||_F, ||g_other - g|| / max(||g||, 1 Nm))."""
    return (float(np.linalg.norm(M_other - M) / np.linalg.norm(M)),
            float(np.linalg.norm(g_other - g) / max(np.linalg.norm(g), 1.0)))


def _samples(model, q0: np.ndarray) -> list[np.ndarray]:
    rng = np.random.default_rng(IDENTITY_SEED)
    lo, hi = np.asarray(model.lowerPositionLimit, float), np.asarray(model.upperPositionLimit, float)
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    return [np.asarray(q0, float)] + [rng.uniform(lo, hi) for _ in range(IDENTITY_SAMPLES)]


def compare(spec, pm, model=None) -> Identity:
    """The file's PlantModel `pm` against the spec's robot (see the module docstring);
    `model`: the Pinocchio model to compare with (default the spec's robot's; the plant
    passes it carrying the spec's payload, which a file plant must carry too)."""
    import mujoco
    import pinocchio as pin

    from tankctl.spec.load import robot_for

    robot = robot_for(spec.robot)
    model = robot.model if model is None else model
    data = model.createData()
    m = pm.model
    d = mujoco.MjData(m)
    jid = [model.getJointId(nm) for nm in robot.joint_names]
    kin, kin_joint, mass, grav = 0.0, robot.joint_names[0], 0.0, 0.0
    Mf = np.zeros((m.nv, m.nv))
    for q in _samples(model, spec.q0):
        d.qpos[:] = m.qpos0
        d.qpos[pm.qadr] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, Mf)
        M_file = Mf[np.ix_(pm.dof, pm.dof)]
        g_file = d.qfrc_bias[pm.dof]
        dm, dg = relative_differences(M_file, g_file, *model_dynamics(model, data, q))
        mass, grav = max(mass, dm), max(grav, dg)
        pin.forwardKinematics(model, data, q)
        p_model = np.array([data.oMi[j].translation for j in jid])
        p_file = np.array([d.xanchor[j] for j in pm.jnt])
        rel = np.linalg.norm((p_file - p_file[0]) - (p_model - p_model[0]), axis=1)
        k = int(np.argmax(rel))
        if rel[k] > kin:
            kin, kin_joint = float(rel[k]), robot.joint_names[k]
    return Identity(kin, kin_joint, mass, grav, IDENTITY_SAMPLES + 1)
