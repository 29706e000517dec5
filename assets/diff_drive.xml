<!--
  Planar differential-drive robot (the default ground robot of mjmarl).

  Degrees of freedom: slide x, slide y (world frame) and hinge yaw. z is not a
  DOF, so the robot needs no floor contact.  Forward motion is driven by a
  velocity actuator on a site transmission along the robot's x axis, turning by
  a velocity actuator on the yaw hinge.  A stiff damper along the robot's y axis
  (a general actuator with affine velocity bias and no control gain) enforces the
  no-side-slip constraint of a differential drive; implicitfast integrates it
  stably (see the note on the inertial below).

  Collision: one sphere (the chassis), contype 7 = robot|wall|item bits,
  conaffinity 1 = robot bit.  Static and mocap geoms in scenes use contype 0
  with the wall (2) or item (4) bit as conaffinity, so static-static pairs never
  enter the collision pipeline (MJX-JAX does not drop them by itself).
  Visual geoms (group 1) have contype = conaffinity = 0.

  Ctrl ranges are rewritten by mjmarl.robots from the task config (max speed,
  max yaw rate); the values here are defaults.
-->
<mujoco model="diff_drive">
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0">
      <!-- The centre of mass sits 1 mm ahead of the yaw axis on purpose: with it on the
           axis the mass matrix is diagonal, MuJoCo marks the body "simple", and the
           implicitfast integrator then keeps only the diagonal of the actuator damping,
           dropping the x-y coupling of the robot-frame actuators (the robot sped up more
           slowly at some headings than at others).  See tests/test_kinematics.py. -->
      <inertial pos="0.001 0 0" mass="2.0" diaginertia="0.02 0.02 0.03"/>
      <joint name="x" type="slide" axis="1 0 0" armature="0.01" damping="0"/>
      <joint name="y" type="slide" axis="0 1 0" armature="0.01" damping="0"/>
      <joint name="yaw" type="hinge" axis="0 0 1" armature="0.005" damping="0"/>
      <geom name="chassis" type="sphere" size="0.15" pos="0 0 0.15"
            contype="7" conaffinity="1" condim="3" friction="0.5 0.005 0.0001"
            rgba="0.2 0.4 0.9 0.25" group="3"/>
      <geom name="body_vis" class="visual" type="cylinder" size="0.15 0.06" pos="0 0 0.1"
            rgba="0.2 0.4 0.9 1"/>
      <geom name="nose_vis" class="visual" type="box" size="0.06 0.03 0.02" pos="0.09 0 0.17"
            rgba="1 1 1 1"/>
      <site name="center" pos="0 0 0.15" size="0.01"/>
    </body>
  </worldbody>
  <actuator>
    <!-- forward speed in the robot frame (m/s): time constant m / kv = 0.05 s; a robot
         stalled against a wall pushes with kv x commanded speed (40 N at 1 m/s).  No force
         limit: MJX's implicit integrators ignore force clamping in the actuator
         derivative, so clamped actuators would make MJX and MuJoCo C disagree. -->
    <velocity name="forward" site="center" gear="1 0 0 0 0 0" kv="40"
              ctrllimited="true" ctrlrange="-1 1"/>
    <!-- yaw rate (rad/s); time constant 0.07 s -->
    <velocity name="turn" joint="yaw" kv="0.5" ctrllimited="true" ctrlrange="-3 3"/>
    <!-- lateral no-slip damper: force = -kd * lateral velocity, no control -->
    <general name="lateral" site="center" gear="0 1 0 0 0 0" gainprm="0" biastype="affine"
             biasprm="0 0 -600" ctrllimited="false"/>
  </actuator>
</mujoco>
