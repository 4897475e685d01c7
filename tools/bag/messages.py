"""The bag's message types: ROS 2's standard ones (sensor_msgs/JointState,
geometry_msgs/WrenchStamped) from rosbags' Humble typestore, and the project's own
`tankctl_msgs/msg/Diag`, one field per diag slot of the spec (tools/docs/control-step.md's
diag names, lower-cased as ROS 2 field names must be: `V_barrier` -> `v_barrier`), float64 or
float64[N]. Its definition is carried in the bag, so any reader decodes it."""

from __future__ import annotations

from rosbags.typesys import Stores, get_typestore, get_types_from_msg

from tankctl.errors import TankctlError
from tankctl.spec.model import Spec, diag_layout

DIAG_TYPE = "tankctl_msgs/msg/Diag"


def field_name(slot_name: str) -> str:
    """A diag slot's name as a ROS 2 field name (lower case)."""
    return slot_name.lower()


def diag_msgdef(spec: Spec) -> str:
    """The .msg text of the spec's Diag: its header, then the diag slots in layout order."""
    lines = ["std_msgs/Header header", "int32 status  # the step's status (0 ok)"]
    seen: set[str] = set()
    for s in diag_layout(spec):
        name = field_name(s.name)
        if name in seen:  # task names are unique ignoring case, so this is a layout bug
            raise TankctlError(f"diag slot {s.name!r}: its ROS 2 field name {name!r} is taken")
        seen.add(name)
        kind = "float64" if s.size == 1 else f"float64[{s.size}]"
        lines.append(f"{kind} {name}  # [{s.unit}] {s.doc}")
    return "\n".join(lines) + "\n"


def typestore(spec: Spec):
    """ROS 2 Humble's types plus the spec's Diag (a typestore of its own per spec)."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(diag_msgdef(spec), DIAG_TYPE))
    return store
