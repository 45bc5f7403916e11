<!--
  Painting: a Cartesian gantry carries a paint brush over a table with a paint
  bucket and a canvas (an easel board on one side of the workspace).

  Grid: the brush tip moves between the centres of a 4 x 4 x 3 grid of cells,
  pitch 0.1 m; cell (0, 0, 0) is where the tip sits at qpos = 0, i.e. world
  (0, 0, 0.05).  The slide-joint ranges are the cell range plus a quarter cell
  on each side, so a push out of the grid is stopped by the joint limit.

  Collisions: only the brush tip ("tip", contype 1) collides, and only with
  solids (conaffinity 1): bucket walls and bottom, canvas board, table.
  The bucket and canvas bodies are placed per layout by simulator/painting.py.
-->
<mujoco model="latchgraph-painting">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <size memory="2M"/>

  <custom>
    <numeric name="grid_shape" data="4 4 3"/>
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
    <joint type="slide" limited="true" damping="0" solreflimit="0.004 1" armature="0.01"/>
    <position kp="16000" dampratio="1"/>
  </default>

  <asset>
    <texture name="floor" type="2d" builtin="checker" width="256" height="256" rgb1="0.82 0.82 0.8" rgb2="0.72 0.72 0.7"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.85 0.95" rgb2="0.35 0.45 0.6" width="64" height="64"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 2" dir="0.3 0.4 -1" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" pos="0.15 0.15 -0.4" size="2 2 0.05" material="floor"/>
    <geom name="table" class="solid" type="box" pos="0.15 0.15 -0.02" size="0.38 0.38 0.02" rgba="0.6 0.45 0.3 1"/>
    <geom name="table_leg0" type="box" pos="-0.18 -0.18 -0.21" size="0.03 0.03 0.19" rgba="0.45 0.33 0.22 1"/>
    <geom name="table_leg1" type="box" pos="0.48 -0.18 -0.21" size="0.03 0.03 0.19" rgba="0.45 0.33 0.22 1"/>
    <geom name="table_leg2" type="box" pos="-0.18 0.48 -0.21" size="0.03 0.03 0.19" rgba="0.45 0.33 0.22 1"/>
    <geom name="table_leg3" type="box" pos="0.48 0.48 -0.21" size="0.03 0.03 0.19" rgba="0.45 0.33 0.22 1"/>

    <!-- gantry frame: two ceiling-hung rails along x -->
    <geom name="rail0" class="rail" pos="0.15 -0.3 1.0" size="0.385 0.015 0.015"/>
    <geom name="rail1" class="rail" pos="0.15 0.6 1.0" size="0.385 0.015 0.015"/>

    <!-- centre of the grid: the cameras look at it -->
    <body name="workspace" pos="0.15 0.15 0.12"/>

    <body name="bridge" pos="0 0.15 1.0" gravcomp="1">
      <joint name="slide_x" axis="1 0 0" range="-0.025 0.325"/>
      <geom name="bridge" class="rail" size="0.02 0.465 0.012" mass="0.1" rgba="0.3 0.45 0.7 1"/>
      <body name="carriage" pos="0 -0.15 0" gravcomp="1">
        <joint name="slide_y" axis="0 1 0" range="-0.025 0.325"/>
        <geom name="carriage" type="box" size="0.04 0.04 0.03" mass="0.1" rgba="0.25 0.35 0.55 1"/>
        <body name="quill" pos="0 0 -0.95" gravcomp="1">
          <joint name="slide_z" axis="0 0 1" range="-0.025 0.225"/>
          <geom name="quill" type="cylinder" fromto="0 0 0.12 0 0 0.98" size="0.01" mass="0.1" rgba="0.7 0.7 0.72 1"/>
          <geom name="handle" type="cylinder" fromto="0 0 0.045 0 0 0.13" size="0.009" mass="0.5" rgba="0.85 0.2 0.15 1"/>
          <geom name="ferrule" type="cylinder" fromto="0 0 0.022 0 0 0.045" size="0.013" mass="0.1" rgba="0.8 0.8 0.82 1"/>
          <geom name="bristles" type="box" pos="0 0 0.012" size="0.014 0.008 0.013" mass="0.05" rgba="0.93 0.85 0.6 1"/>
          <geom name="tip" type="sphere" size="0.01" contype="1" conaffinity="0" mass="0.05" rgba="0.93 0.85 0.6 1"/>
          <site name="tip" size="0.004" rgba="1 0 0 0"/>
        </body>
      </body>
    </body>

    <!-- paint bucket: body origin = centre of its cell (the tip's rest point inside) -->
    <body name="bucket" pos="0.1 0.2 0.05">
      <geom name="bucket_bottom" class="solid" type="box" pos="0 0 -0.046" size="0.04 0.04 0.004" rgba="0.6 0.6 0.63 1"/>
      <geom name="bucket_wall_px" class="solid" type="box" pos="0.035 0 -0.0075" size="0.005 0.04 0.0425" rgba="0.6 0.6 0.63 1"/>
      <geom name="bucket_wall_nx" class="solid" type="box" pos="-0.035 0 -0.0075" size="0.005 0.04 0.0425" rgba="0.6 0.6 0.63 1"/>
      <geom name="bucket_wall_py" class="solid" type="box" pos="0 0.035 -0.0075" size="0.03 0.005 0.0425" rgba="0.6 0.6 0.63 1"/>
      <geom name="bucket_wall_ny" class="solid" type="box" pos="0 -0.035 -0.0075" size="0.03 0.005 0.0425" rgba="0.6 0.6 0.63 1"/>
      <geom name="paint" type="box" pos="0 0 -0.018" size="0.03 0.03 0.024" rgba="0.1 0.3 0.85 1"/>
      <site name="bucket_interior" type="box" pos="0 0 -0.005" size="0.03 0.03 0.04" rgba="0 0 1 0"/>
    </body>

    <!-- canvas: body origin = centre of the grid face it stands beside; local +x points out of the grid -->
    <body name="canvas" pos="0.3 0.15 0.15">
      <geom name="canvas_board" class="solid" type="box" pos="0.035 0 0.01" size="0.005 0.24 0.17" rgba="0.97 0.97 0.94 1"/>
      <geom name="canvas_frame_top" type="box" pos="0.042 0 0.185" size="0.004 0.25 0.008" rgba="0.5 0.35 0.2 1"/>
      <geom name="canvas_frame_l" type="box" pos="0.042 -0.245 0.01" size="0.004 0.008 0.17" rgba="0.5 0.35 0.2 1"/>
      <geom name="canvas_frame_r" type="box" pos="0.042 0.245 0.01" size="0.004 0.008 0.17" rgba="0.5 0.35 0.2 1"/>
      <geom name="easel_leg_l" type="cylinder" fromto="0.05 -0.2 0.2 0.12 -0.2 -0.15" size="0.008" rgba="0.5 0.35 0.2 1"/>
      <geom name="easel_leg_r" type="cylinder" fromto="0.05 0.2 0.2 0.12 0.2 -0.15" size="0.008" rgba="0.5 0.35 0.2 1"/>
      <geom name="paint_splat" type="cylinder" pos="0.0295 0 0" zaxis="1 0 0" size="0.03 0.0005" rgba="0.1 0.3 0.85 0"/>
      <camera name="overview" pos="-0.72 -0.45 0.62" mode="targetbody" target="workspace" fovy="45"/>
    </body>
  </worldbody>

  <actuator>
    <position name="act_x" joint="slide_x" ctrlrange="-0.05 0.35"/>
    <position name="act_y" joint="slide_y" ctrlrange="-0.05 0.35"/>
    <position name="act_z" joint="slide_z" ctrlrange="-0.05 0.25"/>
  </actuator>
</mujoco>
