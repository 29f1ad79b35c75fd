<!-- CLS2 CartPole with Sutton and Barto dynamics: cart 1.0 kg on a frictionless rail, pole a
     uniform rod of 0.1 kg and half-length 0.5 m (inertia m l^2 / 3 about its centre).
     Pole angle 0 is upright; positive angles lean the pole towards +x. -->
<mujoco model="cartpole">
  <include file="common/materials.xml"/>
  <compiler angle="radian"/>
  <!-- RK4 at 2 ms: 10 substeps per 0.02 s control period, as CLS2. -->
  <option timestep="0.002" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light name="light" pos="0 -3 4" dir="0 1 -1"/>
    <!-- Decoration only (no contacts): 1.2 m below the rail, so a pole hanging down (1 m) is drawn above it. -->
    <geom name="floor" type="plane" pos="0 0 -1.2" size="4 2 0.1" material="grid" contype="0" conaffinity="0"/>
    <camera name="front" pos="0 -5 0.5" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <camera name="track_cart" mode="trackcom" pos="0 -3 0.5" xyaxes="1 0 0 0 0 1" target="cart"/>
    <geom name="rail" type="capsule" fromto="-2.6 0 0 2.6 0 0" size="0.015" material="decoration" contype="0" conaffinity="0"/>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0" limited="false"/>
      <inertial pos="0 0 0" mass="1" diaginertia="1e-6 1e-6 1e-6"/>
      <geom name="cart" type="box" size="0.15 0.1 0.06" material="self" contype="0" conaffinity="0" mass="0"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0" limited="false"/>
        <inertial pos="0 0 0.5" mass="0.1" diaginertia="0.00833333333 0.00833333333 1e-8"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 1" size="0.02" material="effector" contype="0" conaffinity="0" mass="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="force" joint="slider" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
