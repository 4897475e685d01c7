# A UR5 whose gripper picks up objects at runtime: the payload at tool0 starts empty (mass 0)
# and the robot stack sets payload_mass, payload_com and payload_inertia when it grasps
# (tools/docs/control-step.md, "A payload"); settled samples, the exact bookkeeping.
# `python -m tankctl.tools.studies.payload` picks up 0.5 / 1 / 2 kg with it.
name: ur5_payload
robot:
  name: ur5
  frames:
    - {name: tcp, parent: tool0, translation: [0.0, 0.0, 0.1], rpy_deg: [0, 0, 0]}
  payload: {frame: tool0, mass: 0.0}
method: proposed
sample_time: 0.001
q0: [0.3, -1.2, 1.5, -1.0, -1.4, 0.2]
tank: {E0: 2.0, E_min: 1.0, E_max: 4.0, delta_alpha: 0.05, settle: true}
tasks:
  - name: p
    type: position
    frame: tcp
    axes: [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    K: [400, 300]
    D: [40, 35]
    saturation: 20
    beta: 0.2
  - name: r
    type: orientation
    frame: tcp
    K: 50
    D: [[8, 1, 0], [1, 6, 0], [0, 0, 5]]
    saturation: 6
    beta: 0.5
  - name: j
    type: joint
    joint: shoulder_pan_joint
    K: 30
    D: 3
scenario: {duration: 4.0}
