<!--
  Arena base: options, floor, light, overview camera.  Walls are attached by mjmarl.scene, sized
  from the task config.
-->
<mujoco model="arena">
  <option timestep="0.0166666666667" integrator="implicitfast" cone="pyramidal" iterations="4"
          ls_iterations="6">
    <flag eulerdamp="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="640"/>
    <quality shadowsize="1024"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.3 0.3 0.3" specular="0.05 0.05 0.05"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.82 0.82 0.80" rgb2="0.74 0.74 0.72"/>
    <material name="floor" texture="grid" texrepeat="4 4" reflectance="0"/>
    <material name="wall" rgba="0.45 0.45 0.5 1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true" diffuse="0.5 0.5 0.5"
           specular="0.1 0.1 0.1"/>
    <!-- the floor touches only geoms with the floor bit (32): the wheels and
         casters of the wheeled robot; planar robots and drones never touch it -->
    <geom name="floor" type="plane" size="10 10 0.1" material="floor"
          contype="0" conaffinity="32" group="2" friction="1 0.005 0.0001"/>
    <camera name="overview" pos="0 0 8" xyaxes="1 0 0 0 1 0" fovy="45"/>
  </worldbody>
</mujoco>
