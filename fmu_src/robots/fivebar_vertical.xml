<!-- A five-bar in the vertical plane carrying a payload: the paper's mechanism (section IV,
     docs/method.md section 1) made asymmetric and put under gravity, with joint friction and
     torque limits. Geometry and inertias are ours: bases 0.12 m apart on the x axis, proximal
     links 0.12 m (left) and 0.10 m (right), distal links 0.20 m and 0.22 m; a 0.3 kg payload is
     welded (a body without a joint) to the tip of the left distal link, where the end effector
     is; gravity -9.81 m/s^2 along -y (y is up). Viscous damping on every joint (relative rates,
     MJCF's rule); the motors' ctrlrange limits the torques to +-3 N m. Passive hinge
     coordinates are relative to the proximal link. The robot hangs: the keyframe puts the end
     effector below the bases (a held torque cannot balance the upright posture, which is
     unstable), with the distal links crossing below the elbows. -->
<mujoco model="FiveBarVertical">
  <compiler angle="radian"/>
  <option gravity="0 -9.81 0"/>
  <worldbody>
    <body name="link11" pos="-0.06 0 0">
      <joint name="theta11" type="hinge" axis="0 0 1" damping="0.02" range="-3.14159 0"/>
      <inertial mass="0.6" pos="0.06 0 0" diaginertia="1e-5 0.0009 0.0009"/>
      <geom type="capsule" fromto="0 0 0 0.12 0 0" size="0.006" contype="0" conaffinity="0"/>
      <body name="link12" pos="0.12 0 0">
        <joint name="theta12" type="hinge" axis="0 0 1" damping="0.005"/>
        <inertial mass="0.5" pos="0.1 0 0" diaginertia="1e-5 0.0017 0.0017"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.005" contype="0" conaffinity="0"/>
        <site name="tip1" pos="0.2 0 0"/>
        <body name="payload" pos="0.2 0 0">
          <inertial mass="0.3" pos="0 0 0" diaginertia="0.0001 0.0001 0.0002"/>
          <geom type="sphere" size="0.02" contype="0" conaffinity="0"/>
          <site name="end_effector" pos="0 0 0"/>
        </body>
      </body>
    </body>
    <body name="link21" pos="0.06 0 0">
      <joint name="theta21" type="hinge" axis="0 0 1" damping="0.02" range="-3.14159 0"/>
      <inertial mass="0.5" pos="0.05 0 0" diaginertia="1e-5 0.0005 0.0005"/>
      <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.006" contype="0" conaffinity="0"/>
      <body name="link22" pos="0.1 0 0">
        <joint name="theta22" type="hinge" axis="0 0 1" damping="0.005"/>
        <inertial mass="0.55" pos="0.11 0 0" diaginertia="1e-5 0.0022 0.0022"/>
        <geom type="capsule" fromto="0 0 0 0.22 0 0" size="0.005" contype="0" conaffinity="0"/>
        <site name="tip2" pos="0.22 0 0"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <connect site1="tip1" site2="tip2"/>
  </equality>
  <actuator>
    <motor name="tau1" joint="theta11" gear="1" ctrlrange="-3 3"/>
    <motor name="tau2" joint="theta21" gear="1" ctrlrange="-3 3"/>
  </actuator>
  <custom>
    <!-- a 2 cm circle about the end effector's start position, 1 rad/s: the controller's default reference (cx cy r rate phase) -->
    <numeric name="reference_circle" data="-0.0085 -0.2554 0.02 1 0"/>
  </custom>
  <keyframe>
    <key qpos="-2.2 1.29 -0.9 -1.31"/>
  </keyframe>
</mujoco>
