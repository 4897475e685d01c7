"""Build and load tools/sim/native/loop.c.

The library links MuJoCo's own libmujoco from the installed wheel (the one the Python
bindings already loaded, so both see the same mjModel / mjData) and is cached under
`cache_root()/sim-loop/<key>`, the key hashing the source, the compiler, its flags and the
MuJoCo version. It is loaded with ctypes.PyDLL: the GIL stays held during the loop, because
MuJoCo may call the bindings' warning callback (Python) from inside mj_step.
"""

from __future__ import annotations

import ctypes
import functools
import sys
from importlib import metadata
from pathlib import Path

import numpy as np

from tankctl.bridge.build import cache_key, cache_root, compile_cached
from tankctl.errors import TankctlError
from tankctl.runtime.compile import CFLAGS, c_compiler

SOURCE = Path(__file__).with_name("loop.c")
_vp, _int, _dbl = ctypes.c_void_p, ctypes.c_int, ctypes.c_double


def _mujoco_dirs() -> tuple[Path, Path]:
    """(include dir, libmujoco.so.*) of the installed mujoco wheel."""
    import mujoco

    root = Path(mujoco.__file__).parent
    libs = sorted(root.glob("libmujoco.so*"))
    if not (root / "include" / "mujoco" / "mujoco.h").is_file() or not libs:
        raise TankctlError(f"the mujoco package at {root} ships no C headers or libmujoco; the compiled loop needs both")
    return root / "include", libs[0]


def library_path(stream=None) -> Path:
    """The compiled loop, built if the cache has none for this environment."""
    include, lib = _mujoco_dirs()
    cc = c_compiler()
    flags = (*CFLAGS, "-ffp-contract=off", f"-I{include}")  # no fused multiply-add: the Python loops' rounding
    key = cache_key(cc, SOURCE.read_text(), " ".join(flags), metadata.version("mujoco"), str(lib))  # its rpath
    out = cache_root() / "sim-loop" / key / "libtankctl_loop.so"
    if out.is_file():
        return out

    def cmd_for(tmp: Path) -> list[str]:
        return [cc, *flags, "-shared", str(SOURCE), "-o", str(tmp), str(lib), f"-Wl,-rpath,{lib.parent}", "-lm"]

    compile_cached(cmd_for, out, "the compiled closed loop", "building the compiled closed loop (once per MuJoCo "
                   "version, ~1 s)", sys.stderr if stream is None else stream)
    return out


class PlantConfig(ctypes.Structure):
    """loop.c's tankctl_plant: the sensor and actuator of a Plant, as pointers into arrays the
    caller keeps alive."""

    _fields_ = [("dof", _vp), ("qadr", _vp), ("noise_q", _vp), ("noise_dq", _vp), ("quant_q", _vp),
                ("quant_dq", _vp), ("torque_limit", _vp), ("rate_step", _dbl), ("delay", _int)]


def _check_rows(a: np.ndarray | None, rows: int) -> None:
    if a is not None and (a.dtype != np.float64 or not a.flags.c_contiguous or a.ndim != 2 or a.shape[0] != rows):
        raise AssertionError(f"xd_dot: a C-contiguous float64 array of {rows} rows")


def _addr(a: np.ndarray | None):
    return None if a is None else a.ctypes.data


class NativeLoop:
    """`run(...)`: samples k0..k1-1 of a closed loop in C; `run_plant(...)` the same on a plant
    that is not the model (see loop.c for the arrays)."""

    def __init__(self, path: Path):
        self.lib = ctypes.PyDLL(str(path))
        fn = self.lib.tankctl_closed_loop
        fn.restype = _int
        fn.argtypes = [_vp, _vp, _vp, _int, *([_int] * 9), _dbl, *([_vp] * 11)]
        self._fn = fn
        pf = self.lib.tankctl_plant_loop
        pf.restype = _int
        pf.argtypes = [_vp, _vp, _vp, _int, ctypes.POINTER(PlantConfig), *([_int] * 7), _dbl, _dbl,
                       *([_vp] * 21), _int]
        self._plant_fn = pf

    def run_plant(self, model, data, track_address: int, warn_singular: int, config: PlantConfig, k0: int, k1: int,
                  dt: float, unstable_dq: float, arrays: dict, scratch: np.ndarray, xd_dot: np.ndarray | None = None
                  ) -> int:
        """Samples k0..k1-1 on the plant; `arrays` holds loop.c's arrays by name (float64 or
        uint8/intc as there); xd_dot (N x nxd_dot) or None (set-points at rest). Returns k1, or
        the sample after which the plant diverged."""
        a = arrays
        n, nxd, nstate, ndiag = a["q"].shape[1], a["xd"].shape[1], a["state"].shape[0], a["diag"].shape[1]
        _check_rows(xd_dot, a["xd"].shape[0])
        names = ("xd", "state", "q", "dq", "states", "tau", "diag", "status", "failed", "q_plant", "dq_plant",
                 "tau_applied", "rate_hit", "limit_hit", "works", "work_clip", "energy", "lim_active", "history")
        for name in names:
            if not a[name].flags.c_contiguous:
                raise AssertionError(f"{name}: C-contiguous arrays only")
        names_in, names_out = names[:1], names[1:]
        end = self._plant_fn(model._address, data._address, track_address, warn_singular, ctypes.byref(config),
                             n, nxd, 0 if xd_dot is None else xd_dot.shape[1], nstate, ndiag, k0, k1, dt, unstable_dq,
                             *(a[name].ctypes.data for name in names_in), _addr(xd_dot),
                             *(a[name].ctypes.data for name in names_out), scratch.ctypes.data, scratch.shape[0])
        if end < 0:
            raise AssertionError("the compiled plant loop refused its inputs (scratch size, nq != nv)")
        return end

    def run(self, model, data, track_address: int, warn_singular: int, k0: int, k1: int, substeps: int, dt: float,
            xd: np.ndarray, params: np.ndarray | None, state: np.ndarray, q: np.ndarray, dq: np.ndarray,
            states: np.ndarray, tau: np.ndarray, diag: np.ndarray, status: np.ndarray, failed: np.ndarray,
            xd_dot: np.ndarray | None = None) -> int:
        """Returns k1, or the sample after whose plant step MuJoCo diverged. xd_dot (N x nxd_dot)
        or None: the set-points at rest."""
        _check_rows(xd_dot, xd.shape[0])
        arrays = (xd, state, q, dq, states, tau, diag)
        if any(a.dtype != np.float64 or not a.flags.c_contiguous for a in arrays) or (
                params is not None and (params.dtype != np.float64 or not params.flags.c_contiguous)):
            raise AssertionError("the compiled loop takes C-contiguous float64 arrays")
        if status.dtype != np.intc or failed.dtype != np.uint8:
            raise AssertionError("status: intc, failed: uint8")
        n, nxd, nstate, ndiag = q.shape[1], xd.shape[1], state.shape[0], diag.shape[1]
        nparams = 0 if params is None else params.shape[1]
        return self._fn(model._address, data._address, track_address, warn_singular, n, nxd,
                        0 if xd_dot is None else xd_dot.shape[1], nparams, nstate, ndiag,
                        k0, k1, substeps, dt, xd.ctypes.data, _addr(xd_dot), None if params is None else params.ctypes.data,
                        state.ctypes.data, q.ctypes.data, dq.ctypes.data, states.ctypes.data, tau.ctypes.data,
                        diag.ctypes.data, status.ctypes.data, failed.ctypes.data)


def choose(native: bool | None, applies: bool, needs: str) -> NativeLoop | None:
    """The compiled loop when `applies` (None: whenever it applies; False: never; True: or an
    error saying what it `needs`)."""
    if native is False:
        return None
    if not applies:
        if native:
            raise TankctlError(f"native=True: the compiled loop needs {needs}")
        return None
    return native_loop()


CHUNK = 1000  # samples per call of a compiled loop: the progress bar moves between calls


def run_chunks(N: int, call, bar=None) -> int | None:
    """`call(k0, k1) -> end` over 0..N in CHUNK-sample pieces; the sample where a piece ended
    early (the loop diverged there), or None when all N ran."""
    k = 0
    while k < N:
        k1 = min(k + CHUNK, N)
        end = call(k, k1)
        if end < k1:
            return end
        if bar is not None:
            bar.update(k1 - k)
        k = k1
    return None


@functools.lru_cache(maxsize=1)
def native_loop() -> NativeLoop:
    return NativeLoop(library_path())
