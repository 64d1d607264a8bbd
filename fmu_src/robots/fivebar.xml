<!-- The paper's five-bar (relaxed computed torque for parallel robots, section IV, eqs. 19-20;
     parameters as restated in docs/method.md section 1): two planar 2R chains with both bases at
     the origin, horizontal (no gravity), cut open at the end effector E and closed by one
     connect. l11 = l21 = 0.102 m, l12 = l22 = 0.18 m; m11 = m21 = 0.8 kg, m12 = m22 = 1.2 kg;
     Iz11 = Iz21 = 0.0027, Iz12 = Iz22 = 0.0013 kg m^2; centres of mass r11 = r21 = 0.05 m,
     r12 = r22 = 0.09 m along each link.

     Coordinates: MJCF hinge coordinates are relative to the parent body, so theta12 and theta22
     are the distal links' angles relative to the proximal ones (the paper's absolute angles
     are theta11 + theta12 and theta21 + theta22). The keyframe holds the paper's start
     theta11 = 2.3, theta21 = 1.1 rad; its passive entries are guesses that the consistent
     start polishes onto the closure in assembly mode "up" (absolute 1.3743, 2.0257 rad). -->
<mujoco model="FiveBar">
  <compiler angle="radian"/>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="link11">
      <joint name="theta11" type="hinge" axis="0 0 1"/>
      <inertial mass="0.8" pos="0.05 0 0" diaginertia="1e-5 0.0027 0.0027"/>
      <geom type="capsule" fromto="0 0 0 0.102 0 0" size="0.006" contype="0" conaffinity="0"/>
      <body name="link12" pos="0.102 0 0">
        <joint name="theta12" type="hinge" axis="0 0 1"/>
        <inertial mass="1.2" pos="0.09 0 0" diaginertia="1e-5 0.0013 0.0013"/>
        <geom type="capsule" fromto="0 0 0 0.18 0 0" size="0.005" contype="0" conaffinity="0"/>
        <site name="tip1" pos="0.18 0 0"/>
        <site name="end_effector" pos="0.18 0 0"/>
      </body>
    </body>
    <body name="link21">
      <joint name="theta21" type="hinge" axis="0 0 1"/>
      <inertial mass="0.8" pos="0.05 0 0" diaginertia="1e-5 0.0027 0.0027"/>
      <geom type="capsule" fromto="0 0 0 0.102 0 0" size="0.006" contype="0" conaffinity="0"/>
      <body name="link22" pos="0.102 0 0">
        <joint name="theta22" type="hinge" axis="0 0 1"/>
        <inertial mass="1.2" pos="0.09 0 0" diaginertia="1e-5 0.0013 0.0013"/>
        <geom type="capsule" fromto="0 0 0 0.18 0 0" size="0.005" contype="0" conaffinity="0"/>
        <site name="tip2" pos="0.18 0 0"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <connect site1="tip1" site2="tip2"/>
  </equality>
  <actuator>
    <motor name="tau1" joint="theta11" gear="1"/>
    <motor name="tau2" joint="theta21" gear="1"/>
  </actuator>
  <custom>
    <!-- the paper's reference circle (centre (0, 0.19) m, radius 0.01 m, 1 rad/s, phase 0): the controller's default reference (cx cy r rate phase) -->
    <numeric name="reference_circle" data="0 0.19 0.01 1 0"/>
  </custom>
  <keyframe>
    <key qpos="2.3 -0.93 1.1 0.93"/>
  </keyframe>
</mujoco>
