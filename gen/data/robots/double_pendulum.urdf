<?xml version="1.0"?>
<!--
  Fully actuated planar double pendulum in a vertical plane (tankctl's shipped robot
  `double_pendulum`; load it with tankctl.robots.load_robot("double_pendulum")).

  World frame: z up, gravity -z (9.81 m/s^2 is Pinocchio's default), motion in the x-z plane.

  Joints (both revolute, actuated, no damping or friction):
    joint1  at the world origin, between `base` (world-fixed) and `link1`.
    joint2  at x = 1 m in the link1 frame, between `link1` and `link2`.
    axis    (0 -1 0) for both: a positive angle turns the link from +x towards +z
            (counter-clockwise seen from the -y side, looking along +y with x to the
            right and z up), so the usual planar-arm formulas hold.
            Pinocchio therefore builds JointModelRevoluteUnaligned joints.
    limits  +-2*pi rad (wide, not meant to be active), effort 1000 N m, velocity 1000 rad/s.

  Links (thin uniform rods along the local +x axis):
    length  L = 1 m each, mass m = 1 kg each
    CoM     at the middle, x = 0.5 m in the link frame
    inertia about the CoM, link frame axes:
            ixx = 1e-4 kg m^2 (axial, small but nonzero so MuJoCo accepts it)
            iyy = izz = m L^2 / 12 = 0.083333333333333333 kg m^2; products 0

  Frames: link1 (origin at joint1), link2 (origin at joint2), tip (fixed at x = 1 m in the
  link2 frame, i.e. the end point of link 2; massless).

  q = 0: both links point horizontally along +x; the tip is at (2, 0, 0) m.
  In general (c1 = cos q1, c12 = cos(q1 + q2), ...):
    tip = (c1 + c12, 0, s1 + s12) m,  joint2 = (c1, 0, s1) m.
  Hanging straight down is q = (-pi/2, 0).
-->
<robot name="double_pendulum">
  <link name="base"/>

  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="1000"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="0.083333333333333333" iyz="0" izz="0.083333333333333333"/>
    </inertial>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="1000"/>
    <dynamics damping="0" friction="0"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="0.083333333333333333" iyz="0" izz="0.083333333333333333"/>
    </inertial>
  </link>

  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="1 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tip"/>
</robot>
