"""Load a compiled controller (ctypes) behind an API that mirrors its C API.

Only the shared library and its spec-independent C ABI are needed: no CasADi at run time.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np

from tankctl.errors import ControllerStatusError, TankctlError


class CompiledController:
    """`NAME_init` / `NAME_step` of a generated controller.

    Sizes come from the layouts the generator wrote into the header; pass them (or a
    Spec via `from_spec`) so the Python side never guesses.
    """

    WARN_SINGULAR = 6  # a warning: outputs valid (see the generated header)

    def __init__(self, library: Path, name: str, nq: int, nxd: int, nstate: int, ndiag: int,
                 param_slots: dict[str, tuple[int, int]] | None = None, nxd_dot: int | None = None):
        self.library, self.name = Path(library), name
        self.nq, self.nxd, self.nstate, self.ndiag = nq, nxd, nstate, ndiag
        self.nxd_dot = nq if nxd_dot is None else nxd_dot  # the tasks' dimensions sum to nq
        self.param_slots = dict(param_slots or {})  # name -> (offset, size)
        # K_ and D_ slots -> (m, "scalar" | "diagonal" | "matrix"): the forms `params` expands
        # like the spec does (from_spec fills it; without it, only the layout's own size).
        self.gain_forms: dict[str, tuple[int, str]] = {}
        self.nparams = sum(size for _, size in self.param_slots.values())
        try:
            # RTLD_LOCAL: two controllers in one process keep their symbols apart.
            self._lib = ctypes.CDLL(str(self.library), mode=ctypes.RTLD_LOCAL)
            self._init = getattr(self._lib, f"{name}_init")
            self._step = getattr(self._lib, f"{name}_step")
            self._track = getattr(self._lib, f"{name}_track")
            self._status = getattr(self._lib, f"{name}_status_string")
            self._task_values = getattr(self._lib, f"{name}_task_values")
            self._default_params = getattr(self._lib, f"{name}_default_params")
            self._check_params = getattr(self._lib, f"{name}_check_params")
            self._params_error = getattr(self._lib, f"{name}_params_error")
        except (OSError, AttributeError) as exc:
            raise TankctlError(f"cannot load controller {name!r} from {self.library}: {exc}") from None
        # void* arguments: passing an array's address (an int) is the cheapest ctypes path.
        vp = ctypes.c_void_p
        self.last_status = 0
        for fn in (self._init, self._task_values):
            fn.argtypes = [vp, vp]
            fn.restype = ctypes.c_int
        self._step.argtypes = [vp, vp, vp, ctypes.c_double, vp, vp, vp, vp]
        self._step.restype = ctypes.c_int
        self._track.argtypes = [vp, vp, vp, vp, ctypes.c_double, vp, vp, vp, vp]
        self._track.restype = ctypes.c_int
        self._default_params.argtypes = [vp]
        self._default_params.restype = None
        self._check_params.argtypes = [vp]
        self._check_params.restype = ctypes.c_int
        self._params_error.argtypes = [ctypes.c_int]
        self._params_error.restype = ctypes.c_char_p
        self._status.argtypes = [ctypes.c_int]
        self._status.restype = ctypes.c_char_p

    @property
    def step_address(self) -> int:
        """The address of NAME_step, for C that calls the controller itself (a compiled loop)."""
        return ctypes.cast(self._step, ctypes.c_void_p).value

    @property
    def track_address(self) -> int:
        """The address of NAME_track (NAME_step with set-point velocities)."""
        return ctypes.cast(self._track, ctypes.c_void_p).value

    @classmethod
    def from_spec(cls, library: Path, spec) -> "CompiledController":
        from tankctl.spec.model import (diag_layout, layout_size, params_layout, state_layout, xd_dot_layout,
                                        xd_layout)

        slots = {s.name: (s.offset, s.size) for s in params_layout(spec)}
        ctrl = cls(library, spec.name, spec.n, *(layout_size(f(spec)) for f in (xd_layout, state_layout, diag_layout)),
                   param_slots=slots, nxd_dot=layout_size(xd_dot_layout(spec)))
        # The forms the spec itself accepts for gains (a scalar, per-axis values, a matrix).
        for t in spec.tasks:
            m = t.dim
            ksize = slots[f"K_{t.name}"][1]
            ctrl.gain_forms[f"K_{t.name}"] = (m, "scalar" if t.type == "orientation" else
                                              ("diagonal" if ksize == m and m > 1 else "matrix"))
            ctrl.gain_forms[f"D_{t.name}"] = (m, "matrix")
        return ctrl

    # ------------------------------------------------------------ runtime parameters

    def default_params(self) -> np.ndarray:
        """NAME_default_params: the spec's values."""
        p = np.zeros(self.nparams)
        self._default_params(p.ctypes.data)
        return p

    def params(self, base=None, **values) -> np.ndarray:
        """A parameter vector: `base` (default: the spec's values) with entries set by name,
        e.g. params(K_x2=200.0, D_x2=28.3, rate_limit_x1=0.1). Matrices as nested lists or
        arrays (row-major). Checked: raises on an unknown name, a wrong size or a value that
        fails NAME_check_params."""
        p = self.default_params() if base is None else self._vec(base, self.nparams, "params").copy()
        for name, value in values.items():
            if name not in self.param_slots:
                hint = ""
                if name.startswith("saturation_") and f"K_{name[len('saturation_'):]}" in self.param_slots:
                    hint = " (that task is not saturated: whether a task saturates is fixed at generation)"
                raise TankctlError(f"params: unknown parameter {name!r}{hint}; valid: {', '.join(self.param_slots)}")
            off, size = self.param_slots[name]
            p[off:off + size] = self._param_value(name, value, size)
        code, msg = self.check_params(p)
        if code:
            name = msg.split(":", 1)[0]
            got = ""
            if name in self.param_slots:
                off, size = self.param_slots[name]
                vals = p[off:off + size]
                got = f" (got {float(vals[0])!r})" if size == 1 else f" (got {np.array2string(vals, separator=', ')})"
            if name == "E_max" and "E_min" in values and "E_max" not in values:  # the entry the caller set
                e_min = float(p[self.param_slots["E_min"][0]])
                raise TankctlError(f"params: E_min = {e_min!r} is not below E_max = {float(vals[0])!r}; "
                                   "valid: 0 < E_min < E_max (set E_max too to raise both)")
            raise TankctlError(f"params: {msg}{got}")
        return p

    def _param_value(self, name: str, value, size: int) -> np.ndarray:
        """`value` as the slot's `size` entries; gains in every form the spec takes."""
        try:
            v = np.asarray(value)
        except ValueError:  # ragged nested lists
            v = np.asarray(None)
        if v.dtype.kind not in "iuf" or v.size == 0:  # no strings, booleans or objects: numbers only
            raise TankctlError(f"params: {name} = {value!r} is not a number or an array of numbers")
        v = v.astype(np.float64)
        form = self.gain_forms.get(name)
        if form is not None:
            return self._gain_entries(name, v, *form)
        if name == "payload_inertia" and v.shape in ((3, 3), (3,)):  # a 3 x 3 matrix or principal moments
            I = v if v.shape == (3, 3) else np.diag(v)
            if not np.allclose(I, I.T, rtol=1e-12, atol=0.0):
                raise TankctlError(f"params: payload_inertia = {I.tolist()} is not symmetric")
            return np.array([I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2]])
        if v.size != size:
            m = math.isqrt(size)  # K and D matrices are m x m, row-major
            shape = f" ({m} x {m}, row-major)" if size > 1 and m * m == size and name.startswith(("K_", "D_")) else ""
            raise TankctlError(f"params: {name} takes {size} value{'s' if size > 1 else ''}{shape}, got {v.size}")
        return v.reshape(-1)

    @staticmethod
    def _gain_entries(name: str, v: np.ndarray, m: int, kind: str) -> np.ndarray:
        """A gain given as the spec takes it (a scalar: s I; m values: their diagonal; m x m)
        as m x m first, then as its slot's entries: k of k I ("scalar", an orientation task),
        the diagonal ("diagonal", a saturated task) or the matrix row-major."""
        if v.size == 1:
            if kind == "scalar":
                return v.reshape(1).copy()  # as given: a non-finite k is NAME_check_params' to name
            M = np.diag(np.full(m, float(v.reshape(-1)[0])))
        elif v.size == m:
            M = np.diag(v.reshape(m))
        elif v.size == m * m:
            M = v.reshape(m, m)
        else:
            forms = {"scalar": f"a scalar (or {m} equal values, or k I)",
                     "diagonal": f"a scalar, {m} per-axis values or a diagonal {m} x {m} matrix",
                     "matrix": f"a scalar, {m} per-axis values or a {m} x {m} matrix (row-major)"}[kind]
            raise TankctlError(f"params: {name} takes {forms}, got {v.size} value{'s' if v.size != 1 else ''}")
        if kind == "scalar":
            if not np.array_equal(M, M[0, 0] * np.eye(m)):
                raise TankctlError(f"params: {name} must be isotropic, k I (an orientation task's stiffness), "
                                   f"got {v.tolist()}")
            return M[:1, 0].copy()
        if kind == "diagonal":
            if np.count_nonzero(M[~np.eye(m, dtype=bool)]):
                raise TankctlError(f"params: {name} must be diagonal (the task saturates: its K is diagonal), "
                                   f"got {M.tolist()}")
            return np.diag(M).copy()
        return M.reshape(-1).copy()

    def check_params(self, params) -> tuple[int, str]:
        """(0, "ok") or (1 + the number of the first bad slot in layout order (not an array
        offset), "NAME: rule")."""
        p = self._vec(params, self.nparams, "params")
        code = int(self._check_params(p.ctypes.data))
        return code, self._params_error(code).decode()

    def status_string(self, status: int) -> str:
        return self._status(int(status)).decode()

    def _vec(self, x, n: int, what: str) -> np.ndarray:
        if x is None:
            raise TankctlError(f"{what} must be {n} numbers, got None")
        try:
            a = np.ascontiguousarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise TankctlError(f"{what} must be {n} numbers, got {x!r:.80}") from None
        if a.shape != (n,):
            raise TankctlError(f"{what} must have shape ({n},), got {a.shape}")
        return a

    @staticmethod
    def _dt(dt) -> float:
        if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, (int, float, np.floating, np.integer)):
            raise TankctlError(f"dt must be a number of seconds > 0, got {dt!r:.80}")
        return float(dt)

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

    def step_raw(self, q, dq, xd, dt: float, state: np.ndarray, tau: np.ndarray, diag: np.ndarray | None,
                 params: np.ndarray | None = None, xd_dot: np.ndarray | None = None) -> int:
        """The C call itself: state updated in place, tau and diag written; returns the status.

        Arrays must be C-contiguous float64 of the right sizes (not checked: this is the
        fast path; `step` checks). params None: the spec's values; xd_dot None: NAME_step
        (set-points at rest), else NAME_track."""
        p, d = None if params is None else params.ctypes.data, None if diag is None else diag.ctypes.data
        if xd_dot is None:
            return self._step(q.ctypes.data, dq.ctypes.data, xd.ctypes.data, dt, p, state.ctypes.data,
                              tau.ctypes.data, d)
        return self._track(q.ctypes.data, dq.ctypes.data, xd.ctypes.data, xd_dot.ctypes.data, dt, p,
                           state.ctypes.data, tau.ctypes.data, d)

    def buffers(self, state: np.ndarray | None = None) -> "StepBuffers":
        """Preallocated arrays bound to this controller: the fastest loop from Python."""
        return StepBuffers(self, state)

    def step(self, q, dq, xd, dt: float, state, params=None, xd_dot=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tau, next_state, diag); the given state is not modified. Raises on an error status;
        the warning WARN_SINGULAR is left in `last_status` (diag has conditioning and sigma).
        params: a vector (see `params`) or None (the spec's values); xd_dot: the set-points'
        velocities (xd_dot layout) or None (at rest)."""
        q, dq = self._vec(q, self.nq, "q"), self._vec(dq, self.nq, "dq")
        xd, dt = self._vec(xd, self.nxd, "xd"), self._dt(dt)
        p = None if params is None else self._vec(params, self.nparams, "params")
        v = None if xd_dot is None else self._vec(xd_dot, self.nxd_dot, "xd_dot")
        nxt = self._vec(state, self.nstate, "state").copy()
        tau, diag = np.zeros(self.nq), np.zeros(self.ndiag)
        status = self.step_raw(q, dq, xd, dt, nxt, tau, diag, p, v)
        self.last_status = status
        if status and status != self.WARN_SINGULAR:
            err = ControllerStatusError(status, self.status_string(status))
            err.fallback_tau = tau
            raise err
        return tau, nxt, diag


class StepBuffers:
    """q, dq, xd, state, tau, diag arrays with their addresses resolved once.

    Write the inputs in place (`buf.q[:] = ...`, `buf.params[...] = ...`), call `buf.step(dt)`,
    read `buf.tau`.
    """

    def __init__(self, ctrl: CompiledController, state: np.ndarray | None = None):
        self.ctrl = ctrl
        self.q, self.dq = np.zeros(ctrl.nq), np.zeros(ctrl.nq)
        self.xd = np.zeros(ctrl.nxd)
        self.xd_dot = np.zeros(ctrl.nxd_dot)  # read by `track`
        self.state = np.zeros(ctrl.nstate) if state is None else np.array(state, dtype=np.float64)
        self.tau, self.diag = np.zeros(ctrl.nq), np.zeros(ctrl.ndiag)
        self.params = ctrl.default_params()  # edit in place to tune (NAME_check_params runs each step)
        self._args = [a.ctypes.data for a in (self.q, self.dq, self.xd, self.params)]
        self._out = [a.ctypes.data for a in (self.state, self.tau, self.diag)]
        self._fn, self._track, self._v = ctrl._step, ctrl._track, self.xd_dot.ctypes.data

    def step(self, dt: float) -> int:
        a, o = self._args, self._out
        return self._fn(a[0], a[1], a[2], dt, a[3], o[0], o[1], o[2])

    def track(self, dt: float) -> int:
        """NAME_track with `xd_dot` as written in place."""
        a, o = self._args, self._out
        return self._track(a[0], a[1], a[2], self._v, dt, a[3], o[0], o[1], o[2])
