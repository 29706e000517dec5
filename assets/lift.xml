<!--
  Lift plate of a delivery robot, attached to the robot's base.  A vertical
  slide with a position servo: down (0) inside the chassis, up (0.30) in the
  shelf layer when the robot carries a shelf.  The plate sphere collides only
  with shelf boards (contype 8 = shelf bit, conaffinity 0).
-->
<mujoco model="lift">
  <worldbody>
    <body name="lift" gravcomp="1">
      <inertial pos="0 0 0" mass="0.2" diaginertia="0.001 0.001 0.001"/>
      <joint name="z" type="slide" axis="0 0 1" range="0 0.3" limited="true" damping="8"
             armature="0.01"/>
      <geom name="plate" type="sphere" size="0.15" pos="0 0 0.15" contype="8" conaffinity="0"
            rgba="0.9 0.9 0.2 0.25" group="3"/>
      <geom name="plate_vis" type="cylinder" size="0.1 0.01" pos="0 0 0.17" contype="0"
            conaffinity="0" group="1" density="0" rgba="0.9 0.8 0.2 1"/>
    </body>
  </worldbody>
  <actuator>
    <position name="lift" joint="z" kp="120" ctrllimited="true" ctrlrange="0 0.3"/>
  </actuator>
</mujoco>
