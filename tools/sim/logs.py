"""A run's log on disk: `<spec>_<method>_<backend>.csv` (commented header with columns and units)
and `.npz`, plus the plant's own columns when the plant is not the model."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tankctl.spec.load import robot_for
from tankctl.spec.model import Spec, diag_layout, state_layout, xd_dot_layout, xd_layout

from .record import Run, _columns


def log_columns(spec: Spec, moving: bool = False) -> list[tuple[str, str]]:
    """(name, unit) of every CSV column, in order; `moving`: the run has set-point velocities
    (a trajectory), logged after the flags as xd_dot_* (layout xd_dot_layout); a contact
    scene's force on the probe (world frame) follows as contact_f{x,y,z}."""
    joints = robot_for(spec.robot).joint_names
    cols = [("t", "s")]
    cols += [(f"q_{j}", "rad") for j in joints]
    cols += [(f"dq_{j}", "rad/s") for j in joints]
    cols += [(f"tau_{j}", "Nm") for j in joints]
    cols += [(f"xd_{c}", u) for c, u in _columns(xd_layout(spec))]
    cols += _columns(diag_layout(spec))
    cols += [(f"state_{c}", u) for c, u in _columns(state_layout(spec))]
    cols += [("status", "1"), ("failed", "1")]
    if moving:
        cols += [(f"xd_dot_{c}", u) for c, u in _columns(xd_dot_layout(spec))]
    if spec.scenario.scene is not None:
        cols += [(f"contact_f{a}", "N") for a in "xyz"]
    return cols


def log_stem(r: Run) -> str:
    return f"{r.spec.name}_{r.method}_{r.backend}"


def write_log(r: Run, out_dir: Path) -> tuple[Path, Path]:
    """Write `<spec>_<method>_<backend>.csv` (commented header with columns and units)
    and a `.npz` with the same arrays; return both paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = out_dir / log_stem(r)
    moving = r.xd_dot is not None
    cols = log_columns(r.spec, moving)
    table = np.column_stack([r.t, r.q, r.dq, r.tau, r.xd, r.diag, r.state, r.status, r.failed,
                             *([r.xd_dot] if moving else []), *([r.contact] if r.contact is not None else [])])
    if r.plant is not None:  # q, dq are then the measurement; the plant's own columns follow
        from tankctl.tools.sim.plant.accounting import log_columns as plant_columns

        extra, extra_table = plant_columns(r)
        cols, table = cols + extra, np.column_stack([table, extra_table])
    header = [
        f"tankctl closed-loop run: spec {r.spec.name} (sha256 {r.spec.sha256[:16]}), method {r.method}, "
        f"backend {r.backend}",
        f"MuJoCo RK4, dt = {r.spec.sample_time_s} s, zero-order hold; one row per control sample; "
        f"diag columns follow diag_layout (storage = S at this sample)",
        *([] if r.plant is None else [f"plant: {r.plant.source}; q, dq = the controller's measurement; "
                                      "W_* = work into the robot up to this sample"]),
        "columns (unit): " + ", ".join(f"{c} ({u})" for c, u in cols),
    ]
    csv = stem.with_suffix(".csv")
    with csv.open("w") as fh:
        fh.write("".join(f"# {line}\n" for line in header))
        fh.write(",".join(c for c, _ in cols) + "\n")
        np.savetxt(fh, table, delimiter=",", fmt="%.17g")
    npz = stem.with_suffix(".npz")
    extra = {} if r.plant is None else {"plant": table[:, len(log_columns(r.spec, moving)):]}
    if moving:
        extra["xd_dot"] = r.xd_dot
    if r.contact is not None:
        extra["contact"] = r.contact
    np.savez_compressed(npz, t=r.t, q=r.q, dq=r.dq, tau=r.tau, xd=r.xd, diag=r.diag, state=r.state,
                        status=r.status, failed=r.failed, columns=np.array([c for c, _ in cols]),
                        units=np.array([u for _, u in cols]), wall_s=r.wall_s, **extra)
    return csv, npz
