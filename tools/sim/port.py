"""The energy the user puts into a run, and the passivity margin net of it: the one
definition behind simulate's tables (metrics.py, plant/accounting.py), the interaction audit
(`simulate --interaction`, interaction.py) and the outside audit behind `tankctl audit`
(tools/audit/energy.py).

Storage S (tools/docs/control-step.md, "Storage"): kinetic energy, the springs' and the
barrier's potentials, the tank. diag `storage` is it at each sample; the outside audit
rebuilds it from the plant and the controller's state and checks the two agree.

The user changes S in two ways that are neither the environment's work nor the controller's:
- a set-point step (outside a trajectory): the springs' potentials jump at once, by
  S(q_k, dq_k; xd_k) - S(q_k, dq_k; xd_{k-1}) (same state). Given (`jumps`), it is netted out
  exactly; not given, the increment of that one sample is dropped.
- a moving set-point (`NAME_track`, xd_dot != 0 at call k or k+1): the springs' anchors
  move and the dampers (acting on xdot - v) do work on the robot within the sample, the
  command's work W_cmd,k. Exactly: the springs' share is the set-point's move of S, the jump
  at sample k+1 (as for a step; given in `jumps`), and the dampers' share is
  diag `command_damper_power` of call k held over the sample (what the proposed law's settled
  samples book; the previous law does not book it yet);
  W_cmd,k = jump_{k+1} + P_D,k (t_{k+1} - t_k). Without the jumps: diag `command_power` held
  over the sample, P_k (t_{k+1} - t_k), which misses the springs' share by O(dt^2) per sample
  (dt^2 v^T K (v/2 - xdot) for a linear spring) — the explicit estimate simulate's tables
  use; the audits measure the jumps.
In the energy-budget mode (`tank.pays_setpoints`) the tank pays both: nothing is netted out.

Margin m_k = S_k - S_0 - W_ext(t_k) - W_user(t_k). Passive: m never rises over any window;
every report gives `max_window_rise(m)`.
"""

from __future__ import annotations

import math

import numpy as np


def changed(xd: np.ndarray) -> np.ndarray:
    """(N,) bool: xd at sample k differs from sample k - 1 (sample 0: False)."""
    out = np.zeros(len(xd), dtype=bool)
    out[1:] = np.any(xd[1:] != xd[:-1], axis=1)
    return out


def moving(xd_dot: np.ndarray | None, N: int) -> np.ndarray:
    """(N-1,) bool: the sample k -> k+1 is under a moving set-point (xd_dot != 0 at k or k+1)."""
    if xd_dot is None:
        return np.zeros(max(N - 1, 0), dtype=bool)
    m = np.any(np.asarray(xd_dot) != 0.0, axis=1)
    return m[:-1] | m[1:]


def command_work(t: np.ndarray, command_power: np.ndarray) -> np.ndarray:
    """(N-1,) W_cmd,k = P_k (t_{k+1} - t_k) [J]: diag command_power held over each sample."""
    return np.asarray(command_power)[:-1] * np.diff(t)


def net_increments(S: np.ndarray, t: np.ndarray, xd: np.ndarray, xd_dot: np.ndarray | None,
                   command_power: np.ndarray | None, paid: bool, jumps: np.ndarray | None = None,
                   damper_power: np.ndarray | None = None) -> np.ndarray:
    """(N-1,) S_{k+1} - S_k less what the user put in over the sample [J] (module docstring).
    `xd`: (N, nxd) the set-points of each call; `jumps`: (N,) S's jump at sample k from a
    set-point change (steps, and the moves of a trajectory), or None (steps: drop those
    increments; moves: the held command_power); `damper_power`: (N,) diag
    command_damper_power, needed with `jumps` while set-points move; `paid`: the
    energy-budget mode."""
    inc = np.diff(np.asarray(S, float))
    if paid:
        return inc
    mv = moving(xd_dot, len(inc) + 1)
    steps = np.nonzero(changed(xd)[1:] & ~mv)[0]  # increment k -> k+1 with a step at k+1
    if jumps is None:
        inc[steps] = 0.0
    else:
        inc[steps] -= np.asarray(jumps)[steps + 1]
    if mv.any():
        inc[mv] -= moving_work(t, command_power, jumps, damper_power)[mv]
    return inc


def moving_work(t: np.ndarray, command_power: np.ndarray | None, jumps: np.ndarray | None = None,
                damper_power: np.ndarray | None = None) -> np.ndarray:
    """(N-1,) W_cmd,k [J] for every sample as if its set-points moved (module docstring):
    jumps[k+1] + damper_power_k dt_k given both, else command_power_k dt_k."""
    if jumps is not None and damper_power is not None:
        return np.asarray(jumps)[1:] + command_work(t, damper_power)
    if command_power is None:
        raise ValueError("a run with moving set-points needs diag command_power to net the command's work")
    return command_work(t, command_power)


def cumulative(increments: np.ndarray, start: float = 0.0) -> np.ndarray:
    """(N,) start + the increments summed up to each sample (sample 0: start)."""
    return start + np.concatenate([[0.0], np.cumsum(increments)])


def max_window_rise(x: np.ndarray) -> float:
    """max over k >= j of x_k - x_j (0 for a non-increasing x); NaNs skipped (NaN if all are)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.max(x - np.minimum.accumulate(x))) if len(x) else math.nan


def rise_window(x: np.ndarray) -> tuple[int, int]:
    """(j, k) of the largest rise x_k - x_j, k >= j (NaNs skipped)."""
    y = np.where(np.isfinite(x), x, np.inf)
    run = np.minimum.accumulate(y)
    k = int(np.argmax(np.where(np.isfinite(x), x - run, -np.inf)))
    return int(np.argmin(y[:k + 1])), k


__all__ = ["changed", "command_work", "cumulative", "max_window_rise", "moving", "moving_work", "net_increments",
           "rise_window"]
