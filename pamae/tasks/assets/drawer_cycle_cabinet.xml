<?xml version="1.0" encoding="utf-8"?>
<!--
  Drawer-Cycle cabinet: a low open-front box (static) with one drawer on a slide joint.
  Frame: origin at the bottom centre of the cabinet, +x points to the back, the front face is
  the plane x = -0.11. The drawer slides out along -x (joint value = opening in metres).
  All collision geometry is boxes/capsules; the drawer keeps >= 2 mm clearance to the cabinet
  (the two are not parent-filtered because the cabinet is welded to the world), so the slide
  joint alone carries it and no drawer/cabinet contacts ever form.
  The handle bar sits 2 cm above the front panel's top edge, so the finger between bar and
  panel passes over the panel when the gripper closes along the slide axis.
-->
<mujoco model="drawer_cycle_cabinet">
  <asset>
    <material name="cabinet_wood" rgba="0.72 0.56 0.38 1" specular="0.1" shininess="0.1"/>
    <material name="drawer_wood" rgba="0.86 0.78 0.62 1" specular="0.1" shininess="0.1"/>
    <material name="drawer_inside" rgba="0.93 0.9 0.82 1" specular="0.05" shininess="0.05"/>
    <material name="handle_metal" rgba="0.15 0.15 0.18 1" specular="0.4" shininess="0.4"/>
  </asset>
  <worldbody>
    <body>
      <body name="object">
        <!-- cabinet shell: bottom, top, two sides, back (interior x -0.11..0.10, |y| < 0.11, z 0.01..0.10) -->
        <geom name="cab_bottom" type="box" pos="0 0 0.005" size="0.11 0.12 0.005" group="0" material="cabinet_wood" friction="1 0.005 0.0001"/>
        <geom name="cab_top" type="box" pos="0 0 0.105" size="0.11 0.12 0.005" group="0" material="cabinet_wood" friction="1 0.005 0.0001"/>
        <geom name="cab_side_l" type="box" pos="0 0.115 0.055" size="0.11 0.005 0.045" group="0" material="cabinet_wood"/>
        <geom name="cab_side_r" type="box" pos="0 -0.115 0.055" size="0.11 0.005 0.045" group="0" material="cabinet_wood"/>
        <geom name="cab_back" type="box" pos="0.105 0 0.055" size="0.005 0.11 0.045" group="0" material="cabinet_wood"/>
        <body name="drawer" pos="-0.11 0 0">
          <inertial pos="0.08 0 0.04" mass="0.6" diaginertia="0.004 0.003 0.005"/>
          <joint name="drawer_slide" type="slide" axis="-1 0 0" limited="true" range="0 0.15"
                 damping="12" frictionloss="1.0" armature="0.05"/>
          <!-- drawer box: floor top at z 0.020, interior x -0.003..0.180, |y| < 0.095 -->
          <geom name="drawer_floor" type="box" pos="0.0935 0 0.016" size="0.0965 0.105 0.004" group="0" material="drawer_inside" friction="1 0.005 0.0001"/>
          <geom name="drawer_side_l" type="box" pos="0.0935 0.1 0.045" size="0.0965 0.005 0.025" group="0" material="drawer_wood"/>
          <geom name="drawer_side_r" type="box" pos="0.0935 -0.1 0.045" size="0.0965 0.005 0.025" group="0" material="drawer_wood"/>
          <geom name="drawer_back" type="box" pos="0.185 0 0.045" size="0.005 0.095 0.025" group="0" material="drawer_wood"/>
          <!-- front panel covers the cabinet opening (x -0.015..-0.003, z 0.004..0.108) -->
          <geom name="drawer_front" type="box" pos="-0.009 0 0.056" size="0.006 0.12 0.052" group="0" material="drawer_wood"/>
          <!-- handle: two L brackets and a bar along y, 3.5 cm in front of the panel -->
          <geom name="handle_arm_l" type="box" pos="-0.0325 0.06 0.1" size="0.0175 0.006 0.006" group="0" material="handle_metal"/>
          <geom name="handle_arm_r" type="box" pos="-0.0325 -0.06 0.1" size="0.0175 0.006 0.006" group="0" material="handle_metal"/>
          <geom name="handle_riser_l" type="box" pos="-0.05 0.06 0.114" size="0.006 0.006 0.014" group="0" material="handle_metal"/>
          <geom name="handle_riser_r" type="box" pos="-0.05 -0.06 0.114" size="0.006 0.006 0.014" group="0" material="handle_metal"/>
          <geom name="handle_bar" type="capsule" fromto="-0.05 -0.06 0.128 -0.05 0.06 0.128" size="0.008" group="0" material="handle_metal" friction="1.5 0.005 0.0001"/>
          <site name="handle_site" pos="-0.05 0 0.128" size="0.005" rgba="0 0 0 0"/>
          <site name="drop_site" pos="0.06 0 0.045" size="0.005" rgba="0 0 0 0"/>
        </body>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.148" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.15 0.15 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
