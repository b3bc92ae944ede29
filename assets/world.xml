<!--
  dmbn-jax world: a dark table, an upright cylinder on it, lights and the robot_view camera.
  envs/scene.py fills the dollar placeholders (robots, object size/colour, table, camera pose,
  actuators, equalities) with string.Template; it is not loadable on its own.

  Collision filtering (contype / conaffinity, envs/robot.py COLLISION_BITS): the table, the
  object, our robot and the other agent each own one contype bit and collide with the three
  others, never with themselves. Robot collision geoms are capsules, the object a cylinder, the
  table a plane: every pair is one MJX implements (plane-capsule, plane-cylinder,
  capsule-capsule, capsule-cylinder). Visual geoms (class "visual") collide with nothing.
-->
<mujoco model="dmbn_world">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="$timestep" integrator="implicitfast" solver="Newton" iterations="$iterations"
          ls_iterations="$ls_iterations" cone="elliptic" impratio="$impratio" gravity="0 0 -9.81">
    <flag warmstart="enable"/>
  </option>
  <size memory="8M"/>

  <visual>
    <global offwidth="$image_size" offheight="$image_size" fovy="45"/>
    <quality shadowsize="0" offsamples="$offsamples" numslices="16" numstacks="8"/>
    <headlight ambient="$ambient" diffuse="$headlight" specular="0.05 0.05 0.05"/>
    <rgba haze="0 0 0 1"/>
    <map znear="0.05" zfar="8"/>
  </visual>

  <!-- The published table is flat grey (45 +- 1.4 levels): no specular highlight. -->
  <asset>
    <material name="matte" specular="0" shininess="0" reflectance="0"/>
  </asset>

  <default>
    <geom solref="0.02 1" solimp="0.95 0.99 0.001" condim="3"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="2" density="0"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="-0.6 -0.4 3.0" dir="$key_dir" directional="true"
           diffuse="$key_diffuse" specular="0.15 0.15 0.15" castshadow="false"/>
    <camera name="robot_view" pos="$camera_pos" xyaxes="$camera_xyaxes" fovy="$camera_fovy"/>

    <!-- Table: visual top, collision plane at the top surface (hidden group 3). -->
    <geom name="table_top" class="visual" type="box" pos="$table_center" size="$table_half"
          material="matte" rgba="$table_rgba"/>
    <geom name="table_plane" type="plane" pos="$table_plane_pos" size="$table_plane_size"
          contype="$table_contype" conaffinity="$table_conaffinity" group="3"
          friction="0.5 0.005 0.0001" rgba="0 0 0 0"/>

    <body name="object" pos="$object_pos">
      <freejoint name="object_free"/>
      <geom name="object_geom" type="cylinder" size="$object_size" density="$object_density"
            rgba="$object_rgba" contype="$object_contype" conaffinity="$object_conaffinity"
            friction="0.5 0.005 0.0001"/>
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
