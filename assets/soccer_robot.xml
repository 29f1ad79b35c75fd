<!-- CAMBADA-style RoboCup Middle Size League robot, FIFA size-5 ball and an 18 m x 12 m field.
     Facts and modelling choices: brl_mujoco/envs/domains/soccer.py.

     Frames: world x, y on the floor (z up), field centre at the origin; the robot's forward
     axis is its body x (heading 0 = world +x), the grabber in front.

     Robot: a planar base (slide robot_x, slide robot_y, hinge robot_yaw; no wheel contact)
     driven by three `<velocity>` actuators, one per omni wheel, acting through a site at the
     wheel's floor contact point whose x-axis is the wheel's drive direction. Wheels sit 0.2 m
     from the centre with axles at 30, 150 and 270 degrees (drive directions at 120, 240, 0
     degrees); gear = 1 / wheel radius (0.05 m) makes ctrl the wheel speed in rad/s and the
     actuator force the wheel torque (forcerange 4 N m = 80 N at the floor).

     Grabber: two spring-loaded levers (hinge about the robot's lateral axis, pivot behind and
     below each roller, stopped at the rest angle 0, preload 0.5 N m) each carrying a driven
     roller (sphere collider of radius 0.03 m, friction 1.5) that touches the top-rear of a
     held ball and spins it towards the robot. Roller drive: torque 0.5 N m at low speed, a
     velocity servo towards 40 rad/s (no control input: it is always on). Robot geoms never
     touch the floor or each other (contype 1, conaffinity 0); only the ball (conaffinity 1)
     collides with them and with the floor.

     Ball: not a free joint but slide x, y, z plus a ball joint, which is the same rigid body
     dynamics; the vector environment places replicas in offset frames, and slide joints keep
     qpos relative to that frame where a free joint's would be in world coordinates. -->
<mujoco model="soccer_robot">
  <include file="common/materials.xml"/>
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" gravity="0 0 -9.81"/>
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" mass="0"/>
    </default>
    <default class="robot_collision">
      <geom contype="1" conaffinity="0" group="3" priority="1" condim="3" friction="0.5 0.005 0.0001"/>
    </default>
    <default class="wheel">
      <velocity kv="1.25" gear="20 0 0 0 0 0" forcerange="-4 4"/>
    </default>
  </default>
  <asset>
    <material name="field_green" rgba="0.15 0.45 0.18 1"/>
    <material name="line_white" rgba="0.95 0.95 0.95 1"/>
    <material name="goal_yellow" rgba="0.95 0.85 0.1 1"/>
    <material name="goal_blue" rgba="0.15 0.3 0.9 1"/>
    <material name="ball_orange" rgba="1 0.45 0.05 1"/>
    <material name="robot_black" rgba="0.12 0.12 0.12 1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 12" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="overview" pos="0 -7 6" mode="targetbody" target="robot" fovy="50"/>
    <camera name="field" pos="0 -11 13" xyaxes="1 0 0 0 0.76 0.65" fovy="60"/>
    <!-- The floor: the only physical world geom (the vector environment keeps planes only).
         Low friction: MuJoCo takes the larger of a pair, so the ball's values rule. -->
    <geom name="floor" type="plane" size="11 8 0.1" material="field_green" friction="0.1 0.001 0.0001"
          contype="1" conaffinity="0" condim="3"/>
    <!-- Field markings (MSL 18 m x 12 m), visual only. -->
    <geom name="line_left_touch" class="visual" type="box" pos="0 6 0.001" size="9 0.0625 0.001" material="line_white"/>
    <geom name="line_right_touch" class="visual" type="box" pos="0 -6 0.001" size="9 0.0625 0.001" material="line_white"/>
    <geom name="line_own_goal" class="visual" type="box" pos="-9 0 0.001" size="0.0625 6 0.001" material="line_white"/>
    <geom name="line_opp_goal" class="visual" type="box" pos="9 0 0.001" size="0.0625 6 0.001" material="line_white"/>
    <geom name="line_middle" class="visual" type="box" pos="0 0 0.001" size="0.0625 6 0.001" material="line_white"/>
    <geom name="centre_circle" class="visual" type="cylinder" pos="0 0 0.0005" size="2 0.0005" material="line_white"/>
    <geom name="centre_circle_inner" class="visual" type="cylinder" pos="0 0 0.001" size="1.875 0.0006" material="field_green"/>
    <!-- Goals 2 m wide, 1 m high, visual only (no task uses them physically). -->
    <geom name="goal_own_left_post" class="visual" type="cylinder" pos="-9 1 0.5" size="0.0625 0.5" material="goal_yellow"/>
    <geom name="goal_own_right_post" class="visual" type="cylinder" pos="-9 -1 0.5" size="0.0625 0.5" material="goal_yellow"/>
    <geom name="goal_own_bar" class="visual" type="box" pos="-9 0 1" size="0.0625 1 0.0625" material="goal_yellow"/>
    <geom name="goal_opp_left_post" class="visual" type="cylinder" pos="9 1 0.5" size="0.0625 0.5" material="goal_blue"/>
    <geom name="goal_opp_right_post" class="visual" type="cylinder" pos="9 -1 0.5" size="0.0625 0.5" material="goal_blue"/>
    <geom name="goal_opp_bar" class="visual" type="box" pos="9 0 1" size="0.0625 1 0.0625" material="goal_blue"/>
    <!-- The task target (position and heading) is fixed at the origin, heading +x. -->
    <geom name="target_marker" class="visual" type="cylinder" pos="0 0 0.002" size="0.25 0.002" material="target"/>
    <geom name="target_heading" class="visual" type="box" pos="0.25 0 0.003" size="0.25 0.02 0.002" material="target"/>

    <body name="robot" pos="0 0 0">
      <joint name="robot_x" type="slide" axis="1 0 0"/>
      <joint name="robot_y" type="slide" axis="0 1 0"/>
      <joint name="robot_yaw" type="hinge" axis="0 0 1"/>
      <!-- 25 kg chassis, 0.24 m radius, 0.02 to 0.78 m high (MSL: 52 cm, 80 cm, 40 kg). -->
      <geom name="chassis" class="robot_collision" type="cylinder" pos="0 0 0.4" size="0.24 0.38" mass="25"/>
      <geom name="chassis_visual" class="visual" type="cylinder" pos="0 0 0.4" size="0.24 0.38" material="robot_black"/>
      <geom name="front_marker" class="visual" type="box" pos="0.2 0 0.78" size="0.04 0.02 0.005" material="self"/>
      <camera name="onboard" pos="0 0 0.8" xyaxes="0 -1 0 0.5 0 0.866" fovy="80"/>
      <!-- Wheels (visual) and their drive sites at the contact points: site x = drive direction. -->
      <geom name="wheel_1_visual" class="visual" type="cylinder" pos="0.1732 0.1 0.05" size="0.05 0.015" zaxis="0.866 0.5 0" material="track"/>
      <geom name="wheel_2_visual" class="visual" type="cylinder" pos="-0.1732 0.1 0.05" size="0.05 0.015" zaxis="-0.866 0.5 0" material="track"/>
      <geom name="wheel_3_visual" class="visual" type="cylinder" pos="0 -0.2 0.05" size="0.05 0.015" zaxis="0 -1 0" material="track"/>
      <site name="wheel_1" pos="0.1732 0.1 0" euler="0 0 120" size="0.01"/>
      <site name="wheel_2" pos="-0.1732 0.1 0" euler="0 0 240" size="0.01"/>
      <site name="wheel_3" pos="0 -0.2 0" euler="0 0 0" size="0.01"/>
      <!-- The mouth: two bumpers beside the held ball (clear of it when centred) that keep it
           from sliding round the convex chassis while the robot turns. -->
      <geom name="mouth_left" class="robot_collision" type="capsule" fromto="0.29 0.17 0.03 0.29 0.17 0.2" size="0.02" mass="0"/>
      <geom name="mouth_right" class="robot_collision" type="capsule" fromto="0.29 -0.17 0.03 0.29 -0.17 0.2" size="0.02" mass="0"/>
      <geom name="mouth_left_visual" class="visual" type="capsule" fromto="0.29 0.17 0.03 0.29 0.17 0.2" size="0.02" material="track"/>
      <geom name="mouth_right_visual" class="visual" type="capsule" fromto="0.29 -0.17 0.03 0.29 -0.17 0.2" size="0.02" material="track"/>
      <site name="grab_point" pos="0.35 0 0.11" size="0.02" rgba="1 0 0 0.3"/>
      <!-- Grabber levers: rest angle 0 at the upper joint limit; positive angles press the
           roller down onto the ball. Spring k = 5 N m/rad with springref 0.1: 0.5 N m preload. -->
      <body name="lever_left" pos="0.2 0.068 0.17">
        <joint name="lever_left" type="hinge" axis="0 1 0" range="-40 0" stiffness="5" springref="5.7296" damping="0.5" armature="0.001"/>
        <geom name="lever_left_visual" class="visual" type="capsule" fromto="0 0 0 0.0888 0 0.0406" size="0.008" material="track"/>
        <inertial pos="0.05 0 0.02" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
        <body name="roller_left" pos="0.0888 0 0.0406">
          <joint name="roller_left" type="hinge" axis="0 0.8286 -0.5599" damping="0.001" armature="1e-5"/>
          <geom name="roller_left" class="robot_collision" type="sphere" size="0.03" friction="1.5 0.005 0.0001" mass="0.1"/>
          <geom name="roller_left_visual" class="visual" type="cylinder" size="0.03 0.015" zaxis="0 0.8286 -0.5599" material="effector"/>
        </body>
      </body>
      <body name="lever_right" pos="0.2 -0.068 0.17">
        <joint name="lever_right" type="hinge" axis="0 1 0" range="-40 0" stiffness="5" springref="5.7296" damping="0.5" armature="0.001"/>
        <geom name="lever_right_visual" class="visual" type="capsule" fromto="0 0 0 0.0888 0 0.0406" size="0.008" material="track"/>
        <inertial pos="0.05 0 0.02" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>
        <body name="roller_right" pos="0.0888 0 0.0406">
          <joint name="roller_right" type="hinge" axis="0 0.8286 0.5599" damping="0.001" armature="1e-5"/>
          <geom name="roller_right" class="robot_collision" type="sphere" size="0.03" friction="1.5 0.005 0.0001" mass="0.1"/>
          <geom name="roller_right_visual" class="visual" type="cylinder" size="0.03 0.015" zaxis="0 0.8286 0.5599" material="effector"/>
        </body>
      </body>
    </body>

    <!-- FIFA size 5: 0.43 kg, 0.22 m, thin shell (I = 2/3 m r^2). mu_roll 0.0085 m gives
         about 0.43 m/s^2 of rolling deceleration. qpos: ball_x, ball_y, ball_z (world, refs
         put the ball 2 m ahead of the robot on the floor), then the ball joint's quaternion. -->
    <body name="ball" pos="2 0 0.11">
      <joint name="ball_x" type="slide" axis="1 0 0" ref="2"/>
      <joint name="ball_y" type="slide" axis="0 1 0"/>
      <joint name="ball_z" type="slide" axis="0 0 1" ref="0.11"/>
      <joint name="ball_rot" type="ball"/>
      <geom name="ball" type="sphere" size="0.11" mass="0.43" shellinertia="true" condim="6"
            friction="0.5 0.005 0.0085" contype="1" conaffinity="1" material="ball_orange"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="wheel_1" class="wheel" site="wheel_1"/>
    <velocity name="wheel_2" class="wheel" site="wheel_2"/>
    <velocity name="wheel_3" class="wheel" site="wheel_3"/>
    <!-- Roller drives without a control input: force = 0.05 (40 - w), clipped to 0.5 N m. -->
    <general name="roller_left" joint="roller_left" gainprm="0" biastype="affine" biasprm="2 0 -0.05" forcerange="-0.5 0.5"/>
    <general name="roller_right" joint="roller_right" gainprm="0" biastype="affine" biasprm="2 0 -0.05" forcerange="-0.5 0.5"/>
  </actuator>
</mujoco>
