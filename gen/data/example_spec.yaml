# A tankctl task spec: a commented template (the paper's Panda experiment, IV-B).
# Field reference: tools/docs/spec-reference.md (`tankctl spec-reference`).
# Units are SI throughout: m, rad, s, N, Nm, J.

# Controller name: the prefix of every C symbol (my_robot_step, MY_ROBOT_NQ, ...).
name: my_robot

robot:
  # A shipped or example-robot-data name (panda, ur5, double_pendulum, xarm7, ...;
  # `tankctl robot` lists them, `tankctl robot NAME` its joints and frames)
  # or a path to a .urdf / MJCF .xml file, or a file inside an installed Python package:
  # package:franky_sim/assets/fr3.urdf (the FR3 of pip install 'tankctl[franka]').
  name: panda
  # Joints to remove from the model, fixed at 0 (or {joint: value} to fix elsewhere).
  lock: [panda_finger_joint1, panda_finger_joint2]
  # Or name the joints to keep and lock every other one (an arm on a mobile base):
  # keep: [arm_1_joint, arm_2_joint, arm_3_joint, arm_4_joint, arm_5_joint, arm_6_joint, arm_7_joint]
  # Extra frames, e.g. a tool centre point 10 cm beyond the flange:
  # frames:
  #   - {name: tool, parent: panda_link8, translation: [0, 0, 0.1], rpy_deg: [0, 0, 0]}
  # Reflected motor inertia [kg m^2] added to M: a number, one per joint, or {joint: value}.
  # URDFs have none; real drives make light wrists 10-40x heavier. Default: the file's.
  # armature: [0.2, 0.2, 0.2, 0.2, 0.07, 0.07, 0.07]

# classical (no tank, not passive) | previous (the paper's ref. [11]) | proposed
method: proposed
sample_time: 0.001          # [s]; NAME_step also takes dt per call
q0: [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 0.7853981633974483]

# The energy tank (previous and proposed): start with E0, never below E_min, no
# refill above E_max; the valve fades the projections out over delta_alpha above E_min.
# settle: true makes each call pay, through the tank, the exact work the torque held over
# the previous sample did (passive per sample, not only as dt -> 0; control-step.md).
# pays_setpoints: true (proposed) makes the tank pay every set-point move and the set-point
# velocity's damping work too; a move it cannot pay waits (the energy-budget mode).
tank: {E0: 1.8, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05, settle: false}

# Tasks, highest priority first. Their dimensions must sum to the robot's DoF (7 here)
# and their stacked Jacobian must be non-singular at q0.
tasks:
  - name: x1
    type: position             # a frame's position along chosen axes
    frame: panda_hand_tcp
    # The base frame rotated 45 deg about y, keep its x and y axes (2 coordinates).
    # Or explicit unit rows in the base frame: axes: [[1, 0, 0], [0, 1, 0]]
    axes: {rotation: {axis: y, angle_deg: 45}, select: [x, y]}
    K: 300                     # [N/m]: scalar, per axis [kx, ky], or a full matrix
    D: 34.64                   # [Ns/m]
    saturation: 15             # [N] per element of the spring force (optional)
    K_P: 3                     # [1/s] drift gain, used by method: previous
    beta: 0                    # share of damping energy refilling the tank, in [0, 1]
    # Set-point shaping inside the step (defaults of runtime parameters; 0 = off):
    # shaping: {rate_limit: 0.1, time_constant: 0.05}   # [m/s or rad/s], [s]
  - name: x2
    type: position
    frame: panda_hand_tcp
    axes: {select: [z]}
    K: 100
    D: 20
    saturation: 15
    K_P: 3
    # A commanded force beside the spring, one value per task coordinate [N or Nm] (runtime
    # parameter force_x2; classical and proposed; the tank pays its work):
    # force: [-10.0]             # press down
  - name: x3
    type: orientation          # the frame's rotation; K must be isotropic (k I)
    frame: panda_hand_tcp
    K: 100                     # [Nm/rad]
    D: 10                      # [Nms/rad]
    saturation: 10             # [Nm] on the norm of the spring torque
    K_P: 3
  - name: x4
    type: joint                # one joint angle
    joint: panda_joint1
    K: 100
    D: 5
    saturation: 10
    K_P: 3

# Near-singular hierarchies are ceded smoothly below rho = 2 eps (optional, default 1e-3).
# singular_threshold: 0.001
# damping_limit: 1.8          # bound on dt |X_ii D_i| per task (a sampled damper needs < 2);
#                             # null turns it off. `tankctl check` tells whether the loop is stable.

# Limits the step enforces itself (optional; tools/docs/control-step.md, "Limits"): a passive
# joint-limit barrier, |tau| and |dtau|/dt bounds, the tank paying what clipping changes.
# limits:
#   preset: franka             # 87/12 Nm, 1000 Nm/s, barrier 0.1 rad inside the URDF limits
#   torque: [87, 87, 87, 87, 12, 12, 12]   # [Nm], bound on the whole joint torque
#   torque_rate: 1000          # [Nm/s]
#   barrier: {margin: 0.1, stiffness: 500, damping: 10}   # [rad, Nm/rad, Nms/rad]

# The simulated plant, where it differs from the controller's model (optional; only
# `tankctl simulate` and `sweep` read it, the generated C does not depend on it;
# tools/docs/plant.md). Uncomment to run the controller on a plant closer to a real arm:
# plant:
#   friction: {coulomb: 0.3, viscous: 0.05}   # [Nm], [Nms/rad]; scalars or one per joint
#   armature: 0.1              # [kg m^2] motor inertia the model does not have
#   joint_limits: true         # the URDF's limits as MuJoCo limit constraints
#   torque_limit: urdf         # clip what reaches the plant to the URDF's effort [Nm]
#   torque_rate_limit: 1000    # [Nm/s] (libfranka)
#   noise: {q: 1.0e-5, dq: 1.0e-3}            # std [rad], [rad/s], seeded by `seed`
#   quantisation: {q: 1.0e-6}  # [rad] encoder resolution
#   delay: 1                   # samples between measurement and torque
#   perturbation: 5            # [%] seeded errors of the link inertias
#   seed: 0
#   # mjcf: my_robot.xml       # or an independently written MJCF of the same robot

# What `tankctl simulate` runs (the C controller itself takes xd at every call).
scenario:
  duration: 8.0                # [s]
  # dq0: [0, 0, 0, 0, 0, 0, 0] # [rad/s]
  # Set-points start at the task values at q0; each step applies from time t on.
  steps:
    - {t: 2.0, task: x1, offset: [-0.10, 0.0]}   # [m] along the task axes
    - {t: 2.0, task: x2, offset: [0.05]}
  # Moving set-points with their velocities (NAME_track), jerk-limited (line, circle, waypoints):
  # trajectories:
  #   - {task: x1, type: circle, t: 4.0, radius: 0.05, speed: 0.1, turns: 1}
  #   - {task: x2, type: line, t: 4.0, offset: [0.03], max_velocity: 0.05}
