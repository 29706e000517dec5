<!--
  A warehouse shelf: a mocap body (task logic moves it: stored at its slot, or
  carried above its robot's lift plate).  Its only collision geom is the board,
  a box in the "shelf layer" (z 0.40 - 0.50), above the robot chassis (top at
  0.30): an unloaded robot drives under it; a loaded robot's raised lift plate
  is in that layer and is stopped by it.  contype 0 / conaffinity 8 (shelf bit).
  Legs and crates are visual only.  Geoms sit directly on the mocap body (MJX
  does not move children of mocap bodies).
-->
<mujoco model="shelf">
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
  </default>
  <worldbody>
    <body name="shelf" mocap="true">
      <geom name="board" type="box" size="0.2 0.2 0.05" pos="0 0 0.45" contype="0"
            conaffinity="8" rgba="0.55 0.4 0.25 1"/>
      <geom name="crate" class="visual" type="box" size="0.14 0.14 0.07" pos="0 0 0.57"
            rgba="0.85 0.7 0.45 1"/>
      <geom name="leg0" class="visual" type="box" size="0.015 0.015 0.2" pos="0.18 0.18 0.2"
            rgba="0.4 0.3 0.2 1"/>
      <geom name="leg1" class="visual" type="box" size="0.015 0.015 0.2" pos="-0.18 0.18 0.2"
            rgba="0.4 0.3 0.2 1"/>
      <geom name="leg2" class="visual" type="box" size="0.015 0.015 0.2" pos="0.18 -0.18 0.2"
            rgba="0.4 0.3 0.2 1"/>
      <geom name="leg3" class="visual" type="box" size="0.015 0.015 0.2" pos="-0.18 -0.18 0.2"
            rgba="0.4 0.3 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
