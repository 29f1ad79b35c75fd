<!-- CLS2 mountain car: a point mass on the hill H(s) under gravity, pushed tangentially.

Coordinates: x is the position s along the ground, z the height. The car has two slide
joints (x, z) and the joint equality `hill` keeps z = H(x). H is piecewise (s^2 + s left of
0, s / sqrt(1 + 5 s^2) right of it), which no fixed MuJoCo polynomial can express, so the
domain module re-centres the constraint polynomial on the car's position before every
physics step (its Taylor expansion to third order, raised by the curvature term that MuJoCo's
constraint dynamics leave out) and sets the push actuator's gear to
1/cos(slope), so that the tangential component of the horizontal push equals the command F.
The hill drawn here is decoration: it has no contacts.
-->
<mujoco model="mountain_car">
  <include file="common/materials.xml"/>
  <compiler angle="radian"/>
  <!-- RK4 at 5 ms (10 substeps per 0.05 s control period, as CLS2) with a stiff constraint,
       within the position and velocity bounds of tests/test_dynamics.py against the accurately
       integrated CLS2 equation. Each car has one equality row, independent of every other car's
       (the vector env packs hundreds into one model): PGS solves such rows exactly and more
       cheaply than Newton, and island discovery, which would make each car its own island,
       costs more per step than it saves. -->
  <option timestep="0.005" integrator="RK4" solver="PGS" gravity="0 0 -9.81">
    <flag contact="disable" refsafe="disable" island="disable"/>
  </option>
  <worldbody>
    <light name="light" pos="0 -2 3" dir="0 1 -1"/>
    <geom name="floor" type="plane" pos="0 0 -0.5" size="3 2 0.1" material="grid" contype="0" conaffinity="0"/>
    <camera name="side" pos="-0.2 -3.2 0.2" xyaxes="1 0 0 0 0.1 1" fovy="45"/>
    <camera name="track_car" mode="trackcom" pos="0 -1.5 0.3" xyaxes="1 0 0 0 0.2 1" target="car"/>
    <geom name="goal_flag" type="box" pos="0.7 0 0.5269" size="0.01 0.01 0.15" material="target" contype="0" conaffinity="0"/>
    <geom name="hill_0" type="capsule" fromto="-1.3000 0 0.3600 -1.2500 0 0.2825" size="0.02" material="track"/>
    <geom name="hill_1" type="capsule" fromto="-1.2500 0 0.2825 -1.2000 0 0.2100" size="0.02" material="track"/>
    <geom name="hill_2" type="capsule" fromto="-1.2000 0 0.2100 -1.1500 0 0.1425" size="0.02" material="track"/>
    <geom name="hill_3" type="capsule" fromto="-1.1500 0 0.1425 -1.1000 0 0.0800" size="0.02" material="track"/>
    <geom name="hill_4" type="capsule" fromto="-1.1000 0 0.0800 -1.0500 0 0.0225" size="0.02" material="track"/>
    <geom name="hill_5" type="capsule" fromto="-1.0500 0 0.0225 -1.0000 0 -0.0300" size="0.02" material="track"/>
    <geom name="hill_6" type="capsule" fromto="-1.0000 0 -0.0300 -0.9500 0 -0.0775" size="0.02" material="track"/>
    <geom name="hill_7" type="capsule" fromto="-0.9500 0 -0.0775 -0.9000 0 -0.1200" size="0.02" material="track"/>
    <geom name="hill_8" type="capsule" fromto="-0.9000 0 -0.1200 -0.8500 0 -0.1575" size="0.02" material="track"/>
    <geom name="hill_9" type="capsule" fromto="-0.8500 0 -0.1575 -0.8000 0 -0.1900" size="0.02" material="track"/>
    <geom name="hill_10" type="capsule" fromto="-0.8000 0 -0.1900 -0.7500 0 -0.2175" size="0.02" material="track"/>
    <geom name="hill_11" type="capsule" fromto="-0.7500 0 -0.2175 -0.7000 0 -0.2400" size="0.02" material="track"/>
    <geom name="hill_12" type="capsule" fromto="-0.7000 0 -0.2400 -0.6500 0 -0.2575" size="0.02" material="track"/>
    <geom name="hill_13" type="capsule" fromto="-0.6500 0 -0.2575 -0.6000 0 -0.2700" size="0.02" material="track"/>
    <geom name="hill_14" type="capsule" fromto="-0.6000 0 -0.2700 -0.5500 0 -0.2775" size="0.02" material="track"/>
    <geom name="hill_15" type="capsule" fromto="-0.5500 0 -0.2775 -0.5000 0 -0.2800" size="0.02" material="track"/>
    <geom name="hill_16" type="capsule" fromto="-0.5000 0 -0.2800 -0.4500 0 -0.2775" size="0.02" material="track"/>
    <geom name="hill_17" type="capsule" fromto="-0.4500 0 -0.2775 -0.4000 0 -0.2700" size="0.02" material="track"/>
    <geom name="hill_18" type="capsule" fromto="-0.4000 0 -0.2700 -0.3500 0 -0.2575" size="0.02" material="track"/>
    <geom name="hill_19" type="capsule" fromto="-0.3500 0 -0.2575 -0.3000 0 -0.2400" size="0.02" material="track"/>
    <geom name="hill_20" type="capsule" fromto="-0.3000 0 -0.2400 -0.2500 0 -0.2175" size="0.02" material="track"/>
    <geom name="hill_21" type="capsule" fromto="-0.2500 0 -0.2175 -0.2000 0 -0.1900" size="0.02" material="track"/>
    <geom name="hill_22" type="capsule" fromto="-0.2000 0 -0.1900 -0.1500 0 -0.1575" size="0.02" material="track"/>
    <geom name="hill_23" type="capsule" fromto="-0.1500 0 -0.1575 -0.1000 0 -0.1200" size="0.02" material="track"/>
    <geom name="hill_24" type="capsule" fromto="-0.1000 0 -0.1200 -0.0500 0 -0.0775" size="0.02" material="track"/>
    <geom name="hill_25" type="capsule" fromto="-0.0500 0 -0.0775 -0.0000 0 -0.0300" size="0.02" material="track"/>
    <geom name="hill_26" type="capsule" fromto="-0.0000 0 -0.0300 0.0500 0 0.0197" size="0.02" material="track"/>
    <geom name="hill_27" type="capsule" fromto="0.0500 0 0.0197 0.1000 0 0.0676" size="0.02" material="track"/>
    <geom name="hill_28" type="capsule" fromto="0.1000 0 0.0676 0.1500 0 0.1122" size="0.02" material="track"/>
    <geom name="hill_29" type="capsule" fromto="0.1500 0 0.1122 0.2000 0 0.1526" size="0.02" material="track"/>
    <geom name="hill_30" type="capsule" fromto="0.2000 0 0.1526 0.2500 0 0.1882" size="0.02" material="track"/>
    <geom name="hill_31" type="capsule" fromto="0.2500 0 0.1882 0.3000 0 0.2191" size="0.02" material="track"/>
    <geom name="hill_32" type="capsule" fromto="0.3000 0 0.2191 0.3500 0 0.2456" size="0.02" material="track"/>
    <geom name="hill_33" type="capsule" fromto="0.3500 0 0.2456 0.4000 0 0.2681" size="0.02" material="track"/>
    <geom name="hill_34" type="capsule" fromto="0.4000 0 0.2681 0.4500 0 0.2872" size="0.02" material="track"/>
    <geom name="hill_35" type="capsule" fromto="0.4500 0 0.2872 0.5000 0 0.3033" size="0.02" material="track"/>
    <geom name="hill_36" type="capsule" fromto="0.5000 0 0.3033 0.5500 0 0.3170" size="0.02" material="track"/>
    <geom name="hill_37" type="capsule" fromto="0.5500 0 0.3170 0.6000 0 0.3286" size="0.02" material="track"/>
    <geom name="hill_38" type="capsule" fromto="0.6000 0 0.3286 0.6500 0 0.3384" size="0.02" material="track"/>
    <geom name="hill_39" type="capsule" fromto="0.6500 0 0.3384 0.7000 0 0.3469" size="0.02" material="track"/>
    <geom name="hill_40" type="capsule" fromto="0.7000 0 0.3469 0.7500 0 0.3541" size="0.02" material="track"/>
    <geom name="hill_41" type="capsule" fromto="0.7500 0 0.3541 0.8000 0 0.3604" size="0.02" material="track"/>
    <geom name="hill_42" type="capsule" fromto="0.8000 0 0.3604 0.8500 0 0.3658" size="0.02" material="track"/>
    <geom name="hill_43" type="capsule" fromto="0.8500 0 0.3658 0.9000 0 0.3705" size="0.02" material="track"/>
    <geom name="hill_44" type="capsule" fromto="0.9000 0 0.3705 0.9500 0 0.3746" size="0.02" material="track"/>
    <geom name="hill_45" type="capsule" fromto="0.9500 0 0.3746 1.0000 0 0.3782" size="0.02" material="track"/>
    <body name="car">
      <joint name="x" type="slide" axis="1 0 0" limited="false"/>
      <joint name="z" type="slide" axis="0 0 1" limited="false"/>
      <inertial pos="0 0 0" mass="1" diaginertia="1e-6 1e-6 1e-6"/>
      <geom name="car" type="sphere" size="0.05" material="self" contype="0" conaffinity="0" mass="0"/>
    </body>
  </worldbody>
  <equality>
    <joint name="hill" joint1="z" joint2="x" polycoef="0 1 1 0 0" solref="0.01 1" solimp="0.9999 0.9999 0.001"/>
  </equality>
  <actuator>
    <motor name="push" joint="x" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
