<!--
  dmbn-jax world: a dark table, a small cylindrical object at its centre, lights and the
  robot_view camera. envs/scene.py fills the dollar placeholders (robots, object size/colour, camera
  pose, actuators, equalities) with string.Template; it is not loadable on its own.

  Collision filtering (contype / conaffinity): the object is the only geom with contype 1; the
  table plane and the fingers have conaffinity 1; everything else has 0 / 0. So the only contact
  pairs are object-table and object-finger, all of them pairs MJX implements (plane-cylinder,
  capsule-cylinder).
-->
<mujoco model="dmbn_world">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="$timestep" integrator="implicitfast" solver="Newton" iterations="$iterations"
          ls_iterations="$ls_iterations" cone="elliptic" impratio="$impratio" gravity="0 0 -9.81">
    <flag warmstart="enable"/>
  </option>
  <size memory="4M"/>

  <visual>
    <global offwidth="$image_size" offheight="$image_size" fovy="45"/>
    <quality shadowsize="0" offsamples="$offsamples"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
    <rgba haze="0 0 0 1"/>
    <map znear="0.05" zfar="8"/>
  </visual>

  <default>
    <geom solref="0.02 1" solimp="0.95 0.99 0.001" condim="3"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2" density="0"/>
    </default>
    <default class="finger">
      <geom contype="0" conaffinity="1" group="0" friction="1.0 0.005 0.0001"/>
    </default>
    <default class="object">
      <geom contype="1" conaffinity="0" group="0" friction="0.5 0.005 0.0001"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="-0.6 -0.4 3.0" dir="0.2 0.15 -1" directional="true"
           diffuse="0.55 0.55 0.55" specular="0.1 0.1 0.1" castshadow="false"/>
    <light name="fill" pos="0.8 0.8 2.5" dir="-0.3 -0.3 -1" directional="true"
           diffuse="0.25 0.25 0.25" specular="0 0 0" castshadow="false"/>
    <camera name="robot_view" pos="$camera_pos" xyaxes="$camera_xyaxes" fovy="$camera_fovy"/>

    <!-- Table: visual top and legs, collision plane at the top surface (hidden group 3). -->
    <geom name="table_top" class="visual" type="box" pos="0 0 $table_top_center"
          size="$table_half 0.02" rgba="0.17 0.17 0.18 1"/>
    <geom name="table_plane" type="plane" pos="0 0 $table_z" size="$table_half 0.01"
          contype="0" conaffinity="1" group="3" friction="0.5 0.005 0.0001" rgba="0 0 0 0"/>
    $table_legs

    <body name="object" pos="$object_pos">
      <freejoint name="object_free"/>
      <geom name="object_geom" class="object" type="cylinder" size="$object_size"
            density="$object_density" rgba="$object_rgba"/>
    </body>

    $robots
  </worldbody>

  <equality>
    $equalities
  </equality>

  <actuator>
    $actuators
  </actuator>
</mujoco>
