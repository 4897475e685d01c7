"""Independent numeric reference of the control laws (numpy + Pinocchio, double).

It shares no code with the symbolic path (tankctl.symbolic, tankctl.codegen,
tankctl.bridge): only the robot model and the parsed spec. The generated C is checked
against it. Modules: so3 (rotations), tasks (springs, potentials, saturation),
kinematics (Pinocchio quantities), hierarchy (N_i, Z_i, J_bar, Lambda, mu, tau_mu),
laws (classical, previous, proposed), controller (NumericController on the C API vectors).
"""

from .controller import NumericController, StepDetails

__all__ = ["NumericController", "StepDetails"]
