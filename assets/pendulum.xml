<!-- CLS2 SimplePole: a point mass m = 1 on a massless rod l = 1, joint friction mu = 0.05.
     Angle 0 is upright (the mass above the pivot); positive angles tip the mass towards +x. -->
<mujoco model="pendulum">
  <include file="common/materials.xml"/>
  <compiler angle="radian"/>
  <!-- RK4 at 10 ms: 10 substeps per 0.1 s control period. -->
  <option timestep="0.01" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light name="light" pos="0 -2 4" dir="0 1 -1"/>
    <geom name="floor" type="plane" pos="0 0 0" size="2 2 0.1" material="grid" contype="0" conaffinity="0"/>
    <camera name="front" pos="0 -4 1.5" xyaxes="1 0 0 0 0 1" fovy="50"/>
    <!-- A three-quarter view aimed at the pivot (the pole body's origin), wide enough for the whole swing. -->
    <camera name="oblique" pos="2.5 -3.5 2.6" mode="targetbody" target="pole" fovy="45"/>
    <geom name="base" type="cylinder" fromto="0 0.05 0 0 0.05 1.5" size="0.03" material="decoration" contype="0" conaffinity="0"/>
    <body name="pole" pos="0 0 1.5">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.05" limited="false"/>
      <inertial pos="0 0 1" mass="1" diaginertia="1e-8 1e-8 1e-8"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 1" size="0.02" material="self" contype="0" conaffinity="0" mass="0"/>
      <geom name="mass" type="sphere" pos="0 0 1" size="0.08" material="effector" contype="0" conaffinity="0" mass="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
