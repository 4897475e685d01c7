# The Panda of the paper's IV-B with a large set-point step (15 cm, 0.3 rad) and a tank
# that stays far above E_min: the arm accelerates hard right after the step, where a
# torque held over the sample does most work the Euler-booked tank did not see
# (tests/test_settle.py).
name: panda_large_step
robot:
  name: panda
  lock: [panda_finger_joint1, panda_finger_joint2]
method: proposed
sample_time: 0.001
q0: [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 0.7853981633974483]
tank: {E0: 20.0, E_min: 1.0, E_max: 40.0, delta_alpha: 0.05}
tasks:
  - {name: x1, type: position, frame: panda_hand_tcp, K: 600, D: 49.0, K_P: 3}
  - {name: x3, type: orientation, frame: panda_hand_tcp, K: 100, D: 10, K_P: 3}
  - {name: x4, type: joint, joint: panda_joint1, K: 100, D: 5, K_P: 3}
scenario:
  duration: 1.0
  steps:
    - {t: 0.2, task: x1, offset: [-0.15, 0.0, 0.0]}   # 15 cm back along the world x axis
    - {t: 0.2, task: x3, offset: [0.3, 0.0, 0.0]}     # 0.3 rad about the world x axis
