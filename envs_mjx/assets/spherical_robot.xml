<!-- Spherical robot of seeds/002 (section 1, Fig. 1): a shell rolling on the floor; inside, a platform
     hanging from the shell centre on a ball joint; under it a fork turned about the platform's vertical
     axis by one motor; in the fork a wheel spun by a second motor, rolling on the inside of the shell.
     Spec, units and modelling choices: envs_mjx/spherical.py and docs/spherical.md.

     The wheel's rolling on the inner surface (radius R_in = 0.145, wheel r = 0.04) is the "gear"
     contact of the project's MJX notes: a sphere "hub" of radius rho fixed at the shell centre touches
     a small sphere "gear" of radius r' concentric with the wheel, with rho + r' = R_in - r and
     r' / rho = r / R_in, so that no slip between hub and gear is exactly the no-slip condition of the
     real wheel on the shell (Omega_x = 0, R_in Omega_y = r phi_dot in the fork frame), with the sense
     of the wheel reversed: the wheel joint's axis is -y so that positive wheel speed is the real
     wheel's. rho = 0.082297, r' = 0.022703, each enlarged by half of a 0.5 mm preload overlap (the
     contact point sits in the middle of the overlap, so an unequal split changes the gear ratio).
     The hub-gear contact is stiffer than the default (solimp 0.99) so that the soft contact's creep
     under the drive force stays below 1e-3 of the wheel speed while accelerating.
     Contacts: floor (contype 1) with shell (conaffinity 1), hub (contype 2) with gear (conaffinity 2):
     2 contact slots in all. -->
<mujoco model="spherical_robot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" solver="Newton" iterations="2" ls_iterations="4"/>
  <default>
    <geom contype="0" conaffinity="0" condim="3" friction="1 0.005 0.0001" mass="0"/>
  </default>
  <worldbody>
    <light pos="0 -3 4" dir="0 1 -1"/>
    <geom name="floor" type="plane" size="0 0 0.05" contype="1" rgba="0.8 0.8 0.8 1"/>
    <body name="shell" pos="0 0 0.15">
      <freejoint name="shell"/>
      <!-- Thin shell of 0.6 kg, R_out 0.15: I = 2/3 m R^2. -->
      <inertial pos="0 0 0" mass="0.6" diaginertia="0.009 0.009 0.009"/>
      <geom name="shell" type="sphere" size="0.15" conaffinity="1" rgba="0.6 0.8 1 0.25"/>
      <geom name="hub" type="sphere" size="0.08254730" contype="2" friction="1.5 0.005 0.0001" solimp="0.99 0.999 0.001" group="3"/>
      <body name="platform">
        <joint name="platform" type="ball" pos="0 0 0"/>
        <!-- 1.2 kg (electronics and the batteries under it), centre of mass 6 cm below the shell
             centre: the pendulum that keeps it level. Roughly a disk of radius 0.1. -->
        <inertial pos="0 0 -0.06" mass="1.2" diaginertia="0.003 0.003 0.006"/>
        <geom name="platform_visual" type="cylinder" size="0.1 0.01" pos="0 0 -0.03" group="1" rgba="0.3 0.3 0.3 1"/>
        <body name="fork">
          <!-- Fork motor: torque gear * ctrl, back-EMF as joint damping. -->
          <joint name="fork" type="hinge" axis="0 0 1" damping="0.004"/>
          <inertial pos="0 0 -0.07" mass="0.15" diaginertia="0.0001 0.0001 0.0001"/>
          <geom name="fork_visual" type="box" size="0.005 0.03 0.035" pos="0 0 -0.07" group="1" rgba="0.8 0.5 0.1 1"/>
          <body name="wheel" pos="0 0 -0.105">
            <!-- Axis -y: the gear contact reverses the wheel's sense (see the header). -->
            <joint name="wheel" type="hinge" axis="0 -1 0" damping="0.003"/>
            <!-- Disk of 0.1 kg, r = 0.04: I_axis = m r^2 / 2, I_diameter = m r^2 / 4. -->
            <inertial pos="0 0 0" mass="0.1" diaginertia="0.00004 0.00008 0.00004"/>
            <geom name="gear" type="sphere" size="0.02295270" conaffinity="2" friction="1.5 0.005 0.0001" solimp="0.99 0.999 0.001" group="3"/>
            <geom name="wheel_visual" type="cylinder" size="0.04 0.008" euler="1.5707963 0 0" group="1" rgba="0.1 0.1 0.1 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- ctrl in [-1, 1] (fork) and [0, 1] (wheel, forward only as in the paper), torque = gear * ctrl
         minus the joint damping's back-EMF; gear = the motors' stall torques, N m. -->
    <motor name="fork" joint="fork" gear="0.01" ctrlrange="-1 1"/>
    <motor name="wheel" joint="wheel" gear="0.06" ctrlrange="0 1"/>
  </actuator>
</mujoco>
