# The paper's Panda experiment (IV-B) on a plant that is not the controller's model:
# the same controller as panda_paper, a robot with motor inertia, friction, joint and
# torque limits. Plant values (tankctl spec-reference, section plant):
# - friction.coulomb: half the swing phi_1 of the sigmoid friction model identified on a
#   real Panda by Gaz, Cognetti, Oliva, Robuffo Giordano, De Luca, "Dynamic Identification
#   of the Franka Emika Panda Robot With Retrieval of Feasible Parameters Using
#   Penalty-Based Optimization", IEEE RA-L 2019 (phi_1 as in the authors' code release,
#   github.com/marcocognetti/FrankaEmikaPandaDynModel). Their model
#   tau_f = phi_1 / (1 + exp(-phi_2 (dq + phi_3))) - const saturates at +-phi_1 / 2 around
#   a small offset; MuJoCo's frictionloss is the symmetric Coulomb part of it.
# - armature 0.1 kg m^2 and damping 1 Nms/rad: MuJoCo Menagerie's Panda model (panda.xml).
# - joint limits and torque limits (87 / 12 Nm) from the URDF, 1000 Nm/s: libfranka's rate limit.
name: panda_real_plant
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
plant:
  friction:
    coulomb: [0.27308, 0.43612, 0.32034, 0.6397, 0.41952, 0.151505, 0.282445]  # phi_1 / 2 [Nm]
  armature: 0.1
  damping: 1.0
  joint_limits: true
  torque_limit: urdf
  torque_rate_limit: 1000
