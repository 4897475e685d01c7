# xArm7, flange orientation damping 1 Nms/rad on its light last joint: unstable at 1 kHz
# without the sampled-damping limit (see ur10_light_wrist.yaml).
name: xarm7_light_wrist
robot:
  name: xarm7
method: proposed
sample_time: 0.001
q0: [0.0, -0.3, 0.0, 1.0, 0.0, 1.3, 0.0]
tank: {E0: 3.0, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05}
tasks:
  - {name: pos, type: position, frame: link_eef, K: 500, D: 45, saturation: 30, K_P: 3}
  - {name: rot, type: orientation, frame: link_eef, K: 50, D: 1, K_P: 3}
  - {name: elbow, type: joint, joint: joint3, K: 20, D: 2, K_P: 3}
scenario:
  duration: 2.0
  steps:
    - {t: 0.5, task: pos, offset: [0.05, 0.0, 0.05]}
