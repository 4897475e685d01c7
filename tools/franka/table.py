"""A table in franky-sim's MuJoCo scene (a spec's `scenario.scene`), on the server side.

The client (tankctl.tools.franka.study) places it from the spec's kinematics exactly as
`tankctl simulate` does (tankctl.tools.sim.scene.table: top `gap` below the probe's lowest
point at q0, centred under it) and passes the box to the server (`--table`). Here it is one
box geom on franky-sim's world body (added before the server starts, the way franky-sim
takes extra scene objects), touched by the FR3's own collision geometry (hand, fingers,
fingertip pads: there is no probe sphere in franky-sim's robot), with the scene's solref
and friction. Per tick of the torque motion (franky-sim's ControlMode.TORQUE, the client's
external-controller motion) `TableTap.after_tick` logs the table's force on the robot (the
sum over the table's contacts of mj_contactForce, world frame) and, `removed_at` after that
motion's first tick, takes the table out (conaffinity and contype 0).

The log is CSV: `tick, t_s, fx_N, fy_N, fz_N` per torque tick (t_s from the motion's first
tick, 1 ms per tick), written as it goes. franky-sim's protocol state has no external
wrench (its O_F_ext_hat_K is never set), so this log is how the force reaches the client.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GEOM = "tankctl_table"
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


def _num(values) -> str:
    return " ".join(f"{float(x):.17g}" for x in values)


def add_table(sim, box: TableBox) -> None:
    """The table geom on franky-sim's world body (before the server starts)."""
    ET.SubElement(sim.worldbody, "geom", name=GEOM, type="box", pos=_num(box.centre_m), size=_num(box.half_m),
                  solref=_num((box.timeconst_s, box.dampratio)), friction=_num((box.friction, 0.005, 0.0001)),
                  condim="3" if box.friction > 0 else "1", rgba="0.55 0.45 0.35 1")


class TableTap:
    """Per-tick force log and removal (module docstring)."""

    def __init__(self, sim, server, box: TableBox, log_path: Path):
        import mujoco
        from franky_sim.franka_robot_server import ControlMode

        self.mj, self.sim, self.server, self.box = mujoco, sim, server, box
        self.torque = ControlMode.TORQUE
        self.geom = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, GEOM)
        self.tick, self.removed = 0, False
        self.log = Path(log_path).open("w")
        self.log.write("tick,t_s,fx_N,fy_N,fz_N\n")
        self._f6 = np.zeros(6)

    def _in_torque_motion(self) -> bool:
        # franky-sim 1.0.4 (pinned) keeps the control mode private
        return any(getattr(rs, "_FrankaRobotServer__control_mode", None) == self.torque
                   for rs in self.server.robot_servers)

    def force(self) -> np.ndarray:
        """(3,) the table's force on the robot, world frame [N] (geom2 is pushed along the normal)."""
        m, d, total = self.sim.model, self.sim.data, np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            if self.geom not in (c.geom1, c.geom2):
                continue
            self.mj.mj_contactForce(m, d, i, self._f6)
            world = np.asarray(c.frame).reshape(3, 3).T @ self._f6[:3]
            total += world if c.geom1 == self.geom else -world
        return total

    def after_tick(self) -> None:
        if not self._in_torque_motion():
            return
        t = self.tick * TICK_S
        f = self.force()
        self.log.write(f"{self.tick},{t:.6f},{f[0]:.17g},{f[1]:.17g},{f[2]:.17g}\n")
        self.tick += 1
        if not self.removed and self.box.removed_at_s is not None and self.tick * TICK_S >= self.box.removed_at_s - 1e-9:
            self.sim.model.geom_conaffinity[self.geom] = 0
            self.sim.model.geom_contype[self.geom] = 0
            self.sim.model.geom_rgba[self.geom, 3] = 0.15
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
