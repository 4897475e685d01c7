"""Load a compiled controller (ctypes) behind an API that mirrors its C API.

Only the shared library and its spec-independent C ABI are needed: no CasADi at run time.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from tankctl.errors import ControllerStatusError, TankctlError



class CompiledController:
    """`NAME_init` / `NAME_step` of a generated controller.

    Sizes come from the layouts the generator wrote into the header; pass them (or a
    Spec via `from_spec`) so the Python side never guesses.
    """

    WARN_SINGULAR = 6  # a warning: outputs valid (see the generated header)

    def __init__(self, library: Path, name: str, nq: int, nxd: int, nstate: int, ndiag: int):
        self.library, self.name = Path(library), name
        self.nq, self.nxd, self.nstate, self.ndiag = nq, nxd, nstate, ndiag
        try:
            # RTLD_LOCAL: two controllers in one process keep their symbols apart.
            self._lib = ctypes.CDLL(str(self.library), mode=ctypes.RTLD_LOCAL)
            self._init = getattr(self._lib, f"{name}_init")
            self._step = getattr(self._lib, f"{name}_step")
            self._status = getattr(self._lib, f"{name}_status_string")
            self._task_values = getattr(self._lib, f"{name}_task_values")
        except (OSError, AttributeError) as exc:
            raise TankctlError(f"cannot load controller {name!r} from {self.library}: {exc}") from None
        # void* arguments: passing an array's address (an int) is the cheapest ctypes path.
        vp = ctypes.c_void_p
        self.last_status = 0
        for fn in (self._init, self._task_values):
            fn.argtypes = [vp, vp]
            fn.restype = ctypes.c_int
        self._step.argtypes = [vp, vp, vp, ctypes.c_double, vp, vp, vp]
        self._step.restype = ctypes.c_int
        self._status.argtypes = [ctypes.c_int]
        self._status.restype = ctypes.c_char_p

    @classmethod
    def from_spec(cls, library: Path, spec) -> "CompiledController":
        from tankctl.spec.model import diag_layout, layout_size, state_layout, xd_layout

        return cls(library, spec.name, spec.n, *(layout_size(f(spec)) for f in (xd_layout, state_layout, diag_layout)))

    def status_string(self, status: int) -> str:
        return self._status(int(status)).decode()

    def _vec(self, x, n: int, what: str) -> np.ndarray:
        a = np.ascontiguousarray(x, dtype=np.float64)
        if a.shape != (n,):
            raise TankctlError(f"{what} must have shape ({n},), got {a.shape}")
        return a

    def _q_to_vector(self, fn, q, size: int, what: str) -> np.ndarray:
        """Call a generated `int f(const double *q, double *out)`; raise on a non-zero status."""
        q = self._vec(q, self.nq, what)
        out = np.zeros(size)
        status = fn(q.ctypes.data, out.ctypes.data)
        if status:
            raise ControllerStatusError(status, self.status_string(status))
        return out

    def init(self, q0) -> np.ndarray:
        """NAME_init: the initial state at q0."""
        return self._q_to_vector(self._init, q0, self.nstate, "q0")

    def task_values(self, q) -> np.ndarray:
        """x(q) in the xd layout: the set-point that holds the current pose."""
        return self._q_to_vector(self._task_values, q, self.nxd, "q")

    def step_raw(self, q, dq, xd, dt: float, state: np.ndarray, tau: np.ndarray, diag: np.ndarray | None) -> int:
        """The C call itself: state updated in place, tau and diag written; returns the status.

        Arrays must be C-contiguous float64 of the right sizes (not checked: this is the
        fast path; `step` checks)."""
        return self._step(q.ctypes.data, dq.ctypes.data, xd.ctypes.data, dt, state.ctypes.data,
                          tau.ctypes.data, None if diag is None else diag.ctypes.data)

    def buffers(self, state: np.ndarray | None = None) -> "StepBuffers":
        """Preallocated arrays bound to this controller: the fastest loop from Python."""
        return StepBuffers(self, state)

    def step(self, q, dq, xd, dt: float, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tau, next_state, diag); the given state is not modified. Raises on an error status;
        the warning WARN_SINGULAR is left in `last_status` (diag has conditioning and sigma)."""
        q, dq = self._vec(q, self.nq, "q"), self._vec(dq, self.nq, "dq")
        xd = self._vec(xd, self.nxd, "xd")
        nxt = self._vec(state, self.nstate, "state").copy()
        tau, diag = np.zeros(self.nq), np.zeros(self.ndiag)
        status = self.step_raw(q, dq, xd, dt, nxt, tau, diag)
        self.last_status = status
        if status and status != self.WARN_SINGULAR:
            err = ControllerStatusError(status, self.status_string(status))
            err.fallback_tau = tau
            raise err
        return tau, nxt, diag


class StepBuffers:
    """q, dq, xd, state, tau, diag arrays with their addresses resolved once.

    Write the inputs in place (`buf.q[:] = ...`), call `buf.step(dt)`, read `buf.tau`.
    """

    def __init__(self, ctrl: CompiledController, state: np.ndarray | None = None):
        self.ctrl = ctrl
        self.q, self.dq = np.zeros(ctrl.nq), np.zeros(ctrl.nq)
        self.xd = np.zeros(ctrl.nxd)
        self.state = np.zeros(ctrl.nstate) if state is None else np.array(state, dtype=np.float64)
        self.tau, self.diag = np.zeros(ctrl.nq), np.zeros(ctrl.ndiag)
        self._args = [a.ctypes.data for a in (self.q, self.dq, self.xd)]
        self._out = [a.ctypes.data for a in (self.state, self.tau, self.diag)]
        self._fn = ctrl._step

    def step(self, dt: float) -> int:
        a, o = self._args, self._out
        return self._fn(a[0], a[1], a[2], dt, o[0], o[1], o[2])
