"""A table in franky-sim's MuJoCo scene (a spec's `scenario.scene`), on the server side.

The client (tankctl.tools.franka.study) places it from the spec's kinematics exactly as
`tankctl simulate` does (tankctl.tools.sim.scene.table: top `gap` below the probe's lowest
point at q0, centred under it) and passes the box to the server (`--table`). Here it is one
box geom on franky-sim's world body (tankctl.tools.sim.scene.table's, added before the
server starts, the way franky-sim takes extra scene objects), touched by the FR3's own
collision geometry (hand, fingers, fingertip pads: there is no probe sphere in franky-sim's
robot), with the scene's solref and friction. Per tick of the torque motion (franky-sim's ControlMode.TORQUE, the client's
external-controller motion) `TableTap.after_tick` logs the table's force on the robot (the
sum over the table's contacts of mj_contactForce, world frame) and, `removed_at` after that
motion's first tick, takes the table out (`set_present`, as `tankctl simulate` does).

The log is CSV: `tick, t_s, fx_N, fy_N, fz_N` per torque tick (t_s from the motion's first
tick, 1 ms per tick), written as it goes. franky-sim's protocol state has no external
wrench (its O_F_ext_hat_K is never set), so this log is how the force reaches the client.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tankctl.tools.sim.scene.table import TABLE, force_on, set_present, table_geom

TICK_S = 0.001  # franky-sim steps 1 ms per tick


@dataclass(frozen=True)
class TableBox:
    centre_m: tuple[float, float, float]  # world (robot base) frame
    half_m: tuple[float, float, float]
    timeconst_s: float
    dampratio: float
    friction: float
    removed_at_s: float | None  # after the torque motion's first tick

    def args(self) -> list[str]:
        """The server's command-line arguments for this table."""
        out = ["--table", *(repr(float(x)) for x in (*self.centre_m, *self.half_m)),
               "--table-solref", repr(float(self.timeconst_s)), repr(float(self.dampratio)),
               "--table-friction", repr(float(self.friction))]
        if self.removed_at_s is not None:
            out += ["--table-removed-at", repr(float(self.removed_at_s))]
        return out


def add_table(sim, box: TableBox) -> None:
    """The table geom on franky-sim's world body (before the server starts)."""
    sim.worldbody.append(ET.fromstring(table_geom(box.centre_m, box.half_m, box.timeconst_s, box.dampratio,
                                                  box.friction)))


class TableTap:
    """Per-tick force log and removal (module docstring)."""

    def __init__(self, sim, server, box: TableBox, log_path: Path):
        import mujoco
        from franky_sim.franka_robot_server import ControlMode

        self.mj, self.sim, self.server, self.box = mujoco, sim, server, box
        self.torque = ControlMode.TORQUE
        self.geom = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, TABLE)
        self.tick, self.removed = 0, False
        self.log = Path(log_path).open("w")
        self.log.write("tick,t_s,fx_N,fy_N,fz_N\n")

    def _in_torque_motion(self) -> bool:
        # franky-sim 1.0.4 (pinned) keeps the control mode private
        return any(getattr(rs, "_FrankaRobotServer__control_mode", None) == self.torque
                   for rs in self.server.robot_servers)

    def after_tick(self) -> None:
        if not self._in_torque_motion():
            return
        t = self.tick * TICK_S
        f = force_on(self.sim.model, self.sim.data, self.geom)
        self.log.write(f"{self.tick},{t:.6f},{f[0]:.17g},{f[1]:.17g},{f[2]:.17g}\n")
        self.tick += 1
        if not self.removed and self.box.removed_at_s is not None and self.tick * TICK_S >= self.box.removed_at_s - 1e-9:
            set_present(self.sim.model, False)
            self.removed = True

    def close(self) -> None:
        self.log.close()


def read_log(path: Path, n: int) -> np.ndarray:
    """(n, 3) the logged force per torque tick [N], zero-padded past the log's end."""
    out = np.zeros((n, 3))
    path = Path(path)
    if not path.exists():
        return out
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if rows.size:
        k = rows[:, 0].astype(int)
        keep = k < n
        out[k[keep]] = rows[keep, 2:5]
    return out
