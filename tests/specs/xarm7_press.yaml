# xArm7 pressing 9 N on a frictionless table below its flange (a one-axis force task under an
# xy task): the static coupling of the hierarchy, predicted against measured (tests/test_forces.py).
name: xarm7_press
robot:
  name: xarm7
method: proposed
sample_time: 0.001
q0: [0.0, -0.3, 0.0, 1.0, 0.0, 1.3, 0.0]
tank: {E0: 3.0, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05, settle: true}
tasks:
  - {name: xy, type: position, frame: link_eef, axes: {select: [x, y]}, K: 300, D: 30, saturation: 20, K_P: 3}
  - {name: z, type: position, frame: link_eef, axes: {select: [z]}, K: 100, D: 20, saturation: 20, K_P: 3,
     force: [-9.0]}
  - {name: rot, type: orientation, frame: link_eef, K: 50, D: 5, saturation: 10, K_P: 3}
  - {name: elbow, type: joint, joint: joint3, K: 20, D: 2, K_P: 3}
scenario:
  duration: 2.5
  scene: {type: table, gap: 0.005, friction: 0.0, timeconst: 0.005}
