# UR10 with a TCP 5 cm beyond tool0 and gains that are stable in continuous time but,
# without the sampled-damping limit, not at 1 kHz: the orientation damper on the light
# wrist has dt |X D| well above 2. Used by the stability-check and remedy tests.
name: ur10_light_wrist
robot:
  name: ur10
  frames:
    - {name: tcp, parent: tool0, translation: [0.0, 0.0, 0.05]}
method: proposed
sample_time: 0.001
q0: [0.0, -1.2, 1.5, -1.8, -1.57, 0.0]
tank: {E0: 3.0, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05}
tasks:
  - {name: pos, type: position, frame: tcp, K: 500, D: 45, saturation: 30, K_P: 3}
  - {name: rot, type: orientation, frame: tcp, K: 50, D: 5, K_P: 3}
scenario:
  duration: 2.0
  steps:
    - {t: 0.5, task: pos, offset: [0.0, 0.05, 0.05]}
