<!--
  Tire removal: a Cartesian gantry carries a drill (pointing -x) in front of a
  car wheel with four lug nuts.

  Grid: the drill tip moves between the centres of a 2 x 5 x 5 grid of cells,
  pitch 0.1 m; cell (0, 0, 0) is where the tip sits at qpos = 0, i.e. world
  (0, 0, 0.3). Layer x = 0 lies against the wheel face (the wheel is in the y-z
  plane, its axle along x); layer x = 1 is one cell back. The slide-joint ranges
  are the cell range plus a quarter cell on each side.

  Collisions: only the drill tip ("tip", contype 1) collides, with solids
  (conaffinity 1): tire, rim, hub cap and nut heads. simulator/tire.py places the
  wheel at the layout's hub cell and the nut bodies at its nut cells.
-->
<mujoco model="latchgraph-tire">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <size memory="2M"/>

  <custom>
    <numeric name="grid_shape" data="2 5 5"/>
    <numeric name="grid_pitch" data="0.1"/>
  </custom>

  <visual>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <quality shadowsize="0"/>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0" condim="1" solref="0.004 1"/>
    <default class="solid">
      <geom conaffinity="1"/>
    </default>
    <default class="rail">
      <geom type="box" rgba="0.55 0.58 0.62 1"/>
    </default>
    <default class="nut">
      <geom conaffinity="1" type="cylinder" pos="-0.024 0 0" zaxis="1 0 0" size="0.017 0.008" rgba="0.35 0.35 0.38 1"/>
      <site type="sphere" size="0.03" rgba="0 1 0 0"/>
    </default>
    <joint type="slide" limited="true" damping="0" solreflimit="0.004 1" armature="0.01"/>
    <position kp="16000" dampratio="1"/>
  </default>

  <asset>
    <texture name="floor" type="2d" builtin="checker" width="256" height="256" rgb1="0.55 0.55 0.55" rgb2="0.47 0.47 0.47"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.85 0.95" rgb2="0.35 0.45 0.6" width="64" height="64"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 2" dir="-0.4 0.3 -1" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" pos="0 0.2 0" size="2 2 0.05" material="floor"/>

    <!-- gantry frame: two ceiling-hung rails along x -->
    <geom name="rail0" class="rail" pos="0.05 -0.35 1.2" size="0.3 0.015 0.015"/>
    <geom name="rail1" class="rail" pos="0.05 0.75 1.2" size="0.3 0.015 0.015"/>

    <!-- centre of the grid: the camera looks at it -->
    <body name="workspace" pos="-0.05 0.3 0.47"/>

    <body name="bridge" pos="0.13 0.2 1.2" gravcomp="1">
      <joint name="slide_x" axis="1 0 0" range="-0.025 0.125"/>
      <geom name="bridge" class="rail" size="0.02 0.565 0.012" mass="0.1" rgba="0.3 0.45 0.7 1"/>
      <body name="carriage" pos="0 -0.2 0" gravcomp="1">
        <joint name="slide_y" axis="0 1 0" range="-0.025 0.425"/>
        <geom name="carriage" type="box" size="0.04 0.04 0.03" mass="0.1" rgba="0.25 0.35 0.55 1"/>
        <body name="quill" pos="-0.13 0 -0.9" gravcomp="1">
          <joint name="slide_z" axis="0 0 1" range="-0.025 0.425"/>
          <geom name="quill" type="cylinder" fromto="0.13 0 0.028 0.13 0 0.95" size="0.01" mass="0.1" rgba="0.7 0.7 0.72 0.35"/>
          <geom name="drill_body" type="cylinder" fromto="0.065 0 0 0.19 0 0" size="0.028" mass="0.5" rgba="0.95 0.7 0.1 1"/>
          <geom name="drill_handle" type="box" pos="0.155 0 -0.06" size="0.017 0.014 0.045" mass="0.1" rgba="0.15 0.15 0.15 1"/>
          <geom name="chuck" type="cylinder" fromto="0.045 0 0 0.065 0 0" size="0.016" mass="0.05" rgba="0.2 0.2 0.22 1"/>
          <geom name="socket" type="cylinder" fromto="0.006 0 0 0.045 0 0" size="0.011" mass="0.05" rgba="0.75 0.75 0.78 1"/>
          <geom name="tip" type="sphere" size="0.01" contype="1" conaffinity="0" mass="0.05" rgba="0.75 0.75 0.78 1"/>
          <site name="tip" size="0.004" rgba="1 0 0 0"/>
        </body>
      </body>
    </body>

    <!-- wheel: body origin = centre of the hub cell (the tip's rest point at the hub); axle along x -->
    <body name="wheel" pos="0 0.2 0.5">
      <geom name="tire" class="solid" type="cylinder" pos="-0.085 0 0" zaxis="1 0 0" size="0.25 0.045" rgba="0.1 0.1 0.1 1"/>
      <geom name="rim" class="solid" type="cylinder" pos="-0.04 0 0" zaxis="1 0 0" size="0.185 0.01" rgba="0.72 0.74 0.78 1"/>
      <geom name="hub_cap" class="solid" type="cylinder" pos="-0.024 0 0" zaxis="1 0 0" size="0.045 0.008" rgba="0.55 0.58 0.65 1"/>
      <geom name="axle" type="cylinder" fromto="-0.13 0 0 -0.45 0 0" size="0.04" rgba="0.3 0.3 0.3 1"/>
      <geom name="car_body" type="box" pos="-0.6 0 0.05" size="0.15 0.45 0.35" rgba="0.7 0.15 0.15 1"/>
      <site name="hub" type="sphere" size="0.03" rgba="0 0 1 0"/>
      <body name="nut0" pos="0 -0.1 -0.1" childclass="nut"><geom name="nut0"/><site name="nut0"/></body>
      <body name="nut1" pos="0 0.1 -0.1" childclass="nut"><geom name="nut1"/><site name="nut1"/></body>
      <body name="nut2" pos="0 -0.1 0.1" childclass="nut"><geom name="nut2"/><site name="nut2"/></body>
      <body name="nut3" pos="0 0.1 0.1" childclass="nut"><geom name="nut3"/><site name="nut3"/></body>
    </body>
    <camera name="overview" pos="0.85 -0.45 0.8" mode="targetbody" target="workspace" fovy="45"/>
  </worldbody>

  <actuator>
    <position name="act_x" joint="slide_x" ctrlrange="-0.05 0.15"/>
    <position name="act_y" joint="slide_y" ctrlrange="-0.05 0.45"/>
    <position name="act_z" joint="slide_z" ctrlrange="-0.05 0.45"/>
  </actuator>
</mujoco>
