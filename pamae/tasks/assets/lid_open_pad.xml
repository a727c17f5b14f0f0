<?xml version="1.0" encoding="utf-8"?>
<!-- Lid-Open target spot: a thin visual-only green pad on the table (no collision). -->
<mujoco model="lid_open_pad">
  <worldbody>
    <body>
      <body name="object">
        <geom name="pad" type="box" size="0.045 0.045 0.0008" pos="0 0 0.0008" rgba="0.15 0.75 0.25 1"
              group="1" contype="0" conaffinity="0" mass="0"/>
      </body>
      <site name="bottom_site" pos="0 0 0" rgba="0 0 0 0" size="0.005"/>
      <site name="top_site" pos="0 0 0.0016" rgba="0 0 0 0" size="0.005"/>
      <site name="horizontal_radius_site" pos="0.045 0.045 0" rgba="0 0 0 0" size="0.005"/>
    </body>
  </worldbody>
</mujoco>
