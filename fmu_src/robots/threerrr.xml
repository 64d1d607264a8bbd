<!-- A planar 3-RRR parallel robot: three legs, each an actuated base revolute, a passive elbow
     revolute and a passive revolute on the platform; equilateral base and platform triangles.
     Architecture: the symmetric 3-RRR studied by C. Gosselin and J. Angeles, "The optimum
     kinematic design of a planar three-degree-of-freedom parallel manipulator", ASME J. Mech.
     Trans. Autom. Des. 110(1):35-41, 1988 (also D. Oetomo et al., "Direct kinematics and
     analytical solution to 3RRR parallel planar mechanisms", ICARCV 2006). The dimensions and
     inertias below are ours (the papers' designs are dimensionless): base circumradius
     R_b = 0.25 m (base joints at -90, 30, 150 degrees), platform circumradius R_p = 0.06 m,
     proximal and distal links 0.15 m each, horizontal (no gravity).

     Tree: leg 1 carries the platform (its platform revolute "p1" is a joint of the tree); the
     tips of legs 2 and 3 are connected to the platform's sites: 7 joint coordinates, 4
     restrictions, 3 degrees of freedom. Angles in this file are in degrees (MJCF's default
     compiler angle); the keyframe qpos is in radians (MJCF's rule for qpos). The platform hinge
     has its anchor off the body origin and its axis along -z on purpose: the reader's handling
     of both is checked against Pinocchio and MuJoCo by the tests.

     Keyframe: the platform centre at (0.01, 0.005) m turned by 5 degrees, every elbow to the
     left of its base-to-platform vector (one working mode), clear of singularities; computed by
     each leg's inverse kinematics (circle intersection). -->
<mujoco model="ThreeRRR">
  <option gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="0 0 1" damping="0"/>
    <geom contype="0" conaffinity="0" size="0.005"/>
  </default>
  <worldbody>
    <site name="base1" pos="0 -0.25 0"/>
    <body name="leg1_proximal" pos="0 -0.25 0" euler="0 0 90">
      <joint name="a1" range="-180 180"/>
      <inertial mass="0.5" pos="0.075 0 0" diaginertia="1e-5 0.0009375 0.0009375"/>
      <geom type="capsule" fromto="0 0 0 0.15 0 0"/>
      <body name="leg1_distal" pos="0.15 0 0">
        <joint name="e1"/>
        <inertial mass="0.4" pos="0.075 0 0" diaginertia="1e-5 0.00075 0.00075"/>
        <geom type="capsule" fromto="0 0 0 0.15 0 0"/>
        <body name="platform" pos="0.15 0.06 0">
          <joint name="p1" pos="0 -0.06 0" axis="0 0 -1"/>
          <inertial mass="0.8" pos="0 0 0" diaginertia="0.00072 0.00072 0.00144"/>
          <geom type="cylinder" size="0.06 0.005"/>
          <site name="end_effector" pos="0 0 0"/>
          <site name="platform2" pos="0.05196152422706632 0.03 0"/>
          <site name="platform3" pos="-0.05196152422706632 0.03 0"/>
        </body>
      </body>
    </body>
    <body name="leg2_proximal" pos="0.21650635094610968 0.125 0" euler="0 0 210">
      <joint name="a2" range="-180 180"/>
      <inertial mass="0.5" pos="0.075 0 0" diaginertia="1e-5 0.0009375 0.0009375"/>
      <geom type="capsule" fromto="0 0 0 0.15 0 0"/>
      <body name="leg2_distal" pos="0.15 0 0">
        <joint name="e2"/>
        <inertial mass="0.4" pos="0.075 0 0" diaginertia="1e-5 0.00075 0.00075"/>
        <geom type="capsule" fromto="0 0 0 0.15 0 0"/>
        <site name="tip2" pos="0.15 0 0"/>
      </body>
    </body>
    <body name="leg3_proximal" pos="-0.21650635094610968 0.125 0" euler="0 0 330">
      <joint name="a3" range="-180 180"/>
      <inertial mass="0.5" pos="0.075 0 0" diaginertia="1e-5 0.0009375 0.0009375"/>
      <geom type="capsule" fromto="0 0 0 0.15 0 0"/>
      <body name="leg3_distal" pos="0.15 0 0">
        <joint name="e3"/>
        <inertial mass="0.4" pos="0.075 0 0" diaginertia="1e-5 0.00075 0.00075"/>
        <geom type="capsule" fromto="0 0 0 0.15 0 0"/>
        <site name="tip3" pos="0.15 0 0"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <connect site1="tip2" site2="platform2"/>
    <connect site1="tip3" site2="platform3"/>
  </equality>
  <actuator>
    <motor name="tau1" joint="a1" gear="1" ctrlrange="-5 5"/>
    <motor name="tau2" joint="a2" gear="1" ctrlrange="-5 5"/>
    <motor name="tau3" joint="a3" gear="1" ctrlrange="-5 5"/>
  </actuator>
  <custom>
    <!-- a 2 cm circle about the platform's start position, 1 rad/s: the controller's default reference (cx cy r rate phase) -->
    <numeric name="reference_circle" data="0.01 0.005 0.02 1 0"/>
  </custom>
  <keyframe>
    <key qpos="0.78175 -1.71921 0.54608 0.90547 -1.86186 0.87779 -1.71383"/>
  </keyframe>
</mujoco>
