"""The controller behind a closed loop: which backend (`make_controller`), one guarded call
(`control_step`) and MuJoCo's warnings collected instead of printed."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from tankctl.errors import ControllerStatusError, TankctlError
from tankctl.spec.model import Spec

BACKENDS = ("generated", "numeric")


def make_controller(spec: Spec, backend: str):
    """The controller of `spec` (its method) from `backend` ("generated" or "numeric")."""
    if backend == "generated":
        from tankctl.pipeline import compiled_controller

        return compiled_controller(spec)
    if backend == "numeric":
        try:
            from tankctl.tools.reference import NumericController
        except ImportError as exc:
            raise TankctlError(f"the numeric backend is not available ({exc})") from None
        return NumericController(spec)
    raise TankctlError(f"unknown backend {backend!r}; valid backends are: {', '.join(BACKENDS)}")


def control_step(ctrl, q: np.ndarray, dq: np.ndarray, xd: np.ndarray, dt: float, state: np.ndarray,
                 params=None, xd_dot=None):
    """One controller call: (tau, state, diag, status, failed); on a ControllerStatusError the
    error's fallback torque (else zeros), the state kept and a NaN diag. params: None (the
    spec's values) or a runtime parameter vector; xd_dot: None (set-points at rest) or the
    set-points' velocities."""
    try:
        if xd_dot is None:  # the regulation call: controllers without set-point velocities keep working
            tau, state, diag = ctrl.step(q, dq, xd, dt, state, params=params)
        else:
            tau, state, diag = ctrl.step(q, dq, xd, dt, state, params=params, xd_dot=xd_dot)
        return tau, state, diag, getattr(ctrl, "last_status", 0), False
    except ControllerStatusError as exc:
        return getattr(exc, "fallback_tau", np.zeros(len(q))), state, np.nan, exc.status, True


@contextmanager
def mujoco_warnings():
    """Collect MuJoCo's warnings (instead of printing them and writing MUJOCO_LOG.TXT)."""
    import mujoco

    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)
