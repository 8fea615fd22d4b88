<!--
  Franka Emika Panda as a bare kinematic chain: 7 hinge joints and the flange site, no dynamics.
  It is the independent reference for envs_mjx/panda.py's forward kinematics (tests/test_panda.py).

  Each body is placed from one row of Franka's published modified (Craig) DH table
  (a_{i-1}, d_i, alpha_{i-1}):  T_i = Rot_x(alpha) Trans_x(a) Rot_z(theta_i) Trans_z(d).
  A translation along x commutes with a rotation about x, and Rot_z(theta) with Trans_z(d), so
      T_i = Trans(a, 0, 0) Rot_x(alpha) Trans_z(d) Rot_z(theta)
          = Trans(a, -d sin(alpha), d cos(alpha)) Rot_x(alpha) Rot_z(theta):
  body pos = (a, -d sin(alpha), d cos(alpha)), body quat = Rot_x(alpha) = (cos(alpha/2), sin(alpha/2), 0, 0),
  and the hinge turns about the body's own z axis at its origin.

      joint  a_{i-1}   d_i     alpha_{i-1}   pos                    quat (w x y z)
      1      0         0.333    0            (0, 0, 0.333)          (1, 0, 0, 0)
      2      0         0       -pi/2         (0, 0, 0)              (c, -c, 0, 0)
      3      0         0.316    pi/2         (0, -0.316, 0)         (c,  c, 0, 0)
      4      0.0825    0        pi/2         (0.0825, 0, 0)         (c,  c, 0, 0)
      5     -0.0825    0.384   -pi/2         (-0.0825, 0.384, 0)    (c, -c, 0, 0)
      6      0         0        pi/2         (0, 0, 0)              (c,  c, 0, 0)
      7      0.088     0        pi/2         (0.088, 0, 0)          (c,  c, 0, 0)
      flange               0.107             site at (0, 0, 0.107) in link 7
  with c = cos(pi/4) = sin(pi/4) = 0.7071067811865476.
-->
<mujoco model="panda_kinematic">
  <compiler angle="radian" autolimits="true"/>
  <option gravity="0 0 0"/>
  <default>
    <geom type="sphere" size="0.01" contype="0" conaffinity="0" mass="0.1"/>
    <joint type="hinge" axis="0 0 1" limited="false"/>
  </default>
  <worldbody>
    <body name="link0">
      <geom name="link0_geom"/>
      <body name="link1" pos="0 0 0.333" quat="1 0 0 0">
        <joint name="joint1"/>
        <geom name="link1_geom"/>
        <body name="link2" pos="0 0 0" quat="0.7071067811865476 -0.7071067811865476 0 0">
          <joint name="joint2"/>
          <geom name="link2_geom"/>
          <body name="link3" pos="0 -0.316 0" quat="0.7071067811865476 0.7071067811865476 0 0">
            <joint name="joint3"/>
            <geom name="link3_geom"/>
            <body name="link4" pos="0.0825 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
              <joint name="joint4"/>
              <geom name="link4_geom"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.7071067811865476 -0.7071067811865476 0 0">
                <joint name="joint5"/>
                <geom name="link5_geom"/>
                <body name="link6" pos="0 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
                  <joint name="joint6"/>
                  <geom name="link6_geom"/>
                  <body name="link7" pos="0.088 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
                    <joint name="joint7"/>
                    <geom name="link7_geom"/>
                    <site name="flange" pos="0 0 0.107" size="0.005"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
