# The paper's experiment (IV-B): Franka Emika Panda, four tasks, proposed law.
# Gains from Table I; saturation, tank and K_P from the text. "K_P = 3I Hz" is read
# as 3 s^-1. E_max is not given by the paper (beta = 0 never refills): 10 J here.
name: panda_paper
robot:
  name: panda
  lock: [panda_finger_joint1, panda_finger_joint2]
method: proposed
sample_time: 0.001
q0: [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 0.7853981633974483]
tank: {E0: 1.8, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05}
tasks:
  - name: x1            # EE x, y in the base frame rotated 45 deg about y
    type: position
    frame: panda_hand_tcp
    axes: {rotation: {axis: y, angle_deg: 45}, select: [x, y]}
    K: 300
    D: 34.64101615137755  # 2 sqrt(300)
    saturation: 15
    K_P: 3
  - name: x2            # EE z
    type: position
    frame: panda_hand_tcp
    axes: {select: [z]}
    K: 100
    D: 20
    saturation: 15
    K_P: 3
  - name: x3            # EE orientation
    type: orientation
    frame: panda_hand_tcp
    K: 100
    D: 10
    saturation: 10
    K_P: 3
  - name: x4            # joint 1
    type: joint
    joint: panda_joint1
    K: 100
    D: 5
    saturation: 10
    K_P: 3
scenario:
  duration: 8.0
  steps:
    - {t: 2.0, task: x1, offset: [-0.10, 0.0]}   # 10 cm backwards along the rotated x axis
    - {t: 2.0, task: x2, offset: [0.05]}         # 5 cm up
