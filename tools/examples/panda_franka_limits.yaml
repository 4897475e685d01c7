# The Panda of the paper's IV-B (gen/data/specs/panda_paper.yaml) with the limits a Franka
# arm enforces, inside the step: libfranka's torque (87/12 Nm) and torque-rate (1000 Nm/s)
# bounds and a passive joint-limit barrier 0.1 rad inside the URDF's limits
# (tools/docs/control-step.md, "Limits"). Benchmarked against the paper's spec in the README.
name: panda_franka_limits
robot:
  name: panda
  lock: [panda_finger_joint1, panda_finger_joint2]
method: proposed
sample_time: 0.001
q0: [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 0.7853981633974483]
tank: {E0: 1.8, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05}
limits: {preset: franka}
tasks:
  - {name: x1, type: position, frame: panda_hand_tcp, axes: {rotation: {axis: y, angle_deg: 45}, select: [x, y]},
     K: 300, D: 34.64101615137755, saturation: 15, K_P: 3}
  - {name: x2, type: position, frame: panda_hand_tcp, axes: {select: [z]}, K: 100, D: 20, saturation: 15, K_P: 3}
  - {name: x3, type: orientation, frame: panda_hand_tcp, K: 100, D: 10, saturation: 10, K_P: 3}
  - {name: x4, type: joint, joint: panda_joint1, K: 100, D: 5, saturation: 10, K_P: 3}
scenario:
  duration: 8.0
  steps:
    - {t: 2.0, task: x1, offset: [-0.10, 0.0]}
    - {t: 2.0, task: x2, offset: [0.05]}
