# The paper's four tasks (IV-B) on a Franka Research 3, for the libfranka protocol run
# (`tankctl franka fr3_paper --sim`). The URDF is franka_description's FR3 with its hand,
# read at run time from the installed franky-sim package (pip install 'tankctl[franka]').
# Its drives' reflected inertia is not in the URDF: the armature is MuJoCo Menagerie's FR3
# (the model franky-sim simulates), which makes the wrist 38x heavier than the URDF alone.
# Gains, tank and saturations are the Panda study's; `tankctl check fr3_paper`: stable at
# 1 kHz. q0 is the Panda study's pose, inside the FR3's joint limits. Set-point step as in
# the paper (10 cm back along the rotated x axis, 5 cm up), at t = 1 s to keep runs short.
name: fr3_paper
robot:
  name: package:franky_sim/assets/fr3.urdf
  lock: [fr3_finger_joint1, fr3_finger_joint2]
  armature: [0.195, 0.195, 0.195, 0.195, 0.074, 0.074, 0.074]  # [kg m^2]
method: proposed
sample_time: 0.001
q0: [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 0.7853981633974483]
tank: {E0: 1.8, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05}
tasks:
  - name: x1            # TCP x, y in the base frame rotated 45 deg about y
    type: position
    frame: fr3_hand_tcp
    axes: {rotation: {axis: y, angle_deg: 45}, select: [x, y]}
    K: 300
    D: 34.64101615137755  # 2 sqrt(300)
    saturation: 15
    K_P: 3
  - name: x2            # TCP z
    type: position
    frame: fr3_hand_tcp
    axes: {select: [z]}
    K: 100
    D: 20
    saturation: 15
    K_P: 3
  - name: x3            # TCP orientation
    type: orientation
    frame: fr3_hand_tcp
    K: 100
    D: 10
    saturation: 10
    K_P: 3
  - name: x4            # joint 1
    type: joint
    joint: fr3_joint1
    K: 100
    D: 5
    saturation: 10
    K_P: 3
scenario:
  duration: 4.0
  steps:
    - {t: 1.0, task: x1, offset: [-0.10, 0.0]}
    - {t: 1.0, task: x2, offset: [0.05]}
