"""tankctl: passive, strictly prioritised multi-task compliance controllers as C.

Generator side (this package): robots, the Pinocchio/CasADi bridge, task specs, the
symbolic control laws and C generation. `tankctl.runtime` compiles and loads the
generated C; `tankctl.tools` holds the independent numeric reference and MuJoCo tooling.
"""

__version__ = "0.1.0"
