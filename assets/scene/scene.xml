<!--
  ambigrasp tabletop scene: a table, lights, the perception camera and a floating
  Franka-hand-like parallel-jaw gripper driven by a mocap weld.
  World frame: origin at the centre of the table top, z up, metres.
  envs/scene.py loads this file and inserts the object assets and bodies at the two
  marked comments; the file also loads on its own (an empty table) for inspection.
-->
<mujoco model="ambigrasp_tabletop">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" cone="elliptic" impratio="10" integrator="implicitfast"/>
  <size memory="16M"/>

  <visual>
    <!-- Software rendering: the default 4096 shadow map costs ~30x (DESIGN.md). -->
    <quality shadowsize="512" offsamples="0"/>
    <global offwidth="256" offheight="256" fovy="40"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.35 0.35 0.35" specular="0.05 0.05 0.05"/>
    <map znear="0.01" zfar="8"/>
  </visual>

  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
    <default class="collision">
      <geom group="3" condim="4" solref="0.004 1" solimp="0.95 0.99 0.001"/>
    </default>
    <default class="pad">
      <geom group="3" condim="6" friction="1.5 0.02 0.0005" solref="0.004 1" solimp="0.95 0.99 0.001" priority="1"/>
    </default>
  </default>

  <asset>
    <texture name="tex_checker" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.45 0.37 0.28" width="64" height="64"/>
    <texture name="tex_grain" type="2d" builtin="flat" mark="random" random="0.15" rgb1="0.6 0.6 0.58" markrgb="0.4 0.4 0.38" width="64" height="64"/>
    <texture name="tex_gradient" type="2d" builtin="gradient" rgb1="0.7 0.7 0.75" rgb2="0.35 0.35 0.4" width="64" height="64"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.55 0.6 0.65" rgb2="0.2 0.22 0.25" width="32" height="32"/>
    <material name="mat_table_checker" texture="tex_checker" texrepeat="6 6"/>
    <material name="mat_table_grain" texture="tex_grain" texrepeat="3 3"/>
    <material name="mat_table_gradient" texture="tex_gradient"/>
    <material name="mat_table_plain" rgba="0.5 0.5 0.5 1"/>
    <material name="mat_gripper" rgba="0.82 0.82 0.85 1" specular="0.3"/>
    <material name="mat_pad" rgba="0.15 0.15 0.15 1"/>
    <!-- OBJECT ASSETS -->
  </asset>

  <worldbody>
    <light name="key_light" pos="0.3 -0.3 1.2" dir="-0.25 0.25 -1" directional="false" castshadow="true" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1" cutoff="60"/>
    <light name="fill_light" pos="-0.5 0.2 1.0" dir="0.4 -0.1 -1" directional="true" castshadow="false" diffuse="0.25 0.25 0.25" specular="0 0 0"/>

    <geom name="table_top" type="box" pos="0 0 -0.02" size="0.35 0.35 0.02" material="mat_table_checker" condim="4" friction="0.8 0.005 0.0001"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>
    <!-- Inactive objects wait here, far outside the camera frustum. -->
    <geom name="parking" type="box" pos="6 0 -0.02" size="1 1 0.02" rgba="0.2 0.2 0.2 1" condim="3"/>

    <!-- Perception camera: ~0.45 m from the workspace centre, looking down ~55 degrees. -->
    <camera name="perception" mode="fixed" pos="0 -0.26 0.37" xyaxes="1 0 0 0 0.82 0.57" fovy="40"/>
    <camera name="overview" mode="fixed" pos="0.45 -0.55 0.45" xyaxes="0.77 0.64 0 -0.3 0.36 0.88" fovy="45"/>

    <body name="gripper_target" mocap="true" pos="0 0.3 0.45">
      <site name="gripper_target_site" size="0.005" rgba="0 1 0 0" group="4"/>
    </body>

    <!-- Franka-hand-like gripper: 0.08 m maximum opening, 2 cm wide pads. The hand frame's -z
         points from the palm to the fingertips; "tcp" is the centre between the pad tips. -->
    <body name="hand" pos="0 0.3 0.45" gravcomp="1">
      <freejoint name="hand_free"/>
      <inertial pos="0 0 -0.02" mass="0.7" diaginertia="0.002 0.0015 0.001"/>
      <geom name="hand_palm_visual" class="visual" type="box" size="0.022 0.1 0.025" pos="0 0 0.0" material="mat_gripper"/>
      <geom name="hand_palm_collision" class="collision" type="box" size="0.022 0.1 0.025" pos="0 0 0.0"/>
      <site name="tcp" pos="0 0 -0.105" size="0.004" rgba="1 0 0 0" group="4"/>
      <body name="finger_left" pos="0 0 -0.025" gravcomp="1">
        <joint name="finger_left_slide" type="slide" axis="0 1 0" range="0 0.04" damping="5" armature="0.01"/>
        <inertial pos="0 0.01 -0.04" mass="0.05" diaginertia="2e-5 2e-5 1e-5"/>
        <geom name="finger_left_visual" class="visual" type="box" size="0.01 0.006 0.045" pos="0 0.006 -0.045" material="mat_gripper"/>
        <geom name="finger_left_pad_visual" class="visual" type="box" size="0.01 0.002 0.0225" pos="0 0.001 -0.0675" material="mat_pad"/>
        <geom name="finger_left_collision" class="collision" type="box" size="0.01 0.006 0.02" pos="0 0.006 -0.02"/>
        <geom name="finger_left_pad" class="pad" type="box" size="0.01 0.006 0.025" pos="0 0.006 -0.065"/>
      </body>
      <body name="finger_right" pos="0 0 -0.025" gravcomp="1">
        <joint name="finger_right_slide" type="slide" axis="0 -1 0" range="0 0.04" damping="5" armature="0.01"/>
        <inertial pos="0 -0.01 -0.04" mass="0.05" diaginertia="2e-5 2e-5 1e-5"/>
        <geom name="finger_right_visual" class="visual" type="box" size="0.01 0.006 0.045" pos="0 -0.006 -0.045" material="mat_gripper"/>
        <geom name="finger_right_pad_visual" class="visual" type="box" size="0.01 0.002 0.0225" pos="0 -0.001 -0.0675" material="mat_pad"/>
        <geom name="finger_right_collision" class="collision" type="box" size="0.01 0.006 0.02" pos="0 -0.006 -0.02"/>
        <geom name="finger_right_pad" class="pad" type="box" size="0.01 0.006 0.025" pos="0 -0.006 -0.065"/>
      </body>
    </body>
    <!-- OBJECT BODIES -->
  </worldbody>

  <equality>
    <weld name="hand_weld" body1="gripper_target" body2="hand" solref="0.01 1" solimp="0.95 0.99 0.001"/>
  </equality>

  <contact>
    <exclude name="exclude_hand_left" body1="hand" body2="finger_left"/>
    <exclude name="exclude_hand_right" body1="hand" body2="finger_right"/>
    <exclude name="exclude_fingers" body1="finger_left" body2="finger_right"/>
  </contact>

  <actuator>
    <!-- Position-controlled fingers: ctrl is the opening of each finger (m), 0 = closed.
         forcerange caps the squeeze (Franka hand: 70 N continuous for both fingers). -->
    <position name="finger_left_act" joint="finger_left_slide" kp="600" ctrlrange="0 0.04" forcerange="-35 35"/>
    <position name="finger_right_act" joint="finger_right_slide" kp="600" ctrlrange="0 0.04" forcerange="-35 35"/>
  </actuator>

</mujoco>
