# Kinova Jaco (example-robot-data): joints 1, 4 and 6 are continuous, taken as angles
# (q0's 4.8 and 4.2 rad lie beyond pi).
name: kinova_continuous
robot:
  name: kinova
  frames:
    - {name: tcp, parent: j2s6s200_end_effector, translation: [0.0, 0.0, 0.05], rpy_deg: [0, 0, 0]}
method: proposed
sample_time: 0.001
q0: [4.8, 2.9, 1.0, 4.2, 1.4, 1.3]
tank: {E0: 2.0, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05}
tasks:
  - {name: p, type: position, frame: tcp, K: 300, D: 30, saturation: 20, K_P: 3}
  - {name: r, type: orientation, frame: tcp, K: 20, D: 2, saturation: 5, K_P: 3, beta: 0.3}
scenario:
  duration: 1.0
  steps:
    - {t: 0.5, task: p, offset: [0.05, 0.0, 0.0]}
