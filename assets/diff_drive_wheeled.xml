<!--
  Higher-fidelity differential-drive robot (robot = "wheeled").

  A free-floating base on two actuated hinge wheels and two passive casters
  (front and back), driven by real wheel-floor friction contacts: no planar
  joints, no lateral damper.  Wheels and casters are spheres (every collision
  pair stays supported by MJX-JAX); wheels have high friction, casters almost
  none; the casters sit 3 mm above the floor so that the wheels carry the
  weight (with all four touching, the casters took most of it and the wheels
  slipped).  Wheel/caster geoms have contype 32 (floor bit) and touch only the
  floor; the chassis sphere collides with robots, walls and items like the
  planar robot's.  Costs several times more per step than the planar robot
  (more DOFs and 4 floor contacts per robot): see `mjmarl bench`.
-->
<mujoco model="diff_drive_wheeled">
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
    <default class="wheel">
      <joint type="hinge" axis="0 1 0" damping="0.002" armature="0.001"/>
      <geom type="sphere" size="0.05" contype="32" conaffinity="0" condim="3"
            friction="1.2 0.01 0.001" rgba="0.1 0.1 0.1 1" mass="0.1"/>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0.05">
      <freejoint name="root"/>
      <inertial pos="0.001 0 0.05" mass="2.0" diaginertia="0.02 0.02 0.03"/>
      <geom name="chassis" type="sphere" size="0.15" pos="0 0 0.1"
            contype="7" conaffinity="1" condim="3" friction="0.5 0.005 0.0001"
            rgba="0.2 0.4 0.9 0.25" group="3" density="0"/>
      <geom name="body_vis" class="visual" type="cylinder" size="0.15 0.06" pos="0 0 0.07"
            rgba="0.2 0.4 0.9 1"/>
      <geom name="nose_vis" class="visual" type="box" size="0.06 0.03 0.02" pos="0.09 0 0.14"
            rgba="1 1 1 1"/>
      <geom name="caster_front" type="sphere" size="0.03" pos="0.11 0 -0.017" contype="32"
            conaffinity="0" condim="1" priority="1" friction="0.0 0 0" density="0" rgba="0.5 0.5 0.5 1"/>
      <geom name="caster_back" type="sphere" size="0.03" pos="-0.11 0 -0.017" contype="32"
            conaffinity="0" condim="1" priority="1" friction="0.0 0 0" density="0" rgba="0.5 0.5 0.5 1"/>
      <site name="center" pos="0 0 0.1" size="0.01"/>
      <body name="wheel_l" pos="0 0.15 0">
        <joint name="wheel_l" class="wheel"/>
        <geom name="wheel_l" class="wheel"/>
      </body>
      <body name="wheel_r" pos="0 -0.15 0">
        <joint name="wheel_r" class="wheel"/>
        <geom name="wheel_r" class="wheel"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- wheel angular speed (rad/s); ranges are set from the config -->
    <velocity name="wheel_l" joint="wheel_l" kv="0.3" ctrllimited="true" ctrlrange="-20 20"
              forcelimited="true" forcerange="-1 1"/>
    <velocity name="wheel_r" joint="wheel_r" kv="0.3" ctrllimited="true" ctrlrange="-20 20"
              forcelimited="true" forcerange="-1 1"/>
  </actuator>
</mujoco>
