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
# q0 = (-60 deg, 120 deg): elbow bent, tip at (1, 0) m, so x1 = 1 m and x2 = 0.707 m at
# rest (see the scenario below for why).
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
# Scenario (the paper gives none): at t = 0 both set-points step, x1 by -0.8 m (to 0.2 m)
# and x2 by +0.3 m (to 1.007 m): the target tip (0.2, 1.224) m is reachable on the same
# elbow branch (q2 = 103 deg), so the tasks are compatible at steady state but conflict in
# the transient: the stiff top task pulls the tip 0.8 m along x, which through the 45 deg
# coupling drags x2 away (its error first grows from -0.3 m to -0.6..-0.7 m) against task 2's
# spring. That flow, w_2^T F_2 < 0, is what the classical law turns into energy (its S
# rises by 6.6 J, t = 0.06..0.11 s) and what drains the tank: the 14 J above E_min are gone
# at t = 0.023 s. Afterwards the previous law lets x_hat_2 drift (steady x2 error 0.41 m)
# and the proposed law cedes the hierarchy (x1 settles in ~1.2 s instead of ~0.1 s) and
# ends with both errors < 1e-6 m. The arm folds to at most q2 = 164 deg (conditioning
# rho >= 0.022, far from the singularity valve). Rejected: the former x2-only +0.5 m step
# (the tank never empties), x1 steps of 0.4 m or less (drain < 14 J or no visible rise of
# the classical S), targets near |tip| = 2 m (stretched-arm singularity).
# Numbers: tests/test_closed_loop.py (tankctl.tools.studies.simulate.main_simulate reproduces them).
scenario:
  duration: 5.0
  steps:
    - {t: 0.0, task: x1, offset: [-0.8]}
    - {t: 0.0, task: x2, offset: [0.3]}
