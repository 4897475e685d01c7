# The paper's simulation (IV-A): fully actuated double pendulum in a vertical plane,
# two position tasks at its tip: x1 along the horizontal axis, x2 along the horizontal
# axis rotated 45 deg in the plane (so the tasks couple). Gains from Table I
# (D_i = sqrt(K_i)); E0 = 15 J, E_min = 1 J, delta_alpha = 0.003 J, beta = 0;
# "K_P = 10 Hz" read as 10 s^-1. E_max is not given (beta = 0): 30 J here.
# Links are 1 m, 1 kg rods (the paper gives none); see gen/data/robots/double_pendulum.urdf.
name: double_pendulum_paper
robot:
  name: double_pendulum
method: proposed
sample_time: 0.001
q0: [-1.0471975511965976, 2.0943951023931953]
tank: {E0: 15.0, E_min: 1.0, E_max: 30.0, delta_alpha: 0.003}
tasks:
  - name: x1            # tip along the horizontal (world x) axis
    type: position
    frame: tip
    axes: [[1.0, 0.0, 0.0]]
    K: 750
    D: 27.386127875258307  # sqrt(750)
  - name: x2            # tip along the horizontal axis rotated 45 deg (upwards) in the x-z plane
    type: position
    frame: tip
    axes: [[0.7071067811865476, 0.0, 0.7071067811865476]]
    K: 200
    D: 14.142135623730951  # sqrt(200)
    K_P: 10
scenario:
  duration: 5.0
  steps:
    - {t: 0.0, task: x1, offset: [-0.8]}
    - {t: 0.0, task: x2, offset: [0.3]}
