"""A run as a rosbag2 folder with MCAP storage (`simulate --bag`), stamped in simulation time:

- `/joint_states` (sensor_msgs/msg/JointState): the robot's joint names, q [rad or m],
  dq [rad/s or m/s], effort = the commanded torque [Nm or N] of that sample;
- `/tankctl/diag` (tankctl_msgs/msg/Diag, tools/bag/messages.py): the step's status and every
  diag slot (S, the tank, alpha, sigma, the task errors, the limits' activity ...);
- `/tf` (tf2_msgs/msg/TFMessage, parent `world`): every sample, each task frame and each frame
  task's commanded set-point as `NAME_setpoint` (a position task's set-point: the point whose
  task coordinates are x_d, the other coordinates the frame's own; an orientation task's:
  R_d at the frame's position); every LINK_STRIDE-th sample also every link of the model,
  for a 3-D view;
- `/robot_description` (std_msgs/msg/String, once at t = 0): the robot's URDF, when the
  robot came from one;
- `/tankctl/contact` (geometry_msgs/msg/WrenchStamped, frame `world`: world axes, acting at the
  scene's probe): the table's force on the probe, with a scene only.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
from rosbags.rosbag2 import StoragePlugin, Writer

from tankctl.spec.load import robot_for
from tankctl.spec.model import diag_layout
from tankctl.tools.sim.record import Run

from .messages import DIAG_TYPE, field_name, typestore

LINK_STRIDE = 10  # every link's transform at 1/10 of the samples (100 Hz at 1 kHz): enough to watch
JOINT_STATES = "/joint_states"
DIAG_TOPIC = "/tankctl/diag"
CONTACT_TOPIC = "/tankctl/contact"


def stamp_ns(t_s: float) -> int:
    """Simulation time [s] as integer nanoseconds (rounded: 1 ms samples stay exact)."""
    return int(round(t_s * 1e9))


def _time(store, ns: int):
    Time = store.types["builtin_interfaces/msg/Time"]
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def write_bag(r: Run, path: Path) -> tuple[Path, float]:
    """Write `r` as the rosbag2 folder `path` (replaced if it exists); (path, wall seconds)."""
    wall0 = time.perf_counter()
    path = Path(path)
    if path.exists():
        shutil.rmtree(path)
    spec = r.spec
    store = typestore(spec)
    T = store.types
    names = list(robot_for(spec.robot).joint_names)
    slots = diag_layout(spec)
    diag = np.asarray(r.diag, dtype=np.float64)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        js = w.add_connection(JOINT_STATES, "sensor_msgs/msg/JointState", typestore=store)
        dg = w.add_connection(DIAG_TOPIC, DIAG_TYPE, typestore=store)
        ct = (w.add_connection(CONTACT_TOPIC, "geometry_msgs/msg/WrenchStamped", typestore=store)
              if r.contact is not None else None)
        tf = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=store)
        robot = robot_for(spec.robot)
        if str(robot.source).endswith(".urdf") and Path(robot.source).is_file():
            desc = w.add_connection("/robot_description", "std_msgs/msg/String", typestore=store)
            w.write(desc, stamp_ns(float(r.t[0])), store.serialize_cdr(
                T["std_msgs/msg/String"](data=Path(robot.source).read_text()), "std_msgs/msg/String"))
        frames = _Frames(spec, robot)
        for k, t_s in enumerate(r.t):
            ns = stamp_ns(float(t_s))
            header = T["std_msgs/msg/Header"](stamp=_time(store, ns), frame_id="")
            w.write(tf, ns, store.serialize_cdr(frames.message(store, ns, r.q[k], r.xd[k], k % LINK_STRIDE == 0),
                                                "tf2_msgs/msg/TFMessage"))
            msg = T["sensor_msgs/msg/JointState"](header=header, name=names, position=np.ascontiguousarray(r.q[k]),
                                                  velocity=np.ascontiguousarray(r.dq[k]),
                                                  effort=np.ascontiguousarray(r.tau[k]))
            w.write(js, ns, store.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
            fields = {field_name(s.name): (float(diag[k, s.offset]) if s.size == 1
                                           else np.ascontiguousarray(diag[k, s.offset:s.offset + s.size]))
                      for s in slots}
            w.write(dg, ns, store.serialize_cdr(T[DIAG_TYPE](header=header, status=int(r.status[k]), **fields),
                                                DIAG_TYPE))
            if ct is not None:
                V3 = T["geometry_msgs/msg/Vector3"]
                f = r.contact[k]
                wrench = T["geometry_msgs/msg/Wrench"](force=V3(x=float(f[0]), y=float(f[1]), z=float(f[2])),
                                                       torque=V3(x=0.0, y=0.0, z=0.0))
                hdr = T["std_msgs/msg/Header"](stamp=_time(store, ns), frame_id="world")  # world axes, at the probe
                w.write(ct, ns, store.serialize_cdr(T["geometry_msgs/msg/WrenchStamped"](header=hdr, wrench=wrench),
                                                    "geometry_msgs/msg/WrenchStamped"))
    return path, time.perf_counter() - wall0


class _Frames:
    """The transforms of one sample: the task frames, the set-points, and (some samples) the links."""

    def __init__(self, spec, robot):
        from tankctl.spec.model import xd_layout

        self.spec, self.robot = spec, robot
        self.data = robot.model.createData()
        self.task_frames = sorted({t.frame for t in spec.tasks if t.frame})
        self.links = [f.name for f in robot.model.frames if f.type == pin.FrameType.BODY and f.name != "world"]
        self.slots = {s.name: s for s in xd_layout(spec)}

    def message(self, store, ns: int, q, xd, links: bool):
        T = store.types
        model, data = self.robot.model, self.data
        pin.framesForwardKinematics(model, data, np.asarray(q, dtype=float))
        poses = {name: data.oMf[self.robot.frame_id(name)] for name in
                 (self.task_frames + ([n for n in self.links if n not in self.task_frames] if links else []))}
        items = [(name, np.asarray(M.translation), np.asarray(M.rotation)) for name, M in poses.items()]
        for t in self.spec.tasks:
            if t.type == "joint":
                continue
            s = self.slots[t.name]
            M = poses[t.frame]
            p, R = np.asarray(M.translation), np.asarray(M.rotation)
            x_d = np.asarray(xd[s.offset:s.offset + s.size], dtype=float)
            if t.type == "position":  # the frame's point moved so that its task coordinates are x_d
                A = np.asarray(t.axes, dtype=float)
                items.append((f"{t.name}_setpoint", p + np.linalg.pinv(A) @ (x_d - A @ p), R))
            else:
                items.append((f"{t.name}_setpoint", p, x_d.reshape(3, 3)))
        stamp = _time(store, ns)
        V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        out = []
        for name, p, R in items:
            qx, qy, qz, qw = pin.Quaternion(R).coeffs()  # Eigen's order: x, y, z, w
            out.append(T["geometry_msgs/msg/TransformStamped"](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="world"), child_frame_id=name,
                transform=T["geometry_msgs/msg/Transform"](translation=V3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                                           rotation=Q(x=float(qx), y=float(qy), z=float(qz),
                                                                      w=float(qw)))))
        return T["tf2_msgs/msg/TFMessage"](transforms=out)
