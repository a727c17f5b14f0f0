<?xml version="1.0" encoding="utf-8"?>
<!-- Lid-Open container: an open box of primitive walls with a lid hinged along its back (+y) top
     edge. A knob on a short arm sticks out of the lid's front (-y) edge: the gripper pinches the
     knob's faces and swings the lid on its arc while the knob turns on its own axle, so the grasp
     stays top-down the whole way. Frame: origin at the box's bottom centre, z up; the lid opens
     about -x, from 0 (closed, resting on its limit) to 2.09 rad (its open stop). -->
<mujoco model="lid_open_container">
  <asset>
    <material name="box_mat" rgba="0.20 0.35 0.75 1" specular="0.1" shininess="0.1"/>
    <material name="lid_mat" rgba="0.55 0.70 0.95 1" specular="0.1" shininess="0.1"/>
    <material name="handle_mat" rgba="0.95 0.75 0.10 1" specular="0.3" shininess="0.3"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <!-- floor and four walls: inner 0.17 x 0.12 m, 0.05 m deep, walls 0.01 m thick -->
        <geom name="floor" type="box" size="0.095 0.07 0.003" pos="0 0 0.003" material="box_mat" group="0" friction="1 0.005 0.0001"/>
        <geom name="wall_far" type="box" size="0.005 0.07 0.025" pos="0.09 0 0.031" material="box_mat" group="0"/>
        <geom name="wall_near" type="box" size="0.005 0.07 0.025" pos="-0.09 0 0.031" material="box_mat" group="0"/>
        <geom name="wall_back" type="box" size="0.085 0.005 0.025" pos="0 0.065 0.031" material="box_mat" group="0"/>
        <geom name="wall_front" type="box" size="0.085 0.005 0.025" pos="0 -0.065 0.031" material="box_mat" group="0"/>
        <!-- the lid; its frame sits on the hinge line, 0.5 mm above the wall tops -->
        <body name="lid" pos="0 0.07 0.0565">
          <joint name="lid_hinge" type="hinge" axis="-1 0 0" pos="0 0 0" range="0 2.09" limited="true"
                 damping="0.03" frictionloss="0.02" armature="0.002"/>
          <geom name="lid_panel" type="box" size="0.095 0.07 0.006" pos="0 -0.07 0.006" material="lid_mat" density="500" group="0"/>
          <geom name="knob_arm" type="box" size="0.005 0.017 0.005" pos="0 -0.155 0.006" material="handle_mat" density="500" group="0"/>
          <geom name="hinge_pin" type="cylinder" fromto="-0.09 0 0.003 0.09 0 0.003" size="0.005" rgba="0.3 0.3 0.3 1" group="1" contype="0" conaffinity="0" mass="0"/>
          <site name="handle" pos="0 -0.18 0.006" size="0.004" rgba="1 0 0 0"/>
          <!-- the knob turns freely on an axle parallel to the hinge; the fingers pinch its two x faces -->
          <body name="knob" pos="0 -0.18 0.006">
            <joint name="knob_axle" type="hinge" axis="1 0 0" pos="0 0 0" damping="0.002" armature="0.0005"/>
            <geom name="knob" type="box" size="0.015 0.0125 0.0125" material="handle_mat" density="1000" group="0" friction="1.2 0.005 0.0001"/>
          </body>
        </body>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.0685" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.095 0.07 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
