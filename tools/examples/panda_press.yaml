# Press 10 N on a table, wipe 20 cm along it, then lose the contact: the paper's Panda
# tasks with a commanded force on the vertical task x2 (tools/docs/control-step.md,
# "Commanded forces") and a MuJoCo table 1 cm below the hand at q0 (spec key
# scenario.scene: placed from the robot's own kinematics). `tankctl simulate` this file:
# results.md gives the table's force on the probe against the command and, after the
# table vanishes at 5 s, how far and how fast the hand moves under each law.
name: panda_press
robot:
  name: panda
  lock: [panda_finger_joint1, panda_finger_joint2]
method: proposed
sample_time: 0.001
q0: [0.0, 0.0, 0.0, -1.5707963267948966, 0.0, 1.5707963267948966, 0.7853981633974483]
tank: {E0: 1.8, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05, settle: true}
tasks:
  - name: x1            # EE x, y in the base frame rotated 45 deg about y
    type: position
    frame: panda_hand_tcp
    axes: {rotation: {axis: y, angle_deg: 45}, select: [x, y]}
    K: 300
    D: 34.64101615137755
    saturation: 15
    K_P: 3
  - name: x2            # EE z: pressed down with 10 N
    type: position
    frame: panda_hand_tcp
    axes: {select: [z]}
    K: 100
    D: 20
    saturation: 15
    K_P: 3
    force: [-10.0]      # -10 N along +z: 10 N down (runtime parameter force_x2)
  - name: x3
    type: orientation
    frame: panda_hand_tcp
    K: 100
    D: 10
    saturation: 10
    K_P: 3
  - name: x4
    type: joint
    joint: panda_joint1
    K: 100
    D: 5
    saturation: 10
    K_P: 3
scenario:
  duration: 7.0
  trajectories:
    - {task: x1, type: line, t: 1.5, offset: [0.0, 0.2]}   # wipe 20 cm along world y
  scene:
    type: table          # the probe: a 1 cm sphere on panda_hand_tcp (the force task's frame)
    gap: 0.01            # 1 cm below the probe at q0
    timeconst: 0.005     # a stiff surface (MuJoCo solref; 0.02 is MuJoCo's default)
    removed_at: 5.0      # contact lost
