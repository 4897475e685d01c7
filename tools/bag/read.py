"""Joint states from a recorded rosbag2 folder (sqlite3 or MCAP storage), mapped onto a
spec's robot: `(t [s] from the first stamp, q, dq, effort or None)` in the spec's joint order.

The joint states' own header stamps are used (the recording's time), falling back to the
bag's receive time where a stamp is zero. Every problem is one line: a topic that is not in
the bag (naming the JointState topics that are), a joint the map cannot place, stamps that
do not increase, non-finite values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tankctl.errors import TankctlError

JOINT_STATE = "sensor_msgs/msg/JointState"


@dataclass(frozen=True)
class Recording:
    t: np.ndarray  # (N,) [s], from the first message
    q: np.ndarray  # (N, n) [rad or m], the spec's joint order
    dq: np.ndarray  # (N, n)
    effort: np.ndarray | None  # (N, n) the recorded effort [Nm or N], None if the bag has none
    topic: str
    stamps_ns: np.ndarray  # (N,) int64, the messages' stamps [ns] (t is (stamps - stamps[0]) 1e-9)
    skipped: int = 0  # messages on the topic without all the spec's joints (another publisher's), left out
    unused: tuple[str, ...] = ()  # the bag's joints that no spec joint took (fingers, another arm's extra joint)

    @property
    def dt(self) -> np.ndarray:
        """(N,) the interval to the next sample [s] from the integer stamps (the last repeats the one before)."""
        d = np.diff(self.stamps_ns) * 1e-9
        return np.append(d, d[-1]) if len(d) else np.array([np.nan])


def parse_joint_map(text: str | None) -> dict[str, str]:
    """`--joint-map bag_name=spec_name,...` as {bag name: spec name}."""
    if not text:
        return {}
    out = {}
    for item in (i for i in text.split(",") if i.strip()):  # a trailing comma is fine
        a, sep, b = item.partition("=")
        if not sep or not a.strip() or not b.strip():
            raise TankctlError(f"--joint-map {text!r} is not valid; expected bag_joint=spec_joint pairs separated "
                               "by commas")
        out[a.strip()] = b.strip()
    return out


def check_joint_map(joint_map: dict[str, str], joint_names: list[str]) -> None:
    """Every target is one of the spec's joints, and no two bag joints map onto one."""
    for bag_name, spec_name in joint_map.items():
        if spec_name not in joint_names:
            raise TankctlError(f"--joint-map {bag_name}={spec_name}: {spec_name!r} is not valid; expected a joint "
                               f"of the spec's robot: {', '.join(joint_names)}")
    targets = list(joint_map.values())
    twice = sorted({t for t in targets if targets.count(t) > 1})
    if twice:
        raise TankctlError(f"--joint-map: {twice[0]!r} is the target of two bag joints; expected each spec joint "
                           "at most once")


def read_joint_states(bag: Path, joint_names: list[str], topic: str = "/joint_states",
                      joint_map: dict[str, str] | None = None) -> Recording:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = Path(bag)
    if not (bag / "metadata.yaml").is_file():
        raise TankctlError(f"{str(bag)!r} is not valid; expected a rosbag2 folder (with metadata.yaml)")
    joint_map = joint_map or {}
    check_joint_map(joint_map, joint_names)
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # a damaged bag: rosbags' own error, in one line
        raise TankctlError(f"{str(bag)!r}: cannot read it as a rosbag2 ({type(exc).__name__}: {exc})") from None
    try:
        states = sorted({c.topic for c in reader.connections if c.msgtype == JOINT_STATE})
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns or conns[0].msgtype != JOINT_STATE:
            raise TankctlError(f"--topic {topic!r} is not valid; expected a {JOINT_STATE} topic of the bag: "
                               + (", ".join(states) or "it has none"))
        stamps, rows = [], []
        names, order, skipped, first_error, unused = None, None, 0, None, ()
        for conn, ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if list(msg.name) != names:  # each message names its joints: a new list is mapped again
                names = list(msg.name)
                try:
                    order = _order(names, joint_names, joint_map)
                    if not rows:
                        unused = tuple(n for i, n in enumerate(names) if i not in set(order.tolist()))
                except TankctlError as exc:  # e.g. a gripper's states on the same topic: skipped
                    order, first_error = None, first_error or exc
            if order is None:
                skipped += 1
                continue
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            stamps.append(stamp or ns)
            k = len(rows)
            if len(msg.position) != len(names) or len(msg.velocity) != len(names):
                what = "position" if len(msg.position) != len(names) else "velocity"
                raise TankctlError(f"{topic}: message {k} has {len(getattr(msg, what))} {what} values for "
                                   f"{len(names)} joint names; expected one per joint (a replay needs q and dq)")
            eff = np.asarray(msg.effort, float)[order] if len(msg.effort) == len(names) else None
            rows.append((np.asarray(msg.position, float)[order], np.asarray(msg.velocity, float)[order], eff))
    finally:
        reader.close()
    if not rows:
        if first_error is not None:
            raise first_error
        raise TankctlError(f"--topic {topic!r}: the bag has no messages on it")
    if len(rows) < 2:
        raise TankctlError(f"{topic}: 1 message with the spec's joints; expected at least 2 (a replay needs a "
                           "sample interval)")
    stamps = np.asarray(stamps, dtype=np.int64)
    bad = np.nonzero(np.diff(stamps) <= 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise TankctlError(f"{topic}: message {k} is stamped {stamps[k]} ns, not after message {k - 1} "
                           f"({stamps[k - 1]} ns); expected increasing stamps")
    q = np.array([r[0] for r in rows])
    dq = np.array([r[1] for r in rows])
    for what, a in (("position", q), ("velocity", dq)):
        if not np.all(np.isfinite(a)):
            k, j = np.argwhere(~np.isfinite(a))[0]
            raise TankctlError(f"{topic}: message {k} has {what} {float(a[k, j])!r} for joint {joint_names[j]}; "
                               "expected finite values (a replay needs q and dq at every sample)")
    effort = None if any(r[2] is None for r in rows) else np.array([r[2] for r in rows])
    return Recording((stamps - stamps[0]) * 1e-9, q, dq, effort, topic, stamps, skipped, unused)


def _order(bag_names: list[str], joint_names: list[str], joint_map: dict[str, str]) -> np.ndarray:
    """Index into the bag's arrays of each spec joint; a spec joint nobody provides is an error."""
    mapped = [joint_map.get(b, b) for b in bag_names]
    out = []
    for name in joint_names:
        if name not in mapped:
            raise TankctlError(f"joint {name!r} of the spec's robot is not in the bag's joint states "
                               f"({', '.join(bag_names)}); map it with --joint-map BAG_NAME={name}")
        out.append(mapped.index(name))
    return np.asarray(out)
