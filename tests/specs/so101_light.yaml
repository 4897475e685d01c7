# SO-101 (a 5-joint hobby arm, example-robot-data's so101, gripper locked): the lightest arm
# the suite runs, gains a new user would pick. Used by the previous law's contact audit
# (tests/test_interaction.py): its wall and spring scenes are where the damper's negative
# power first showed (control-step.md, "Previous").
name: so101_light
robot:
  name: so101
  lock: [gripper]
method: previous
sample_time: 0.001
q0: [0.0, -0.5, 0.5, 0.5, 0.0]
tank: {E0: 1.5, E_min: 1.0, E_max: 10.0, delta_alpha: 0.05}
tasks:
  - {name: p, type: position, frame: gripper_frame_link, K: 100, D: 5, saturation: 5, K_P: 3}
  - {name: wf, type: joint, joint: wrist_flex, K: 2, D: 0.1, K_P: 3}
  - {name: wr, type: joint, joint: wrist_roll, K: 2, D: 0.1, K_P: 3}
scenario:
  duration: 1.5
  steps:
    - {t: 0.5, task: p, offset: [0.02, 0.0, 0.02]}
