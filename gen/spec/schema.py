"""JSON Schema of the task spec (YAML). The spec reference in the docs is generated from it."""

from __future__ import annotations

from .scene import SCENE_SCHEMA
from .trajectory import TRAJECTORY_SCHEMA

_number = {"type": "number"}
_vec3 = {"type": "array", "items": _number, "minItems": 3, "maxItems": 3}
# a rotational inertia: its 6 entries xx, xy, xz, yy, yz, zz, or 3 principal moments
_inertia = {"anyOf": [{"type": "array", "items": _number, "minItems": 6, "maxItems": 6}, _vec3]}
_gain = {
    "description": "scalar (times identity), per-axis list (diagonal), or full m x m matrix",
    "anyOf": [
        {"type": "number"},
        {"type": "array", "items": {"type": "number"}, "minItems": 1},
        {"type": "array", "items": {"type": "array", "items": {"type": "number"}}, "minItems": 1},
    ],
}
_axis_name = {"enum": ["x", "y", "z"]}
NAME_MAX_LEN = 64  # controller and task names: C identifiers, and part of file names (libNAME.so)

_per_joint = {
    "description": "scalar (every joint) or one value per joint, in the order of q",
    "anyOf": [{"type": "number"}, {"type": "array", "items": {"type": "number"}, "minItems": 1}],
}

# The simulated plant (tankctl.tools.sim.plant): what differs from the controller's model.
# Read only by the simulation; the controller and its generated C do not depend on it.
PLANT_SCHEMA: dict = {
    "type": "object",
    "description": "the simulated plant, where it differs from the controller's model (default: the model itself)",
    "additionalProperties": False,
    "properties": {
        "mjcf": {"type": "string", "description": "an independently written MJCF of the same robot as the plant "
                 "(joints matched by name; its actuators disabled), instead of the model's own MuJoCo model; "
                 "refused if its kinematics or dynamics are not the model's (tools/docs/plant.md)"},
        "allow_mismatch": {"type": "boolean", "description": "accept a plant MJCF that is measurably another robot "
                           "than the model (a deliberate mismatch; the measured difference is still reported)"},
        "friction": {
            "type": "object",
            "description": "joint friction",
            "additionalProperties": False,
            "properties": {
                "coulomb": {**_per_joint, "description": "Coulomb friction torque [Nm] (MuJoCo frictionloss); " + _per_joint["description"]},
                "viscous": {**_per_joint, "description": "viscous friction [Nms/rad]; " + _per_joint["description"]},
            },
        },
        "armature": {**_per_joint, "description": "motor (reflected rotor) inertia added to the plant only [kg m^2]; " + _per_joint["description"]},
        "damping": {**_per_joint, "description": "joint damping [Nms/rad] (adds to friction.viscous); " + _per_joint["description"]},
        "joint_limits": {
            "description": "joint position limits as MuJoCo limit constraints: true = the URDF's, or {lower, upper} per joint [rad]",
            "anyOf": [
                {"type": "boolean"},
                {"type": "object", "additionalProperties": False, "required": ["lower", "upper"],
                 "properties": {"lower": {"type": "array", "items": _number}, "upper": {"type": "array", "items": _number}}},
            ],
        },
        "torque_limit": {
            "description": "bound on the torque that reaches the plant [Nm]: 'urdf' (the URDF's effort limits), or " + _per_joint["description"],
            "anyOf": [{"const": "urdf"}, *_per_joint["anyOf"]],
        },
        "torque_rate_limit": {**_number, "description": "bound on the change of the applied torque [Nm/s] (libfranka: 1000)"},
        "noise": {
            "type": "object",
            "description": "Gaussian measurement noise (seeded by plant.seed)",
            "additionalProperties": False,
            "properties": {
                "q": {**_per_joint, "description": "standard deviation on q [rad]; " + _per_joint["description"]},
                "dq": {**_per_joint, "description": "standard deviation on dq [rad/s]; " + _per_joint["description"]},
            },
        },
        "quantisation": {
            "type": "object",
            "description": "measurement resolution (after the noise): round to multiples of the step",
            "additionalProperties": False,
            "properties": {
                "q": {**_per_joint, "description": "step of q [rad]; " + _per_joint["description"]},
                "dq": {**_per_joint, "description": "step of dq [rad/s]; " + _per_joint["description"]},
            },
        },
        "delay": {"type": "integer", "description": "whole samples between the measurement and the torque it produces (>= 0, default 0)"},
        "perturbation": {**_number, "description": "each link's mass, centre of mass and principal second moments scaled by "
                         "seeded random factors in [1 - p/100, 1 + p/100] [%] (physically consistent inertias)"},
        "seed": {"type": "integer", "description": "seed of the perturbation and the noise (default 0)"},
    },
}

SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "tankctl task spec",
    "type": "object",
    "additionalProperties": False,
    "required": ["name", "robot", "method", "sample_time", "tasks", "q0"],
    "properties": {
        "name": {
            "type": "string",
            "pattern": "^[a-z][a-z0-9_]*$",
            "maxLength": NAME_MAX_LEN,
            "description": "controller name: C identifier prefix of every exported symbol",
        },
        "robot": {
            "type": "object",
            "description": "the robot model",
            "additionalProperties": False,
            "required": ["name"],
            "properties": {
                "name": {"type": "string", "description": "robot name (panda, ur5, double_pendulum, ...), path to a .urdf/.xml file, or package:<python package>/<file in it>"},
                "lock": {
                    "description": "joints fixed out of the model: list of names (at 0) or {name: value [rad or m]}",
                    "anyOf": [
                        {"type": "array", "items": {"type": "string"}},
                        {"type": "object", "additionalProperties": {"type": "number"}},
                    ],
                },
                "keep": {
                    "type": "array",
                    "items": {"type": "string"},
                    "minItems": 1,
                    "description": "the joints the controller moves; every other joint is locked, at its `lock` "
                    "value if given, else at 0 (the nearest limit if 0 is outside its range). q keeps the robot "
                    "file's joint order. For an arm on a mobile base or a humanoid",
                },
                "armature": {
                    "description": "reflected motor inertia added to M's diagonal [kg m^2, kg for prismatic]: "
                    "one number for all joints, a list in q order, or {joint: value}; default: the robot file's "
                    "(0 for URDF, `armature` of an MJCF). Real arms' drives make light wrists 10-40x heavier",
                    "anyOf": [
                        {"type": "number"},
                        {"type": "array", "items": _number},
                        {"type": "object", "additionalProperties": _number},
                    ],
                },
                "payload": {
                    "type": "object",
                    "description": "a tool or grasped object fixed in a frame: it enters M, C and g of the "
                    "generated step, and its values are the defaults of the runtime parameters payload_mass, "
                    "payload_com and payload_inertia: a pick-up or a drop is a parameter change at runtime, "
                    "paid through the tank (tools/docs/control-step.md, 'A payload')",
                    "additionalProperties": False,
                    "required": ["frame", "mass"],
                    "properties": {
                        "frame": {"type": "string", "description": "the frame it is fixed in (e.g. the flange or a TCP)"},
                        "mass": {**_number, "description": "mass [kg], >= 0"},
                        "com": {**_vec3, "description": "centre of mass in the frame [m] (default the origin)"},
                        "inertia": {**_inertia, "description": "inertia about the centre of mass in the frame's "
                                    "axes [kg m^2]: [xx, xy, xz, yy, yz, zz], or [xx, yy, zz] (principal axes along "
                                    "the frame's); default 0 (a point mass)"},
                    },
                },
                "frames": {
                    "type": "array",
                    "description": "extra named frames at an offset from a parent frame (e.g. a TCP)",
                    "items": {
                        "type": "object",
                        "additionalProperties": False,
                        "required": ["name", "parent"],
                        "properties": {
                            "name": {"type": "string", "description": "name of the new frame"},
                            "parent": {"type": "string", "description": "existing frame it is attached to"},
                            "translation": {**_vec3, "description": "offset in the parent frame [m]"},
                            "rpy_deg": {**_vec3, "description": "roll, pitch, yaw relative to the parent [deg]"},
                        },
                    },
                },
            },
        },
        "method": {"enum": ["classical", "previous", "proposed"], "description": "control law"},
        "sample_time": {"type": "number", "description": "controller sample time [s]"},
        "singular_threshold": {
            "type": "number",
            "description": "epsilon in (0, 0.5) of the singularity valve: below rho = 2 eps the hierarchy "
            "is ceded smoothly, at rho <= eps fully (default 1e-3)",
        },
        "damping_limit": {
            "anyOf": [{"type": "number"}, {"type": "null"}],
            "description": "bound in (0, 2) on each task's sampled damper ratio dt |X_ii D_i| (X_ii = J_i M^-1 J_i^T): "
            "above it the step scales that task's D down, which keeps the 1 kHz loop stable on light wrists and "
            "never adds energy; null turns it off (default 1.8)",
        },
        "q0": {"type": "array", "items": _number, "description": "initial joint configuration [rad]"},
        "limits": {
            "type": "object",
            "additionalProperties": False,
            "description": "limits the step enforces itself (tools/docs/control-step.md, 'Limits'); per-joint values: "
            "a number, a list in q order or {joint: value}; default none",
            "properties": {
                "preset": {"enum": ["franka"], "description": "start from a robot's documented values (franka: "
                           "torque 87/12 Nm, torque_rate 1000 Nm/s, barrier margin 0.1 rad; refused on a robot whose joints are "
                           "not panda_joint1..7 or fr3_joint1..7); keys given here override it"},
                "torque": {"description": "bound on |tau_j| per joint, the whole commanded torque with gravity "
                           "[Nm]; a bound below a joint's gravity torque at q0 or along the scenario is named by "
                           "check, generate and simulate (the arm cannot hold itself there)",
                           "anyOf": [_number, {"type": "array", "items": _number}, {"type": "object", "additionalProperties": _number}]},
                "torque_rate": {"description": "bound on |tau_j(k) - tau_j(k-1)| / dt per joint [Nm/s]",
                                "anyOf": [_number, {"type": "array", "items": _number}, {"type": "object", "additionalProperties": _number}]},
                "rate_policy": {"enum": ["yield", "absolute"],
                                "description": "what the torque-rate bound does when no command inside it fits what "
                                "the tank and the springs hold (the environment drives a joint along a torque the rate "
                                "box still holds): 'yield' (default) the rate bound yields to the least extra braking "
                                "that fits (diag rate_yielded), so the command never does unpaid work; 'absolute' the "
                                "rate bound holds and the unpaid work is reported (diag unaccounted)"},
                "barrier": {
                    "type": "object",
                    "additionalProperties": False,
                    "description": "passive joint-limit barrier: V = 1/2 k (margin - d)^2 within margin of a limit "
                    "(d: distance to it), damping there; outside the task hierarchy",
                    "properties": {
                        "margin": {"description": "width of the layer inside each limit [rad or m], > 0",
                                   "anyOf": [_number, {"type": "array", "items": _number}, {"type": "object", "additionalProperties": _number}]},
                        "stiffness": {"description": "k [Nm/rad or N/m], >= 0 (force at the limit: k * margin)",
                                      "anyOf": [_number, {"type": "array", "items": _number}, {"type": "object", "additionalProperties": _number}]},
                        "damping": {"description": "damping inside the layer [Nms/rad or Ns/m], >= 0",
                                    "anyOf": [_number, {"type": "array", "items": _number}, {"type": "object", "additionalProperties": _number}]},
                        "lower": {"description": "lower joint limits (default: the robot model's)",
                                  "anyOf": [{"type": "array", "items": _number}, {"type": "object", "additionalProperties": _number}]},
                        "upper": {"description": "upper joint limits (default: the robot model's)",
                                  "anyOf": [{"type": "array", "items": _number}, {"type": "object", "additionalProperties": _number}]},
                    },
                },
            },
        },
        "tank": {
            "type": "object",
            "additionalProperties": False,
            "required": ["E0", "E_min", "E_max", "delta_alpha"],
            "description": "energy tank (required for previous and proposed)",
            "properties": {
                "E0": {**_number, "description": "initial tank energy [J]"},
                "E_min": {**_number, "description": "lower tank limit [J], > 0"},
                "E_max": {**_number, "description": "overflow level [J], > E_min"},
                "delta_alpha": {**_number, "description": "valve smoothing width (15) [J], >= 0"},
                "settle": {"type": "boolean", "description": "settle each sample's exact work through the tank "
                           "(tools/docs/control-step.md, 'Settled samples'; default false)"},
                "reserve": {**_number, "description": "settled samples only: the fraction of E_min the settlements "
                            "may draw the tank below E_min (the hierarchy stays ceded there; the command brakes to "
                            "refill it), so that the sampled loop's own error is paid when the tank is spent "
                            "(tools/docs/control-step.md, 'Settled samples'; default 0.5, in [0, 1))"},
                "pays_setpoints": {"type": "boolean", "description": "energy-budget mode: every set-point move and "
                                   "the set-point velocity's damping work are paid by the tank, and a move the tank "
                                   "cannot pay waits (tools/docs/control-step.md, 'Moving set-points'; default false)"},
            },
        },
        "tasks": {
            "type": "array",
            "minItems": 1,
            "description": "ordered tasks, highest priority first; dimensions sum to n",
            "items": {
                "type": "object",
                "description": "a task: a mapping with name, type, K, D and frame (position, orientation) or joint",
                "additionalProperties": False,
                "required": ["name", "type", "K", "D"],
                "properties": {
                    "name": {"type": "string", "pattern": "^[A-Za-z][A-Za-z0-9_]*$", "maxLength": NAME_MAX_LEN, "description": "task name (an identifier; names the C layout macros)"},
                    "type": {"enum": ["position", "orientation", "joint"], "description": "task type"},
                    "frame": {"type": "string", "description": "frame of a position or orientation task"},
                    "joint": {"type": "string", "description": "joint of a joint task"},
                    "axes": {
                        "description": "position task axes (default x, y, z of the base frame): "
                        "{rotation: {axis: x|y|z, angle_deg: a}, select: [x, y, ...]} selects axes of the base frame "
                        "rotated by a about axis, or a list of explicit unit rows in the base frame",
                        "anyOf": [
                            {
                                "type": "object",
                                "additionalProperties": False,
                                "properties": {
                                    "rotation": {
                                        "type": "object",
                                        "additionalProperties": False,
                                        "required": ["axis", "angle_deg"],
                                        "properties": {"axis": _axis_name, "angle_deg": _number},
                                        "description": "rotation of the base frame about one of its axes",
                                    },
                                    "select": {"type": "array", "items": _axis_name, "minItems": 1, "maxItems": 3},
                                },
                            },
                            {"type": "array", "items": _vec3, "minItems": 1, "maxItems": 3},
                        ],
                    },
                    "K": {**_gain, "description": "stiffness [N/m, Nm/rad]; " + _gain["description"]},
                    "D": {**_gain, "description": "damping [Ns/m, Nms/rad]; " + _gain["description"]},
                    "saturation": {**_number, "description": "bound on the elastic force, per element (norm for orientation) [N or Nm]"},
                    "K_P": {**_number, "description": "previous method drift gain [1/s]"},
                    "beta": {**_number, "description": "damping refill coefficient in [0, 1] (default 0)"},
                    "force": {"type": "array", "items": _number, "description": "commanded force, one value per task "
                              "coordinate (position: N along the axes; orientation: world moment Nm; joint: Nm or N), "
                              "paid by the tank (tools/docs/control-step.md, 'Commanded forces'); the default of the "
                              "runtime parameter force_NAME"},
                    "shaping": {
                        "type": "object",
                        "additionalProperties": False,
                        "description": "set-point shaping inside the step (defaults of the runtime parameters; 0 = off)",
                        "properties": {
                            "rate_limit": {**_number, "description": "largest set-point speed [m/s, rad/s; orientation: rad/s along the geodesic]"},
                            "time_constant": {**_number, "description": "first-order filter time constant [s]"},
                        },
                    },
                },
            },
        },
        "plant": PLANT_SCHEMA,
        "scenario": {
            "type": "object",
            "description": "the simulated scenario (tankctl simulate)",
            "additionalProperties": False,
            "properties": {
                "dq0": {"type": "array", "items": _number, "description": "initial joint velocity [rad/s] (default 0)"},
                "duration": {**_number, "description": "simulated time [s]"},
                "initial": {
                    "type": "object",
                    "description": "task -> set-point at t=0 (default: the task value at q0)",
                    "additionalProperties": {"type": "array", "items": _number},
                },
                "steps": {
                    "type": "array",
                    "description": "set-point steps, each applied from time t on",
                    "items": {
                        "type": "object",
                        "additionalProperties": False,
                        "required": ["t", "task"],
                        "properties": {
                            "t": {**_number, "description": "time of the step [s]"},
                            "task": {"type": "string", "description": "name of the task whose set-point steps"},
                            "offset": {"type": "array", "items": _number, "description": "relative to the initial set-point (orientation: rotation vector [rad])"},
                            "value": {"type": "array", "items": _number, "description": "absolute set-point (orientation: R_d row-major)"},
                        },
                    },
                },
                "trajectories": TRAJECTORY_SCHEMA,
                "scene": SCENE_SCHEMA,
                "payload": {
                    "type": "array",
                    "description": "the plant's payload changes (a pick-up, a drop) in robot.payload's frame, each "
                    "from time t on; the controller's payload parameters follow as `tell` says",
                    "items": {
                        "type": "object",
                        "additionalProperties": False,
                        "required": ["t", "mass"],
                        "properties": {
                            "t": {**_number, "description": "time of the change [s]"},
                            "mass": {**_number, "description": "the payload's mass from then on [kg] (0: dropped)"},
                            "com": {**_vec3, "description": "its centre of mass in the frame [m] (default the origin)"},
                            "inertia": {**_inertia, "description": "about its centre of mass [kg m^2]: "
                                        "[xx, xy, xz, yy, yz, zz] or [xx, yy, zz] (default 0)"},
                            "tell": {
                                "description": "when the controller's payload parameters take the new value: true "
                                "(the same sample, default), false (never: the controller is not told), or a "
                                "delay [s] >= 0 (told late)",
                                "anyOf": [{"type": "boolean"}, _number],
                            },
                        },
                    },
                },
            },
        },
    },
}
