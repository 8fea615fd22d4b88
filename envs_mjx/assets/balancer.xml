<!-- Two-wheel balancer on the slope course of seeds/003 (chapters 4.1-4.2, Fig. 10).
     Spec, units and modelling choices: envs_mjx/balancer.py. The terrain boxes have their top faces
     on the polyline of balancer.COURSE; tests/test_balancer.py checks them.
     Contacts: only wheel (contype 1) against terrain (conaffinity 1), 2 x 5 = 10 pairs. -->
<mujoco model="balancer">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" solver="Newton" iterations="4" ls_iterations="8"/>
  <default>
    <geom contype="0" conaffinity="0" friction="1 0.005 0.0001"/>
  </default>
  <worldbody>
    <light pos="4 -4 4" dir="0 1 -1"/>
    <!-- Course, axle distance 0 at x = 0: 3 m flat from x = -1, 2 m at -20 deg, 2 m flat,
         3 m at +10 deg (flag at 9 m travelled), 1 m plateau. Half-thickness 0.2, half-width 1. -->
    <geom name="flat_start" type="box" size="1.5 1 0.2" pos="0.5 0 -0.2" euler="0 0 0" conaffinity="1" rgba="0.6 0.6 0.6 1"/>
    <geom name="slope_down" type="box" size="1 1 0.2" pos="2.871289 0 -0.529959" euler="0 20 0" conaffinity="1" rgba="0.5 0.5 0.5 1"/>
    <geom name="flat_low" type="box" size="1 1 0.2" pos="4.879385 0 -0.884040" euler="0 0 0" conaffinity="1" rgba="0.6 0.6 0.6 1"/>
    <geom name="slope_up" type="box" size="1.5 1 0.2" pos="7.391327 0 -0.620530" euler="0 -10 0" conaffinity="1" rgba="0.5 0.5 0.5 1"/>
    <geom name="plateau" type="box" size="0.5 1 0.2" pos="9.333809 0 -0.363096" euler="0 0 0" conaffinity="1" rgba="0.6 0.6 0.6 1"/>
    <site name="flag" type="cylinder" size="0.01 0.5" pos="8.833809 0 0.336904" rgba="1 0 0 1"/>

    <!-- Planar root at the axle: qpos = (x, z, pitch, wheel_left, wheel_right); pitch > 0 leans
         the top forward (+x). qpos = 0 puts the wheels exactly on the start flat. -->
    <body name="robot" pos="0 0 0.1">
      <joint name="root_x" type="slide" axis="1 0 0"/>
      <joint name="root_z" type="slide" axis="0 0 1"/>
      <joint name="pitch" type="hinge" axis="0 1 0"/>
      <geom name="body" type="box" size="0.025 0.1 0.2" pos="0 0 0.2" mass="0.9" rgba="0.8 0.1 0.1 1"/>
      <body name="wheel_left" pos="0 0.13 0">
        <joint name="wheel_left" type="hinge" axis="0 1 0"/>
        <!-- Thin disk of 0.4 kg: I_axis = m r^2 / 2, I_diameter = m r^2 / 4. -->
        <inertial pos="0 0 0" mass="0.4" diaginertia="0.001 0.002 0.001"/>
        <geom name="wheel_left" type="sphere" size="0.1" mass="0" contype="1" rgba="0.2 0.2 0.2 0.3"/>
        <geom name="wheel_left_visual" type="cylinder" size="0.1 0.01" euler="90 0 0" mass="0" group="1" rgba="0.2 0.2 0.2 1"/>
      </body>
      <body name="wheel_right" pos="0 -0.13 0">
        <joint name="wheel_right" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="0.4" diaginertia="0.001 0.002 0.001"/>
        <geom name="wheel_right" type="sphere" size="0.1" mass="0" contype="1" rgba="0.2 0.2 0.2 0.3"/>
        <geom name="wheel_right_visual" type="cylinder" size="0.1 0.01" euler="90 0 0" mass="0" group="1" rgba="0.2 0.2 0.2 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- Wheel speed servos, torque kv (target - joint speed), clipped to +-forcerange N m; the
         target (ctrl, rad/s, relative to the body) integrates the commanded acceleration. -->
    <velocity name="wheel_left" joint="wheel_left" kv="1" forcerange="-1 1"/>
    <velocity name="wheel_right" joint="wheel_right" kv="1" forcerange="-1 1"/>
  </actuator>
</mujoco>
