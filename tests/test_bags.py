"""rosbag2 logs (tools/bag): `simulate --bag` writes what `rosbags` reads back field for field,
and `tankctl replay` runs a recorded log through a controller.

- the bag of a `simulate` run, read with rosbags' own reader: every /joint_states message is
  the CSV's q, dq and commanded torque exactly, stamped at the CSV's t in nanoseconds, every
  /tankctl/diag message carries the diag by name (its definition is in the bag), /tf has the
  task frames (Pinocchio's FK) and set-points (task coordinates = x_d), and the URDF is in
  /robot_description;
- a bag the test writes itself with rosbags' writer, laid out as a Franka ROS 2 stack records
  it (`/franka/joint_states`, the arm's joints plus the fingers in another order, a wall-clock
  nanosecond stamp, sqlite3 storage), replayed: the controller's torque equals what it
  commanded in `simulate` on the same states (1e-9 relative; dt from integer stamps);
- a bag with a missing joint, a bad topic, stamps that go back, or NaN: one line, exit 2.
"""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

from tankctl.cli import main
from tankctl.spec.load import load_spec, robot_for
from tankctl.spec.model import diag_layout
from tankctl.tools.sim.loop import run

WALL_NS = 1_766_000_000_123_456_789  # a recording's wall-clock start [ns]


def test_simulate_bag_reads_back_field_for_field(bridge, tmp_path):
    out = tmp_path / "sim"
    assert main(["simulate", "--method", "proposed", "--duration", "2.3", "--bag", "--out", str(out)]) == 0
    log = np.load(out / "panda_paper_proposed_generated.npz", allow_pickle=True)
    spec = load_spec("panda_paper")
    names = list(robot_for(spec.robot).joint_names)
    bag = out / "panda_paper_proposed_generated_bag"
    assert (bag / "metadata.yaml").is_file() and any(p.suffix == ".mcap" for p in bag.iterdir())
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {"/joint_states": "sensor_msgs/msg/JointState", "/tankctl/diag": "tankctl_msgs/msg/Diag",
                          "/tf": "tf2_msgs/msg/TFMessage", "/robot_description": "std_msgs/msg/String"}
        js = [(ns, reader.deserialize(raw, c.msgtype)) for c, ns, raw in reader.messages()
              if c.topic == "/joint_states"]
        dg = [reader.deserialize(raw, c.msgtype) for c, ns, raw in reader.messages() if c.topic == "/tankctl/diag"]
        tf = [reader.deserialize(raw, c.msgtype) for c, ns, raw in reader.messages() if c.topic == "/tf"]
        desc = [reader.deserialize(raw, c.msgtype) for c, ns, raw in reader.messages()
                if c.topic == "/robot_description"]
    assert len(desc) == 1 and "<robot" in desc[0].data and len(tf) == 2300
    _check_frames(spec, log, tf)
    assert len(js) == len(dg) == len(log["t"]) == 2300
    for k in (0, 1, 1999, 2000, 2299):
        ns, m = js[k]
        assert ns == round(log["t"][k] * 1e9) and m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == ns
        assert list(m.name) == names
        assert np.array_equal(m.position, log["q"][k]) and np.array_equal(m.velocity, log["dq"][k])
        assert np.array_equal(m.effort, log["tau"][k])
        for s in diag_layout(spec):
            got = getattr(dg[k], s.name.lower())
            want = log["diag"][k, s.offset:s.offset + s.size]
            assert np.array_equal(np.atleast_1d(got), want), s.name
        assert dg[k].status == log["status"][k]


def _check_frames(spec, log, tf):
    """The TCP's transform is Pinocchio's FK of the logged q; x1's set-point frame has task
    coordinates x_d (the commanded set-point, after the step at 2 s); every link at 100 Hz."""
    import pinocchio as pin

    from tankctl.spec.model import xd_layout

    robot = robot_for(spec.robot)
    data = robot.model.createData()
    x1 = next(s for s in xd_layout(spec) if s.name == "x1")
    A = np.asarray(spec.tasks[0].axes)
    for k in (0, 2100):
        pin.framesForwardKinematics(robot.model, data, log["q"][k])
        by = {t.child_frame_id: t.transform for t in tf[k].transforms}
        tcp = by["panda_hand_tcp"].translation
        assert np.allclose([tcp.x, tcp.y, tcp.z], data.oMf[robot.frame_id("panda_hand_tcp")].translation, atol=1e-12)
        sp = by["x1_setpoint"].translation
        assert np.allclose(A @ [sp.x, sp.y, sp.z], log["xd"][k, x1.offset:x1.offset + x1.size], atol=1e-12)
        assert ("panda_link3" in by) == (k % 10 == 0)
    assert "panda_link3" not in {t.child_frame_id for t in tf[2101].transforms}


def _franka_bag(path, spec, r, storage_mcap=False, drop=None, topic="/franka/joint_states", edit=None):
    """A bag as a Franka ROS 2 stack records it, from the run `r`'s states and torques."""
    arm = list(robot_for(spec.robot).joint_names)
    names = ["fr3_finger_joint1", "fr3_finger_joint2"] + arm[::-1]  # not the spec's order
    if drop:
        names.remove(drop)
    idx = [arm.index(n) if n in arm else None for n in names]
    messages = []
    for k in range(len(r.t)):
        ns = WALL_NS + round(r.t[k] * 1e9)  # received in order; the header's stamp may be edited
        stamp = edit(k, ns) if edit and edit(-1, 0) != "nan" else ns
        pos = np.array([0.02 if i is None else r.q[k, i] for i in idx])
        vel = np.array([0.0 if i is None else r.dq[k, i] for i in idx])
        eff = np.array([0.0 if i is None else r.tau[k, i] for i in idx])
        if edit and k == 5 and edit(-1, 0) == "nan":
            pos[3] = np.nan
        messages.append((ns, names, pos, vel, eff, stamp))
    return _bag_of(path, messages, topic, storage_mcap)


@pytest.fixture(scope="module")
def fr3_run(bridge):
    spec = load_spec("fr3_paper")
    return spec, run(spec, "generated", duration=1.5, progress=False)


def test_replay_of_a_franka_stacks_bag_reproduces_the_controller(fr3_run, tmp_path, capsys):
    spec, r = fr3_run
    bag = _franka_bag(tmp_path / "franka_bag", spec, r)
    out = tmp_path / "replay"
    assert main(["replay", str(bag), "fr3_paper", "--topic", "/franka/joint_states", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Largest difference:" in text and "Every step returned OK." in text
    data = np.loadtxt(out / "replay.csv", delimiter=",", skiprows=1)
    n = spec.n
    tau, effort = data[:, 1:1 + n], data[:, 1 + n:1 + 2 * n]
    assert np.array_equal(effort, r.tau)
    assert np.abs(tau - r.tau).max() <= 1e-9 * np.abs(r.tau).max()
    assert (out / "replay.png").is_file() and (out / "replay.md").is_file()


@pytest.mark.parametrize("case,fragment", [
    ("missing joint", "joint 'fr3_joint7' of the spec's robot is not in the bag's joint states"),
    ("bad topic", "--topic '/joint_states' is not valid; expected a sensor_msgs/msg/JointState topic of the bag: "
                  "/franka/joint_states"),
    ("stamps go back", "message 7 is stamped"),
    ("nan", "message 5 has position nan for joint"),
    ("bad map", "--joint-map 'fr3_joint1' is not valid; expected bag_joint=spec_joint pairs"),
])
def test_a_bad_bag_is_one_line(case, fragment, fr3_run, tmp_path, capsys):
    spec, r = fr3_run
    short = type(r)(r.spec, r.backend, r.t[:20], r.q[:20], r.dq[:20], r.xd[:20], r.tau[:20], r.diag[:20],
                    r.status[:20], r.failed[:20], r.state[:20])
    edit = {"stamps go back": lambda k, ns: ns - 5_000_000 if k == 7 else (0 if k == -1 else ns),
            "nan": lambda k, ns: "nan" if k == -1 else ns}.get(case)
    bag = _franka_bag(tmp_path / "b", spec, short, storage_mcap=True, drop="fr3_joint7" if case == "missing joint" else None,
                      edit=edit)
    args = ["replay", str(bag), "fr3_paper", "--out", str(tmp_path / "o")]
    if case != "bad topic":
        args += ["--topic", "/franka/joint_states"]
    if case == "bad map":
        args += ["--joint-map", "fr3_joint1"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err


def test_the_foxglove_layout_plots_fields_the_bag_has(bridge, tmp_path):
    """Every plotted message path of the shipped layout names a topic of the bag and a field
    of its message definition (with the index inside the field's size), so the layout opens on
    the bag; the Franka-limits spec's torque bounds are its reference lines."""
    import json

    from tankctl.spec.load import parse_spec
    from tankctl.tools.bag.foxglove import write_layout
    from tankctl.tools.bag.write import write_bag

    base = load_spec("panda_paper")
    spec = parse_spec({**base.raw, "limits": {"preset": "franka"}})
    r = run(spec, "generated", duration=0.05, progress=False)
    bag, _ = write_bag(r, tmp_path / "bag")
    lay = json.loads(write_layout(spec, bag).read_text())
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = {c.topic: c for c in reader.connections}
        first = {}
        for c, _, raw in reader.messages():
            first.setdefault(c.topic, reader.deserialize(raw, c.msgtype))
    paths = [p["value"] for cfg in lay["configById"].values() for p in cfg.get("paths", [])]
    assert len(paths) >= 4 + spec.n
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in conns, path
        name, _, index = field.partition("[")
        value = getattr(first[topic], name)
        if index:
            assert int(index.rstrip("]")) < len(value), path
    assert {ln["value"] for ln in lay["configById"]["Plot!torque"]["referenceLines"]} == {87.0, 12.0, -87.0, -12.0}
    assert "/robot_description" in conns and "/tf" in conns


def _bag_of(path, messages, topic="/joint_states", mcap=False):
    """A rosbag2 (sqlite3, or MCAP) with JointState messages on `topic`, given as (receive ns,
    names, position, velocity, effort[, header stamp ns])."""
    from rosbags.rosbag2 import StoragePlugin

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3) as w:
        conn = w.add_connection(topic, "sensor_msgs/msg/JointState", typestore=store)
        for ns, names, pos, vel, eff, *stamp in messages:
            st = stamp[0] if stamp else ns
            hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=st // 10**9, nanosec=st % 10**9),
                                           frame_id="")
            msg = T["sensor_msgs/msg/JointState"](header=hdr, name=names, position=np.asarray(pos, float),
                                                  velocity=np.asarray(vel, float), effort=np.asarray(eff, float))
            w.write(conn, ns, store.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    return path


def test_replay_remaps_each_message_and_skips_another_publishers(fr3_run, tmp_path, capsys):
    """Messages whose joint order changes are mapped each by its own names; a gripper's
    JointState on the same topic is left out (and counted); the result is the run's torque."""
    spec, r = fr3_run
    arm = list(robot_for(spec.robot).joint_names)
    msgs = []
    for k in range(40):
        ns = WALL_NS + k * 1_000_000
        order = list(range(7)) if k % 2 else list(range(6, -1, -1))  # every other message reversed
        msgs.append((ns, [arm[i] for i in order], r.q[k, order], r.dq[k, order], r.tau[k, order]))
        if k % 10 == 0:  # the gripper publishes on the same topic, in between
            msgs.append((ns + 500_000, ["fr3_finger_joint1", "fr3_finger_joint2"], [0.02, 0.02], [0.0, 0.0], [0.0, 0.0]))
    bag = _bag_of(tmp_path / "mixed", msgs)
    out = tmp_path / "o"
    assert main(["replay", str(bag), "fr3_paper", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 messages on /joint_states without all the spec's joints" in text
    data = np.loadtxt(out / "replay.csv", delimiter=",", skiprows=1)
    assert np.abs(data[:, 1:8] - r.tau[:40]).max() <= 1e-9 * np.abs(r.tau).max()


@pytest.mark.parametrize("case,fragment", [
    ("map to a non-joint", "--joint-map fr3_joint2=fr3_jiont2: 'fr3_jiont2' is not valid; expected a joint of the "
                           "spec's robot"),
    ("map twice", "--joint-map: 'fr3_joint1' is the target of two bag joints"),
    ("no velocity", "message 0 has 0 velocity values for 7 joint names"),
    ("one message", "1 message with the spec's joints; expected at least 2"),
])
def test_bad_maps_and_short_messages_are_one_line(case, fragment, fr3_run, tmp_path, capsys):
    spec, r = fr3_run
    arm = list(robot_for(spec.robot).joint_names)
    n = 1 if case == "one message" else 3
    msgs = [(WALL_NS + k * 1_000_000, arm, r.q[k], [] if case == "no velocity" else r.dq[k], r.tau[k])
            for k in range(n)]
    bag = _bag_of(tmp_path / "b", msgs)
    args = ["replay", str(bag), "fr3_paper", "--out", str(tmp_path / "o")]
    if case == "map to a non-joint":
        args += ["--joint-map", "fr3_joint2=fr3_jiont2"]
    if case == "map twice":
        args += ["--joint-map", "fr3_joint2=fr3_joint1,fr3_joint3=fr3_joint1"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err


def test_a_layout_with_a_partial_torque_bound_is_valid_json(tmp_path):
    """Joints without a bound get no reference line (JSON has no Infinity)."""
    import json

    from tankctl.spec.load import parse_spec
    from tankctl.tools.bag.foxglove import layout

    base = load_spec("panda_paper")
    spec = parse_spec({**base.raw, "limits": {"torque": {"panda_joint2": 50.0}}})
    text = json.dumps(layout(spec), allow_nan=False)
    assert {ln["value"] for ln in json.loads(text)["configById"]["Plot!torque"]["referenceLines"]} == {50.0, -50.0}
