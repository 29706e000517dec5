<!--
  Holonomic drone of the coverage task.

  Slide x, y, z joints (world frame), no rotation.  Velocity actuators track
  commanded x/y velocities; a position servo on z holds the cruise altitude (set
  by mjmarl.scene from the config; a dead drone is sent below the floor, out of
  reach of every collision geom).  gravcomp cancels gravity, so the servo needs
  no steady-state error.

  Collision: one sphere, contype 18 = drone|wall bits, conaffinity 16 = drone
  bit: drones collide with each other and with walls, never with ground robots
  (whose contype has no drone bit).
-->
<mujoco model="drone">
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0" gravcomp="1">
      <inertial pos="0.001 0 0" mass="0.5" diaginertia="0.005 0.005 0.008"/>
      <joint name="x" type="slide" axis="1 0 0" armature="0.005"/>
      <joint name="y" type="slide" axis="0 1 0" armature="0.005"/>
      <joint name="z" type="slide" axis="0 0 1" armature="0.005" damping="4"/>
      <geom name="hull" type="sphere" size="0.12" contype="18" conaffinity="16" condim="3"
            friction="0.3 0.005 0.0001" rgba="0.9 0.9 0.95 0.2" group="3"/>
      <geom name="body_vis" class="visual" type="box" size="0.06 0.06 0.02" rgba="0.25 0.25 0.3 1"/>
      <geom name="arm1_vis" class="visual" type="capsule" fromto="-0.09 -0.09 0 0.09 0.09 0"
            size="0.01" rgba="0.3 0.3 0.35 1"/>
      <geom name="arm2_vis" class="visual" type="capsule" fromto="-0.09 0.09 0 0.09 -0.09 0"
            size="0.01" rgba="0.3 0.3 0.35 1"/>
      <geom name="rotor_vis" class="visual" type="ellipsoid" size="0.12 0.12 0.005" pos="0 0 0.02"
            rgba="0.2 0.6 0.9 0.5"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="10" ctrllimited="true" ctrlrange="-1.5 1.5"/>
    <velocity name="vy" joint="y" kv="10" ctrllimited="true" ctrlrange="-1.5 1.5"/>
    <position name="alt" joint="z" kp="40" ctrllimited="true" ctrlrange="-5 5"/>
  </actuator>
</mujoco>
